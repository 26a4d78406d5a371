"""The observer's linear solve (``estimation.observer._solve``, a performance edit of issue
13): the same numbers as ``np.linalg.solve``, None where that raises (a singular matrix),
and numpy's own result for inputs that are not finite."""

from __future__ import annotations

import numpy as np

from estimation.observer import _solve


def test_the_solve_gives_numpys_numbers() -> None:
    rng = np.random.default_rng(3)
    for n in (4, 6):
        a = rng.normal(size=(n, n))
        a = a @ a.T + n * np.eye(n)  # an innovation covariance: symmetric positive definite
        b = rng.normal(size=(n, 5))
        r = _solve(a, b)
        assert r is not None and np.array_equal(r, np.linalg.solve(a, b))


def test_a_singular_matrix_gives_none_and_no_warning(recwarn) -> None:
    a = np.array([[1.0, 2.0], [2.0, 4.0]])
    assert _solve(a, np.ones((2, 3))) is None
    assert not recwarn.list


def test_inputs_that_are_not_finite_give_what_numpy_gives() -> None:
    a = np.eye(3)
    a[1, 1] = np.nan
    r = _solve(a, np.ones((3, 2)))
    expected = np.linalg.solve(a, np.ones((3, 2)))
    assert r is not None and np.array_equal(r, expected, equal_nan=True)

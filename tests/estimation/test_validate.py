"""The issue's acceptance criteria, checked on the rod twin (one shared run, ≈3 s)."""

import pytest

from estimation.validate import paper_metrics, run_validation
from payload_app import cli


@pytest.fixture(scope="module")
def result():
    return run_validation()


def test_the_papers_figures_are_recomputed_from_its_table():
    assert paper_metrics("inward")["component_mean_n"] == pytest.approx(0.039, abs=5e-4)
    assert paper_metrics("outward")["component_mean_n"] == pytest.approx(0.072, abs=5e-4)
    assert paper_metrics("inward")["norm_mean_n"] == pytest.approx(0.061, abs=5e-4)
    assert paper_metrics("outward")["norm_mean_n"] == pytest.approx(0.110, abs=5e-4)


def test_paper_method_is_worse_outward_than_inward_as_in_the_paper(result):
    inward = result.metrics("paper", "inward")["component_mean_n"]
    outward = result.metrics("paper", "outward")["component_mean_n"]
    assert outward > 2 * inward


@pytest.mark.parametrize("label", ["directional (direction known)",
                                   "observer (direction known)"])
@pytest.mark.parametrize("case", ["inward", "outward"])
def test_with_the_direction_known_the_error_is_within_target(result, label, case):
    m = result.metrics(label, case)
    assert m["component_mean_n"] <= 0.02
    assert m["norm_mean_n"] <= 0.03


@pytest.mark.parametrize("case", ["inward", "outward"])
def test_observer_without_prior_is_accurate_where_it_can_see_and_honest_elsewhere(result, case):
    m = result.metrics("observer (no prior)", case)
    assert m["seen_mean_n"] <= 0.02
    assert m["coverage_2sigma"] >= 0.9


def test_validate_command_writes_the_report(tmp_path):
    out = tmp_path / "report.md"
    assert cli.main(["validate", "--out", str(out), "--no-sensitivity"]) == 0
    text = out.read_text()
    assert "| observer (no prior) | outward |" in text


def test_without_matplotlib_the_report_is_written_and_the_figure_skipped(tmp_path, monkeypatch,
                                                                         capsys):
    import sys

    from estimation.validate import run_validation as real_run

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import fails like when missing
    monkeypatch.setattr("estimation.validate.run_validation",
                        lambda **kw: real_run(row_s=0.2, tare_s=0.2, **kw))  # quicker run
    out = tmp_path / "r.md"
    assert cli.main(["validate", "--out", str(out), "--no-sensitivity"]) == 0
    assert "matplotlib is not installed" in capsys.readouterr().err
    assert out.exists() and not (tmp_path / "r.png").exists()

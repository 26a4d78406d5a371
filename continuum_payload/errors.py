"""The exception tree of continuum-payload, and the one way to swallow an error.

Every exception the product raises on purpose derives from :class:`ContinuumPayloadError`
and from exactly one category, as python-can's ``CanError`` tree does:

- :class:`PayloadInitError` — a part cannot be set up as asked: a bad config key, parameter,
  calibration or input file, a missing serial port, a servo of the wrong model. Fix the input;
  retrying the same call fails the same way.
- :class:`PayloadOperationError` — an operation of a working part failed: a request outside
  the workspace, a malformed sample or frame, a servo that did not answer, a refused command.
  The part stays usable; retry, or do something else.
- :class:`PayloadTimeoutError` — something did not finish in the time allowed (also a
  builtin :class:`TimeoutError`).

Each package keeps its own base (``ArmError``, ``ServoBusError``, ``EstimationError``,
``ImuError``, ``ParamError``, ``LinkError``) under the root, so a caller can catch by part or
by category. Where a class was a ``ValueError``, ``KeyError``, ``RuntimeError`` or
``TimeoutError`` it stays one.

:func:`best_effort` and :class:`FailureTally` are for the steps whose failure must not stop
what comes next (a safe stop, a log write): the failure is logged, never dropped silently.
"""

from __future__ import annotations

import logging
from collections.abc import Callable


class ContinuumPayloadError(Exception):
    """Root of every exception continuum-payload raises on purpose."""


class PayloadInitError(ContinuumPayloadError):
    """Bad configuration, parameters or files, or a part that cannot be opened: do not retry,
    fix what the message names."""


class PayloadOperationError(ContinuumPayloadError):
    """An operation of a started part failed; the part is still usable."""


class PayloadTimeoutError(ContinuumPayloadError, TimeoutError):
    """An operation did not finish within its time limit."""


def best_effort(log: logging.Logger, what: str, fn: Callable[..., object], *args: object,
                level: int = logging.WARNING, **kwargs: object) -> bool:
    """Call ``fn(*args, **kwargs)``; if it raises an :class:`Exception`, log
    ``"<what> failed: <ErrorType>: <message>"`` with the traceback at ``level`` and go on.

    Returns True if the call succeeded. ``what`` names the step (``"stow on stop"``) so the
    log line says what was skipped."""
    try:
        fn(*args, **kwargs)
    except Exception as exc:
        log.log(level, "%s failed: %s", what, _describe(exc), exc_info=True)
        return False
    return True


class FailureTally:
    """:func:`best_effort` for a step that runs often (a log write per row): the first failure
    of a run of failures is logged with its traceback, the others are only counted, and the
    first success after them logs how many there were. ``failures`` counts them all."""

    def __init__(self, log: logging.Logger, what: str, level: int = logging.ERROR) -> None:
        self._log = log
        self.what = what
        self.level = level
        self.failures = 0
        self._in_a_row = 0

    def call(self, fn: Callable[..., object], *args: object) -> bool:
        """Call ``fn(*args)``; True if it succeeded."""
        try:
            fn(*args)
        except Exception as exc:
            self.failures += 1
            self._in_a_row += 1
            if self._in_a_row == 1:
                self._log.log(self.level, "%s failed: %s (further failures are counted, not "
                              "logged, until it works again)", self.what, _describe(exc),
                              exc_info=True)
            return False
        if self._in_a_row:
            self._log.warning("%s works again after %d failures", self.what, self._in_a_row)
            self._in_a_row = 0
        return True


def _describe(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__

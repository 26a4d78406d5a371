"""The ground side's errors: what a commander of component 191 raises when an operation with
the payload fails, one class per way a command ends
(:func:`payload_app.ground_commands.command_error` picks it). A new error of the ground side
goes here, under :class:`PayloadClientError`."""

from __future__ import annotations

from continuum_payload.errors import PayloadOperationError
from mavlink_bridge.api import CommandResult, DenyReason


class PayloadClientError(PayloadOperationError, RuntimeError):
    """Base class of the ground side's errors: an operation with the payload failed (its
    timeouts are also builtin :class:`TimeoutError`); the client stays usable."""


class PayloadLinkError(PayloadClientError):
    """The link cannot be opened, or the client's I/O stopped."""


class PayloadNotFoundError(PayloadClientError, TimeoutError):
    """No heartbeat of component 191 arrived in time."""


class CommandError(PayloadClientError):
    """A command that did not end ACCEPTED. ``result`` is its last MAV_RESULT (None: no ACK at
    all), ``reason`` the payload's ARM_DENY_REASON, ``text`` what the payload said about it
    (its STATUSTEXT), ``progress`` the last progress in %."""

    def __init__(self, message: str, *, command: int, result: CommandResult | None,
                 reason: DenyReason = DenyReason.NONE, text: str = "",
                 progress: int = 0) -> None:
        super().__init__(message)
        self.command = command
        self.result = result
        self.reason = reason
        self.text = text
        self.progress = progress


class CommandTimeoutError(CommandError, TimeoutError):
    """No COMMAND_ACK at all, after every retransmission."""


class ActionTimeoutError(CommandError, TimeoutError):
    """The action was still IN_PROGRESS when the caller's time ran out (it keeps running on the
    payload; :meth:`PayloadClient.cancel` stops it)."""


class CommandTemporarilyRejectedError(CommandError):
    """MAV_RESULT_TEMPORARILY_REJECTED (e.g. starting up, or another commander holds the
    arm): the same command may succeed later."""


class CommandDeniedError(CommandError):
    """MAV_RESULT_DENIED: a parameter out of range, the wrong state, not authorised ..."""


class CommandUnsupportedError(CommandError):
    """MAV_RESULT_UNSUPPORTED."""


class CommandFailedError(CommandError):
    """MAV_RESULT_FAILED: accepted, then it did not work out (the text says why)."""


class CommandCancelledError(CommandError):
    """MAV_RESULT_CANCELLED: cancelled, aborted or superseded."""


class ParamTimeoutError(PayloadClientError, TimeoutError):
    """No PARAM_VALUE came back (for a set: not signed with the payload's key, or not an
    allowed commander, gets no reply at all)."""


class TelemetryTimeoutError(PayloadClientError, TimeoutError):
    """No telemetry update (that the caller's predicate accepts) within the time asked."""


class ParamRejectedError(PayloadClientError):
    """The payload kept another value than the one set (``value_in_force``)."""

    def __init__(self, message: str, *, name: str, value_in_force: float) -> None:
        super().__init__(message)
        self.name = name
        self.value_in_force = value_in_force


"""The ground side of the payload's protocols, with no I/O: what a commander needs to talk to
component 191, shared by :class:`payload_app.client.PayloadClient` (its own link and thread)
and the MAVProxy module :mod:`payload_app.mavproxy_payload` (MAVProxy's link and loop).

This module is what they import; where a change goes:

- :mod:`payload_app.ground_commands` — the command protocol: :class:`CommandExchange` (when to
  (re)send a COMMAND_LONG, its ACKs, its final result), :func:`command_error`, the cancel
  fallbacks, :func:`describe_request` (a command in the user's units);
- :mod:`payload_app.ground_telemetry` — what the payload sends, decoded:
  :class:`TelemetryDecoder` into an :class:`ArmTelemetry`, :class:`StatusTexts` (chunks
  reassembled), PARAM_VALUE and :func:`param_spec` (the payload's table);
- :mod:`payload_app.ground_errors` — the errors, one class per way a command ends.
"""

from __future__ import annotations

from payload_app.ground_commands import (
    CANCEL_CONFIRM_S,
    CANCEL_FALLBACK,
    MAX_CONFIRMATION,
    CancelReport,
    CommandExchange,
    CommandReply,
    cancel_fallbacks,
    command_error,
    describe_request,
    is_perch_abort,
)
from payload_app.ground_errors import (
    ActionTimeoutError,
    CommandCancelledError,
    CommandDeniedError,
    CommandError,
    CommandFailedError,
    CommandTemporarilyRejectedError,
    CommandTimeoutError,
    CommandUnsupportedError,
    ParamRejectedError,
    ParamTimeoutError,
    PayloadClientError,
    PayloadLinkError,
    PayloadNotFoundError,
)
from payload_app.ground_telemetry import (
    PAYLOAD_COMPONENT_ID,
    ArmTelemetry,
    StatusTexts,
    TelemetryDecoder,
    param_name_of,
    param_spec,
    param_value_of,
    text_of,
)

__all__ = [
    "CANCEL_CONFIRM_S", "CANCEL_FALLBACK", "MAX_CONFIRMATION", "PAYLOAD_COMPONENT_ID",
    "ActionTimeoutError", "ArmTelemetry", "CancelReport", "CommandCancelledError",
    "CommandDeniedError", "CommandError", "CommandExchange", "CommandFailedError",
    "CommandReply", "CommandTemporarilyRejectedError", "CommandTimeoutError",
    "CommandUnsupportedError", "ParamRejectedError", "ParamTimeoutError", "PayloadClientError",
    "PayloadLinkError", "PayloadNotFoundError", "StatusTexts", "TelemetryDecoder",
    "cancel_fallbacks", "command_error", "describe_request", "is_perch_abort", "param_name_of",
    "param_spec", "param_value_of", "text_of",
]

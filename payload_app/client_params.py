"""The ground client's parameter protocol: PARAM_REQUEST_READ, PARAM_SET and
PARAM_REQUEST_LIST to the payload over a :class:`~payload_app.client_link.ClientLink`, with
retries, the missing ones of a list asked by index, and a set the payload kept another value
for told apart from one it never answered. Checked against the payload's own table
(:func:`payload_app.ground_protocol.param_spec`) before anything is sent. A change to how a
parameter is read or set from the ground goes here; :class:`payload_app.client.PayloadClient`
calls these.
"""

from __future__ import annotations

import struct
import time

from mavlink_bridge.params import encode_param_value
from payload_app.client_link import ClientLink
from payload_app.config import PARAM_TABLE
from payload_app.ground_protocol import ParamRejectedError, ParamTimeoutError, param_spec


def param_get(io: ClientLink, name: str, *, retries: int, timeout_s: float) -> float:
    """One parameter's value (PARAM_REQUEST_READ; INT32 values decoded byte-wise)."""
    spec = param_spec(name)
    target = io.require_payload()
    t_sent = time.monotonic()
    for _ in range(max(1, retries)):
        io.post(io.m.MAVLink_param_request_read_message(
            target[0], target[1], spec.name.encode("ascii"), -1))
        got = _wait_param(io, spec.name, t_sent, timeout_s / max(1, retries))
        if got is not None:
            return got
    raise ParamTimeoutError(f"no PARAM_VALUE for {spec.name} from {io.who()} within "
                            f"{timeout_s:g} s")


def param_set(io: ClientLink, name: str, value: float, *, retries: int,
              timeout_s: float) -> float:
    """Set a parameter; returns the value in force (see :meth:`PayloadClient.param_set`)."""
    spec = param_spec(name)
    checked = spec.check(value)
    target = io.require_payload()
    texts_before = io.texts.count
    t_sent = time.monotonic()
    got: float | None = None
    for _ in range(max(1, retries)):
        io.post(io.m.MAVLink_param_set_message(
            target[0], target[1], spec.name.encode("ascii"),
            encode_param_value(spec, checked), int(spec.type)))
        got = _wait_param(io, spec.name, t_sent, timeout_s / max(1, retries))
        if got is not None:
            break
    if got is None:
        raise ParamTimeoutError(
            f"no PARAM_VALUE for {spec.name} from {io.who()} within {timeout_s:g} s "
            "after PARAM_SET: a payload with signing on ignores an unsigned set or one "
            "from a commander it does not allow")
    if not _same_float32(got, checked):
        with io.cond:  # the link notifies on every message it keeps
            text = io.cond.wait_for(lambda: _param_text(io, texts_before), 0.5)
        raise ParamRejectedError(
            f"{spec.name} = {_with_unit(checked, spec.unit)}: the payload kept "
            f"{_with_unit(got, spec.unit)}" + (f" ({text})" if text else ""),
            name=spec.name, value_in_force=got)
    return got


def all_params(io: ClientLink, *, timeout_s: float) -> dict[str, float]:
    """Every parameter (PARAM_REQUEST_LIST; the missing ones asked by index)."""
    target = io.require_payload()
    t_sent = time.monotonic()
    io.post(io.m.MAVLink_param_request_list_message(target[0], target[1]))
    deadline = t_sent + timeout_s
    quiet_s = 0.5
    with io.cond:
        while True:
            fresh = {k: v for k, v in io.params.items() if v[3] >= t_sent}
            count = max((v[2] for v in fresh.values()), default=len(PARAM_TABLE))
            if fresh and len(fresh) >= count:
                break
            last = max((v[3] for v in fresh.values()), default=t_sent)
            now = time.monotonic()
            if now >= deadline:
                missing = sorted({s.name for s in PARAM_TABLE} - set(fresh))
                raise ParamTimeoutError(
                    f"only {len(fresh)} of {count} parameters from {io.who()} within "
                    f"{timeout_s:g} s" + (f" (missing {', '.join(missing)})"
                                           if missing else ""))
            if now - last >= quiet_s:  # ask for the missing ones by index
                have = {v[1] for v in fresh.values()}
                for index in range(count):
                    if index not in have:
                        io.post(io.m.MAVLink_param_request_read_message(
                            target[0], target[1], b"", index))
                quiet_s += 0.5
            io.cond.wait(0.05)
        ordered = sorted(fresh.items(), key=lambda kv: kv[1][1])
    return {k: v[0] for k, v in ordered}


def _wait_param(io: ClientLink, name: str, since_s: float, timeout_s: float) -> float | None:
    def answered() -> tuple[float, int, int, float] | None:
        io.check_io()
        got = io.params.get(name)
        return got if got is not None and got[3] >= since_s else None

    with io.cond:  # the link notifies on every message it keeps
        got = io.cond.wait_for(answered, timeout_s)
    return None if got is None else got[0]


def _param_text(io: ClientLink, since: int) -> str:
    return next((t for _s, _v, t in reversed(io.texts.since(since))
                 if t.startswith("param")), "")


def _with_unit(value: float, unit: str) -> str:
    return f"{value:g} {unit}" if unit else f"{value:g}"


def _same_float32(a: float, b: float) -> bool:
    return struct.pack("<f", a) == struct.pack("<f", b)

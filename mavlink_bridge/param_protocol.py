"""The MAVLink parameter protocol on our component, over a :class:`ParamStore`.

- PARAM_REQUEST_LIST (to us or broadcast) → every PARAM_VALUE, in index order.
- PARAM_REQUEST_READ by id (param_index −1) or index → that PARAM_VALUE; unknown → silence.
- PARAM_SET (to us, authorised) → range check → app's ``on_param_changed`` → persisted →
  PARAM_VALUE broadcast with the value now in force (the old one when refused).
  An unauthorised PARAM_SET has no effect and no reply; an unknown name, no reply.
INT32 parameters travel byte-wise in the float (see :func:`encode_param_value`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from mavlink_bridge.params import (
    ParamError,
    ParamSpec,
    ParamStore,
    UnknownParamError,
    decode_param_set,
    encode_param_value,
)


@dataclass(slots=True)
class ParamStats:
    sets_accepted: int = 0
    sets_rejected: int = 0
    sets_unauthorized: int = 0
    values_sent: int = 0


def _param_id(msg: Any) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamServer:
    def __init__(
        self,
        m: ModuleType,
        store: ParamStore,
        send: Callable[[Any], None],
        *,
        our_ids: Callable[[], tuple[int, int]],
        authorized: Callable[[Any], bool],
        on_changed: Callable[[str, float], bool],
        on_message: Callable[[str, int], None] | None = None,
    ) -> None:
        self._m = m
        self.store = store
        self._send = send
        self._our_ids = our_ids
        self._authorized = authorized
        self._on_changed = on_changed
        self._on_message = on_message
        self.stats = ParamStats()

    def _for_us(self, msg: Any, allow_broadcast: bool) -> bool:
        our_sys, our_comp = self._our_ids()
        if msg.target_system not in (0, our_sys):
            return False
        return msg.target_component == our_comp or (allow_broadcast and msg.target_component == 0)

    def param_value(self, spec: ParamSpec) -> Any:
        value = self.store.get(spec.name)
        return self._m.MAVLink_param_value_message(
            spec.name.encode("ascii"), encode_param_value(spec, value), int(spec.type),
            len(self.store), self.store.index_of(spec.name),
        )

    def _emit(self, spec: ParamSpec) -> None:
        self.stats.values_sent += 1
        self._send(self.param_value(spec))

    def handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg, allow_broadcast=True):
                for spec in self.store.table:
                    self._emit(spec)
        elif kind == "PARAM_REQUEST_READ":
            if not self._for_us(msg, allow_broadcast=True):
                return
            try:
                if msg.param_index >= 0:
                    spec = self.store.spec_at(msg.param_index)
                else:
                    spec = self.store.spec(_param_id(msg))
            except UnknownParamError:
                return
            self._emit(spec)
        elif kind == "PARAM_SET":
            self._handle_set(msg)

    def _handle_set(self, msg: Any) -> None:
        if not self._for_us(msg, allow_broadcast=False):
            return
        if not self._authorized(msg):
            self.stats.sets_unauthorized += 1
            return
        try:
            spec = self.store.spec(_param_id(msg))
        except UnknownParamError:
            return
        value = decode_param_set(spec, msg.param_value, msg.param_type)
        try:
            checked = spec.check(value)
            if not self._on_changed(spec.name, checked):
                raise ParamError(f"{spec.name} = {checked:g} refused by the payload")
            self.store.set(spec.name, checked)
            self.stats.sets_accepted += 1
        except (ParamError, OSError) as exc:
            self.stats.sets_rejected += 1
            if self._on_message is not None:
                self._on_message(f"param rejected: {exc}", 4)
        self._emit(spec)

"""The PARAM protocol over the stand-in's :class:`~sitl.px4.param_table.ParamTable`:
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET, each answered with PARAM_VALUE (values
bytewise-encoded as PX4 does); an unknown name gets only a STATUSTEXT, as in PX4.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl.px4.mavlink.telemetry import SEVERITY_WARNING, send_statustext
from sitl.px4.param_table import MAV_PARAM_TYPE_REAL32, ParamTable, encode_bytewise

_PARAMS_PER_CYCLE = 16


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")


class ParamServer:
    """Serves ``table`` through codec ``mav``; values set persist in the table.

    ``on_changed`` is called with the table after every successful PARAM_SET. A PARAM_SET with
    the wrong type, a non-finite float or a value the table or ``on_changed`` refuses
    (ValueError, e.g. a negative gain) keeps the old value and answers with it. A requested
    list goes out 16 values per :meth:`send_batch`.
    """

    def __init__(
        self,
        table: ParamTable,
        mav: Any,
        on_changed: Callable[[ParamTable], None] | None,
    ) -> None:
        self._params = table
        self._mav = mav
        self._on_changed = on_changed
        self._cursor: int | None = None

    @property
    def listing(self) -> bool:
        """Whether a requested list is still being sent."""
        return self._cursor is not None

    def request_list(self) -> None:
        """PARAM_REQUEST_LIST: (re)start sending every value, in table order."""
        self._cursor = 0

    def send_batch(self) -> None:
        """Send the next values of a requested list (nothing if none is pending)."""
        if self._cursor is None:
            return
        end = min(self._cursor + _PARAMS_PER_CYCLE, len(self._params))
        for index in range(self._cursor, end):
            self._send_param(index)
        self._cursor = end if end < len(self._params) else None

    def handle_read(self, msg: Any) -> None:
        """PARAM_REQUEST_READ by index (if >= 0) or by name."""
        if msg.param_index >= 0:
            if msg.param_index < len(self._params):
                self._send_param(msg.param_index)
            return
        name = _param_name(msg.param_id)
        if name in self._params:
            self._send_param(self._params.index_of(name))
        else:
            send_statustext(self._mav, SEVERITY_WARNING, f"[pm] unknown param: {name}")

    def handle_set(self, msg: Any) -> None:
        """PARAM_SET: store the value (or keep the old one) and answer with the stored one."""
        name = _param_name(msg.param_id)
        if name not in self._params:
            send_statustext(self._mav, SEVERITY_WARNING, f"[pm] unknown param: {name}")
            return
        entry = self._params.get(name)
        try:
            if msg.param_type != entry.param_type:
                raise ValueError(f"type {msg.param_type} is not the parameter's {entry.param_type}")
            if entry.param_type == MAV_PARAM_TYPE_REAL32 and not math.isfinite(msg.param_value):
                raise ValueError("not finite")
            self._params.set_from_wire(name, msg.param_value)
            if self._on_changed is not None:
                self._on_changed(self._params)
        except ValueError as exc:
            self._params.set(name, entry.value)  # keep the old value (also in the model)
            send_statustext(self._mav, SEVERITY_WARNING, f"[pm] rejected {name}: {exc}")
        self._send_param(self._params.index_of(name))

    def _send_param(self, index: int) -> None:
        entry = self._params.by_index(index)
        self._mav.param_value_send(
            entry.name.encode("ascii"),
            encode_bytewise(entry.value, entry.param_type),
            entry.param_type,
            len(self._params),
            index,
        )


__all__ = ["ParamServer"]

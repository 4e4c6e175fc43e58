"""The MAVLink parameter protocol as a vehicle (list, read, set) over ``app.params.ParamTable``, for
``app/services/gcs.py``.

PARAM_REQUEST_LIST starts a stream of every PARAM_VALUE on the link it came from, ``per_turn`` at a time every
``period_s`` (a new request restarts it); PARAM_REQUEST_READ by index, or by id when the index is -1 (an unknown
id or index gets no answer, as ArduPilot); PARAM_SET checked against the table (the value taken as the
shortest decimal of its float32), applied with ``SetParams``; accepted, it is written to the parameter file
and echoed on every link; refused (out of range, or by the vehicle) the old value is echoed to the sender and a
STATUSTEXT names the id, the value and the allowed range; an unknown id gets only the STATUSTEXT. A retry of
a value already held is answered with the echo alone. Every value goes out as MAV_PARAM_TYPE_REAL32.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)
from app.params import ParamError, ParamTable, shortest_float32, write_param_file
from app.vehicle import EventResult, SetParams, Severity, VehicleEvent

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink


@dataclass
class ParamStats:
    sent: int = 0  # PARAM_VALUE sent (streams, reads, echoes)
    lists: int = 0  # PARAM_REQUEST_LIST served
    set: int = 0  # PARAM_SET accepted (retries of a value held included)
    refused: int = 0  # PARAM_SET refused: unknown id, out of range, or by the vehicle
    reads_unknown: int = 0  # PARAM_REQUEST_READ of an id or index that does not exist
    file_errors: int = 0  # an accepted value that could not be written to the parameter file


@dataclass
class _Stream:
    pending: deque[int]
    due_s: float


class ParamServer:
    """The vehicle's side of the parameter protocol (module docstring). ``send(link, msg)`` answers on one link,
    ``broadcast(msg)`` on every link, ``say(severity, text)`` is a STATUSTEXT, ``apply`` the vehicle's door."""

    def __init__(self, params: ParamTable, param_file: Path | None, apply: Callable[[VehicleEvent], EventResult],
                 send: Callable[[Any, Any], None], broadcast: Callable[[Any], None], say: Callable[[int, str], None],
                 clock: Callable[[], float], *, per_turn: int = 4, period_s: float = 0.02) -> None:
        self.params = params
        self.param_file = param_file
        self.apply = apply
        self.send = send
        self.broadcast = broadcast
        self.say = say
        self.clock = clock
        self.per_turn = per_turn
        self.period_s = period_s
        self.stats = ParamStats()
        self._streams: dict[int, tuple[Any, _Stream]] = {}  # by id() of the link

    def value_message(self, index: int) -> Any:
        spec = self.params.entries[index]
        return mavlink.MAVLink_param_value_message(spec.id.encode(), self.params.value(spec.id),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _send_value(self, link: Any, index: int) -> None:
        self.stats.sent += 1
        self.send(link, self.value_message(index))

    # ---------------------------------------------------------------- list, read

    def on_request_list(self, link: Any, msg: Any) -> None:
        self.stats.lists += 1
        self._streams[id(link)] = (link, _Stream(deque(range(len(self.params))), self.clock()))

    def pump(self, now_s: float) -> float:
        """Send what is due of every stream; returns when the next batch is due (inf when none is left)."""
        wake = math.inf
        for key, (link, st) in list(self._streams.items()):
            if now_s >= st.due_s:
                for _ in range(min(self.per_turn, len(st.pending))):
                    self._send_value(link, st.pending.popleft())
                st.due_s = now_s + self.period_s
            if st.pending:
                wake = min(wake, st.due_s)
            else:
                del self._streams[key]
        return wake

    def on_request_read(self, link: Any, msg: Any) -> None:
        index = int(msg.param_index)
        if index == -1:
            pid = str(msg.param_id)
            if pid not in self.params:
                self.stats.reads_unknown += 1
                return
            index = self.params.index_of(pid)
        elif not 0 <= index < len(self.params):
            self.stats.reads_unknown += 1
            return
        self._send_value(link, index)

    # ---------------------------------------------------------------- set

    def on_set(self, link: Any, msg: Any) -> None:
        pid = str(msg.param_id)
        value = shortest_float32(float(msg.param_value))  # 0.6 typed arrives as float32 0.6000000238
        if pid not in self.params:
            self.stats.refused += 1
            self.say(Severity.WARNING, f"PARAM_SET {pid} = {value:g} refused: unknown parameter")
            return
        index = self.params.index_of(pid)
        spec = self.params.spec(pid)
        try:
            overrides = self.params.check(pid, value)
        except ParamError as e:
            self.stats.refused += 1
            self._send_value(link, index)
            self.say(Severity.WARNING, str(e))
            return
        if spec.to_param(spec.check(value)) == self.params.value(pid):  # a retry, or no change: the echo alone
            self.stats.set += 1
            self._send_value(link, index)
            return
        res = self.apply(SetParams(overrides, source=f"gcs {msg.get_srcSystem()}"))
        if not res.accepted:
            self.stats.refused += 1
            self._send_value(link, index)
            self.say(Severity.WARNING, f"{pid} = {value:g} refused: {res.text}; allowed {spec.range_text()}")
            return
        self.params.set(pid, value)
        self.stats.set += 1
        self._persist(pid)
        self.stats.sent += 1
        self.broadcast(self.value_message(index))  # every ground station sees the change

    def _persist(self, pid: str) -> None:
        if self.param_file is None:
            return
        try:
            write_param_file(self.param_file, self.params.values())
        except (OSError, ParamError) as e:
            self.stats.file_errors += 1
            self.say(Severity.ERROR, f"{pid} set but not saved to {self.param_file}: {e}")

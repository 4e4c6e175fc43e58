"""The tick's straight-leg rows (the GPS velocity against the heading, kept per fix for the heading offset A)
grow while something still holds a frame that looked at them: the transit's check must read a copy, not a view.

A view exports the array's buffer; a frame kept alive after its function returned keeps its locals, the view
among them (a sampling profiler does that: Dask's workers run one, and two S5 campaign runs of 32 died with
"BufferError: cannot resize an array that is exporting buffers" at the next fix's row). Here a profile hook keeps
the check's frames, as such a profiler would, and the rows must still grow."""

from __future__ import annotations

import sys
from array import array
from types import FrameType
from typing import Any

from app.config import Config, replace
from app.vehicle import LEG_COLUMNS, VehicleTick


def test_the_rows_grow_while_a_frame_of_the_transit_check_is_kept() -> None:
    cfg = replace(Config(), {"mission": {"current_id_enable": False, "transit_s": 300.0}})
    tick = VehicleTick(cfg, strategies=())
    # 200 fixes of a straight leg at 1 Hz: time, heading, u, v, GPS vN, vE, rate
    tick._legs = array("d", [v for k in range(200) for v in (float(k), 0.5, 1.9, 0.0, 1.7, 0.9, 0.0)])
    kept: list[FrameType] = []

    def keep(frame: FrameType, event: str, arg: Any) -> None:
        if event == "return" and frame.f_code.co_name == "_transit_flown":
            kept.append(frame)  # alive after the return, with its locals

    sys.setprofile(keep)
    try:
        flown = tick._transit_flown(cfg.nav.heading_cal)
    finally:
        sys.setprofile(None)
    assert kept and "rows" in kept[0].f_locals  # the frame and its rows outlived the call
    assert flown is False  # 200 s of leg, less the settling, is short of the 300 s asked
    tick._legs.extend((200.0, 0.5, 1.9, 0.0, 1.7, 0.9, 0.0))  # the next fix's row: BufferError with a view
    assert len(tick._legs) == 201 * LEG_COLUMNS

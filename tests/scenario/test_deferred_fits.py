"""GIVEN the circle manoeuvre flown onboard, WHEN it ends, THEN its fits (the current, the deviation curve) act from
the first sample ``nav.fit_apply_delay_s`` after its end, whatever runs them and however long they take: inline, a
worker thread, or a runner not done at that sample (the tick then waits, and says so): the same estimate, bit for
bit."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from app.config import Config, replace
from app.mission import MissionState
from app.vehicle import Arm, FitRunner, StartMission, UploadMission, VehicleTick
from sim.scenarios import get_scenario
from sim.world import World

CIRCLE_S = 135.0
DELAY_S = 7.5


class _Late:
    """A handle never done before it is asked for: the fit runs when the tick waits for it."""

    def __init__(self, fn: Any, args: Any, kwargs: Any) -> None:
        self.call = (fn, args, kwargs)

    def done(self) -> bool:
        return False

    def result(self) -> Any:
        fn, args, kwargs = self.call
        return fn(*args, **kwargs)


class LateFits:
    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> _Late:
        return _Late(fn, args, kwargs)


def _fly(cfg: Config, fits: FitRunner | None) -> dict[str, Any]:
    vcfg = replace(cfg, {"mission": {"current_id_enable": True, "current_id_duration_s": CIRCLE_S},
                         "nav": {"fit_apply_delay_s": DELAY_S}})
    sc = get_scenario("S2", cfg)
    world = World(cfg, sc, seed=1, at_rest=True)
    tick = VehicleTick(vcfg, strategies=("mains",), fits=fits)
    north, texts, started = [], [], False
    circle_end_t = identified_t = learnt_t = None
    prev_t = None
    for _ in range(round((CIRCLE_S + DELAY_S + 20.0) / world.dt_s)):
        ws = world.sense()
        was = tick.state
        out = tick.step(ws.imu, (ws.gps,) if ws.gps else (), (ws.depth,) if ws.depth else ())
        if not started and tick.initialised:
            assert tick.apply(UploadMission(sc.waypoints)).accepted
            assert tick.apply(Arm()).accepted and tick.apply(StartMission()).accepted
            started = True
        if was == MissionState.CURRENT_ID and tick.state == MissionState.RUNNING:
            circle_end_t = out.t_s
        if out.current_id is not None:
            identified_t = (prev_t, out.t_s)
        if out.heading_cal is not None:
            learnt_t = out.t_s
        texts += [n.text for n in out.notices]
        if "mains" in out.nav:
            north.append(out.nav["mains"].north_m)
        prev_t = out.t_s
        c = out.command
        world.set_command(c.rudder_rad, c.stern_plane_rad, c.thruster_rpm if c.thruster_on else 0.0)
        world.advance()
    return {"north": np.array(north), "texts": texts, "circle_end_t": circle_end_t, "identified_t": identified_t,
            "learnt_t": learnt_t}


def test_the_circle_fits_act_at_a_sample_the_data_fix_whatever_runs_them(cfg: Config) -> None:
    inline = _fly(cfg, None)
    # the current acts at the first sample at or after the circle's end plus the delay, the curve with it
    assert inline["circle_end_t"] is not None and inline["identified_t"] is not None, inline["texts"]
    before, at = inline["identified_t"]
    due = inline["circle_end_t"] + DELAY_S
    assert before < due - 1e-9 <= at
    # (135 s is too short a circle for the deviation curve: its fit refuses, said at the same sample)
    assert inline["learnt_t"] is None and any("heading deviation not learnt" in t for t in inline["texts"])
    assert any("current identified" in t for t in inline["texts"])
    assert not any("waited" in t for t in inline["texts"])
    with ThreadPoolExecutor(max_workers=1) as pool:
        threaded = _fly(cfg, pool)
    late = _fly(cfg, LateFits())
    for other in (threaded, late):
        assert other["identified_t"] == inline["identified_t"]
        assert np.array_equal(other["north"], inline["north"])
    # a fit not done at its sample: the tick waited for it, and said so
    assert any("the circle fits were not done at their sample: the tick waited" in t for t in late["texts"])

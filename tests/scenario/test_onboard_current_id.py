"""GIVEN a vehicle told a wrong current, WHEN it flies the circle manoeuvre after MISSION_START (CID_ENABLE),
THEN it identifies the current onboard from its own GPS fixes and its filters carry on with it."""

from __future__ import annotations

import math

import pytest

from app.config import Config, replace
from app.mission import MissionState
from app.vehicle import Arm, Notice, StartMission, UploadMission, VehicleTick
from sim.scenarios import get_scenario
from sim.world import World

CIRCLE_S = 600.0
SEED = 4


def test_the_circle_manoeuvre_identifies_the_current_onboard(cfg: Config) -> None:
    vcfg = replace(cfg, {"mission": {"current_id_enable": True, "current_id_duration_s": CIRCLE_S},
                         "nav": {"current_speed0_mps": 0.05, "current_direction_deg": 250.0}})
    sc = get_scenario("S2", cfg).with_overrides(current_speed_mps=0.25, current_dir_deg=30.0)
    world = World(cfg, sc, seed=SEED, at_rest=True)
    tick = VehicleTick(vcfg, strategies=("mains",))
    notices: list[Notice] = []
    identified_at = None
    started = False
    n = round((CIRCLE_S + 60.0) / world.dt_s)
    for k in range(n):
        ws = world.sense()
        out = tick.step(ws.imu, (ws.gps,) if ws.gps else (), (ws.depth,) if ws.depth else ())
        notices += out.notices
        if not started and tick.initialised:
            assert tick.apply(UploadMission(sc.waypoints)).accepted
            assert tick.apply(Arm()).accepted and tick.apply(StartMission()).accepted
            started = True
            assert tick.state == MissionState.CURRENT_ID
        if out.current_id is not None:
            identified_at = (k, out.current_id)
        c = out.command
        world.set_command(c.rudder_rad, c.stern_plane_rad, c.thruster_rpm if c.thruster_on else 0.0)
        world.advance()
    assert identified_at is not None, [n.text for n in notices]
    k, res = identified_at
    assert tick.state == MissionState.RUNNING  # the waypoints follow the circle
    # the truth's 0.25 m/s to 30 deg, from a 10-minute circle of Garmin-class fixes (the simulated GPS error)
    # (a seeded world started at the first fix: one outcome per build; margins: direction -1.17 deg of 4, speed
    # +1.0 % of 12 %, the filter's direction 0.21 deg of 1 from the identified, its speed 0.001 of 0.05 m/s)
    assert abs(math.remainder(res.beta_c_deg - 30.0, 360.0)) < 4.0
    assert res.V_c_mps == pytest.approx(0.25, rel=0.12)
    est = tick.estimate
    assert est is not None
    # the filter is rebuilt on the identified direction; its current across that direction (an error state) then
    # turns the estimate by what the fixes say, a little
    assert abs(math.degrees(math.remainder(est.current_dir_rad - math.radians(res.beta_c_deg), 2 * math.pi))) < 1.0
    assert abs(est.current_speed_mps - 0.25) < 0.05  # the filter runs on from the identified current
    assert any("current identified" in n.text for n in notices)

"""The autopilot on the 6-DOF NLDM: the 30 deg heading step, the 0.8 deg/s ramp, the 5 m depth hold.

The loops here are closed directly on the plant (``Nldm.step``), independent of the step-response tool,
so the figure in config/hrc_auv.toml is checked by a second implementation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import load_config
from app.control import Autopilot, ControlMeasurement
from app.guidance import DepthReference, HeadingRateLimiter
from drivers.vocab.messages import GuidanceReference, ssa
from sim.nldm import Nldm, X

CFG = load_config()
DT = CFG.sim.dt_s


@pytest.fixture(scope="module")
def plant() -> Nldm:
    return Nldm.from_config(CFG.vehicle)


def _measure(x: np.ndarray) -> ControlMeasurement:
    return ControlMeasurement(heading_rad=float(x[X.PSI]), yaw_rate_radps=float(x[X.R]), depth_m=float(x[X.D]),
                              pitch_rad=float(x[X.THETA]), pitch_rate_radps=float(x[X.Q]), u_mps=float(x[X.UR]))


def _cruise(plant: Nldm) -> np.ndarray:
    return plant.initial_state(u_mps=1.9, rpm=CFG.control.thruster_rpm)


def test_30_degree_heading_step_settles_in_about_40_s_with_little_overshoot(plant: Nldm) -> None:
    # GIVEN the vehicle cruising north at 1.9 m/s (500 rpm) in still water
    x = _cruise(plant)
    assert abs(x[X.UR] - 1.9) < 0.05
    ap = Autopilot(CFG.control)
    # WHEN the heading reference steps by 30 deg, with no rate limiter
    ref = GuidanceReference(t_s=0.0, heading_ref_rad=math.radians(30.0), depth_ref_m=0.0, thruster_on=True)
    zero = np.zeros(3)
    cmd = np.zeros(3)
    n = int(120.0 / DT)
    psi = np.empty(n)
    rudder = np.empty(n)
    for k in range(n):
        c = ap.step(ref, _measure(x), k * DT)
        cmd[:] = (c.rudder_rad, c.stern_plane_rad, c.thruster_rpm)
        x = plant.step(x, cmd, zero, zero, DT)
        psi[k] = math.degrees(ssa(x[X.PSI]))
        rudder[k] = c.rudder_rad
    t = (np.arange(n) + 1) * DT
    outside = np.nonzero(np.abs(psi - 30.0) > 2.0)[0]
    settling_s = t[outside[-1] + 1]
    overshoot_pct = (psi.max() - 30.0) / 30.0 * 100.0
    # THEN it settles within +-2 deg in about 40 s (the paper's figure) with at most 10 % overshoot
    assert 20.0 <= settling_s <= 42.0, f"settling {settling_s:.1f} s"
    assert overshoot_pct <= 10.0, f"overshoot {overshoot_pct:.1f} %"
    assert abs(psi[-1] - 30.0) < 1.0
    # and the rudder never left +-30 deg nor moved faster than the servo's 30 deg/s
    assert np.abs(rudder).max() <= CFG.control.heading.output_limit + 1e-12
    assert np.abs(np.diff(rudder)).max() <= CFG.control.heading.output_rate_limit * DT + 1e-12


def test_a_0_8_deg_per_s_reference_ramp_is_tracked_closely(plant: Nldm) -> None:
    # GIVEN the rate-limited reference of a 90 deg turn (the paper's hardest manoeuvre)
    x = _cruise(plant)
    ap = Autopilot(CFG.control)
    lim = HeadingRateLimiter.from_config(CFG.guidance)
    lim.reset(0.0, 0.0)
    zero = np.zeros(3)
    cmd = np.zeros(3)
    worst = 0.0
    for k in range(int(180.0 / DT)):
        t = k * DT
        h, r = lim.update(math.radians(90.0), t)
        ref = GuidanceReference(t_s=t, heading_ref_rad=h, depth_ref_m=0.0, thruster_on=True,
                                heading_ref_rate_radps=r)
        c = ap.step(ref, _measure(x), t)
        cmd[:] = (c.rudder_rad, c.stern_plane_rad, c.thruster_rpm)
        x = plant.step(x, cmd, zero, zero, DT)
        worst = max(worst, abs(math.degrees(ssa(h - x[X.PSI]))))
    # THEN the heading follows the ramp within 1 deg throughout (the steady-turn feed-forward at work)
    assert worst < 1.0, f"worst tracking error {worst:.2f} deg"
    assert math.degrees(ssa(x[X.PSI])) == pytest.approx(90.0, abs=0.5)


def test_depth_dive_and_hold_at_5_m(plant: Nldm) -> None:
    # GIVEN the vehicle at the surface, WHEN it is told to hold 5 m (reference rate-limited at 0.2 m/s)
    x = _cruise(plant)
    ap = Autopilot(CFG.control)
    zref = DepthReference.from_config(CFG.guidance)
    zref.reset(0.0, 0.0)
    zero = np.zeros(3)
    cmd = np.zeros(3)
    depth = []
    for k in range(int(200.0 / DT)):
        t = k * DT
        z, _ = zref.update(5.0, t)
        ref = GuidanceReference(t_s=t, heading_ref_rad=0.0, depth_ref_m=z, thruster_on=True)
        c = ap.step(ref, _measure(x), t)
        cmd[:] = (c.rudder_rad, c.stern_plane_rad, c.thruster_rpm)
        x = plant.step(x, cmd, zero, zero, DT)
        depth.append(x[X.D])
    d = np.array(depth)
    # THEN it never goes more than 0.2 m past 5 m, and from 60 s on holds 5 m within +-0.2 m
    assert d.max() < 5.2
    assert np.abs(d[int(60.0 / DT):] - 5.0).max() < 0.2
    assert abs(math.degrees(x[X.THETA])) < 1.0


def test_step_response_tool_prints_the_figures_and_writes_the_plot(tmp_path, capsys) -> None:
    import json

    from tools.cli import main

    assert main(["step-response", "--no-depth", "--json", "--out", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    h = doc["heading"]
    assert h["step_deg"] == 30.0 and h["settling_s"] <= 42.0 and h["overshoot_pct"] <= 10.0
    assert 0.0 < h["rise_s"] < h["settling_s"]
    assert (tmp_path / "step_response.png").stat().st_size > 10_000
    # a refused option: exit status 2 and a message naming it
    assert main(["step-response", "--depth-m", "12", "--out", str(tmp_path)]) == 2
    assert "--depth-m 12" in capsys.readouterr().err

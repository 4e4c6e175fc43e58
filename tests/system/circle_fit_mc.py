"""The spread of ``test_sitl_gcs_fly``'s learnt deviation curve, by Monte Carlo (run once; the figures are written
beside the test's assertions). ``python -m tests.system.circle_fit_mc [--wait-s W] [--draws N]``.

Why a Monte Carlo and not the fit's own standard errors: the test's circle is 240 s (221 one-second bins after
the 20 s settle, 2.3 turns). Over so few turns the compass-minus-gyro residual's power at the curve's harmonics
is mostly taken by the harmonics themselves, so the Newey-West standard error of ``fit_turn`` sees only a
fraction of it: the gyro's angle random walk (0.03 deg/s/sqrt(Hz): about 0.05 deg on B over 221 s) and the
compass's 0.3 deg / 300 s Gauss-Markov term (about 0.04 deg) are each larger than the 0.01-0.02 deg the fit
reports. The errors are linear in Gaussian processes, so the estimate's error is Gaussian (to the small
nonlinearity of the heading-dependent regressors) and its spread is what the test's allowance needs.

How: the world and the vehicle tick fly the test's circle in-process (S2's environment without a mission, the
test's seed, at rest ``--wait-s`` seconds as the SITL waits for the ground station, then the one-leg plan with
``CID_DURATION_S`` 240), which gives the trajectory and the learnt curve of that one realisation. Then, per draw,
the simulator's own AHRS and wave error processes (``sim.sensors.Ahrs``, ``sim.environment.Environment``, fresh
generators) are laid on that trajectory, binned as ``TurnAccumulator`` bins and fitted by ``fit_turn`` over the
vehicle's window (from the settle) and over ``hrc-auv calibrate-heading``'s (the whole held rudder). A ground
station that connects at another moment flies the same circle shape on other stretches of the same stationary
processes, so the spread over draws is the spread over connection moments too.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from dataclasses import replace as dc_replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.config import Config, load_config, replace
from app.mission_files import parse_plan
from app.nav.heading_cal import basis, fit_turn, turn_start_s
from app.vehicle import Arm, StartMission, UploadMission, VehicleTick
from sim.environment import Environment
from sim.scenarios import get_scenario
from sim.sensors import Ahrs
from sim.world import World, scenario_config

ONE_LEG = Path(__file__).resolve().parents[1] / "data" / "one_leg.plan"
SEED = 3  # test_sitl_gcs_fly's
CIRCLE_S = 240.0  # its CID_DURATION_S


@dataclass(frozen=True)
class Circle:
    """One in-process flight of the test's circle: the truth from the circle's start to the curve learnt."""

    t_start_s: float
    n_bins: int  # the bins the vehicle's fit used
    traj: NDArray[np.float64]  # t, heading (unwrapped), roll, pitch, q, r (truth)
    true_rad: NDArray[np.float64]  # the drawn curve A..E
    learnt_rad: NDArray[np.float64]  # A..E as the vehicle learnt them (A not learnt: 0)
    learnt_se_rad: NDArray[np.float64]
    current_err_ne_mps: tuple[float, float]  # identified minus truth, at the identification
    current_se: tuple[float, float]  # the identification's standard errors: speed (m/s), direction (deg)


def fly(cfg: Config, wait_s: float) -> Circle:
    vcfg = replace(cfg, {"mission": {"current_id_enable": True, "current_id_duration_s": CIRCLE_S}})
    sc = get_scenario("S2", cfg)
    sc = dc_replace(sc, name=f"{sc.name} (no mission)", waypoints=(), schedule=None)
    world = World(cfg, sc, seed=SEED, at_rest=True)
    tick = VehicleTick(vcfg, strategies=("mains",))
    items = parse_plan(ONE_LEG.read_text()).items
    rows: list[tuple[float, ...]] = []
    t_start = math.nan
    ident = None
    for _ in range(round((wait_s + CIRCLE_S + 120.0) / world.dt_s)):
        ws = world.sense()
        out = tick.step(ws.imu, (ws.gps,) if ws.gps else (), (ws.depth,) if ws.depth else ())
        if math.isnan(t_start) and tick.initialised and ws.t_s >= wait_s:
            for ev in (UploadMission(items), Arm(), StartMission()):
                assert tick.apply(ev).accepted, ev
            t_start = ws.t_s
        if out.current_id is not None:
            res = out.current_id
            cn, ce, _ = ws.truth.current_ned_mps
            ident = ((res.v_c_north_mps - cn, res.v_c_east_mps - ce), (res.V_c_se_mps, res.beta_c_se_deg))
        if not math.isnan(t_start):
            tr = ws.truth
            rows.append((ws.t_s, tr.heading_rad, tr.roll_rad, tr.pitch_rad, float(tr.gyro_frd_radps[1]),
                         float(tr.gyro_frd_radps[2])))
        if tick.heading_curve.identified[1]:
            break
        c = out.command
        world.set_command(c.rudder_rad, c.stern_plane_rad, c.thruster_rpm if c.thruster_on else 0.0)
        world.advance()
    curve = tick.heading_curve
    if not curve.identified[1] or ident is None:
        raise RuntimeError("the circle did not identify the current and learn the curve")
    traj = np.array(rows)
    traj[:, 1] = np.unwrap(traj[:, 1])
    return Circle(t_start_s=t_start, n_bins=curve.n_samples, traj=traj,
                  true_rad=np.array(world.sensors.ahrs.deviation_coeffs_rad),
                  learnt_rad=np.array(curve.coeffs_rad), learnt_se_rad=np.array(curve.se_rad),
                  current_err_ne_mps=ident[0], current_se=ident[1])


def _binned_fit(t: NDArray[np.float64], pm: NDArray[np.float64], pg: NDArray[np.float64], t0: float,
                n_bins: int | None, cfg: Config) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """B..E and their standard errors from samples at ``t >= t0``, in one-second bins from the first sample
    (as ``TurnAccumulator``), the first ``n_bins`` of them (all when None)."""
    keep = t >= t0
    t, pm, pg = t[keep], pm[keep], pg[keep]
    k = np.floor((t - t[0]) + 1e-9).astype(int)
    cnt = np.bincount(k)
    tb, pmb, pgb = (np.bincount(k, x) / cnt for x in (t, pm, pg))
    if n_bins is not None:
        tb, pmb, pgb = tb[:n_bins], pmb[:n_bins], pgb[:n_bins]
    hc = cfg.nav.heading_cal
    fit = fit_turn(tb, pmb, pgb, slow_knot_s=hc.slow_knot_s, hac_lag_bins=hc.hac_lag_bins, min_turns=hc.min_turns)
    return np.array(fit.curve.coeffs_rad[1:]), np.array(fit.curve.se_rad[1:])


def monte_carlo(cfg: Config, circle: Circle, draws: int, seed: int = 20261225) -> dict[str, object]:
    sc = get_scenario("S2", cfg)
    rcfg = scenario_config(cfg, sc)
    t, psi, ph, th, q, r = circle.traj.T
    dt = float(np.median(np.diff(t)))
    d_true = basis(psi) @ circle.true_rad
    vehicle_t0 = turn_start_s(circle.t_start_s, cfg.nav.current_id.settle_s)
    onboard, onboard_se, tool = [], [], []
    for i in range(draws):
        rng = np.random.default_rng([seed, i])
        e = Ahrs(rcfg.sensors.ahrs, rng, dt).draw_errors(len(t))
        wave = Environment(rcfg.environment, rng, dt).draw(len(t))[1][:, 0]
        phm, thm = ph + e.attitude_rad[:, 0], th + e.attitude_rad[:, 1]
        qm, rm = q + e.gyro_radps[:, 1], r + e.gyro_radps[:, 2]
        # the accumulator's Euler heading rate from the measured body rates and the AHRS's own roll and pitch
        rate = (qm * np.sin(phm) + rm * np.cos(phm)) / np.maximum(np.cos(thm), 0.1)
        pg = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))))
        pm = psi + d_true + wave + e.heading_rad
        c, s = _binned_fit(t, pm, pg, vehicle_t0, circle.n_bins, cfg)
        onboard.append(c)
        onboard_se.append(s)
        tool.append(_binned_fit(t, pm, pg, circle.t_start_s, None, cfg)[0])
    err = np.degrees(np.array(onboard) - circle.true_rad[1:])
    se = np.degrees(np.array(onboard_se))
    diff = np.degrees(np.array(tool) - np.array(onboard))
    sd = err.std(axis=0, ddof=1)
    # the test's old allowance, per draw: any of B..E beyond max(4 of the fit's standard errors, 0.05 deg)
    old_fail = np.any(np.abs(err) > np.maximum(4.0 * se, 0.05), axis=1)
    old_tool_fail = np.any(np.abs(diff) > 2.0 * se, axis=1)
    return {
        "draws": draws, "bins": circle.n_bins, "t_start_s": circle.t_start_s,
        "err_mean_deg": err.mean(axis=0).round(4).tolist(), "err_sd_deg": sd.round(4).tolist(),
        "err_mean_se_deg": (sd / math.sqrt(draws)).round(4).tolist(),
        "err_kurtosis_excess": (((err - err.mean(0)) ** 4).mean(0) / sd**4 - 3.0).round(2).tolist(),
        "err_max_over_sd": (np.abs(err).max(axis=0) / sd).round(2).tolist(),
        "fit_se_mean_deg": se.mean(axis=0).round(4).tolist(),
        "z_sd": (err / se).std(axis=0, ddof=1).round(2).tolist(),
        "old_allowance_fail_fraction": float(old_fail.mean()),
        "tool_minus_onboard_sd_deg": diff.std(axis=0, ddof=1).round(4).tolist(),
        "tool_minus_onboard_mean_deg": diff.mean(axis=0).round(4).tolist(),
        "old_tool_check_fail_fraction": float(old_tool_fail.mean()),
        "this_flight_err_deg": np.degrees(circle.learnt_rad[1:] - circle.true_rad[1:]).round(4).tolist(),
        "this_flight_se_deg": np.degrees(circle.learnt_se_rad[1:]).round(4).tolist(),
        "this_flight_current_err_ne_mps": [round(x, 4) for x in circle.current_err_ne_mps],
        "this_flight_current_se": [round(x, 4) for x in circle.current_se],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wait-s", type=float, default=3.0, help="seconds at rest before the ground station's start")
    ap.add_argument("--draws", type=int, default=2000)
    a = ap.parse_args()
    cfg = load_config()
    print(json.dumps(monte_carlo(cfg, fly(cfg, a.wait_s), a.draws)))


if __name__ == "__main__":
    main()

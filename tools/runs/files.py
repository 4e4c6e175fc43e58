"""The files of a run folder that ``hrc-auv simulate``, ``sitl`` and ``replay`` write alike: nav.csv
(``NAV_COLUMNS``, a row per estimate, floats repr-exact), truth.csv (``sim.harness.TRUTH_COLUMNS``),
run.tlog (every sample and command as the app logs it, the truth as SIM_STATE) and what ``hrc-auv replay``
needs beside it (config.json, nav_start.json, calibration.toml).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from app.config import Config
from app.replay import CALIBRATION_FILE, CONFIG_FILE, NAV_START_FILE, write_nav_start
from drivers.tlog import TlogWriter
from drivers.vocab.messages import NavEstimate
from drivers.vocab.truth_columns import truth_csv_line
from sim.harness import TRUTH_COLUMNS, RunResult, strategy_init
from sim.nldm_reference import rotation_ned_from_body
from sim.scenarios import Scenario
from sim.truth import TruthSample

NAV_COLUMNS = ("t_s", "strategy", "north_m", "east_m", "heading_rad", "u_mps", "v_mps", "current_speed_mps",
               "current_dir_rad", "std_north_m", "std_east_m")


def nav_csv_line(name: str, e: NavEstimate) -> str:
    """One nav.csv row (``NAV_COLUMNS``), floats repr-exact (simulate, sitl and replay write the same file)."""
    return (f"{e.t_s!r},{name},{e.north_m!r},{e.east_m!r},{e.heading_rad!r},{e.u_mps!r},{e.v_mps!r},"
            f"{e.current_speed_mps!r},{e.current_dir_rad!r},{e.std_north_m!r},{e.std_east_m!r}\n")


def decimation(res: RunResult, rate_hz: float) -> np.ndarray:
    """The steps kept for files written at ``rate_hz`` (every step at the plant's rate or above)."""
    step = max(1, round(1.0 / (rate_hz * res.dt_s)))
    return np.arange(0, len(res.truth), step)


def write_nav_csv(path: Path, res: RunResult, rate_hz: float) -> None:
    """nav.csv of an in-process run: every strategy's estimates at ``rate_hz``."""
    idx = decimation(res, rate_hz)
    with open(path, "w", newline="") as f:
        f.write(",".join(NAV_COLUMNS) + "\n")
        for name, est in res.nav.items():
            for k in idx:
                f.write(nav_csv_line(name, est[k]))


def write_truth_csv(path: Path, res: RunResult, rate_hz: float) -> None:
    """truth.csv: the plant's state at ``rate_hz`` (``TRUTH_COLUMNS``)."""
    rows = res.truth[decimation(res, rate_hz)]
    with open(path, "w", newline="") as f:
        f.write(",".join(TRUTH_COLUMNS) + "\n")
        for row in rows:
            f.write(truth_csv_line(row))


def write_tlog(path: Path, res: RunResult, cfg: Config, rate_hz: float) -> None:
    """Every sensor sample and command as the app logs it, and the truth as SIM_STATE."""
    origin = res.origin
    keep = set(decimation(res, rate_hz).tolist())
    # merge the streams in time order; at equal times: truth, depth, gps, imu, command, nav
    with TlogWriter(path, origin=origin) as w:
        gi = di = 0
        gps, depth = res.gps, res.depth
        for k, imu in enumerate(res.imu):
            t = imu.t_s
            if k in keep:
                w.write_truth(_truth_from_row(res, k))
            # a step's inputs in the app recorder's order (drivers.tlog.TickStep): depth and fixes, the sample,
            # the command
            while di < len(depth) and depth[di].t_s <= t + 1e-9:
                w.write_depth(depth[di])
                di += 1
            while gi < len(gps) and gps[gi].t_s <= t + 1e-9:
                w.write_gps(gps[gi])
                gi += 1
            w.write_imu(imu)
            w.write_command(res.commands[k])
            for est in res.nav.values():
                if k < len(est) and k % 10 == 0:
                    w.write_nav(est[k])


def write_replay_files(out: Path, cfg: Config, sc: Scenario, names: list[str], *, nav_vc0_mps: float | None = None,
                       nav_beta_c_deg: float | None = None, calibration: str | Path | None = None) -> None:
    """What ``hrc-auv replay`` needs beside run.tlog (``app.replay``): the estimators' config, their start,
    the calibration they were given."""
    (out / CONFIG_FILE).write_text(cfg.model_dump_json(indent=2) + "\n")
    if names:
        write_nav_start(out / NAV_START_FILE, strategy_init(sc, current_speed_mps=nav_vc0_mps,
                                                            current_dir_deg=nav_beta_c_deg))
    if calibration is not None:
        shutil.copyfile(calibration, out / CALIBRATION_FILE)


def _truth_from_row(res: RunResult, k: int) -> TruthSample:
    r = res.truth[k]
    c = {name: float(r[i]) for i, name in enumerate(TRUTH_COLUMNS)}
    phi, th, psi = c["roll_rad"], c["pitch_rad"], c["heading_rad"]
    R = rotation_ned_from_body(phi, th, psi)
    vel = R @ np.array([c["u_mps"], c["v_mps"], c["w_mps"]])
    return TruthSample(
        t_s=c["t_s"], north_m=c["north_m"], east_m=c["east_m"], down_m=c["down_m"], roll_rad=phi,
        pitch_rad=th, heading_rad=psi, vel_ned_mps=vel, accel_ned_mps2=np.zeros(3),
        gyro_frd_radps=np.array([c["p_radps"], c["q_radps"], c["r_radps"]]),
        nu_r_mps=np.array([c["ur_mps"], c["vr_mps"], c["wr_mps"]]),
        current_ned_mps=np.array([c["current_north_mps"], c["current_east_mps"], 0.0]),
        wave_heading_rad=c["wave_heading_rad"], rudder_rad=c["rudder_rad"], stern_plane_rad=c["stern_plane_rad"],
        rpm=c["rpm"],
    )

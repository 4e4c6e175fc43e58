"""The S3 sweep (docs/figures.md): the sea current identified from the circle manoeuvre, in-process.

GIVEN S3 (500 rpm, rudder 0.45 rad from 20 s, sea state 2, the simulated GPS error) flown for the configured
circle (``mission.current_id_duration_s``) with V_c 0.1, 0.2 and 0.3 m/s and one direction per quadrant,
one seed each, WHEN the current is identified as ``hrc-auv identify-current`` does (``tools.analysis.current_sweep``
on the run's samples), THEN from GPS beta_c is within 2 deg and V_c within 10 % of the truth (the mean
water velocity over the window); the model residual within the tolerance it reaches; the unaided INS,
which drifts kilometres, is refused with its reason or far off.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
import pytest

from app.config import Config
from tests.support import on_compass_heading
from tools.analysis.current_sweep import BETA_TOL_DEG, SPEED_TOL, SweepRow, fly_s3, identify_run

pytestmark = pytest.mark.slow(s=55)

# (V_c m/s, beta_c deg, seed): every speed, every quadrant, the hardest speed twice; seeds fixed beforehand.
# `make test` flies the slowest and the fastest current in opposite quadrants (about a minute of the suite's
# six); `make test-full` (HRC_AUV_FULL=1) all four, and `hrc-auv current-sweep` the 48-run sweep of the figure.
ALL_CASES = ((0.1, 30.0, 1), (0.2, 120.0, 2), (0.3, 210.0, 3), (0.1, 300.0, 4))
CASES = ALL_CASES if os.environ.get("HRC_AUV_FULL") == "1" else (ALL_CASES[0], ALL_CASES[2])
# The model residual (GPS minus the VDNM run without current) reaches the same figures at 1800 s: over 48
# runs of ``hrc-auv current-sweep --duration-s 1800 --seeds 4`` its worst errors were 1.2 deg and 3.8 %
# (GPS 1.5 deg, 3.4 %); it carries the same GPS error, the model adds little over a circle.
MODEL_RESIDUAL_BETA_TOL_DEG = BETA_TOL_DEG
MODEL_RESIDUAL_SPEED_TOL = SPEED_TOL


@pytest.fixture(scope="module")
def runs(cfg: Config) -> list[Any]:
    return [fly_s3(cfg, v, beta, cfg.mission.current_id_duration_s, seed) for v, beta, seed in CASES]


@pytest.fixture(scope="module")
def sweep(cfg: Config, runs: list[Any]) -> list[SweepRow]:
    rows: list[SweepRow] = []
    for i, ((v, beta, seed), run) in enumerate(zip(CASES, runs, strict=True)):
        # the INS on one run is enough to show what it does (its replay is the costly part)
        sources = ["gps", "model-residual", "ins"] if i == 0 else ["gps", "model-residual"]
        rows.extend(identify_run(cfg, run, sources, speed_mps=v, dir_deg=beta, seed=seed))
    return rows


def test_the_heading_deviation_curve_comes_out_of_each_circle_within_its_standard_errors(
        cfg: Config, runs: list[Any]) -> None:
    """The same circles give the AHRS's deviation curve (compass against gyro, as the vehicle
    tick computes it when CURRENT_ID ends): B..E against the simulator's drawn ones turned by A (the fit's
    regressors are the compass heading, which carries A: a known bias, taken out), and the residual after the
    correction. A (a constant) is not observable from a turn."""
    from tools.calibration.heading import curve_from_samples

    for (v, beta, seed), run in zip(CASES, runs, strict=True):
        fit = curve_from_samples(run.imu, cfg.nav.heading_cal, t0_s=20.0)
        got, se = np.array(fit.curve.coeffs_rad), np.array(fit.curve.se_rad)
        true = np.array(on_compass_heading(run.deviation_coeffs_rad))
        err_deg = np.degrees(got[1:] - true[1:])
        print(f"V_c {v} to {beta} seed {seed}: B..E error {np.round(err_deg, 3)} deg, std err "
              f"{np.round(np.degrees(se[1:]), 3)} deg; residual RMS {np.degrees(np.std(fit.residual_before_rad)):.3f}"
              f" -> {np.degrees(np.std(fit.residual_after_rad)):.3f} deg")
        # Seeded (one outcome per build); margins seen on all four cases (seeds 1-4; A +0.71, +0.11, -0.92, -0.29
        # deg; `make test` flies seeds 1 and 3):
        assert fit.turns > 15.0  # 17.1 on each
        assert np.all(np.abs(err_deg) <= 0.1), err_deg  # a tenth of the curve's 1 deg RMS, or better: worst 0.040
        # worst |z| 2.38 (B, seed 1: 0.040 deg of se 0.017; 0.031 against the unturned curve), next 1.86 (B, seed 2)
        assert np.all(np.abs(got[1:] - true[1:]) <= 4.0 * se[1:]), (err_deg, np.degrees(se))
        assert np.std(fit.residual_after_rad) < 0.5 * np.std(fit.residual_before_rad)  # 0.11-0.33 of it


def _of(rows: list[SweepRow], source: str) -> list[SweepRow]:
    return [r for r in rows if r.source == source]


def test_gps_meets_2_deg_and_10_percent_at_each_speed_and_quadrant_flown(sweep: list[SweepRow]) -> None:
    gps = _of(sweep, "gps")
    assert len(gps) == len(CASES)
    for r in gps:
        assert not r.refused, r.refused
        # seeded; the worst over all four cases (of seeds 1 and 3 alone in brackets):
        assert abs(r.err_beta_deg) <= BETA_TOL_DEG, r  # 0.76 deg (0.29)
        assert abs(r.err_V_rel) <= SPEED_TOL, r  # 1.0 % (1.0 %)
        # and the standard errors are of the right size: the error is within 4 of them
        assert abs(r.err_beta_deg) <= 4.0 * r.beta_c_se_deg, r  # |z| 1.90 (1.22)
        assert abs(r.V_c_mps - r.true_V_c_mps) <= 4.0 * r.V_c_se_mps, r  # |z| 0.84 (0.84)
        # the paper's least-squares line through the centres: the same accuracy on direction
        assert abs(r.err_beta_line_deg) <= BETA_TOL_DEG, r  # 0.75 deg (0.28)


def test_model_residual_is_within_its_measured_tolerance(sweep: list[SweepRow]) -> None:
    res = _of(sweep, "model-residual")
    assert len(res) == len(CASES)
    for r in res:
        assert not r.refused, r.refused
        # seeded; the worst over all four cases (of seeds 1 and 3 alone in brackets):
        assert abs(r.err_beta_deg) <= MODEL_RESIDUAL_BETA_TOL_DEG, r  # 0.75 deg (0.46)
        assert abs(r.err_V_rel) <= MODEL_RESIDUAL_SPEED_TOL, r  # 1.4 % (0.41 %)


def test_unaided_ins_is_refused_with_its_reason_or_far_off(sweep: list[SweepRow]) -> None:
    (r,) = _of(sweep, "ins")
    if r.refused:
        # the reason names the source and how far the INS drifted from GPS
        assert r.refused.startswith("source ins") and "m from GPS" in r.refused, r.refused
    else:
        assert abs(r.err_V_rel) > 1.0 or abs(r.err_beta_deg) > 10.0 * BETA_TOL_DEG, r


# --------------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def cli():
    """The real entry point (it imports only the module of the subcommand it is given)."""
    import tools.cli

    return tools.cli.main


def test_command_prints_the_table_and_writes_json_and_png(tmp_path, cli, capsys) -> None:
    # GIVEN a short sweep (one case, 300 s: too short for the figure, long enough to identify)
    out = tmp_path / "sweep"
    assert cli(["current-sweep", "--speeds", "0.3", "--directions", "120", "--duration-s", "300", "--sources",
                "gps", "--quiet", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # THEN one row, its verdict and the summary, and the files
    (line,) = [ln for ln in text.splitlines() if ln.startswith(" 0.30  120.0    0 gps ")]
    info = json.loads((out / "current_sweep.json").read_text())
    (row,) = info["rows"]
    assert line.endswith("pass" if row["passed"] else "FAIL") and f"{row['beta_c_deg']:8.2f}" in line
    assert "\nsummary" in text
    assert row["source"] == "gps" and row["true_beta_c_deg"] == pytest.approx(120.0, abs=1e-6)
    assert abs(row["err_beta_deg"]) < 20.0 and row["n_centres"] > 100
    assert info["summary"]["gps"]["runs"] == 1
    assert (out / "current_sweep.png").stat().st_size > 10_000


@pytest.mark.parametrize("args, needle", [
    (["--speeds", "0.5"], "max_speed_mps"),
    (["--speeds", "0"], "outside (0"),
    (["--sources", "gps,dvl"], "unknown dvl"),
    (["--directions", "30,x"], "comma-separated numbers"),
    (["--duration-s", "30"], "--duration-s 30: allowed (40"),
    (["--seeds", "0"], "--seeds 0"),
])
def test_bad_options_are_refused(tmp_path, cli, capsys, args: list[str], needle: str) -> None:
    assert cli(["current-sweep", *args, "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()

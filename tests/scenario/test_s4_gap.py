"""``hrc-auv s4-gap`` (tools/analysis/s4_gap.py) on one short seed of S4: the flight keeps what the replays need,
the as-flown replay is the vehicle's MA-INS bit for bit, and the ablations' hooks reach the filter.

The full size (seeds 1-20, a whole S4 with the curve from an earlier run) is docs/figures.md's command; here 90 s of
S4 with the curve not corrected (``heading_cal`` "off": no earlier run to fly).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config
from app.nav.base import Inp
from app.nav.heading_cal import basis
from app.nav.metrics import wrap_rad
from sim.scenarios import get_scenario
from tools.analysis.evaluation import ideal_ratio
from tools.analysis.s4_gap import Flight, fly_seed, format_gap, gap_report, seed_job, variant_rows

pytestmark = pytest.mark.slow(s=60)  # one 90 s flight, three replays (and, on a fresh cache, their kernel compiled)
SEED = 3
RUN_S = 90.0


@pytest.fixture(scope="module")
def flight(cfg: Config) -> tuple[Flight, object]:
    sc = get_scenario("S4", cfg).with_overrides(duration_s=RUN_S)
    return fly_seed(seed_job(cfg, sc, SEED, heading_cal="off")), sc


def test_the_flight_keeps_the_rows_the_truth_and_the_sensor_errors(flight: tuple[Flight, object], tmp_path) -> None:
    fl, _ = flight
    n = round(RUN_S / 0.01)
    fixes = np.flatnonzero(fl.rows[:, Inp.GPS_VALID] != 0.0)
    # THEN a row per AHRS sample, a fix a second, the simulator's GPS Gauss-Markov error at every fix
    assert fl.rows.shape == (n, len(Inp)) and abs(fixes.size - RUN_S) <= 1
    assert np.all(np.isfinite(fl.gps_gm_ne_m[fixes])) and np.all(np.isnan(np.delete(fl.gps_gm_ne_m[:, 0], fixes)))
    # AND the fix less the truth less that error is the white part: at most 5 of its std (1.03 m) on each of the
    # 180 axes' fixes (a false failure once in 10^4 flights)
    white = fl.rows[fixes][:, [Inp.GPS_N, Inp.GPS_E]] - np.column_stack(
        (fl.truth["north_m"][fixes], fl.truth["east_m"][fixes])) - fl.gps_gm_ne_m[fixes]
    assert np.max(np.abs(white)) < 5.0 * math.sqrt(0.2 * 5.26)
    # AND, the curve not corrected, the rows' heading is the raw AHRS's; the simulator's curve taken out leaves the
    # true heading, the waves' and the AHRS's own error, to rounding
    assert np.array_equal(fl.rows[:, Inp.HEADING], fl.raw_heading_rad)
    tc = variant_rows(fl, "true-curve")[:, Inp.HEADING]
    left = wrap_rad(tc - fl.truth["heading_rad"] - fl.truth["wave_heading_rad"] - fl.ahrs_err_rad)
    assert np.max(np.abs(left)) < 1e-9
    assert np.max(np.abs(wrap_rad(fl.raw_heading_rad - tc) - basis(fl.truth["heading_rad"]) @ fl.dev_true_rad)) < 1e-9
    # AND it reads back as it was saved
    fl.save(tmp_path / "f.npz")
    back = Flight.load(tmp_path / "f.npz")
    assert back is not None and np.array_equal(back.rows, fl.rows, equal_nan=True)


def test_the_replays_as_flown_and_with_an_oracle(cfg: Config, flight: tuple[Flight, object]) -> None:
    fl, sc = flight
    rep = gap_report(cfg, sc, {fl.seed: fl}, ["ins-true-heading", "gps-white"])
    v = rep["variants"]
    # THEN the as-flown replay is the vehicle's MA-INS of the same flight (gap_report refuses more than 1e-9 m/s)
    assert rep["replay_max_diff_mps"] <= 1e-12
    # AND the oracles reach the filter: the INS turned by the true heading moves the second-half error, the
    # white GPS moves the ideal's too (its fixes and model), the heading oracle leaves the ideal as flown
    base, oracle, gps = (v[k]["per_seed"][0] for k in ("as-flown", "ins-true-heading", "gps-white"))
    assert abs(oracle["mains"]["err_pct"] - base["mains"]["err_pct"]) > 1e-3
    assert oracle["ideal"] == base["ideal"] and abs(gps["ideal"]["err_pct"] - base["ideal"]["err_pct"]) > 1e-3
    # AND the reverse ablation (the ideal without its heading coupling) is another estimator on the same data
    nc = rep["ideal_without_heading_coupling"]
    assert abs(nc["per_seed"][0]["err_pct"] - base["ideal"]["err_pct"]) > 1e-9 and math.isfinite(nc["ratio_to_ideal"])
    # AND the ratio is the two RMS over the seeds, as hrc-auv evaluate's line computes it from its own records
    s = v["as-flown"]["summary"]
    assert s["ratio"] == pytest.approx(abs(base["mains"]["err_pct"] / base["ideal"]["err_pct"]), rel=1e-12)
    mains_rec = {"current_mean_2nd_half_mps": 0.2 * (1.0 + base["mains"]["err_pct"] / 100.0),
                 "current_true_mean_2nd_half_mps": 0.2, "current_first_10pct_s": base["mains"]["first_s"]}
    ev = ideal_ratio({"per_seed": [{"strategies": {"mains": mains_rec}, "current_ideal_own_cross": {
        "mean_err_2nd_half_frac": base["ideal"]["err_pct"] / 100.0, "first_within_s": base["ideal"]["first_s"]}}]})
    assert ev is not None and ev["ratio"] == pytest.approx(s["ratio"], rel=1e-9)
    # AND the table has a row per variant with its share of the gap
    text = format_gap(rep)
    assert all(any(ln.startswith(k) for ln in text.splitlines()) for k in ("as-flown", "ins-true-heading",
                                                                            "gps-white"))

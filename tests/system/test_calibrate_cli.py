"""``hrc-auv calibrate LOG.tlog`` as a user runs it: a simulated run calibrated, the file loaded by the filter,
and the refusals (truncated tlog, missing messages, too short a run) with exit status 2."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.config import load_config
from app.nav.calibration_data import MEASUREMENT_NAMES, STATE_NAMES, calibrated_strategy
from app.nav.calibration_io import read_calibration
from drivers.tlog import TlogWriter, read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix
from sim.harness import strategy_init
from sim.scenarios import get_scenario
from tools.calibration.noise import load_calibration
from tools.cli import main


@pytest.fixture(scope="module")
def run_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """S1 for 70 s (a straight leg at the surface, GPS at 1 Hz), logged as the app logs it."""
    out = tmp_path_factory.mktemp("cal") / "s1"
    rc = main(["simulate", "S1", "--duration-s", "70", "--seed", "5", "--nav", "none", "--no-plot", "--out",
               str(out), "--json"])
    assert rc == 0
    return out / "run.tlog"


@pytest.fixture(scope="module")
def calibrated(run_tlog: Path, tmp_path_factory: pytest.TempPathFactory
               ) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("out") / "calibration.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", str(run_tlog), "-o", str(out), "--iterations", "4", "--json", "--quiet"])
    assert rc == 0
    return out, json.loads(buf.getvalue())


def test_calibrate_writes_a_file_the_filter_loads(calibrated: tuple[Path, dict[str, object]], run_tlog: Path) -> None:
    out, info = calibrated
    assert out.is_file() and out.with_name("calibration_loglik.png").stat().st_size > 0
    ll = np.array(info["loglik_history"])
    assert info["iterations"] == 4 and ll.size == 5
    assert np.all(np.diff(ll) >= 0.0), "the log-likelihood decreased"
    assert ll[-1] > ll[0] + 1000.0  # the data-sheet values are not the maximum
    assert info["steps"] == 7000 and 60 <= info["gps_fixes"] <= 71
    # by default the INS rows stay out of the likelihood; the file holds the rows EM calibrated, by name
    observed = ("r_gyro", "psi_ahrs", "x_gps", "y_gps")
    rows = [MEASUREMENT_NAMES.index(n) for n in observed]
    cal = read_calibration(out)
    assert cal.Q.shape == (9, 9) and cal.R.shape == (4, 4)
    assert cal.state_names == STATE_NAMES and cal.measurement_names == observed
    assert cal.iterations == 4 and cal.final_loglik == pytest.approx(ll[-1])
    after = np.array(info["r_diag_after"])
    assert np.allclose(np.diag(cal.Q), info["q_diag_after"]) and np.allclose(np.diag(cal.R), after[rows])
    before = np.array(info["r_diag_before"])
    seen = np.array(info["r_observed"]) > 0
    assert [MEASUREMENT_NAMES[i] for i in np.flatnonzero(seen)] == list(observed)
    assert np.array_equal(after[~seen], before[~seen]) and not np.allclose(after[seen], before[seen])

    # the 13-state model the vehicle flies: EM's error states are in the file, and the filter flies them
    es = cal.error_states
    assert es is not None and info["error_states"]["bounds"] == list(es.bounds)
    assert {k: v for k, v in info["error_states"].items() if k != "bounds"} == pytest.approx(
        {k: v for k, v in vars(es).items() if k != "bounds"})
    assert not es.heading_curve  # no --heading-cal: the uncorrected compass's case
    # by default the correlation times are held at the config's (a run does not identify them) and the stds learnt
    cfg0 = load_config()
    assert es.heading_bias_time_s == pytest.approx(cfg0.nav.heading_bias_time_s)
    assert es.gps_correlation_time_s == pytest.approx(cfg0.nav.gps_correlation_time_s)
    assert es.heading_bias_std_deg != pytest.approx(cfg0.nav.heading_bias_uncalibrated_std_deg, rel=1e-6)
    white = float(np.mean(after[6:8]))  # the fix's white part (its rows of R)
    assert es.gps_variance_m2 == pytest.approx(white / (1.0 - es.gps_correlated_fraction))
    noise = load_calibration(out)
    assert np.allclose(noise.qd, cal.Q) and noise.gps_variance_m2 == pytest.approx(white)
    assert noise.error_states == es
    assert np.allclose(noise.r_diag[[2, 5]], after[[2, 5]]) and np.all(np.isnan(noise.r_diag[[0, 1, 3, 4]]))
    cfg = load_config()
    init = strategy_init(get_scenario("S1", cfg))
    st = calibrated_strategy(cfg, Origin(0.0, 0.0), init, noise)
    nav = st.filter.cfg.nav
    assert st.filter.n_x == 13 and nav.heading_bias_uncalibrated_std_deg == pytest.approx(es.heading_bias_std_deg)
    assert (nav.heading_bias_time_s, nav.gps_correlated_fraction, nav.gps_correlation_time_s,
            nav.gps_variance_m2) == pytest.approx((es.heading_bias_time_s, es.gps_correlated_fraction,
                                                   es.gps_correlation_time_s, es.gps_variance_m2))
    tl = read_tlog(run_tlog)
    est = None
    for imu, cmd in zip(tl.imu[:300], tl.commands[:300], strict=True):
        est = st.step(imu, cmd, None)
    assert est is not None and math.isfinite(est.north_m) and abs(est.heading_rad) < 0.2


def test_nine_state_calibration_flies_the_nine_state_filter(run_tlog: Path, tmp_path: Path) -> None:
    # GIVEN --nine-state WHEN calibrated THEN the file has no error states and the filter loaded from it is the
    # paper's nine-state one, whose white Q and R they are
    out = tmp_path / "nine.toml"
    assert main(["calibrate", str(run_tlog), "-o", str(out), "--iterations", "2", "--nine-state", "--no-plot",
                 "--quiet"]) == 0
    cal = read_calibration(out)
    assert cal.error_states is None and "no error states" in out.read_text()
    cfg = load_config()
    st = calibrated_strategy(cfg, Origin(0.0, 0.0), strategy_init(get_scenario("S1", cfg)), load_calibration(out))
    assert st.filter.n_x == 9


def test_truncated_tlog_is_refused_naming_where(run_tlog: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(run_tlog.read_bytes()[:200_007])  # mid-record
    rc = main(["calibrate", str(cut), "-o", str(tmp_path / "c.toml"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "truncated" in err and "after byte" in err
    assert not (tmp_path / "c.toml").exists()


def test_tlog_without_imu_is_refused_naming_the_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "no_imu.tlog"
    with TlogWriter(p, origin=Origin(43.0, 5.0)) as w:
        for k in range(200):
            t = k * 0.5
            w.write_command(ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=0.0, stern_plane_rad=0.0))
            w.write_gps(GpsFix(t_s=t, lat_deg=43.0, lon_deg=5.0 + 1e-6 * k, fix_quality=1, num_sats=8, hdop=1.0))
    rc = main(["calibrate", str(p), "-o", str(tmp_path / "c.toml"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "no imu (HIGHRES_IMU" in err and "ATTITUDE_QUATERNION" in err
    assert not (tmp_path / "c.toml").exists()


def test_too_short_a_run_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "short"
    assert main(["simulate", "S3", "--duration-s", "20", "--seed", "1", "--nav", "none", "--no-plot", "--out",
                 str(out), "--json"]) == 0
    capsys.readouterr()
    rc = main(["calibrate", str(out / "run.tlog"), "-o", str(tmp_path / "c.toml"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "too short to calibrate: 20.0 s" in err and "at least 60 s" in err


def test_bad_options_are_refused(run_tlog: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", str(run_tlog), "--iterations", "0", "-o", str(tmp_path / "c.toml")]) == 2
    assert "--iterations 0" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "nope.tlog"), "-o", str(tmp_path / "c.toml")]) == 2
    assert "no such tlog file" in capsys.readouterr().err


def test_simulate_flies_the_mains_on_the_calibration(calibrated: tuple[Path, dict[str, object]],
                                                     tmp_path: Path) -> None:
    # GIVEN a calibration file WHEN simulate runs the MA-INS on it THEN the run completes with a sane estimate,
    # and a calibration without the MA-INS among the strategies is refused
    cal_path = calibrated[0]
    out = tmp_path / "sim"
    assert main(["simulate", "S1", "--duration-s", "40", "--seed", "9", "--nav", "mains",
                 "--calibration", str(cal_path), "--out", str(out), "--json"]) == 0
    info = json.loads((out / "summary.json").read_text())
    assert info["nav"]["mains"]["rms_error_m"] < 20.0
    assert main(["simulate", "S1", "--duration-s", "5", "--nav", "ins", "--calibration", str(cal_path),
                 "--out", str(tmp_path / "x")]) == 2

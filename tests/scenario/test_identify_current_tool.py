"""``hrc-auv identify-current LOG.tlog``: the current from a logged circle manoeuvre, and clear refusals.

GIVEN a tlog of a circle manoeuvre (synthetic GPS fixes and commands, or a simulated S3 run), WHEN the
tool is run on it, THEN it reports the current within its goals (docs/figures.md) and writes its files;
a truncated log, one without the needed messages, or a manoeuvre too short are refused (exit 2).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.config import load_config
from drivers.tlog import TlogWriter
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix
from tools.cli import ToolError

ORIGIN = Origin(23.15, -82.36)


@pytest.fixture
def cli():
    """The real entry point (it imports only the module of the subcommand it is given)."""
    import tools.cli

    return tools.cli.main


def write_circle_tlog(path: Path, *, duration_s: float = 600.0, vc_mps: float = 0.2, beta_deg: float = 120.0,
                      rudder_from_s: float = 20.0, rudder_rad: float = 0.45, noise_m: float = 0.7,
                      gps: bool = True, seed: int = 0) -> Path:
    """Commands at 10 Hz (rudder from ``rudder_from_s``) and 1 Hz GPS fixes of a sliding circle: straight
    at 1.5 m/s, then a 0.06 rad/s turn, carried by the current, with white and correlated noise."""
    rng = np.random.default_rng(seed)
    b = math.radians(beta_deg)
    vcn, vce = vc_mps * math.cos(b), vc_mps * math.sin(b)
    with TlogWriter(path) as w:
        for k in range(int(duration_s * 10) + 1):
            t = k / 10.0
            w.write_command(ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=rudder_rad if t >= rudder_from_s
                                            else 0.0, stern_plane_rad=0.0, thruster_on=True))
        if not gps:
            return path
        t = np.arange(0.0, duration_s + 1e-9, 1.0)
        psi = np.where(t < rudder_from_s, 0.0, 0.06 * (t - rudder_from_s))
        u = 1.5
        # water-relative track: straight north, then the circle (continuous at rudder_from_s)
        n_w = np.where(t < rudder_from_s, u * t, u * rudder_from_s + (u / 0.06) * np.sin(psi))
        e_w = np.where(t < rudder_from_s, 0.0, (u / 0.06) * (1.0 - np.cos(psi)))
        g = np.zeros((t.size, 2))
        for i in range(1, t.size):
            g[i] = 0.98 * g[i - 1] + rng.normal(0.0, noise_m * 0.2, 2)
        n = n_w + vcn * t + g[:, 0] + rng.normal(0.0, noise_m, t.size)
        e = e_w + vce * t + g[:, 1] + rng.normal(0.0, noise_m, t.size)
        for ti, ni, ei in zip(t, n, e, strict=True):
            lat, lon = ORIGIN.to_geodetic(float(ni), float(ei))
            w.write_gps(GpsFix(t_s=float(ti), lat_deg=lat, lon_deg=lon, fix_quality=1, num_sats=8, hdop=1.0))
    return path


def test_gps_source_reports_the_current_and_writes_a_profile(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "circle.tlog")
    out = tmp_path / "out"
    assert cli(["identify-current", str(log), "--json", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["source"] == "gps"
    assert abs((res["beta_c_deg"] - 120.0 + 180.0) % 360.0 - 180.0) <= 2.0
    assert abs(res["V_c_mps"] - 0.2) <= 0.02
    assert res["window_start_s"] >= 40.0  # the manoeuvre starts at 20 s, plus 20 s settling
    assert res["n_centres_used"] > 400
    assert (out / "current_id.png").stat().st_size > 10_000
    assert json.loads((out / "current_id.json").read_text())["V_c_mps"] == res["V_c_mps"]
    # the profile starts the filter from the identified current
    cfg = load_config(profiles=[str(out / "current_id.toml")])
    assert cfg.nav.current_speed0_mps == pytest.approx(res["V_c_mps"], abs=1e-4)
    assert cfg.nav.current_direction_deg == pytest.approx((res["beta_c_deg"] + 180) % 360 - 180, abs=0.01)


def test_text_report(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "circle.tlog", beta_deg=300.0, vc_mps=0.3)
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    text = capsys.readouterr().out
    assert "beta_c (paper)" in text and "V_c" in text and "rudder 25.8 deg held 20.0-600.0 s" in text
    assert not (tmp_path / "o" / "current_id.png").exists()


def test_truncated_log_is_refused_unless_allowed(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "circle.tlog")
    data = log.read_bytes()
    log.write_bytes(data[: len(data) - 7])  # cut inside the last record
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "truncated" in err and "--allow-truncated" in err and "circle.tlog" in err
    assert not (tmp_path / "o").exists()
    assert cli(["identify-current", str(log), "--allow-truncated", "--json", "--out", str(tmp_path / "o")]) == 0


def test_log_without_gps_is_refused(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "nogps.tlog", gps=False)
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o")]) == 2
    assert "no gps (GPS_RAW_INT" in capsys.readouterr().err


def test_model_residual_needs_the_ahrs_samples(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "circle.tlog", duration_s=200.0)
    assert cli(["identify-current", str(log), "--source", "model-residual", "--out", str(tmp_path / "o")]) == 2
    assert "no imu (HIGHRES_IMU" in capsys.readouterr().err


def test_too_short_a_manoeuvre_is_refused(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "short.tlog", duration_s=70.0)
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o")]) == 2
    assert "manoeuvre too short: 30.0 s" in capsys.readouterr().err  # 40-70 s after settling


def test_no_circle_in_the_commands_is_refused(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "straight.tlog", rudder_rad=0.0, duration_s=200.0)
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o")]) == 2
    assert "no circle manoeuvre in the commands" in capsys.readouterr().err


def test_missing_file(tmp_path, cli, capsys) -> None:
    assert cli(["identify-current", str(tmp_path / "nope.tlog")]) == 2
    assert "nope.tlog: no such tlog file" in capsys.readouterr().err


@pytest.mark.slow(s=21)
def test_simulated_s3_from_gps_and_model_residual(tmp_path, cli, capsys) -> None:
    # GIVEN a simulated S3 circle (500 rpm, rudder 0.45 rad, V_c 0.2 m/s to 30 deg), 400 s, seed 3
    sim = tmp_path / "sim"
    assert cli(["simulate", "S3", "--seed", "3", "--duration-s", "400", "--out", str(sim), "--no-plot",
                "--truth-rate-hz", "1", "--nav", "none"]) == 0
    capsys.readouterr()
    results = {}
    for source in ("gps", "model-residual"):
        # WHEN the current is identified from each source
        assert cli(["identify-current", str(sim / "run.tlog"), "--source", source, "--json",
                    "--out", str(tmp_path / source)]) == 0
        results[source] = json.loads(capsys.readouterr().out)
    # THEN both find the current within their own standard errors (4 sigma) and to a few degrees:
    # 400 s of GPS with the simulated error is worth about 2.5 deg (1 sigma) at 0.2 m/s (unit tests)
    for source, r in results.items():
        dbeta = (r["beta_c_deg"] - 30.0 + 180.0) % 360.0 - 180.0
        assert abs(dbeta) <= 4.0 * r["beta_c_se_deg"] and abs(dbeta) <= 10.0, (source, r)
        assert abs(r["V_c_mps"] - 0.2) <= max(4.0 * r["V_c_se_mps"], 0.02), (source, r)


def test_the_library_refuses_in_its_own_terms(tmp_path) -> None:
    from drivers.tlog import read_tlog
    from tools.calibration.identify import FLAGS, IdentifyError, identify_source, manoeuvre_window

    contents = read_tlog(write_circle_tlog(tmp_path / "c.tlog", duration_s=200.0))
    cfg = load_config()
    cases = [
        (lambda: manoeuvre_window(contents, settle_s=-1.0), "settle_s -1.0: must be 0 or more",
         "--settle-s -1.0: must be 0 or more"),
        (lambda: manoeuvre_window(contents, start_s=50.0, end_s=40.0), "end_s 40.0 is not after start_s 50.0",
         "--end-s 40.0 is not after --start-s 50.0"),
        (lambda: identify_source(contents, cfg, "dvl"), "source 'dvl': unknown; known: gps, ins, model-residual",
         "--source 'dvl': unknown"),
    ]
    for call, library, cli_words in cases:
        with pytest.raises(IdentifyError) as e:
            call()
        # THEN a ValueError naming the parameters, no command-line flag; worded(FLAGS) gives the flags
        assert isinstance(e.value, ValueError) and not isinstance(e.value, ToolError)
        assert library in str(e.value) and "--" not in str(e.value)
        assert cli_words in e.value.worded(FLAGS)


def test_the_library_error_survives_a_process_pool(tmp_path) -> None:
    import pickle

    from tools.calibration.identify import FLAGS, IdentifyError

    e = IdentifyError("{path}: {settle_s} {v}: must be 0 or more", path="a{b}.tlog", v=-1.0)
    back = pickle.loads(pickle.dumps(e))
    assert str(back) == "a{b}.tlog: settle_s -1.0: must be 0 or more"
    assert back.worded(FLAGS) == "a{b}.tlog: --settle-s -1.0: must be 0 or more"


@pytest.mark.parametrize(("argv", "needle"), [
    (["--settle-s", "-1"], "--settle-s -1.0: must be 0 or more"),
    (["--start-s", "50", "--end-s", "40"], "--end-s 40.0 is not after --start-s 50.0"),
])
def test_the_command_words_the_library_refusal_in_its_flags(tmp_path, cli, capsys, argv: list[str],
                                                            needle: str) -> None:
    log = write_circle_tlog(tmp_path / "c.tlog", duration_s=200.0)
    assert cli(["identify-current", str(log), *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "settle_s" not in err and "end_s" not in err
    assert not (tmp_path / "o").exists()


def test_no_circle_names_the_flags_that_choose_a_window(tmp_path, cli, capsys) -> None:
    log = write_circle_tlog(tmp_path / "straight.tlog", rudder_rad=0.0, duration_s=200.0)
    assert cli(["identify-current", str(log), "--out", str(tmp_path / "o")]) == 2
    assert "(--start-s/--end-s choose a window by hand)" in capsys.readouterr().err


def test_calibrate_heading_words_the_window_refusal_in_its_flags(tmp_path, cli, capsys) -> None:
    from drivers.vocab.messages import ImuSample

    log = tmp_path / "imu.tlog"
    with TlogWriter(log) as w:
        for k in range(100):
            w.write_imu(ImuSample(t_s=k / 10.0, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0,
                                  heading_rad=0.0, gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81)))
    # manoeuvre_window refuses in its parameters' names; calibrate-heading has the same flags and rewords it
    assert cli(["calibrate-heading", str(log), "--start-s", "50", "--end-s", "40", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--end-s 40.0 is not after --start-s 50.0" in err and "end_s" not in err

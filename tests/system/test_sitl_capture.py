"""``hrc-auv sitl --capture`` then ``hrc-auv import`` of what it recorded and ``hrc-auv replay``: the round trip
of a sea trial made without the app (docs/sea-trial-data.md, "Trying it on the SITL").

GIVEN the short plan flown in lockstep with the capture on (the MTi's bytes, the GPS's NMEA, a ground
station's tlog and a DataFlash log of the autopilot, on clocks seconds apart), WHEN the capture is imported
with the offset the SITL says and replayed, THEN:

- with the app's own commands (its log as a CSV of commands), the MA-INS and the INS are the app's to the
  two runs' NED planes (the import's origin is its first fix, the app's the config's: 1e-8 to 1e-7 of the
  distance from the origin, ``_planes_m``): the samples (float32 in Xbus, read by the driver's own code),
  the fixes (the NMEA's 1e-5 minute, 0.01 s) and their placement on the samples are the app's to the bit;
- with the autopilot's tlog, the MA-INS is within what the tlog holds of the commands: the PWM the autopilot
  output, in whole microseconds (1.3 mrad of rudder, 2.25 rpm), ten times a second (the app's commands change
  at every sample): measured 0.107 m at worst and 0.017 m median on this run (0.107-0.119 m, median
  0.027-0.031 m, on seeds 1-5 flown to the plan's end), so 0.25 m and 0.05 m bound it;
  the INS (no commands) is the app's to the planes' difference;
- the metrics against the truth (RMS, CEP50, CEP95, maximum) agree with the app's run within 1 %;
- ``--offset-s auto`` finds the offset from the tlog's ATTITUDE and from the DataFlash log's ATT within 20 ms
  (the issue's figure; 2 ms is asserted).

The app's first GPS epoch came before any MTi sample (the SITL sends a step's fix before its sample) and could
not be placed (its summary counts it); the import places it on the first sample, so the NMEA is imported
without that epoch, as the app had it.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import load_config
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.truth_columns import TC
from tests.system.stack import ROOT, hrc
from tools.cli import main
from tools.harness import free_udp_port

PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"
CFG = load_config()
APP_ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
SEED = 3
DURATION_S = 190.0  # the first leg and the fillet turn (100-175 s): what the offset's estimate needs
# the metrics over the run; not the final error, one sample's, which the commands' precision moves by a few %
METRICS = ("rms_error_m", "cep50_m", "cep95_m", "max_error_m")
pytestmark = pytest.mark.slow(s=40)  # one SITL run in lockstep (190 simulated s), four imports and replays


def _run(cmd: list[str], timeout_s: float = 240.0) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    return proc.stdout


def _cli(*args: str) -> dict[str, Any]:
    """``hrc-auv ARGS --json`` in this process (an import or a replay: no interpreter to start each time); its
    JSON summary."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([*args, "--json"])
    assert rc == 0, buf.getvalue()[-3000:]
    return json.loads(buf.getvalue().strip().splitlines()[-1])


@pytest.fixture(scope="module")
def captured(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sitl_capture")
    stdout = _run(hrc("sitl", "--speed", "max", "--seed", str(SEED), "--gcs", f"udpout:127.0.0.1:{free_udp_port()}",
                      "--out", str(out), "--strategies", "mains,ins", "--no-plot", "--json", "--rerun", "off",
                      "--mission", str(PLAN), "--param", "CID_ENABLE=0", "--duration-s", str(DURATION_S), "--capture"))
    info = json.loads(stdout.strip().splitlines()[-1])
    cap = out / "sim" / "capture"
    # the epoch the app could not place (before its first MTi sample) left out, as the app had the NMEA: the
    # first one only (the app has samples from then on)
    unplaced = json.loads((out / "app" / "summary.json").read_text())["gps"]["unplaced_fixes"]
    assert unplaced <= 1
    lines = (cap / "gps.nmea").read_bytes().splitlines(keepends=True)
    assert lines[0].startswith(b"$GPGGA") and lines[3].startswith(b"$GPGGA")  # GGA, RMC, VTG an epoch
    (out / "gps_as_placed.nmea").write_bytes(b"".join(lines[3 * unplaced:]))
    return out, info


def _import(out: Path, name: str, autopilot: Path | None, offset: str) -> dict[str, Any]:
    """``hrc-auv import`` of the capture into ``out/name``, the truth beside it in its NED plane (its origin),
    then ``hrc-auv replay`` of mains and ins; the replay's summary, and the import's."""
    cap, run = out / "sim" / "capture", out / name
    cmd = ["import", "--mti", str(cap / "mti.xbus"), "--gps", str(out / "gps_as_placed.nmea"), "--offset-s", offset,
           "-o", str(run)]
    if autopilot is not None:
        cmd += ["--autopilot", str(autopilot)]
    imported = _cli(*cmd)
    o = Origin(imported["origin"]["lat_deg"], imported["origin"]["lon_deg"])
    moved = out / f"truth_at_{o.lat_deg!r}_{o.lon_deg!r}.csv"  # the imports of one NMEA share their origin
    if not moved.exists():
        truth = np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1, ndmin=2)
        header = (out / "truth.csv").read_text().splitlines()[0]
        for row in truth:
            row[TC["north_m"]], row[TC["east_m"]] = o.to_ned(*APP_ORIGIN.to_geodetic(row[TC["north_m"]],
                                                                                    row[TC["east_m"]]))
        np.savetxt(moved, truth, delimiter=",", header=header, comments="", fmt="%.17g")
    shutil.copyfile(moved, run / "truth.csv")
    replayed = _cli("replay", str(run / "run.tlog"), "--strategy", "mains,ins", "--no-plot")
    return {"import": imported, "replay": replayed, "origin": o, "dir": run}


def _planes_m(got: dict[str, Any], reach_m: float) -> float:
    """How far apart the import's NED plane (its origin at its first fix) and the app's (the config's origin) put
    one point ``reach_m`` from the origins: the east axis's scale goes with the cosine of the origin's latitude,
    the radii with its latitude too (``drivers.vocab.geo.Origin``), so twice the latitudes' difference in radians
    times (|tan(latitude)| + 1) of the reach bounds it, with 10 nm for the sums' rounding."""
    o: Origin = got["origin"]
    dlat = math.radians(abs(o.lat_deg - APP_ORIGIN.lat_deg))
    return 2.0 * dlat * (abs(math.tan(math.radians(o.lat_deg))) + 1.0) * reach_m + 1e-8


def _diff_m(out: Path, got: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per strategy, the distance (m) of each replayed estimate from the app's at the same sample, both in the
    app's NED plane; and (key ``reach_m``) how far from the origin the app's estimates went."""
    logged = read_tlog(out / "app" / "run.tlog", streams=("nav",)).nav_by_strategy()
    rows = np.genfromtxt(got["dir"] / "replay" / "nav.csv", delimiter=",", names=True, dtype=None, encoding=None)
    o: Origin = got["origin"]
    res = {"reach_m": np.array([max(math.hypot(e.north_m, e.east_m) for n in ("mains", "ins") for e in logged[n])])}
    for name in ("mains", "ins"):
        app = {round(e.t_s * 100): (e.north_m, e.east_m) for e in logged[name]}
        d = []
        for r in rows[rows["strategy"] == name]:
            k = round(float(r["t_s"]) * 100)
            if k in app:
                n, e = APP_ORIGIN.to_ned(*o.to_geodetic(float(r["north_m"]), float(r["east_m"])))
                d.append(math.hypot(n - app[k][0], e - app[k][1]))
        assert len(d) >= len(app) - 2, (name, len(d), len(app))  # every sample the app estimated
        res[name] = np.array(d)
    return res


def _offset(info: dict[str, Any]) -> float:
    return float(info["sim"]["capture"]["clocks"]["mti_zero_utc_s"])


def test_the_capture_holds_the_four_recordings_on_their_clocks(captured: tuple[Path, dict[str, Any]]) -> None:
    out, info = captured
    cap = info["sim"]["capture"]
    c = cap["clocks"]
    assert 3.0 <= c["mti_zero_after_s"] < 12.0 and 20.0 <= c["autopilot_boot_s"] < 90.0  # seconds apart
    assert c["mti_zero_utc_s"] == pytest.approx(CFG.sensors.gps.utc_start_s + c["mti_zero_after_s"])
    n = round(DURATION_S * 10)  # 10 Hz each
    assert cap["counts"]["servo_output_raw"] == n and cap["counts"]["attitude"] == n
    assert cap["counts"]["rcou"] == n and cap["counts"]["att"] == n
    sim = json.loads((out / "sim" / "summary.json").read_text())
    assert cap["counts"]["gps_bytes"] == sim["gps"]["bytes_written"]  # the NMEA as sent, all of it
    assert (out / "sim" / "capture" / "mti.xbus").stat().st_size == cap["counts"]["mti_bytes"] > 100 * 190 * 90


def test_with_the_apps_commands_the_import_replays_to_the_apps_estimates(
        captured: tuple[Path, dict[str, Any]]) -> None:
    out, info = captured
    off = _offset(info)
    cmds = read_tlog(out / "app" / "run.tlog", streams=("commands",)).commands
    lines = ["utc_s,rpm,rudder_rad,stern_plane_rad,thruster_on"] + [
        f"{c.t_s + off!r},{c.thruster_rpm!r},{c.rudder_rad!r},{c.stern_plane_rad!r},{int(c.thruster_on)}"
        for c in cmds]
    (out / "app_commands.csv").write_text("\n".join(lines) + "\n")
    got = _import(out, "imported_app_commands", out / "app_commands.csv", repr(off))
    d = _diff_m(out, got)
    planes = _planes_m(got, float(d["reach_m"][0]))
    assert d["ins"].max() < planes, (d["ins"].max(), planes)
    assert d["mains"].max() < planes, (d["mains"].max(), planes)


def test_from_the_autopilots_tlog_the_import_replays_within_the_commands_precision(
        captured: tuple[Path, dict[str, Any]]) -> None:
    out, info = captured
    got = _import(out, "imported_tlog", out / "sim" / "capture" / "autopilot.tlog", repr(_offset(info)))
    assert got["import"]["written"]["commands"] == got["import"]["written"]["samples"] > 18000
    d = _diff_m(out, got)
    assert d["ins"].max() < _planes_m(got, float(d["reach_m"][0])), d["ins"].max()
    assert d["mains"].max() < 0.25 and float(np.median(d["mains"])) < 0.05, (d["mains"].max(), np.median(d["mains"]))
    r = got["replay"]
    assert r["against"].startswith("truth")
    for name in ("mains", "ins"):
        for m in METRICS:
            assert r["nav"][name][m] == pytest.approx(info["nav"][name][m], rel=0.01), (name, m)


def test_the_dataflash_log_imports_as_the_tlog_does(captured: tuple[Path, dict[str, Any]]) -> None:
    out, info = captured
    got = _import(out, "imported_bin", out / "sim" / "capture" / "autopilot.bin", repr(_offset(info)))
    assert got["import"]["autopilot"]["commands_from"] == "RCOU"
    d = _diff_m(out, got)
    assert d["mains"].max() < 0.25 and float(np.median(d["mains"])) < 0.05
    for m in METRICS:
        assert got["replay"]["nav"]["mains"][m] == pytest.approx(info["nav"]["mains"][m], rel=0.01), m


@pytest.mark.parametrize("log", ["autopilot.tlog", "autopilot.bin"])
def test_auto_offset_finds_the_clocks_offset_within_20_ms(captured: tuple[Path, dict[str, Any]], log: str) -> None:
    out, info = captured
    cap = out / "sim" / "capture"
    got = _cli("import", "--mti", str(cap / "mti.xbus"), "--gps", str(out / "gps_as_placed.nmea"), "--autopilot",
               str(cap / log), "--offset-s", "auto", "-o", str(out / f"auto_{log}"))
    t = got["time"]
    assert t["alignment"] == "auto"
    # the 20 ms, and 2 ms: five seeds were within 0.6 ms (standard error 0.35 ms, so a false failure
    # is a 5.7-sigma event); the half-sample bias the fine peak's fit removed was 5 ms
    assert abs(t["offset_s"] - _offset(info)) < 0.002, (t["offset_s"], _offset(info), t["estimate"])
    assert t["estimate"]["std_error_s"] < 0.002

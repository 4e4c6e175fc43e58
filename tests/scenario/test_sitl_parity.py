"""Parity of the SITL with the in-process world (docs/figures.md): the same physics, the same seed.

The SITL process runs paced (``--speed 10``) while this test, as a ground-station-side autopilot driver over
real UDP, arms the emulated autopilot and streams a changing command on the wall clock, so when each
command reaches the plant depends on the machine. The in-process ``World``, built from the same options
(``sim.sitl.build_world``) and driven by the commands the SITL's sim.tlog says it applied, must then give
its truth.csv byte for byte (``tools.runs.files.write_truth_csv``: the same file format, too), and to float32
rounding from the ACTUATOR_CONTROL_TARGET stream alone.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil  # MAVLINK20 is set by tests/conftest.py before any test module imports it

from app.config import Config
from drivers.autopilot import Autopilot, pwm_to_command
from drivers.tlog import read_tlog, tlog_us_to_t_s
from drivers.vocab.messages import ActuatorCommand
from drivers.vocab.truth_columns import TC, TRUTH_COLUMNS
from sim.harness import RunResult
from sim.sitl import SitlOptions, build_world
from tools.harness import free_udp_port
from tools.runs.files import write_truth_csv

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 20.0
SPEED = 10.0


async def fly(argv: list[str], cfg: Config, port: int) -> dict:
    """Run the SITL process; arm it and stream commands that change every 0.1 wall seconds until it ends."""
    proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "sim.sitl", *argv, cwd=ROOT,
                                                stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    ap = Autopilot.from_config(cfg.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
    assert proc.stdout is not None

    async def event(name: str, timeout_s: float) -> dict:
        while True:
            line = await asyncio.wait_for(proc.stdout.readline(), timeout_s)
            assert line, f"the SITL ended before {name!r}"
            if line.startswith(b"{") and json.loads(line).get("event") == name:
                return json.loads(line)

    try:
        await event("ready", 90.0)
        await ap.start()
        await ap.arm()
        await event("start", 30.0)
        end_task = asyncio.create_task(event("end", 60.0))
        i = 0
        while not end_task.done():
            ap.set_command(ActuatorCommand(t_s=0.0, thruster_rpm=400.0 + 50.0 * (i % 5),
                                           rudder_rad=0.3 * math.sin(0.7 * i), stern_plane_rad=0.05 * math.cos(i)))
            i += 1
            await asyncio.wait({end_task}, timeout=0.1)
        end = end_task.result()
        assert await asyncio.wait_for(proc.wait(), 30.0) == 0
        return end
    finally:
        await ap.stop()
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


def applied_commands_from_pwm(path: Path, cfg: Config, dt_s: float) -> dict[int, tuple[float, float, float]]:
    """{step: (rudder, stern plane, rpm)} from the SERVO_OUTPUT_RAW the SITL logged at each change."""
    ap = cfg.links.autopilot
    out: dict[int, tuple[float, float, float]] = {}
    log = mavutil.mavlogfile(str(path))
    try:
        while (m := log.recv_match(type="SERVO_OUTPUT_RAW")) is not None:
            k = round(tlog_us_to_t_s(round(m._timestamp * 1e6)) / dt_s)
            out[k] = tuple(pwm_to_command(int(getattr(m, f"servo{act.channel}_raw")), act)
                           for act in (ap.rudder, ap.stern_plane, ap.thruster))
    finally:
        log.close()
    return out


def replay(argv: list[str], cfg: Config, commands: dict[int, tuple[float, float, float]], n_steps: int) -> RunResult:
    """The in-process world of the same options, each command set at its step and held."""
    world, _ = build_world(SitlOptions.parse(argv), cfg)
    truth = np.empty((n_steps, len(TRUTH_COLUMNS)))
    for k in range(n_steps):
        world.sense()
        if k in commands:
            world.set_command(*commands[k])
        world.record(truth[k])
        world.advance()
    return RunResult(scenario=world.scenario, seed=world.seed, dt_s=world.dt_s, truth=truth, origin=world.origin)


@pytest.mark.portable
def test_sitl_truth_is_the_in_process_world_under_the_applied_commands(cfg: Config, tmp_path: Path) -> None:
    """Same machine, same build on both sides: byte for byte.

    GIVEN the SITL flown at 10x by commands streamed on the wall clock (their timing is the machine's)
    WHEN the in-process world of the same scenario and seed replays the commands the SITL logged as applied
    THEN the truth is the SITL's truth.csv byte for byte; from ACTUATOR_CONTROL_TARGET (float32) to 1e-6."""
    port = free_udp_port()
    out = tmp_path / "out"
    argv = ["--seed", "11", "--current-speed-mps", "0.25", "--current-dir-deg", "40", "--sea-state", "3",
            "--duration-s", str(DURATION_S), "--speed", str(SPEED), "--start-timeout-s", "1",
            "--mti-link", str(tmp_path / "mti"), "--gps-link", str(tmp_path / "gps"),
            "--autopilot-listen", f"udpin:127.0.0.1:{port}", "--out", str(out)]
    end = asyncio.run(asyncio.wait_for(fly(argv, cfg, port), 150.0))
    n = round(DURATION_S / cfg.sim.dt_s)
    assert end["steps"] == n and end["autopilot"]["armed"] and end["autopilot"]["overrides_accepted"] > 20

    world_dt = cfg.sim.dt_s
    commands = applied_commands_from_pwm(out / "sim.tlog", cfg, world_dt)
    assert min(commands) == 0 and len({c[0] for c in commands.values()}) >= 10  # the rudder really moved
    res = replay(argv, cfg, commands, n)
    write_truth_csv(tmp_path / "replay.csv", res, 100.0)
    assert (tmp_path / "replay.csv").read_bytes() == (out / "truth.csv").read_bytes()
    assert res.distance_m > 10.0 and float(np.max(np.abs(res.column("r_radps")))) > 0.02  # it went, it turned

    # the documented command stream (float32 controls) gives the same track to rounding
    tl = read_tlog(out / "sim.tlog", require=("commands", "truth"))
    cmds32 = {round(c.t_s / world_dt): (c.rudder_rad, c.stern_plane_rad, c.thruster_rpm) for c in tl.commands}
    assert cmds32.keys() == commands.keys()
    res32 = replay(argv, cfg, cmds32, n)
    for col in ("north_m", "east_m", "down_m"):
        assert np.max(np.abs(res32.truth[:, TC[col]] - res.truth[:, TC[col]])) < 1e-6, col

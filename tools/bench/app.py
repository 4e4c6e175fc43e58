"""The app at real time against the SITL's emulators: its CPU and the AHRS-sample-to-override latency, beside
the bare MTi driver loop (samples in, an override out per command period) timed in the same run.

Each is its own process against its own SITL at ``--speed 1`` (IMU at 100 Hz on a pty, the autopilot on UDP):
first the bare loop, then the app flying ``config/missions/demo.plan`` (circle manoeuvre off) with its
default strategies, its recorder and a ground-station link. CPU: the process's user + system time over a
window that starts ``WARMUP_S`` after the SITL's clock does (imports and compilation left out), as a share
of one core. Latency: the SITL's, from writing an answer-asking AHRS sample to the pty to the override
arriving on the autopilot link (pty, the app's whole step, UDP). The goals (docs/figures.md): CPU at most 5 % of a
core; latency median 2 ms, p99 10 ms.

``--rerun``: a third process, the app with the live view saving to a file (``--rerun save=FILE``,
``app.services.viz``), measured the same way after the app without it: the view's cost is the difference.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.config import CONFIG_DIR, load_config
from drivers.autopilot import Autopilot, command_period_index
from drivers.mti import MtiDevice
from drivers.vocab.messages import ActuatorCommand, ImuSample
from tools.bench import Say, option
from tools.harness import JsonLines, free_udp_port, start_process, stop_process

WARMUP_S = 5.0
PLAN = CONFIG_DIR / "missions" / "demo.plan"
CLK_TCK = os.sysconf("SC_CLK_TCK")


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench app``'s options, by the same names)."""

    duration_s: float = option(30.0, 'measured window per process (default %(default)s)')
    strategies: str = option('mains,baseline', "the app's strategies (default %(default)s)")
    rerun: bool = option(False, 'also measure the app with its live view saving an .rrd (--rerun save=FILE)')
    json: bool = option(False)
    reference: bool = option(False, hidden=True)
    mti: str | None = option(None, hidden=True)
    autopilot: str | None = option(None, hidden=True)


def cpu_s(pid: int) -> float:
    """A process's user + system CPU seconds so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def measure(kind: str, duration_s: float, strategies: str, tmp: Path) -> dict[str, Any]:
    """One process (``kind`` "app", "app+viz" or "bare") against its own SITL at real time; its figures."""
    links = tmp / kind
    links.mkdir(parents=True, exist_ok=True)
    ap_port = free_udp_port()
    sim_cmd = [sys.executable, "-m", "sim.sitl", "--no-mission", "--speed", "1",
               "--duration-s", str(duration_s + WARMUP_S + 2.0), "--mti-link", str(links / "mti"),
               "--gps-link", str(links / "gps"), "--autopilot-listen", f"udpin:127.0.0.1:{ap_port}",
               "--out", str(links / "sim"), "--stop-on-stdin-eof"]
    sitl = start_process(sim_cmd, links / "sim.log", stdout_pipe=True)
    client = None
    try:
        assert sitl.stdout is not None
        lines = JsonLines(sitl.stdout)
        _wait(lines, sitl, "ready", 120.0)
        if kind.startswith("app"):
            cmd = [sys.executable, "-m", "app", "--profile", "sitl", "--mti", f"serial:{links / 'mti'}:115200",
                   "--gps", f"serial:{links / 'gps'}:4800", "--autopilot", f"udpout:127.0.0.1:{ap_port}",
                   "--gcs", f"udpout:127.0.0.1:{free_udp_port()}", "--out", str(links / "app"),
                   "--param-file", str(links / "params.toml"), "--strategies", strategies,
                   "--mission", str(PLAN), "--arm-and-start", "--param", "CID_ENABLE=0"]
            if kind == "app+viz":
                cmd += ["--rerun", f"save={links / 'app' / 'run.rrd'}"]
        else:
            cmd = [sys.executable, "-m", "tools.cli", "bench", "app", "--reference", "--mti",
                   f"serial:{links / 'mti'}:115200", "--autopilot", f"udpout:127.0.0.1:{ap_port}"]
        client = start_process(cmd, links / f"{kind}.log", stdout_pipe=False)
        _wait(lines, sitl, "start", 120.0)
        time.sleep(WARMUP_S)
        c0, w0 = cpu_s(client.pid), time.monotonic()
        time.sleep(duration_s)
        c1, w1 = cpu_s(client.pid), time.monotonic()
        end = _wait(lines, sitl, "end", 60.0)
    finally:
        stop_process(client)
        stop_process(sitl)
    out: dict[str, Any] = {"cpu_pct": round(100.0 * (c1 - c0) / (w1 - w0), 2),
                           "latency_ms": end.get("answer_latency_ms"), "answers": end.get("answers_received"),
                           "due": end.get("due_samples")}
    summary = links / "app" / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        out["imu_period_ms"] = s.get("imu_period_ms")
        out["bus_drops"] = s.get("bus_drops")
    rrd = links / "app" / "run.rrd"
    if rrd.exists():
        out["rrd_bytes"] = rrd.stat().st_size
    return out


def _wait(lines: JsonLines, proc: subprocess.Popen[bytes], event: str, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for obj in lines.read():
            if obj.get("event") == event:
                return obj
        if proc.poll() is not None and lines.closed:
            break
        time.sleep(0.05)
    raise RuntimeError(f"the SITL gave no {event!r} within {timeout_s} s")


async def _reference(mti_uri: str, ap_uri: str) -> None:
    """The bare loop: the MTi driver's samples (``MtiDevice.run``: each read's, in the port's reader callback),
    one neutral override per command period, nothing else."""
    cfg = load_config(profiles=["sitl"])
    ap = Autopilot.from_config(cfg.links.autopilot, uri=ap_uri)
    await ap.start()
    rate, dt = cfg.links.autopilot.command_rate_hz, 1.0 / cfg.sensors.ahrs.rate_hz
    neutral = ActuatorCommand(t_s=0.0, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0, thruster_on=False)
    last = [-1]

    def on_batch(batch: list[ImuSample]) -> None:
        for s in batch:
            p = command_period_index(s.t_s, rate, dt)
            if p != last[0]:
                last[0] = p
                ap.send_command(neutral)

    await MtiDevice(mti_uri, cfg.links.mti, output_rate_hz=cfg.sensors.ahrs.rate_hz).run(on_batch)


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.reference:
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(_reference(opts.mti, opts.autopilot))
        return 0
    with tempfile.TemporaryDirectory(prefix="hrc-auv-bench-app-") as d:
        tmp = Path(d)
        note(f"bench app: {opts.duration_s:g} s at real time for each, the bare driver loop then the app "
             f"({opts.strategies}, recorder, ground-station link, flying {PLAN.name})")
        bare = measure("bare", opts.duration_s, opts.strategies, tmp)
        app = measure("app", opts.duration_s, opts.strategies, tmp)
        viz = measure("app+viz", opts.duration_s, opts.strategies, tmp) if opts.rerun else None
    res = {"bare": bare, "app": app, "goal": {"cpu_pct": 5.0, "latency_p50_ms": 2.0, "latency_p99_ms": 10.0}}
    if viz is not None:
        res["app_viz"] = viz
    if opts.json:
        say(json.dumps(res))
        return 0
    la, lb = app["latency_ms"] or {}, bare["latency_ms"] or {}
    say(f"{'':22}{'bare MTi loop':>16}{'the app':>12}{'ratio':>8}{'goal':>10}")
    say(f"{'CPU, % of one core':22}{bare['cpu_pct']:>16.2f}{app['cpu_pct']:>12.2f}"
          f"{app['cpu_pct'] / max(bare['cpu_pct'], 1e-9):>8.2f}{'<= 5':>10}")
    for key, goal in (("p50", "<= 2"), ("p99", "<= 10"), ("max", "")):
        a, b = la.get(key, float("nan")), lb.get(key, float("nan"))
        say(f"{'latency ' + key + ', ms':22}{b:>16.3f}{a:>12.3f}{a / b if b else float('nan'):>8.2f}{goal:>10}")
    per = app.get("imu_period_ms") or {}
    if per:
        say(f"AHRS period as the app received it: p1 {per['p1']:.2f} ms, p50 {per['p50']:.2f} ms, "
              f"p99 {per['p99']:.2f} ms, max {per['max']:.2f} ms over {per['n']} samples")
    say(f"answers: bare {bare['answers']}/{bare['due']}, app {app['answers']}/{app['due']} command periods")
    if viz is not None:
        lv = viz["latency_ms"] or {}
        say(f"\nthe live view (--rerun save=FILE), same window:{'the app':>12}{'app + view':>12}{'difference':>12}")
        say(f"{'CPU, % of one core':46}{app['cpu_pct']:>12.2f}{viz['cpu_pct']:>12.2f}"
              f"{viz['cpu_pct'] - app['cpu_pct']:>+12.2f}")
        for key in ("p50", "p99", "max"):
            a, v = la.get(key, float("nan")), lv.get(key, float("nan"))
            say(f"{'latency ' + key + ', ms':46}{a:>12.3f}{v:>12.3f}{v - a:>+12.3f}")
        say(f"answers {viz['answers']}/{viz['due']} command periods; bus drops {viz.get('bus_drops') or {}}; "
              f".rrd {viz.get('rrd_bytes', 0) / 1e6:.2f} MB")
    return 0

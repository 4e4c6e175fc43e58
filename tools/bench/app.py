"""The app at real time against the SITL's emulators: its CPU and the AHRS-sample-to-override latency, beside
the bare MTi driver loop (samples in, an override out per command period) timed in the same run.

Each is its own process against its own SITL at ``--speed 1`` (IMU at 100 Hz on a pty, the autopilot on UDP):
first the bare loop, then the app flying ``config/missions/demo.plan`` (circle manoeuvre off) with its
default strategies, its recorder and a ground-station link. CPU: the process's user + system time over a
window that starts ``WARMUP_S`` after the SITL's clock does (imports and compilation left out), as a share
of one core. Latency: the SITL's, from writing an answer-asking AHRS sample to the pty to the override
arriving on the autopilot link (pty, the app's whole step, UDP). The goals (``GOALS``, docs/figures.md): CPU
at most 3 % of a core and 1.5x the bare loop, the bare loop at most 1.5 %; latency median 1 ms, p99 5 ms, max
10 ms.

The app's CPU and latency are those of the app as a vehicle runs it: its step timing off. A third process, the
app with its step timing on (``app.services.step_times``; ``--no-breakdown`` skips it), gives the breakdown:
its summary.json says, per AHRS sample, where the CPU went (the Xbus decode, the tick and the strategies and
the pilot in it, the command out, the bus, the recorder, the ground-station face, the rest of the tasks, and
the event loop with the transports' callbacks: the process's CPU less the tasks'). The timing wraps every
task's resumption and every part of the step in two clock reads, which is not free (a profile of the timed
app put a sixth of its busy samples in the wrappers), so that run's CPU is printed beside the app's as the
timing's own cost and never stands for the app's.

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
from app.services.step_times import STEP_TIMES_ENV, TASK_PREFIX
from drivers.autopilot import Autopilot, command_period_index
from drivers.mti import MtiDevice
from drivers.vocab.messages import ActuatorCommand, ImuSample
from tools.bench import Say, option
from tools.harness import JsonLines, free_udp_port, start_process, stop_process

WARMUP_S = 5.0
# the budget of the app at 100 Hz with two strategies, the recorder and one GCS link, on a 2-core x86 (a Raspberry
# Pi 4 is about three times slower a core, and carries BlueOS and a video stream beside it): CPU as a share of one
# core, and against the bare MTi loop measured in the same run (the figure that travels to another computer)
GOALS = {"cpu_pct": 3.0, "cpu_ratio": 1.5, "bare_cpu_pct": 1.5, "latency_p50_ms": 1.0, "latency_p99_ms": 5.0,
         "latency_max_ms": 10.0}
PLAN = CONFIG_DIR / "missions" / "demo.plan"
CLK_TCK = os.sysconf("SC_CLK_TCK")


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench app``'s options, by the same names)."""

    duration_s: float = option(30.0, 'measured window per process (default %(default)s)')
    strategies: str = option('mains,baseline', "the app's strategies (default %(default)s)")
    rerun: bool = option(False, 'also measure the app with its live view saving an .rrd (--rerun save=FILE)')
    no_breakdown: bool = option(False, "skip the run with the app's step timing on that gives the breakdown")
    json: bool = option(False)
    reference: bool = option(False, hidden=True)
    mti: str | None = option(None, hidden=True)
    autopilot: str | None = option(None, hidden=True)


def cpu_s(pid: int) -> float:
    """A process's user + system CPU seconds so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def measure(kind: str, duration_s: float, strategies: str, tmp: Path) -> dict[str, Any]:
    """One process (``kind`` "app", "app+timed", "app+viz" or "bare") against its own SITL at real time; its
    figures."""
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
        with _env(STEP_TIMES_ENV, "1" if kind == "app+timed" else None):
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
        if s.get("step_times"):
            out["breakdown"] = breakdown(s["step_times"])
    rrd = links / "app" / "run.rrd"
    if rrd.exists():
        out["rrd_bytes"] = rrd.stat().st_size
    return out


@contextlib.contextmanager
def _env(name: str, value: str | None) -> Any:
    """``name`` set to ``value`` (None: unset) in this process's environment, for the children started inside."""
    old = os.environ.get(name)
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old


# the breakdown's rows: (label, task names summed; "*" ends a prefix), in the order printed
_TASK_ROWS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("MTi driver: read and Xbus decode", ("mti",)),
    ("recorder", ("recorder",)),
    ("ground-station face", ("gcs", "GcsService.*", "MissionServer.*", "ParamServer.*")),
    ("live view", ("viz", "VizService.*")),
    ("autopilot driver (its reader, heartbeat)", ("autopilot", "autopilot-events", "Autopilot.*")),
    ("GPS driver", ("gps",)),
)


def breakdown(st: dict[str, Any]) -> dict[str, Any]:
    """The app's summary.json ``step_times`` as rows of microseconds per AHRS sample that add up to its CPU:
    the tick task split into its parts, the other tasks grouped, and the rest (the event loop itself and the
    transports' read callbacks)."""
    us: dict[str, float] = st["us_per_sample"]
    tasks = {k[len(TASK_PREFIX):]: v for k, v in us.items() if k.startswith(TASK_PREFIX)}
    strategies = {k.split(": ", 1)[1]: v for k, v in us.items() if k.startswith("strategy: ")}
    tick, pilot = us.get("tick", 0.0), us.get("pilot", 0.0)
    rows: list[tuple[str, float]] = [(f"strategy {name}", v) for name, v in sorted(strategies.items())]
    rows += [("pilot: mission and guidance", us.get("pilot: mission", 0.0)),
             ("pilot: autopilot", us.get("pilot: autopilot", 0.0)),
             ("pilot: the rest", pilot - us.get("pilot: mission", 0.0) - us.get("pilot: autopilot", 0.0)),
             ("tick: the rest (placement, heading, flow)", tick - pilot - sum(strategies.values())),
             ("command out (pack, send)", us.get("command out", 0.0)),
             ("bus publish", us.get("bus", 0.0)),
             ("nav service: the rest of the tick task",
              tasks.pop("tick", 0.0) - tick - us.get("command out", 0.0) - us.get("bus", 0.0))]
    for label, names in _TASK_ROWS:
        v = 0.0
        for name in list(tasks):
            if any(name == n or (n.endswith("*") and name.startswith(n[:-1])) for n in names):
                v += tasks.pop(name)
        rows.append((label, v))
    rows.append(("other tasks", sum(tasks.values())))
    cpu = float(st["cpu_us_per_sample"])
    rows.append(("event loop and transports (CPU less the tasks)", cpu - sum(v for _, v in rows)))
    rate_hz = round(st["samples"] / max(st["wall_s"], 1e-9), 2)
    return {"cpu_us_per_sample": cpu, "samples": st["samples"], "rate_hz": rate_hz,
            "rows": [[k, round(v, 2)] for k, v in rows]}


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
        timed = None if opts.no_breakdown else measure("app+timed", opts.duration_s, opts.strategies, tmp)
        viz = measure("app+viz", opts.duration_s, opts.strategies, tmp) if opts.rerun else None
    res = {"bare": bare, "app": app, "goal": GOALS}
    if timed is not None:
        res["app_timed"] = timed
    if viz is not None:
        res["app_viz"] = viz
    if opts.json:
        say(json.dumps(res))
        return 0
    la, lb = app["latency_ms"] or {}, bare["latency_ms"] or {}
    say(f"{'':22}{'bare MTi loop':>16}{'the app':>12}{'ratio':>8}{'goal':>10}")
    say(f"{'CPU, % of one core':22}{bare['cpu_pct']:>16.2f}{app['cpu_pct']:>12.2f}"
          f"{app['cpu_pct'] / max(bare['cpu_pct'], 1e-9):>8.2f}{'<= ' + format(GOALS['cpu_pct'], 'g'):>10}")
    say(f"{'':22}{'goal <= ' + format(GOALS['bare_cpu_pct'], 'g'):>16}{'':>12}"
        f"{'<= ' + format(GOALS['cpu_ratio'], 'g'):>8}")
    for key, goal in (("p50", GOALS["latency_p50_ms"]), ("p99", GOALS["latency_p99_ms"]),
                      ("max", GOALS["latency_max_ms"])):
        a, b = la.get(key, float("nan")), lb.get(key, float("nan"))
        say(f"{'latency ' + key + ', ms':22}{b:>16.3f}{a:>12.3f}{a / b if b else float('nan'):>8.2f}"
            f"{'<= ' + format(goal, 'g'):>10}")
    per = app.get("imu_period_ms") or {}
    if per:
        say(f"AHRS period as the app received it: p1 {per['p1']:.2f} ms, p50 {per['p50']:.2f} ms, "
              f"p99 {per['p99']:.2f} ms, max {per['max']:.2f} ms over {per['n']} samples")
    say(f"answers: bare {bare['answers']}/{bare['due']}, app {app['answers']}/{app['due']} command periods")
    bd = (timed or {}).get("breakdown")
    if timed is not None and bd:
        cpu, pct = bd["cpu_us_per_sample"], bd["rate_hz"] * 1e-4  # us per sample -> % of a core
        say(f"\nwhere the app's CPU goes, per AHRS sample, from a third run with its step timing on "
            f"({timed['cpu_pct']:.2f} % of a core against the app's {app['cpu_pct']:.2f} %: the timing's own cost "
            f"is {timed['cpu_pct'] - app['cpu_pct']:+.2f} %, inside the rows; {bd['samples']} samples at "
            f"{bd['rate_hz']:g} Hz; each part's wall time, the last row the process's CPU less the parts):")
        say(f"{'':50}{'us/sample':>10}{'% core':>8}{'share':>8}")
        for label, v in bd["rows"]:
            say(f"{label:50}{v:>10.1f}{v * pct:>8.2f}{100.0 * v / cpu:>7.1f}%")
        say(f"{'the app (process CPU)':50}{cpu:>10.1f}{cpu * pct:>8.2f}")
        if bd["rows"][-1][1] < 0.0:
            say("(the parts' wall time exceeds the CPU the process was given: on a busy machine a part counts its "
                "waits for a core too, and a send its wake-up of the receiver)")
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

"""The SITL in lockstep with the app against the in-process harness flying the same mission, and at real time
the AHRS period as the app receives it and the app's CPU.

Lockstep: ``config/missions/demo.plan`` (circle manoeuvre off) flown by the app (``--strategies``) against
the SITL at ``--speed max`` for ``--sim-s`` simulated seconds: the SITL's speed (simulated over wall
seconds from its clock's start), beside the in-process harness (``sim.harness``: the same world, mission,
tick and strategies in one process, no devices) on the same plan and seed timed in the same run. Goal
(docs/figures.md): the process-level SITL at least 20 times real time. Real time: ``bench app``'s measurement of the
app (its CPU, and the period between AHRS samples as it received them: p50, p99).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from app.config import load_config
from sim.harness import Harness, MissionController
from sim.scenarios import get_scenario, plan_scenario
from tools.bench import Say, option
from tools.bench.app import PLAN, measure
from tools.harness import free_udp_port


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench sitl``'s options, by the same names)."""

    sim_s: float = option(300.0, 'simulated seconds flown (default %(default)s)')
    realtime_s: float = option(20.0, 'the real-time window (default %(default)s)')
    strategies: str = option('mains,baseline')
    seed: int = option(1)
    json: bool = option(False)


def lockstep(opts: Options, out: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "tools.cli", "sitl", "--mission", str(PLAN), "--param", "CID_ENABLE=0",
           "--speed", "max", "--seed", str(opts.seed), "--duration-s", str(opts.sim_s), "--after-complete-s", "1e9",
           "--gcs", f"udpout:127.0.0.1:{free_udp_port()}", "--strategies", opts.strategies, "--out", str(out),
           "--no-plot", "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"hrc-auv sitl failed: {proc.stderr[-2000:]}")
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    # each process's CPU: the SITL's over its clock's run, the app's over its life (start-up included)
    sim = json.loads((out / "sim" / "summary.json").read_text())
    app = json.loads((out / "app" / "summary.json").read_text())
    return {"rtf": info["sim"]["rtf"], "sim_s": info["sim"]["sim_time_s"], "wall_s": info["sim"]["wall_time_s"],
            "answers": info["sim"]["answers_received"], "timeouts": info["sim"]["answer_timeouts"],
            "sitl_cpu_s": sim.get("cpu_s"), "sitl_wait_s": sim.get("profile_s", {}).get("wait_s"),
            "app_cpu_s": app.get("cpu_s")}


def in_process(opts: Options) -> dict[str, Any]:
    cfg = load_config()
    sc = replace(plan_scenario(get_scenario("S2", cfg), PLAN, cfg), duration_s=opts.sim_s)
    names = [n.strip() for n in opts.strategies.split(",")]
    h = Harness(cfg, sc, seed=opts.seed, controller=MissionController(cfg, sc, steer_on=names[0], record=False),
                nav=names)
    t0, c0 = time.perf_counter(), time.process_time()
    h.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"rtf": round(opts.sim_s / wall, 2), "sim_s": opts.sim_s, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3)}


def run(opts: Options, say: Say, note: Say) -> int:
    with tempfile.TemporaryDirectory(prefix="hrc-auv-bench-sitl-") as d:
        tmp = Path(d)
        note(f"bench sitl: {opts.sim_s:g} simulated s of {PLAN.name} in lockstep and in-process, then "
             f"{opts.realtime_s:g} s at real time")
        ls = lockstep(opts, tmp / "lockstep")
        ip = in_process(opts)
        rt = measure("app", opts.realtime_s, opts.strategies, tmp)
    res = {"lockstep": ls, "in_process": ip, "realtime": rt, "goal_rtf": 20.0}
    if opts.json:
        say(json.dumps(res))
        return 0
    say(f"{'':34}{'x real time':>12}{'wall s':>9}")
    say(f"{'SITL in lockstep (two processes)':34}{ls['rtf']:>12.1f}{ls['wall_s']:>9.1f}   goal >= 20; answers "
          f"{ls['answers']}, timeouts {ls['timeouts']}")
    say(f"{'in-process harness, same mission':34}{ip['rtf']:>12.1f}{ip['wall_s']:>9.1f}")
    say(f"{'ratio SITL / in-process':34}{ls['rtf'] / ip['rtf']:>12.2f}")
    if ls.get("sitl_cpu_s") is not None and ls.get("app_cpu_s") is not None:
        ms_per_s = 1e3 / ls["sim_s"]
        say(f"CPU per simulated s: SITL {ls['sitl_cpu_s'] * ms_per_s:.1f} ms (it waited for the app "
            f"{ls['sitl_wait_s']:.1f} of {ls['wall_s']:.1f} wall s), app {ls['app_cpu_s'] * ms_per_s:.1f} ms (start-up "
            f"included), in-process harness {ip['cpu_s'] * ms_per_s:.1f} ms")
    per = rt.get("imu_period_ms") or {}
    if per:
        say(f"at --speed 1: AHRS period as the app received it p50 {per['p50']:.2f} ms, p99 {per['p99']:.2f} ms "
              f"(p1 {per['p1']:.2f}, max {per['max']:.2f}); the app's CPU {rt['cpu_pct']:.2f} % of one core")
    return 0

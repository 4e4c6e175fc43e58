"""Plant, environment and sensors over S1: real-time factor, against a Fossen-style numpy Euler loop.

The reference is the same plant written the way Fossen's PythonVehicleSimulator writes its REMUS 100
(numpy matrices, forward Euler at 0.01 s; ``sim/nldm_reference.py``), timed in this same run on a
slice and scaled per step. The anchor: PythonVehicleSimulator's REMUS 100 runs about 130 times real
time on this machine. The goal (docs/figures.md): 300 times real time or more for plant, environment and
sensors together.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from app.config import load_config
from sim.harness import Harness
from sim.nldm import Nldm
from sim.nldm_reference import MatrixNldm
from sim.scenarios import get_scenario
from tools.bench import Say, option


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench sim``'s options, by the same names)."""

    duration_s: float | None = option(None, 'simulated seconds (default: all of S1)')
    reference_steps: int = option(3000, 'steps of the numpy reference to time')
    seed: int = option(1)


def time_reference(plant: Nldm, steps: int) -> float:
    """Seconds per step of the matrix-form forward-Euler loop."""
    ref = MatrixNldm(plant.hydro)
    eta = np.zeros(6)
    nu = np.array([1.9, 0.0, 0.0, 0.0, 0.0, 0.0])
    act = np.array([0.1, 0.0, 500.0])
    t0 = time.perf_counter()
    for _ in range(steps):
        eta, nu = ref.euler_step(eta, nu, act, 0.01)
    return (time.perf_counter() - t0) / steps


def run(opts: Options, say: Say, note: Say) -> int:
    cfg = load_config()
    plant = Nldm.from_config(cfg.vehicle)
    sc = get_scenario("S1", cfg)
    if opts.duration_s is not None:
        sc = sc.with_overrides(duration_s=opts.duration_s)
    # warm-up: compile the kernels and touch the sensor code before timing
    Harness(cfg, sc.with_overrides(duration_s=1.0), seed=opts.seed, plant=plant).run()
    h = Harness(cfg, sc, seed=opts.seed, plant=plant)
    t0 = time.perf_counter()
    res = h.run()
    wall = time.perf_counter() - t0
    sim_s = len(res.truth) * res.dt_s
    steps = len(res.truth)

    n = steps
    cmds = np.tile([0.1, 0.0, 500.0], (n, 1))
    z = np.zeros((n, 3))
    x0 = plant.initial_state(u_mps=1.9, rpm=500.0)
    t1 = time.perf_counter()
    plant.run(x0, cmds, z, z, 0.01)
    plant_wall = time.perf_counter() - t1

    ref_step = time_reference(plant, opts.reference_steps)
    ref_rt = 0.01 / ref_step
    rt = sim_s / wall
    say(f"scenario: S1 ({sim_s:.0f} s simulated, {steps} steps of 0.01 s, RK4)")
    say(f"wall_time_s: {wall:.2f}")
    say(f"realtime_factor: {rt:.0f}")
    say(f"us_per_step: {1e6 * wall / steps:.1f}  (plant + environment + sensors + open-loop controller)")
    say(f"plant_only_realtime_factor: {sim_s / plant_wall:.0f}  (compiled RK4 loop, no sensors)")
    say(f"reference_realtime_factor: {ref_rt:.0f}  (numpy matrix form, forward Euler, {opts.reference_steps} steps)")
    say(f"ratio_to_reference: {rt / ref_rt:.1f}")
    say("anchor: PythonVehicleSimulator REMUS 100, forward Euler 0.01 s: about 130x real time")
    say(f"goal: 300x real time -> {'met' if rt >= 300 else 'NOT met'}")
    return 0

"""The tick's estimates as rows: each strategy's row, built into a NavEstimate when asked, equals the estimate
the same strategy gives stepped alone on the messages, bit for bit; a sample's estimates stay its own after
later samples; a replay's rows equal the tick's online estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config, replace
from app.nav.base import EST_SMALL, StrategyInit
from app.nav.strategy import make_strategy
from app.vehicle import VehicleTick
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate

NAMES = ("mains", "baseline", "ins", "vdnm-open-loop")
FIELDS = ("t_s", "north_m", "east_m", "heading_rad", "u_mps", "v_mps", "r_radps", "current_speed_mps",
          "current_dir_rad", "std_north_m", "std_east_m", "lat_deg", "lon_deg", "health")


def _samples(n: int) -> list[tuple[ImuSample, ActuatorCommand, GpsFix | None]]:
    """A turning run with noise: heading through +-pi, a fix each second, a step of the rudder."""
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        t = 0.01 * k
        psi = (0.6 * t + math.pi) % (2.0 * math.pi) - math.pi
        imu = ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.01 * rng.standard_normal(),
                        pitch_rad=0.01 * rng.standard_normal(), heading_rad=psi,
                        gyro_frd_radps=(0.0, 0.0, 0.1 + 0.01 * rng.standard_normal()),
                        accel_frd_mps2=tuple(0.05 * rng.standard_normal(3) + (0.0, 0.0, -9.81)))
        cmd = ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=0.1 if t > 2.0 else 0.0, stern_plane_rad=0.0)
        fix = None
        if k % 100 == 50:
            fix = GpsFix(t_s=t, lat_deg=59.0 + 1e-6 * k, lon_deg=10.0 + 2e-6 * k, fix_quality=1)
        out.append((imu, cmd, fix))
    return out


def _same_fields(a: NavEstimate, b: NavEstimate) -> None:
    assert a.strategy == b.strategy
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x == y or (x != x and y != y), f


def _same(a: NavEstimate, b: NavEstimate) -> None:
    _same_fields(a, b)
    if a.covariance is None:
        assert b.covariance is None
    else:
        assert b.covariance is not None and np.array_equal(a.covariance, b.covariance)


@pytest.fixture
def cfg1(cfg: Config) -> Config:
    return replace(cfg, {"sensors": {"gps": {"origin_lat_deg": 59.0, "origin_lon_deg": 10.0}}})


def test_the_tick_rows_equal_each_strategy_stepped_alone(cfg1: Config) -> None:
    # GIVEN a tick with all four strategies from a given start, and each strategy built alone from the same start
    init = StrategyInit(u_mps=1.0, rpm=500.0, heading_rad=0.0)
    tick = VehicleTick(cfg1, strategies=NAMES, pilot=False, init=init)
    alone = {n: make_strategy(n, cfg1, tick.origin, init) for n in NAMES}
    held = []
    for k, (imu, cmd, fix) in enumerate(_samples(1200)):
        out = tick.step(imu, (fix,) if fix is not None else (), command=cmd)
        if k % 7 == 0:
            held.append((out, {n: s.step(imu, cmd, fix) for n, s in alone.items()}))
        else:
            for s in alone.values():
                s.step(imu, cmd, fix)
    # THEN every held output, read after all the later samples, gives what the strategy alone gave at its sample
    for out, ref in held:
        assert set(out.nav) == set(NAMES)
        for n in NAMES:
            _same(ref[n], out.nav[n])


def test_a_replay_keeps_the_rows_the_tick_writes_online(cfg1: Config) -> None:
    # GIVEN the same samples through a tick writing its own chunks and one bound to a caller's array
    init = StrategyInit(u_mps=1.0, rpm=500.0)
    online = VehicleTick(cfg1, strategies=("mains", "baseline"), pilot=False, init=init)
    bound = VehicleTick(cfg1, strategies=("mains", "baseline"), pilot=False, init=init)
    samples = _samples(700)
    rows = np.full((len(samples), 2, EST_SMALL), np.nan)
    bound.bind_rows(rows)
    outs = []
    for imu, cmd, fix in samples:
        gps = (fix,) if fix is not None else ()
        outs.append(online.step(imu, gps, command=cmd))
        bound.step(imu, gps, command=cmd)
    # THEN the bound rows build the same estimates (without the covariance, which the narrow rows leave out)
    for j, n in enumerate(("mains", "baseline")):
        b = bound.estimators[n]
        for k in range(0, len(samples), 13):
            est = b.estimate_from(rows[k, j])
            assert est.covariance is None
            _same_fields(outs[k].nav[n], est)

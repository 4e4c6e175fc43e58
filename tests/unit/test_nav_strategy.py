"""The navigation strategies' protocol and factory (app/nav/strategy.py)."""

from __future__ import annotations

import math

import pytest

from app.config import Config
from app.nav.strategy import STRATEGIES, NavStrategy, StrategyInit, make_strategy
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, ImuSample, NavEstimate, NavHealth


@pytest.mark.parametrize("name", STRATEGIES)
def test_every_strategy_steps_on_the_same_inputs(cfg: Config, name: str) -> None:
    init = StrategyInit(north_m=5.0, east_m=-3.0, heading_rad=0.3, u_mps=1.9, rpm=500.0, current_speed_mps=0.2,
                        current_dir_rad=math.radians(100.0))
    s = make_strategy(name, cfg, Origin(23.15, -82.36), init)
    assert isinstance(s, NavStrategy)
    assert s.name == name
    cmd = ActuatorCommand(t_s=0.0, thruster_rpm=500.0, rudder_rad=0.0, stern_plane_rad=0.0)
    est = None
    for k in range(100):
        imu = ImuSample(t_s=k * 0.01, quat_wxyz=(1, 0, 0, 0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.3,
                        gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
        est = s.step(imu, cmd, None)
    assert isinstance(est, NavEstimate) and est.strategy == name
    assert est.t_s == pytest.approx(0.99)
    assert est.health & NavHealth.NO_GPS
    # one second at 1.9 m/s on 0.3 rad plus the current: every strategy dead-reckons about the same
    vn = 1.9 * math.cos(0.3) + 0.2 * math.cos(math.radians(100.0))
    assert est.north_m == pytest.approx(5.0 + 0.99 * vn, abs=0.1)


def test_unknown_strategy_is_refused(cfg: Config) -> None:
    with pytest.raises(ValueError, match=r"unknown navigation strategy 'ekf'.*mains"):
        make_strategy("ekf", cfg, Origin(0.0, 0.0))


def test_init_defaults_come_from_the_config(cfg: Config) -> None:
    i = StrategyInit()
    assert i.current_speed(cfg) == cfg.nav.current_speed0_mps
    assert i.current_dir(cfg) == pytest.approx(math.radians(cfg.nav.current_direction_deg))

"""Navigation metrics (app/nav/metrics.py) on synthetic tracks with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.nav.metrics import metrics_table, settling_time_s, strategy_metrics

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)


def test_position_figures() -> None:
    # GIVEN a 1 km straight track and an estimate off by a known, growing error (3-4-5 triangle)
    t = np.arange(1001.0)
    tn, te = t.copy(), np.zeros_like(t)
    err = t / 100.0  # 0 .. 10 m
    en, ee = tn + 0.6 * err, te + 0.8 * err
    m = strategy_metrics("x", t, en, ee, tn, te)
    assert m.distance_m == pytest.approx(1000.0)
    assert m.final_error_m == pytest.approx(10.0)
    assert m.final_error_pct_distance == pytest.approx(1.0)
    assert m.max_error_m == pytest.approx(10.0)
    assert m.rms_error_m == pytest.approx(math.sqrt(np.mean(err**2)))
    assert m.cep50_m == pytest.approx(5.0)
    assert m.cep95_m == pytest.approx(9.5)
    assert math.isnan(m.current_speed_error_final_mps)


def test_current_figures_and_settling() -> None:
    t = np.arange(0.0, 200.0, 0.5)
    true_speed = np.full_like(t, 0.2)
    est = 0.2 - 0.1 * np.exp(-t / 20.0)  # from 0.1 towards 0.2
    true_dir = np.full_like(t, math.radians(179.0))
    est_dir = np.full_like(t, math.radians(-179.0))  # 2 deg across the wrap
    z = np.zeros_like(t)
    m = strategy_metrics("mains", t, z, z, z, z, est, est_dir, true_speed, true_dir)
    # within 10 % (0.02) once 0.1 exp(-t/20) <= 0.02: t >= 20 ln 5 = 32.2 s
    assert m.current_speed_settling_10pct_s == pytest.approx(20.0 * math.log(5.0), abs=0.5)
    # monotone here, so the first time within 10 % is the settling time
    assert m.current_speed_first_10pct_s == pytest.approx(m.current_speed_settling_10pct_s)
    # an estimate that comes within 10 % at 10 s and leaves again: first 10 s, never settled
    bump = np.where((t >= 10.0) & (t < 50.0), 0.2, 0.1)
    m2 = strategy_metrics("mains", t, z, z, z, z, bump, est_dir, true_speed, true_dir)
    assert m2.current_speed_first_10pct_s == pytest.approx(10.0) and m2.current_speed_settling_10pct_s == math.inf
    assert m.current_speed_error_final_mps == pytest.approx(est[-1] - 0.2)
    assert m.current_dir_error_final_deg == pytest.approx(2.0)
    assert m.current_speed_mean_second_half_mps == pytest.approx(np.mean(est[len(t) // 2:]))
    assert m.current_speed_true_mean_second_half_mps == pytest.approx(0.2)
    assert settling_time_s(t, np.full_like(t, 0.5), true_speed, 0.1) == math.inf


def test_nan_current_of_a_strategy_without_one() -> None:
    t = np.arange(10.0)
    z = np.zeros_like(t)
    nan = np.full_like(t, np.nan)
    m = strategy_metrics("ins", t, z, z, z, z, nan, nan, z + 0.2, z)
    assert math.isnan(m.current_speed_error_rms_mps) and math.isnan(m.current_dir_error_final_deg)
    d = m.to_dict()
    assert d["current_speed_error_rms_mps"] is None
    json.dumps(d)  # JSON-ready
    table = metrics_table([m])
    assert "ins" in table and "-" in table


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="est_east_m"):
        strategy_metrics("x", np.arange(3.0), np.zeros(3), np.zeros(2), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="no samples"):
        strategy_metrics("x", np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))

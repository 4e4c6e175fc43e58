"""The AHRS's heading deviation curve from a circle: the samples of a logged or simulated circle through the
computation the vehicle tick runs when CURRENT_ID ends (``app.nav.heading_cal.fit_turn``: compass heading
against the gyro-integrated heading; B, C, D, E with standard errors; A is not observable from a turn).

``curve_from_samples`` fits the curve from AHRS samples in a window; ``earlier_run_curve`` flies an earlier day
at sea of the same vehicle (S3's circle, then S2's surface mission to learn A) for ``hrc-auv evaluate
--heading-cal earlier-run``; ``write_png`` draws the residual before and after the curve.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from app.config import Config, HeadingCalConfig
from app.config import replace as cfg_replace
from app.nav.heading_cal import (
    DeviationCurve,
    TurnAccumulator,
    TurnFit,
    basis,
    fit_turn,
)
from drivers.vocab.messages import ImuSample
from sim.harness import Harness, MissionController
from sim.scenarios import s2_a_to_e, s3_circle

EARLIER_RUN_SEED_OFFSET = 100_000  # the earlier run's noise seed: the vehicle's, plus this (another day at sea)


def curve_from_samples(samples: Iterable[ImuSample], hc: HeadingCalConfig, *, t0_s: float = -math.inf,
                       t1_s: float = math.inf, source: str = "circle (gyro)") -> TurnFit:
    """``fit_turn`` over the samples with ``t0_s <= t_s <= t1_s`` (``HeadingCalError`` says why not)."""
    acc = TurnAccumulator()
    for s in samples:
        if t0_s <= s.t_s <= t1_s:
            acc.add(s)
    t, pm, pg = acc.arrays()
    return fit_turn(t, pm, pg, slow_knot_s=hc.slow_knot_s, hac_lag_bins=hc.hac_lag_bins, min_turns=hc.min_turns,
                    source=source)


def earlier_run_curve(cfg: Config, seed: int, circle_s: float, *,
                      surface_mission: bool = True) -> tuple[DeviationCurve, TurnFit, np.ndarray]:
    """An earlier day at sea of the vehicle of ``cfg`` (its ``sensors.ahrs.deviation_seed``): S3's circle for
    ``circle_s`` (B..E, compass against gyro), then, with ``surface_mission``, S2's mission at the surface
    (900 m legs on four headings: its straight legs are the compass box) flown with the circle's curve applied,
    the vehicle tick learning A from the legs when the mission ends, as onboard. Noise seeds
    ``seed + EARLIER_RUN_SEED_OFFSET`` (and + 1). Returns the curve, the circle's fit and the simulator's true
    coefficients (rad). (A box of 500 m legs is too short for this vehicle: a 90 deg turn rate-limited to
    0.8 deg/s takes 210 m and the line-of-sight guidance overshoots the corner by 50 deg.)"""
    if cfg.sensors.ahrs.deviation_seed < 0:
        raise ValueError("earlier_run_curve: sensors.ahrs.deviation_seed is -1 (a new vehicle every run): "
                         "an earlier run of the same vehicle needs a fixed deviation seed")
    sc = s3_circle(cfg)
    settle = sc.schedule.segments[1][0] if sc.schedule is not None and len(sc.schedule.segments) > 1 else 20.0
    sc = sc.with_overrides(duration_s=settle + circle_s)
    h = Harness(cfg, sc, seed=seed + EARLIER_RUN_SEED_OFFSET)
    res = h.run()
    fit = curve_from_samples(res.imu, cfg.nav.heading_cal, t0_s=settle,
                             source=f"earlier run: S3 circle {circle_s:g} s, seed {seed + EARLIER_RUN_SEED_OFFSET}")
    truth = np.array(h.world.sensors.ahrs.deviation_coeffs_rad, dtype=float)
    curve = fit.curve
    if surface_mission:
        s2_cfg = cfg_replace(cfg, {"nav": {"heading_cal": {"learn_offset": True}}})
        s2 = s2_a_to_e(s2_cfg)
        mc = MissionController(s2_cfg, s2, steer_on="truth", record=False)
        hb = Harness(s2_cfg, s2, seed=seed + EARLIER_RUN_SEED_OFFSET + 1, controller=mc, nav=("mains",),
                     heading_cal=curve)
        hb.run()
        curve = hb.tick.heading_curve
    return curve, fit, truth


def write_png(path: Path, fit: TurnFit, curve: DeviationCurve, truth: np.ndarray | None, title: str) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    psi = (fit.heading_rad + math.pi) % (2 * math.pi) - math.pi
    order = np.argsort(psi)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axes[0]
    ax.plot(np.degrees(psi), np.degrees(fit.residual_before_rad), ".", ms=2, alpha=0.4,
            label="compass - gyro, slow terms removed "
            f"(RMS {math.degrees(float(np.std(fit.residual_before_rad))):.2f} deg)")
    grid = np.linspace(-math.pi, math.pi, 361)
    fitted = basis(grid)[:, 1:] @ np.asarray(curve.coeffs_rad[1:])
    ax.plot(np.degrees(grid), np.degrees(fitted), "r-", lw=2, label="fitted B..E")
    if truth is not None:
        ax.plot(np.degrees(grid), np.degrees(basis(grid)[:, 1:] @ truth[1:]), "k--", lw=1.5, label="simulator's B..E")
    ax.set_xlabel("heading (deg)")
    ax.set_ylabel("deg")
    ax.set_title("deviation against heading")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(np.degrees(psi[order]), np.degrees(fit.residual_after_rad[order]), ".", ms=2, alpha=0.4,
            label=f"after the curve (RMS {math.degrees(float(np.std(fit.residual_after_rad))):.3f} deg)")
    ax.set_xlabel("heading (deg)")
    ax.set_ylabel("deg")
    ax.set_title("residual after correction")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

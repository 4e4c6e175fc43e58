"""S5 flown as a dive is flown: the circle, a straight surface transit, the heading offset A learnt onboard at the
transit's end against the circle's current and corrected from then on, then the dive."""

from __future__ import annotations

import math

import pytest

from app.config import Config
from sim.harness import Harness, MissionController
from sim.scenarios import get_scenario
from tools.analysis.evaluation import SeedJob, _seed_config

pytestmark = pytest.mark.slow(s=40)

CIRCLE_S, TRANSIT_S = 600.0, 300.0


@pytest.fixture(scope="module")
def flown(cfg: Config):
    # GIVEN S5 with the 600 s circle (B..E learnt), a 300 s transit and the dive's first minutes, seed 3, the
    # MA-INS on board, steering on truth (evaluate --circle-s 600 --heading-cal learn --transit-s 300)
    sc = get_scenario("S5", cfg).with_overrides(duration_s=60.0)
    job = SeedJob(cfg=cfg, scenario=sc, seed=3, nav=("mains",), circle_s=CIRCLE_S, heading_cal="learn",
                  transit_s=TRANSIT_S)
    run_cfg, run_sc, _ = _seed_config(job)
    mc = MissionController(run_cfg, run_sc, steer_on="truth", record=False, current_id=True)
    h = Harness(run_cfg, run_sc, seed=job.seed, nav=job.nav, controller=mc)
    learnt, notices = [], []
    step = h.tick.step

    def watch(*args, **kwargs):
        out = step(*args, **kwargs)
        if out.heading_cal is not None:
            learnt.append((out.t_s, out.heading_cal))
        notices.extend(out.notices)
        return out

    h.tick.step = watch
    res = h.run()
    return h, res, learnt, notices, run_cfg


def _transit_end_s(h: Harness, run_cfg: Config) -> float:
    """When the transit ended: the sample its A was learnt at, less the fits' delay."""
    (t_a, *_), = h.tick.offsets_learnt
    return t_a - run_cfg.nav.fit_apply_delay_s


def test_the_transit_is_its_length_of_straight_leg_at_the_surface_then_the_vehicle_dives(flown) -> None:
    h, res, _, _, run_cfg = flown
    end = _transit_end_s(h, run_cfg)
    fixes = [g.t_s for g in res.gps if g.valid]
    # THEN the transit lasts its 300 s of straight leg after the turn out of the circle (about 200 s here) ...
    assert CIRCLE_S + TRANSIT_S + 60.0 < end < CIRCLE_S + run_cfg.mission.transit_max_s
    # ... with GPS throughout (the antenna dry), and the vehicle dives at its end: no fix half a minute later
    assert max(t for t in fixes if t <= end) > end - 2.0
    assert not [t for t in fixes if t > end + 30.0]


def test_a_is_learnt_at_the_transit_s_end_within_its_std_error_and_corrected_from_then_on(flown) -> None:
    h, _, learnt, notices, run_cfg = flown
    true_a = float(h.world.sensors.ahrs.deviation_coeffs_rad[0])
    delay = run_cfg.nav.fit_apply_delay_s
    end = _transit_end_s(h, run_cfg)
    # THEN two curves come out: the circle's B..E, and A once the transit ends, each at its fits' sample
    assert [round(t, 2) for t, _ in learnt] == [CIRCLE_S + delay, round(end + delay, 2)]
    before, after = learnt[0][1], learnt[1][1]
    assert not before.identified[0] and after.identified == (True,) * 5
    assert after.coeffs_rad[1:] == before.coeffs_rad[1:]  # the transit moves A alone
    # and the tick corrects with it from the next sample on
    assert h.tick.heading_curve.coeffs_rad == after.coeffs_rad
    (_, a, se, what), = h.tick.offsets_learnt
    assert what == "the transit leg" and a == after.coeffs_rad[0]
    # A within 3 of its std error of the simulator's: the leg's fit (the circle's current error carried in)
    # combined with A's prior, so the std error is the posterior's; were it honest, 3 of it fails 0.27 % of the
    # seeds; over seeds 1-18 the error was within 2 of it on 16 and its RMS z 1.06 (docs/figures.md; it leaves out
    # the compass's slow error averaged over the leg). Seeded: the simulator's +0.48 deg, learnt -0.01 +- 0.24
    # (z -2.1: this seed's circle saw the current 0.008 m/s weaker than the leg had it)
    assert abs(a - true_a) <= 3.0 * se
    assert math.radians(0.05) < se < math.radians(0.41)  # better than the prior, not better than the data allow
    # and the vehicle says so, with A and its std error
    said = [n.text for n in notices if "heading offset A learnt from the transit leg" in n.text]
    assert len(said) == 1 and f"{math.degrees(a):+.2f} +- {math.degrees(se):.2f} deg" in said[0]

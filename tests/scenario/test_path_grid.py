"""The path-following grid (``tools.analysis.path_grid``, ``hrc-auv path-grid``) at make test's size: the small
size on the test plan's two legs (490 m, one 45 deg corner) in a 0.2 m/s current across the first leg, steering on
truth, flown with the app's guidance and with the paper's plain LOS. Deterministic (one seed, fixed beforehand):
no false-failure rate. ``make path-grid`` flies the full 216-run grid of the path-following goals."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.config import Config
from tools.analysis.path_grid import (
    FULL,
    SMALL,
    arc_points,
    fly_track,
    format_table,
    grid_cases,
    plot_tracks,
    row_from_json,
    row_json,
    time_ok,
)

pytestmark = pytest.mark.slow(s=25)

SHORT = Path(__file__).resolve().parents[1] / "data" / "short.plan"


def test_the_full_grid_is_the_goals_and_the_small_one_flies_both_guidances(cfg: Config, tmp_path: Path) -> None:
    # the goals' grid: 3 plans x 3 currents x 4 directions x 3 seeds, both guidances
    assert len(grid_cases(FULL)) == 3 * 3 * 4 * 3 * 2
    cases = grid_cases(replace(SMALL, plans=(str(SHORT),), duration_s=400.0))
    assert [c.guidance for c in cases] == ["app", "paper"]
    tracks = [fly_track(cfg, c) for c in cases]  # fly_case's figures, with the tracks kept for the figure
    rows = [tr.row for tr in tracks]
    app, paper = rows
    # THEN both complete; the app's guidance holds the line (its corner a fillet) and meets every goal
    assert app.complete and paper.complete
    assert app.mean_xt_ok and app.path_rms_ok and app.plan_max_ok and time_ok(rows)[app.case]
    # AND plain LOS does not: it settles off the line across the current and swings wide of the corner
    # (measured: |mean xt| 0.22 against 34 m, 12.6 against 34.4 m from the plan, 242 against 252 s)
    assert paper.mean_xt_worst_m > 5.0 * max(app.mean_xt_worst_m, 0.2)
    assert paper.plan_max_m > app.plan_max_m
    assert math.isfinite(app.plan_allow_m) and app.plan_allow_m > 10.0  # the fillet's need is counted
    text = format_table(rows)
    assert "short      app" in text and "1/1/1/1" in text
    # AND a row read back from its --jsonl line is the row (NaN kept as NaN through None)
    back = [row_from_json(json.loads(json.dumps(row_json(r)))) for r in rows]
    assert format_table(back) == text and [b.case for b in back] == [r.case for r in rows]

    # AND the figure of both flights: the app's one arc, drawn from its tangent point in to the one out, on its
    # circle; each true track from the launch point to the last item (the mission's part only)
    arcs = tracks[0].fillets
    assert len(arcs) == 1 and tracks[1].fillets == []
    pts = arc_points(arcs[0])
    assert np.allclose(pts[0], arcs[0].in_ne) and np.allclose(pts[-1], arcs[0].out_ne)
    assert np.allclose(np.hypot(pts[:, 0] - arcs[0].center_ne[0], pts[:, 1] - arcs[0].center_ne[1]),
                       arcs[0].radius_m)
    for tr in tracks:
        end = tr.plan_ne[-1]
        assert math.hypot(tr.truth[-1, 1] - end[0], tr.truth[-1, 2] - end[1]) < 20.0  # reached (10 m + the estimate)
        assert math.hypot(tr.truth[0, 1] - tr.plan_ne[0][0], tr.truth[0, 2] - tr.plan_ne[0][1]) < 1e-9
    png = plot_tracks(tracks, tmp_path / "tracks.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000

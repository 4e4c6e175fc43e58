"""The rerun recording (app/viz.py): a short synthetic run saved to an .rrd and read back with rerun's own
reader (entity paths, the sim_time timeline, 10 Hz decimation); the option; the covariance ellipse."""

from __future__ import annotations

import argparse
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from app.viz import (
    DEFAULT_CONNECT_URL,
    SHAPE_EVERY,
    TIMELINE,
    RerunTarget,
    VizError,
    cov_ellipse,
    open_recording,
    parse_rerun,
    position_cov_ne,
    save_run,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, MissionItem, NavEstimate, NavState

N = 200  # AHRS samples (2 s at 100 Hz): 20 frames at 10 Hz
STRATEGIES = ("mains", "baseline")


def _est(t: float, name: str, k: int) -> NavEstimate:
    P = np.eye(9) * 0.01
    ix, iy = (NavState.X, NavState.Y) if name == "mains" else (0, 1)
    P[ix, ix], P[iy, iy] = 4.0, 1.0
    return NavEstimate(t_s=t, strategy=name, north_m=0.5 * k * 0.01, east_m=0.1 * k * 0.01, heading_rad=0.2,
                       u_mps=1.0, v_mps=0.0, r_radps=0.0, current_speed_mps=0.2, current_dir_rad=1.0,
                       std_north_m=2.0, std_east_m=1.0, covariance=P)


def _chunk_rows(path: Path) -> tuple[Counter[str], Counter[str], str]:
    """Rows per entity on the sim_time timeline, static rows per entity, the schema (rerun's own reader)."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).store()
    timed: Counter[str] = Counter()
    static: Counter[str] = Counter()
    for line in store.summary().splitlines():
        entity, *fields = line.split()
        kv = dict(f.split("=", 1) for f in fields if "=" in f and not f.startswith(("cols", "timelines")))
        if kv["static"] == "True":
            static[entity] += int(kv["rows"])
        else:
            assert f"'{TIMELINE}'" in line, line
            timed[entity] += int(kv["rows"])
    return timed, static, str(store.schema())


def test_recording_reads_back_with_its_paths_timeline_and_10hz(tmp_path: Path) -> None:
    origin = Origin(59.0, 10.0)
    t = np.arange(N) * 0.01
    nav = {s: [None] * 5 + [_est(float(t[k]), s, k) for k in range(5, N)] for s in STRATEGIES}
    cmds = [ActuatorCommand(t_s=float(tk), thruster_rpm=800.0, rudder_rad=0.05, stern_plane_rad=-0.02)
            for tk in t]
    truth = np.column_stack([t, 0.5 * t, 0.1 * t, np.full(N, 0.25)])
    lat, lon = origin.to_geodetic(0.3, 0.05)
    gps = [GpsFix(t_s=0.5, lat_deg=lat, lon_deg=lon), GpsFix(t_s=1.5, lat_deg=lat, lon_deg=lon)]
    wps = [MissionItem(seq=0, command=16, lat_deg=59.001, lon_deg=10.0, north_m=111.0, east_m=0.0),
           MissionItem(seq=1, command=16, lat_deg=59.001, lon_deg=10.001, north_m=111.0, east_m=57.0)]
    out = tmp_path / "run.rrd"
    logger = save_run(RerunTarget("save", str(out)), STRATEGIES, name="test", origin=origin, waypoints=wps,
                      t_s=t, nav=nav, heading_rad=np.full(N, 0.2), commands=cmds, depth_m=np.full(N, 1.5),
                      heading_ref_rad=np.full(N, 0.25), active_seq=np.full(N, 1), truth=truth, gps=gps,
                      events=[(0.0, "mission: t=0.00 s IDLE -> ARMED: armed", "INFO"),
                              (1.0, "AHRS stale", "WARN")])
    assert logger.frames == N // 10
    rows, static, schema = _chunk_rows(out)
    frames = N // 10
    for path in ("/series/heading/measured", "/series/heading/reference", "/series/rudder_deg",
                 "/series/stern_plane_deg", "/series/rpm", "/series/depth_m", "/series/current_speed/truth",
                 "/map/truth"):
        assert rows[path] == frames, path
    # the first 5 samples have no estimate: the frame at sample 0 lacks them; the ellipses and the arrows
    # (latest only on the map) are on every SHAPE_EVERY-th frame
    shapes = len([f for f in range(1, frames) if f % SHAPE_EVERY == 0])
    for s in STRATEGIES:
        for path in (f"/map/{s}/track", f"/series/pos_error/{s}", f"/series/pos_std/{s}",
                     f"/series/current_speed/{s}"):
            assert rows[path] == frames - 1, path
        assert rows[f"/map/{s}/cov"] == shapes
    assert rows["/map/current"] == shapes
    assert rows["/map/gps"] == 2
    assert rows["/events"] == 2
    assert static["/map/waypoints"] == 1 and "/map/waypoints" not in rows
    assert rows["/map/active_leg"] == 1  # logged when the leg changes
    assert f"timeline:{TIMELINE}" in schema
    from rerun.chunk import RrdReader

    reader = RrdReader(out)
    (bp,) = reader.blueprints()  # the layout goes with the recording
    layout = reader.store(store=bp).summary()
    assert layout.count("/ViewContents rows=") == 9  # the map, seven series views, the events
    for s in STRATEGIES:  # the tracks keep their history on the map; the ellipses do not
        assert f"overrides/map/{s}/track/visualizers" in layout
        assert f"overrides/map/{s}/cov" not in layout


def test_parse_rerun() -> None:
    assert parse_rerun("off") == RerunTarget("off")
    assert parse_rerun("spawn") == RerunTarget("spawn")
    assert parse_rerun("serve") == RerunTarget("serve")
    assert parse_rerun("connect") == RerunTarget("connect", DEFAULT_CONNECT_URL)
    assert parse_rerun("connect=rerun+http://10.0.0.2:9876/proxy").arg == "rerun+http://10.0.0.2:9876/proxy"
    assert parse_rerun("save=out/a.rrd") == RerunTarget("save", "out/a.rrd")
    for bad in ("save", "nope", "spawn=1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_rerun(bad)


def test_connect_refused_is_a_viz_error() -> None:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with pytest.raises(VizError, match="no rerun viewer"):
        open_recording(RerunTarget("connect", f"rerun+http://127.0.0.1:{port}/proxy"), STRATEGIES)


def test_cov_from_either_state_order_and_the_ellipse() -> None:
    for name in STRATEGIES:
        c = position_cov_ne(_est(0.0, name, 0))
        assert c is not None
        assert np.allclose(c, np.diag([4.0, 1.0]))
    e = _est(0.0, "mains", 0)
    ring = cov_ellipse(10.0, 20.0, np.diag([4.0, 1.0]), sigma=2.0)
    # map coordinates (east, -north): 2 sigma is 4 m north-south, 2 m east-west
    assert np.isclose(ring[:, 0].max(), 22.0) and np.isclose(ring[:, 0].min(), 18.0)
    assert np.isclose(-ring[:, 1].max(), 6.0) and np.isclose(-ring[:, 1].min(), 14.0)
    # a rotated covariance: the ring is where x^T C^-1 x = sigma^2, as numpy's eigen-decomposition says
    c = np.array([[5.0, 2.0], [2.0, 2.0]])
    ring = cov_ellipse(0.0, 0.0, c, sigma=2.0)
    ne = np.column_stack([-ring[:, 1], ring[:, 0]])
    assert np.allclose(np.einsum("ij,jk,ik->i", ne, np.linalg.inv(c), ne), 4.0)
    no_cov = NavEstimate(t_s=0.0, strategy="ins", north_m=0.0, east_m=0.0, heading_rad=0.0, u_mps=0.0, v_mps=0.0,
                         r_radps=0.0, current_speed_mps=math.nan, current_dir_rad=math.nan,
                         std_north_m=math.nan, std_east_m=math.nan)
    assert position_cov_ne(no_cov) is None
    assert e.covariance is not None

"""The live view in rerun: the project's types logged to a ``rerun.RecordingStream`` (no asyncio here).

One recording per run, on the timeline ``sim_time`` (a duration: the samples' ``t_s``, the navigation time of
the app, the replay's logged time, the simulator's time). What is logged (entity paths):

- ``map/...``: the 2D map, east right, north up. rerun's 2D views point y down, so a point is logged at
  ``(east_m, -north_m)``: read a hovered y as minus north. ``map/truth`` (when known), ``map/<strategy>/track``,
  ``map/gps`` (each fix), ``map/<strategy>/cov`` (the 2-sigma ellipse of the horizontal position covariance),
  ``map/current`` (one arrow per strategy: the estimated current's drift over ``CURRENT_ARROW_S``),
  ``map/waypoints`` and ``map/active_leg``. The tracks are short segments, one per logged sample, shown with
  all their history (the blueprint's time range), so a frame costs the same at the start of a run as after
  an hour; the ellipse and the arrows show the latest only.
- ``series/...``: ``heading/measured`` and ``heading/reference`` (deg), ``rudder_deg``, ``stern_plane_deg``,
  ``rpm``, ``depth_m``, ``current_speed/<strategy>`` and ``current_speed/truth`` (m/s),
  ``pos_error/<strategy>`` (m, against the truth when known), ``pos_std/<strategy>`` (m, the horizontal
  standard deviation sqrt(std_n^2 + std_e^2)).
- ``events``: a TextLog of mission transitions, notices (failsafes among them) and link events.

The map and the series are decimated to ``DECIMATE`` (every 10th AHRS sample: 10 Hz; the ellipses and the
arrows, shown latest only, 1 Hz); events and GPS fixes are always logged. The frames are buffered and sent
as columns once a second (``FLUSH_FRAMES``): a per-row ``log`` costs ten times more CPU. ``rerun`` is
imported only by ``open_recording``, ``blueprint`` and ``VizLogger``: the app and ``hrc-auv --help`` never
load it unless ``--rerun`` asks for it.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import socket
import urllib.parse
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.vocab.messages import ActuatorCommand, GpsFix, MissionItem, NavEstimate, NavState

if TYPE_CHECKING:
    from drivers.vocab.geo import Origin

log = logging.getLogger(__name__)

TIMELINE = "sim_time"
DECIMATE = 10  # every 10th AHRS sample (10 Hz at the MTi's 100 Hz) on the map and the series
APPLICATION_ID = "hrc_auv"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
CONNECT_PROBE_TIMEOUT_S = 1.0  # rerun's connect_grpc waits 5 s and then fails silently: probe first
CURRENT_ARROW_S = 100.0  # the arrow of the current is its drift over this time (0.2 m/s: 20 m)
COV_SIGMA = 2.0  # the ellipse is drawn at 2 sigma (about 86 % of the horizontal position in 2D)
COV_POINTS = 48
FLUSH_FRAMES = 10  # live: the buffered frames are sent once a second of samples (10 frames)
FLUSH_FRAMES_AFTER = 1000  # a finished run (replay, simulate): bigger batches, fewer calls
SHAPE_EVERY = 10  # the ellipses and the current's arrows (shown latest only) on every 10th frame: 1 Hz
MODES = ("spawn", "connect", "serve", "save", "off")
RERUN_HELP = ("live view in rerun: spawn (a viewer), connect[=URL] (a running viewer; default "
              f"{DEFAULT_CONNECT_URL}), serve (a gRPC server a viewer connects to), save=FILE (.rrd), off")

# fixed colours per name (RGB), so a strategy looks the same in every view and every run
_COLOURS: dict[str, tuple[int, int, int]] = {
    "truth": (230, 230, 230), "gps": (150, 150, 150), "mains": (60, 140, 255), "baseline": (255, 150, 40),
    "ins": (80, 200, 100), "vdnm-open-loop": (200, 90, 220), "measured": (60, 140, 255),
    "reference": (255, 80, 80),
}
_SPARE = [(0, 200, 200), (220, 220, 60), (255, 100, 160), (140, 110, 80)]


class VizError(Exception):
    """A rerun sink that cannot be opened (the option, the viewer, the URL): said once, the run goes on."""


def colour(name: str) -> tuple[int, int, int]:
    if name in _COLOURS:
        return _COLOURS[name]
    return _SPARE[sum(name.encode()) % len(_SPARE)]


# --------------------------------------------------------------------------------------------------
# The option
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RerunTarget:
    """Where the recording goes: ``mode`` one of ``MODES``; ``arg`` the URL (connect) or the file (save)."""

    mode: str
    arg: str | None = None

    @property
    def on(self) -> bool:
        return self.mode != "off"

    def __str__(self) -> str:
        return self.mode if self.arg is None else f"{self.mode}={self.arg}"


def parse_rerun(text: str) -> RerunTarget:
    """``spawn``, ``connect``, ``connect=URL``, ``serve``, ``save=FILE`` or ``off`` (an argparse ``type``)."""
    mode, sep, arg = text.strip().partition("=")
    mode = mode.lower()
    if mode not in MODES:
        raise argparse.ArgumentTypeError(f"{text!r}: expected one of spawn, connect[=URL], serve, save=FILE, off")
    if mode == "save":
        if not arg:
            raise argparse.ArgumentTypeError(f"{text!r}: save needs a file, e.g. save=out/run.rrd")
        return RerunTarget("save", arg)
    if mode == "connect":
        return RerunTarget("connect", arg or DEFAULT_CONNECT_URL)
    if sep:
        raise argparse.ArgumentTypeError(f"{text!r}: {mode} takes no value")
    return RerunTarget(mode)


OFF = RerunTarget("off")


def add_rerun_argument(p: argparse.ArgumentParser, *, default: RerunTarget | None = OFF, extra: str = "") -> None:
    p.add_argument("--rerun", type=parse_rerun, default=default, metavar="SINK",
                   help=RERUN_HELP + (f"; {extra}" if extra else " (default off)"))


# --------------------------------------------------------------------------------------------------
# The recording and its layout
# --------------------------------------------------------------------------------------------------


def _paths(strategies: Sequence[str]) -> dict[str, str]:
    return {s: f"map/{s}" for s in strategies}


def blueprint(strategies: Sequence[str]) -> Any:
    """The same layout every time: the map and the events on the left, the time series on the right."""
    import rerun.blueprint as rrb  # rerun is the viz extra: loaded when a sink is asked for

    # the tracks keep their whole history up to the time cursor; the ellipse and the arrows are the latest
    history = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                   end=rrb.TimeRangeBoundary.cursor_relative())
    # entity paths in a blueprint are absolute (rerun does not resolve them against the view's origin)
    trails = ["/map/truth", "/map/gps", *(f"/map/{s}/track" for s in strategies)]
    series = [
        rrb.TimeSeriesView(origin="series/heading", name="heading, deg"),
        rrb.TimeSeriesView(origin="/", contents=["/series/rudder_deg", "/series/stern_plane_deg"],
                           name="fins, deg"),
        rrb.TimeSeriesView(origin="/", contents=["/series/rpm"], name="thruster, rpm"),
        rrb.TimeSeriesView(origin="/", contents=["/series/depth_m"], name="depth, m"),
        rrb.TimeSeriesView(origin="series/current_speed", name="current speed, m/s"),
        rrb.TimeSeriesView(origin="series/pos_error", name="position error against truth, m"),
        rrb.TimeSeriesView(origin="series/pos_std", name="position std (horizontal), m"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="map", name="map (east right, north up)",
                                  overrides={p: history for p in trails}),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(*series),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _probe(url: str, what: str = "no rerun viewer at") -> None:
    """Raise VizError when nothing listens at the viewer's URL (rerun would retry silently, then drop all)."""
    u = urllib.parse.urlsplit(url)
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        with socket.create_connection((host, port), timeout=CONNECT_PROBE_TIMEOUT_S):
            pass
    except OSError as e:
        raise VizError(f"{what} {url} ({e}); start one with `rerun`, or use --rerun save=FILE") from None


def open_recording(target: RerunTarget, strategies: Sequence[str], *, name: str = "run",
                   recording_id: str | None = None) -> Any:
    """A ``rerun.RecordingStream`` writing to ``target``, with the blueprint sent. VizError when it cannot be
    opened. Blocking (a spawn starts a process, a connect probes the URL): the app calls it in a thread."""
    if not target.on:
        raise VizError("--rerun off")
    try:
        import rerun as rr  # the viz extra: loaded when a sink is asked for
    except ImportError as e:  # a declared dependency, but an install may lack it
        raise VizError(f"rerun-sdk is not installed ({e})") from None
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    bp = blueprint(strategies)
    try:
        if target.mode == "save":
            path = Path(str(target.arg))
            path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(path, default_blueprint=bp)
        elif target.mode == "connect":
            _probe(str(target.arg))
            rec.connect_grpc(target.arg, default_blueprint=bp)
        elif target.mode == "serve":
            url = rec.serve_grpc(default_blueprint=bp)
            rec.serve_url = url  # for a tool that must say where (its logging may be quiet)
            log.info("rerun: serving the recording at %s (open it with: rerun --connect %s)", url, url)
        elif target.mode == "spawn":
            rec.spawn(default_blueprint=bp)
            # a viewer that could not start (no display) is otherwise only a silent retry in rerun's client
            _probe(DEFAULT_CONNECT_URL, what="the spawned rerun viewer is not listening at")
        rec.send_recording_name(name)
    except VizError:
        raise
    except Exception as e:  # the viewer binary missing, a file that cannot be written, a port taken
        raise VizError(f"rerun {target}: {type(e).__name__}: {e}") from None
    return rec


def close_recording(rec: Any, timeout_s: float = 2.0) -> None:
    """Flush (bounded: a viewer gone must not hold up the end of a run) and disconnect."""
    with contextlib.suppress(Exception):
        rec.flush(timeout_sec=timeout_s)
    with contextlib.suppress(Exception):
        rec.disconnect()


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------


def _xy(north_m: float, east_m: float) -> list[float]:
    """Map coordinates: east right, north up on rerun's y-down 2D view."""
    return [east_m, -north_m]


def _heading_deg(rad: float) -> float:
    return math.degrees(rad) % 360.0


_COV_PAIRS = ((int(NavState.X), int(NavState.Y)), (0, 1))  # MA-INS / VDNM states; the baseline's (DN, DE)


def position_cov_ne(est: NavEstimate) -> np.ndarray | None:
    """The 2x2 north/east position covariance, m^2: from ``est.covariance`` where its diagonal matches the
    estimate's std (the strategies order their states differently), else diagonal from ``std_*_m``."""
    P = est.covariance
    sn, se = est.std_north_m, est.std_east_m
    if P is not None and P.ndim == 2 and P.shape[0] == P.shape[1]:
        for i, j in _COV_PAIRS:
            if (max(i, j) < P.shape[0]
                    and math.isclose(math.sqrt(max(P[i, i], 0.0)), sn, rel_tol=1e-6, abs_tol=1e-9)
                    and math.isclose(math.sqrt(max(P[j, j], 0.0)), se, rel_tol=1e-6, abs_tol=1e-9)):
                c = P[np.ix_((i, j), (i, j))]
                return np.asarray(0.5 * (c + c.T), dtype=float)
    if math.isfinite(sn) and math.isfinite(se):
        return np.diag([sn * sn, se * se])
    return None


_CIRCLE = np.vstack([np.cos(np.linspace(0.0, 2.0 * math.pi, COV_POINTS + 1)),
                     np.sin(np.linspace(0.0, 2.0 * math.pi, COV_POINTS + 1))])


def cov_ellipse(north_m: float, east_m: float, cov_ne: np.ndarray, sigma: float = COV_SIGMA) -> np.ndarray:
    """The ``sigma`` ellipse of ``cov_ne`` around the point, as a closed strip of map coordinates (the 2x2
    eigen-decomposition in closed form: np.linalg.eigh costs ten times more, at 10 Hz per strategy)."""
    a, b, c = float(cov_ne[0, 0]), float(cov_ne[0, 1]), float(cov_ne[1, 1])
    mid, half = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    r1, r2 = sigma * math.sqrt(max(mid + half, 0.0)), sigma * math.sqrt(max(mid - half, 0.0))
    th = 0.5 * math.atan2(2.0 * b, a - c)  # the major axis, from north towards east
    ct, st = math.cos(th), math.sin(th)
    u, v = r1 * _CIRCLE[0], r2 * _CIRCLE[1]
    north, east = north_m + ct * u - st * v, east_m + st * u + ct * v
    return np.column_stack([east, -north])


# --------------------------------------------------------------------------------------------------
# The logger
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TruthPoint:
    """What the map and the series need of the truth at one sample (the simulator's, the SITL's)."""

    north_m: float
    east_m: float
    current_speed_mps: float = math.nan


class _Column:
    """One entity's rows since the last flush, sent as one ``send_columns`` (a per-row ``log`` costs about
    0.14 ms of Python each, a ``send_columns`` about 0.5 ms whatever its length: batching is what keeps the
    view within the companion's CPU budget)."""

    __slots__ = ("colours", "kind", "labels", "lengths", "t_s", "values")

    def __init__(self, kind: str) -> None:
        self.kind = kind  # "scalar", "segment" (one strip per row), "points", "arrows" (several per row)
        self.t_s: list[float] = []
        self.values: list[Any] = []
        self.lengths: list[int] = []
        self.labels: list[str] = []
        self.colours: list[tuple[int, int, int]] = []


class VizLogger:
    """Logs one run's samples to ``rec`` (module docstring). Call ``due()`` once per AHRS sample: when it
    says True, ``frame(...)`` buffers the map and the series (10 Hz), sent every ``flush_frames`` frames;
    ``gps`` is buffered the same way; ``event``, ``waypoints`` and the active leg are logged at once.
    ``flush()`` at the end (``close`` does)."""

    def __init__(self, rec: Any, strategies: Sequence[str], *, origin: Origin | None = None,
                 decimate: int = DECIMATE, flush_frames: int = FLUSH_FRAMES) -> None:
        import rerun as rr  # the viz extra (as in open_recording)

        self.rr = rr
        self.rec = rec
        self.strategies = tuple(strategies)
        self.origin = origin
        self.decimate = max(1, int(decimate))
        self.flush_frames = max(1, int(flush_frames))
        self.samples = 0  # AHRS samples counted by due()
        self.frames = 0  # frames logged
        self.events = 0
        self._cols: dict[str, _Column] = {}
        self._styled: set[str] = set()
        self._pending = 0  # frames buffered since the last flush
        self._prev: dict[str, list[float]] = {}  # the last point of each track, where the next segment starts
        self._waypoints: dict[int, tuple[float, float]] = {}
        self._waypoint_order: list[int] = []
        self._leg: tuple[int, ...] | None = None

    # -- time ---------------------------------------------------------------------------------------
    def due(self) -> bool:
        """Count one AHRS sample; True on every ``decimate``-th (the first included)."""
        k = self.samples
        self.samples += 1
        return k % self.decimate == 0

    def _at(self, t_s: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t_s))

    # -- buffering ----------------------------------------------------------------------------------
    def _col(self, path: str, kind: str, name: str) -> _Column:
        c = self._cols.get(path)
        if c is None:
            c = self._cols[path] = _Column(kind)
            if path not in self._styled:
                self._style(path, kind, name)
        return c

    def _style(self, path: str, kind: str, name: str) -> None:
        """Colour, width and legend name once per entity (static): the same in every view and every run."""
        rr, rgb = self.rr, colour(name)
        self._styled.add(path)
        if kind == "scalar":
            self.rec.log(path, rr.SeriesLines(colors=[rgb], names=[name]), static=True)
        elif kind == "segment":
            width = 1.0 if path.endswith("/cov") else 1.5
            self.rec.log(path, rr.LineStrips2D.from_fields(colors=[rgb], radii=[rr.Radius.ui_points(width)]),
                         static=True)
        elif kind == "points":
            self.rec.log(path, rr.Points2D.from_fields(colors=[rgb], radii=[rr.Radius.ui_points(2.5)]), static=True)

    def _scalar(self, path: str, name: str, t_s: float, value: float) -> None:
        c = self._col(path, "scalar", name)
        c.t_s.append(t_s)
        c.values.append(value)

    def _strip(self, path: str, name: str, t_s: float, strip: Any) -> None:
        c = self._col(path, "segment", name)
        c.t_s.append(t_s)
        c.values.append(strip)

    def flush(self) -> None:
        """Send what is buffered, one ``send_columns`` per entity."""
        rr, rec = self.rr, self.rec
        cols, self._cols = self._cols, {}
        self._pending = 0
        for path, c in cols.items():
            if not c.t_s:
                continue
            index = [rr.TimeColumn(TIMELINE, duration=np.asarray(c.t_s))]
            n = len(c.t_s)
            if c.kind == "scalar":
                data: Any = rr.Scalars.columns(scalars=np.asarray(c.values, dtype=float))
            elif c.kind == "segment":  # strips of one length: one array, cheaper to convert than a list
                data = rr.LineStrips2D.columns(strips=np.asarray(c.values, dtype=np.float32)
                                               ).partition(np.ones(n, dtype=np.int64))
            elif c.kind == "points":
                data = rr.Points2D.columns(positions=np.asarray(c.values, dtype=float).reshape(-1, 2))
            else:  # arrows: several per row
                o, v = zip(*c.values, strict=True)
                data = rr.Arrows2D.columns(origins=np.asarray(o, dtype=float), vectors=np.asarray(v, dtype=float),
                                           colors=np.asarray(c.colours, dtype=np.uint8), labels=c.labels
                                           ).partition(np.asarray(c.lengths, dtype=np.int64))
            rec.send_columns(path, indexes=index, columns=data)

    # -- the 10 Hz frame -----------------------------------------------------------------------------
    def frame(self, t_s: float, *, nav: Mapping[str, NavEstimate | None], heading_rad: float = math.nan,
              command: ActuatorCommand | None = None, heading_ref_rad: float = math.nan,
              depth_m: float = math.nan, truth: TruthPoint | None = None, active_seq: int = -1) -> None:
        t_s = float(t_s)
        self.frames += 1
        if math.isfinite(heading_rad):
            self._scalar("series/heading/measured", "measured", t_s, _heading_deg(heading_rad))
        if math.isfinite(heading_ref_rad):
            self._scalar("series/heading/reference", "reference", t_s, _heading_deg(heading_ref_rad))
        if command is not None:
            self._scalar("series/rudder_deg", "rudder", t_s, math.degrees(command.rudder_rad))
            self._scalar("series/stern_plane_deg", "stern plane", t_s, math.degrees(command.stern_plane_rad))
            self._scalar("series/rpm", "rpm", t_s, command.thruster_rpm if command.thruster_on else 0.0)
        if math.isfinite(depth_m):
            self._scalar("series/depth_m", "depth", t_s, depth_m)
        if truth is not None and math.isfinite(truth.north_m):
            self._segment("map/truth", "truth", t_s, truth.north_m, truth.east_m)
            if math.isfinite(truth.current_speed_mps):
                self._scalar("series/current_speed/truth", "truth", t_s, truth.current_speed_mps)
        origins: list[list[float]] = []
        vectors: list[list[float]] = []
        arrows = None
        shapes = (self.frames - 1) % SHAPE_EVERY == 0
        for s in self.strategies:
            e = nav.get(s)
            if e is None or not (math.isfinite(e.north_m) and math.isfinite(e.east_m)):
                continue
            self._segment(f"map/{s}/track", s, t_s, e.north_m, e.east_m)
            cov = position_cov_ne(e)
            if cov is not None and np.all(np.isfinite(cov)):
                if shapes:
                    self._strip(f"map/{s}/cov", s, t_s, cov_ellipse(e.north_m, e.east_m, cov))
                self._scalar(f"series/pos_std/{s}", s, t_s, math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
            if math.isfinite(e.current_speed_mps) and math.isfinite(e.current_dir_rad):
                self._scalar(f"series/current_speed/{s}", s, t_s, e.current_speed_mps)
            if shapes and math.isfinite(e.current_speed_mps) and math.isfinite(e.current_dir_rad):
                d = e.current_speed_mps * CURRENT_ARROW_S
                origins.append(_xy(e.north_m, e.east_m))
                vectors.append(_xy(d * math.cos(e.current_dir_rad), d * math.sin(e.current_dir_rad)))
                arrows = arrows or self._col("map/current", "arrows", "current")
                arrows.colours.append(colour(s))
                arrows.labels.append(f"{s} {e.current_speed_mps:.3f} m/s")
            if truth is not None and math.isfinite(truth.north_m):
                err = math.hypot(e.north_m - truth.north_m, e.east_m - truth.east_m)
                self._scalar(f"series/pos_error/{s}", s, t_s, err)
        if arrows is not None:
            arrows.t_s.append(t_s)
            arrows.values.extend(zip(origins, vectors, strict=True))
            arrows.lengths.append(len(origins))
        if active_seq >= 0:
            self._active_leg(t_s, active_seq)
        self._pending += 1
        if self._pending >= self.flush_frames:
            self.flush()

    def _segment(self, path: str, name: str, t_s: float, north_m: float, east_m: float) -> None:
        """One segment of a track, from the previous logged point to this one (the view keeps the history)."""
        p = _xy(north_m, east_m)
        prev = self._prev.get(path, p)
        self._prev[path] = p
        self._strip(path, name, t_s, [prev, p])

    # -- always --------------------------------------------------------------------------------------
    def gps(self, fix: GpsFix) -> None:
        """A valid fix as a point on the map (needs the origin of the NED plane); sent with the frames."""
        if self.origin is None or not fix.valid:
            return
        n, e = self.origin.to_ned(fix.lat_deg, fix.lon_deg)
        c = self._col("map/gps", "points", "gps")
        c.t_s.append(float(fix.t_s))
        c.values.append(_xy(n, e))

    def event(self, t_s: float, text: str, level: str = "INFO") -> None:
        self._at(t_s)
        self.events += 1
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def waypoints(self, items: Iterable[MissionItem]) -> None:
        """The mission's positional items (``north_m``/``east_m`` projected, ``app.mission.project``), static."""
        pts: dict[int, tuple[float, float]] = {}
        for it in items:
            if math.isfinite(it.north_m) and math.isfinite(it.east_m) and not (it.lat_deg == 0.0 and it.lon_deg == 0.0):
                pts[it.seq] = (it.north_m, it.east_m)
        self.waypoint_points(pts)

    def waypoint_points(self, points: Mapping[int, tuple[float, float]]) -> None:
        """Waypoints as ``{seq: (north_m, east_m)}``, static (they hold for the whole recording)."""
        rr = self.rr
        self._waypoints = dict(points)
        self._waypoint_order = sorted(points)
        self._leg = None
        xy = [_xy(*points[k]) for k in self._waypoint_order]
        self.rec.log("map/waypoints", rr.Points2D(xy, labels=[str(k) for k in self._waypoint_order],
                                                  colors=[(255, 220, 0)], radii=[rr.Radius.ui_points(5.0)],
                                                  show_labels=True), static=True)
        if len(xy) > 1:
            self.rec.log("map/waypoints/plan", rr.LineStrips2D([xy], colors=[(255, 220, 0, 90)]), static=True)

    def _active_leg(self, t_s: float, seq: int) -> None:
        """The line from the previous waypoint to the one being flown (logged when it changes)."""
        if seq not in self._waypoints:
            return
        i = self._waypoint_order.index(seq)
        leg = tuple(self._waypoint_order[max(0, i - 1):i + 1])
        if leg == self._leg:
            return
        self._leg = leg
        pts = [_xy(*self._waypoints[k]) for k in leg]
        if len(pts) == 1:  # the first leg starts where the vehicle was: from its current track point
            pts = [self._prev.get(f"map/{self.strategies[0]}/track", pts[0]), pts[0]] if self.strategies else pts
        self._at(t_s)
        self.rec.log("map/active_leg", self.rr.LineStrips2D([pts], colors=[(255, 60, 60)],
                                                            radii=[self.rr.Radius.ui_points(2.5)]))


def severity_level(severity: int) -> str:
    """A MAVLink severity (0 emergency .. 7 debug) as a TextLog level."""
    if severity <= 2:
        return "CRITICAL"
    if severity == 3:
        return "ERROR"
    if severity == 4:
        return "WARN"
    if severity == 7:
        return "DEBUG"
    return "INFO"


# --------------------------------------------------------------------------------------------------
# A whole run after the fact (hrc-auv replay, hrc-auv simulate)
# --------------------------------------------------------------------------------------------------

_SAME_SAMPLE_S = 0.004  # two stamps within this are the same AHRS sample (0.01 s apart)


def log_run(logger: VizLogger, t_s: Sequence[float] | np.ndarray, *,
            nav: Mapping[str, Sequence[NavEstimate | None]],
            heading_rad: Sequence[float] | np.ndarray | None = None,
            commands: Sequence[ActuatorCommand | None] | None = None,
            depth_m: Sequence[float] | np.ndarray | None = None,
            heading_ref_rad: Sequence[float] | np.ndarray | None = None,
            active_seq: Sequence[int] | np.ndarray | None = None,
            truth: np.ndarray | None = None,
            gps: Iterable[GpsFix] = (),
            events: Iterable[tuple[float, str, str]] = ()) -> None:
    """Every AHRS sample of a finished run through ``logger`` (decimated as live). The per-sample sequences
    are aligned with ``t_s``; ``nav`` per strategy is matched on time (a strategy may start late or skip);
    ``truth`` is rows of (t_s, north_m, east_m, current_speed_mps) on any grid, matched on time; ``events``
    are (t_s, text, level)."""
    t = np.asarray(t_s, dtype=float)
    ests = {s: [e for e in nav.get(s, ()) if e is not None] for s in logger.strategies}
    ptr = dict.fromkeys(ests, 0)
    tt = truth[:, 0] if truth is not None and len(truth) else None
    for k in range(len(t)):
        if not logger.due():
            continue
        tk = float(t[k])
        now: dict[str, NavEstimate | None] = {}
        for s, lst in ests.items():
            p = ptr[s]
            while p < len(lst) and lst[p].t_s < tk - _SAME_SAMPLE_S:
                p += 1
            ptr[s] = p
            now[s] = lst[p] if p < len(lst) and abs(lst[p].t_s - tk) <= _SAME_SAMPLE_S else None
        tp = None
        if tt is not None and truth is not None:
            i = int(np.searchsorted(tt, tk - _SAME_SAMPLE_S))
            if i < len(tt) and abs(tt[i] - tk) <= _SAME_SAMPLE_S:
                tp = TruthPoint(float(truth[i, 1]), float(truth[i, 2]), float(truth[i, 3]))
        logger.frame(tk, nav=now,
                     heading_rad=float(heading_rad[k]) if heading_rad is not None else math.nan,
                     command=commands[k] if commands is not None else None,
                     depth_m=float(depth_m[k]) if depth_m is not None else math.nan,
                     heading_ref_rad=float(heading_ref_rad[k]) if heading_ref_rad is not None else math.nan,
                     active_seq=int(active_seq[k]) if active_seq is not None else -1,
                     truth=tp)
    for fix in gps:
        logger.gps(fix)
    for te, text, level in events:
        logger.event(te, text, level)
    logger.flush()


def save_run(target: RerunTarget, strategies: Sequence[str], *, name: str, origin: Origin | None = None,
             waypoints: Iterable[MissionItem] = (), **kwargs: Any) -> VizLogger:
    """``log_run`` into a new recording at ``target``, flushed and closed (VizError if it cannot be opened)."""
    rec = open_recording(target, strategies, name=name)
    logger = VizLogger(rec, strategies, origin=origin, flush_frames=FLUSH_FRAMES_AFTER)
    try:
        wps = list(waypoints)
        if wps:
            logger.waypoints(wps)
        log_run(logger, **kwargs)
    finally:
        if target.mode == "serve":  # the server lives with the stream: the caller holds it (hold_if_serving)
            with contextlib.suppress(Exception):
                rec.flush(timeout_sec=30.0)
        else:
            close_recording(rec, timeout_s=30.0)  # after the fact: the file or the viewer gets it all
    return logger

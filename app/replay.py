"""Replay: a run's tlog fed through the same vehicle tick the app runs, on the logged timeline.

What a replay needs sits in the log and beside it:

- the tick's inputs, in the groups the tick took them (``drivers.tlog.read_tlog(steps=True)``): each AHRS
  sample with the GPS fixes and depth readings handed over with it, and the command it gave. The command
  is logged to the bit, so the replay does not fly the pilot: it gives the logged command (a changed
  guidance gain cannot change a logged track; a changed filter can change the estimate);
- the mission transitions (STATUSTEXT ``mission: t=... A -> B: ...``): the circle manoeuvre's window, so
  the current is identified from the same fixes and the strategies restart at the same sample as onboard
  (``VehicleTick.replay_transition``);
- the run's config (``config.json`` beside the tlog, as ``hrc-auv run`` and ``hrc-auv simulate`` write it;
  else the vehicle file), an EM calibration (``calibration.toml`` beside it when the run had one, or given),
  and the navigation start when the run was given one (``nav_start.json``: ``hrc-auv simulate``'s scenario
  start; the app starts at its first fix, which the replay finds in the log again);
- the truth, when the log holds SIM_STATE or sits in a SITL run folder (``truth.csv`` beside ``app/``).

With the run's own config the replay reproduces the logged estimates; ``compare`` says by how much they
differ and from which sample on. A log cut short or corrupted replays up to the damage (``ReplayInput.
damage`` says where). Parameter changes a ground station made during the run (the recorder's ``event
SetParams(...) -> ACCEPTED`` lines) are applied again between the same two samples (``logged_param_changes``).

No printing, no progress bars: ``tools/cli/replay.py`` is the command.
"""

from __future__ import annotations

import ast
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, config_from_dict, load_config
from app.mission import MissionState
from app.nav.base import EST_SMALL, Est, StrategyInit
from app.params import config_with_params
from app.runlog import fixes_ne, metrics_against_fixes
from app.runlog import metrics_against_truth as on_truth
from drivers.tlog import TlogContents, TlogError, read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavEstimate
from drivers.vocab.truth_columns import TC, TRUTH_COLUMNS

CONFIG_FILE = "config.json"
CALIBRATION_FILE = "calibration.toml"
HEADING_CAL_FILE = "heading_calibration.toml"  # the deviation curve the run started with (app.main)
NAV_START_FILE = "nav_start.json"
TRUTH_FILE = "truth.csv"
# the recorder writes a transition's time with two decimals (app.mission.Transition.__str__): a logged time
# names the AHRS sample within half of that
_T_TEXT_TOL_S = 0.005
_TRANSITION = re.compile(r"^mission: t=(-?[\d.]+) s (\w+) -> (\w+):")


class ReplayError(ValueError):
    """A log that cannot be replayed, said with the file and why."""


@dataclass(frozen=True, slots=True)
class LoggedTransition:
    t_s: float
    from_state: MissionState
    to_state: MissionState


@dataclass
class ReplayInput:
    """A run as the replay reads it (``load_run``)."""

    log_path: Path
    contents: TlogContents
    cfg: Config
    config_source: str
    logged_strategies: tuple[str, ...]
    transitions: list[LoggedTransition]
    param_changes: list[tuple[float, Any]] = field(default_factory=list)  # (t_s, app.vehicle.SetParams)
    noise: Any = None  # app.nav.calibration_data.FilterNoise
    calibration_source: str | None = None
    init: StrategyInit | None = None
    heading_cal: Any = None  # app.nav.heading_cal.DeviationCurve the run started with
    truth: np.ndarray | None = None  # rows of drivers.vocab.truth_columns.TRUTH_COLUMNS
    truth_source: str | None = None
    params: dict[str, float] = field(default_factory=dict)
    _tracks: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = field(default=None, repr=False)

    def logged_tracks(self) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``logged_tracks(contents)``, made once (each replay of this input compares against it)."""
        if self._tracks is None:
            self._tracks = logged_tracks(self.contents)
        return self._tracks

    @property
    def origin(self) -> Origin:
        """The local NED plane's origin: the log's GPS_GLOBAL_ORIGIN, else the run's config (as the app)."""
        if self.contents.origin is not None:
            return self.contents.origin
        g = self.cfg.sensors.gps
        return Origin(g.origin_lat_deg, g.origin_lon_deg)

    @property
    def damage(self) -> str | None:
        """Where the log stops being readable, or None for a whole log."""
        c = self.contents
        said = []
        if c.truncated:
            last = c.steps[-1].imu.t_s if c.steps else math.nan
            said.append(f"cut short after byte {c.truncated_at_byte} of {c.file_size} "
                        f"(replayed up to t = {last:.2f} s)")
        if c.bad_records:
            said.append(f"{c.bad_records} corrupted stretch(es) skipped")
        return "; ".join(said) or None


@dataclass(frozen=True, slots=True)
class StrategyDiff:
    """The replayed estimate against the logged one, on the samples both have."""

    strategy: str
    compared: int
    worst_m: float
    worst_t_s: float
    first_over_index: int | None  # index (in the replay's steps) of the first sample over the tolerance
    first_over_t_s: float | None
    first_over_m: float | None
    tol_m: float

    @property
    def identical(self) -> bool:
        return self.compared > 0 and self.first_over_index is None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class ReplayResult:
    strategies: tuple[str, ...]
    t_s: np.ndarray  # per replayed step
    rows: dict[str, np.ndarray]  # per step, the estimate row (app.nav.base.Est, no covariance; T NaN: not started)
    steps: int
    skipped_no_command: int  # samples logged without their command (the last one before a cut)
    current_ids: list[Any]  # app.nav.current_id.CurrentIdResult, each identification made
    counters: Any  # app.vehicle.TickCounters
    diffs: dict[str, StrategyDiff] = field(default_factory=dict)
    builders: dict[str, Any] = field(default_factory=dict)  # per strategy: what builds a row's NavEstimate
    _nav: dict[str, list[NavEstimate | None]] | None = field(default=None, repr=False)

    @property
    def nav(self) -> dict[str, list[NavEstimate | None]]:
        """Per step, each strategy's ``NavEstimate`` (None before navigation started; without the covariance),
        built from ``rows`` at the first access."""
        if self._nav is None:
            out: dict[str, list[NavEstimate | None]] = {}
            for name in self.strategies:
                b, rows = self.builders[name], self.rows[name]
                started = rows[:, Est.T] == rows[:, Est.T]
                out[name] = [b.estimate_from(rows[k]) if started[k] else None for k in range(rows.shape[0])]
            self._nav = out
        return self._nav

    def started(self, name: str) -> list[NavEstimate]:
        return [e for e in self.nav[name] if e is not None]


# --------------------------------------------------------------------------------------------------
# Reading a run
# --------------------------------------------------------------------------------------------------


def logged_transitions(contents: TlogContents) -> list[LoggedTransition]:
    out: list[LoggedTransition] = []
    for _t, _sev, text in contents.texts:
        m = _TRANSITION.match(text)
        if m is None:
            continue
        try:
            out.append(LoggedTransition(float(m.group(1)), MissionState[m.group(2)], MissionState[m.group(3)]))
        except KeyError:
            continue  # a state this version does not know: not one the replay acts on
    return out


_SET_PARAMS = re.compile(r"^event (SetParams\(.*\)) -> ACCEPTED: ")
# a text's record time is on the tlog's 4 us grid: an event logged after the sample at t_e comes before any sample
# later than t_e by more than this
_T_RECORD_TOL_S = 5e-6


def logged_param_changes(texts: Sequence[tuple[float, int, str]]) -> list[tuple[float, Any]]:
    """The accepted parameter changes of a run, each with the time of the sample it came after: the recorder's
    ``event SetParams(overrides={...}, source='...') -> ACCEPTED: ...`` lines (``repr`` of the event, read back
    as literals only, never evaluated)."""
    from app.vehicle import SetParams  # the filters and scipy: not at import (report --help)

    out = []
    for t_s, _sev, text in texts:
        m = _SET_PARAMS.match(text)
        if m is None:
            continue
        try:
            call = ast.parse(m.group(1), mode="eval").body
            kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords} if isinstance(call, ast.Call) else {}
        except (SyntaxError, ValueError):
            continue  # a text cut by the log's damage: not a change the replay can apply
        if isinstance(kw.get("overrides"), dict):
            out.append((t_s, SetParams(kw["overrides"], source=str(kw.get("source", "")))))
    return out


def _logged_strategies(contents: TlogContents) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for e in contents.nav:
        seen.setdefault(e.strategy, None)
    return tuple(seen)


def _run_config(log: Path, config: str | Path | None, params: Mapping[str, float]) -> tuple[Config, str]:
    if config is not None:
        try:
            cfg, source = load_config(config), str(config)
        except ConfigError as e:
            raise ReplayError(f"--config {config}: {e}") from None
    else:
        beside = log.parent / CONFIG_FILE
        if beside.is_file():
            try:
                cfg = config_from_dict(json.loads(beside.read_text()), str(beside))
            except (ValueError, ConfigError) as e:
                raise ReplayError(f"{beside}: {e}") from None
            source = str(beside)
        else:
            cfg, source = load_config(), "config/hrc_auv.toml (no config.json beside the log)"
    if params:
        try:
            cfg = config_with_params(cfg, dict(params))
        except (ValueError, ConfigError) as e:
            raise ReplayError(f"--param: {e}") from None
        source += " + " + ", ".join(f"{k}={v:g}" for k, v in params.items())
    return cfg, source


def _truth_rows_from_records(contents: TlogContents) -> np.ndarray:
    rows = np.full((len(contents.truth), len(TRUTH_COLUMNS)), np.nan)
    for i, r in enumerate(contents.truth):
        row = rows[i]
        for name in ("t_s", "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "heading_rad",
                     "wave_heading_rad", "rpm", "rudder_rad", "stern_plane_rad"):
            row[TC[name]] = getattr(r, name)
        cn, ce = float(r.current_ned_mps[0]), float(r.current_ned_mps[1])
        row[TC["current_north_mps"]], row[TC["current_east_mps"]] = cn, ce
        row[TC["current_speed_mps"]] = math.hypot(cn, ce)
        row[TC["current_dir_rad"]] = math.atan2(ce, cn) % (2.0 * math.pi)
        row[TC["ur_mps"]], row[TC["vr_mps"]], row[TC["wr_mps"]] = (float(x) for x in r.nu_r_mps)
        row[TC["p_radps"]], row[TC["q_radps"]], row[TC["r_radps"]] = (float(x) for x in r.gyro_frd_radps)
    return rows


def find_truth(log: Path, contents: TlogContents) -> tuple[np.ndarray | None, str | None]:
    # simulate's folder: RUN/run.tlog beside RUN/truth.csv; a SITL run folder: RUN/app/run.tlog, RUN/truth.csv
    # (and RUN/sim/truth.csv)
    cands = [log.parent / TRUTH_FILE]
    if log.parent.name == "app":
        cands += [log.parent.parent / TRUTH_FILE, log.parent.parent / "sim" / TRUTH_FILE]
    for cand in cands:
        if cand.is_file():
            try:
                rows = np.loadtxt(cand, delimiter=",", skiprows=1, ndmin=2)
            except ValueError as e:
                raise ReplayError(f"{cand}: unreadable truth: {e}") from None
            if rows.shape[0] and rows.shape[1] == len(TRUTH_COLUMNS):
                return rows, str(cand)
    if contents.truth:
        return _truth_rows_from_records(contents), f"{log} (SIM_STATE)"
    return None, None


def load_run(log: str | Path, *, config: str | Path | None = None, calibration: str | Path | None = None,
             params: Mapping[str, float] | None = None, contents: TlogContents | None = None) -> ReplayInput:
    """Read a run's tlog and what sits beside it (module docstring); ReplayError says what is missing.
    ``contents``: the log already read with ``read_tlog(log, steps=True)``."""
    p = Path(log)
    if contents is None or (not contents.steps and contents.imu):
        try:
            contents = read_tlog(p, steps=True)
        except TlogError as e:
            raise ReplayError(str(e)) from None
    if not contents.steps:
        raise ReplayError(f"{p}: no AHRS samples to replay (HIGHRES_IMU + ATTITUDE_QUATERNION of the samples "
                          "component)")
    if not any(s.command is not None for s in contents.steps):
        raise ReplayError(f"{p}: no actuator commands logged with the samples (ACTUATOR_CONTROL_TARGET): "
                          "a replay gives the logged commands to the tick")
    cfg, source = _run_config(p, config, params or {})
    noise, cal_source = None, None
    cal = Path(calibration) if calibration is not None else (p.parent / CALIBRATION_FILE)
    if calibration is not None or cal.is_file():
        from app.nav.calibration_data import load_filter_noise  # the filters: not at import (report --help)

        try:
            noise = load_filter_noise(cal)
        except (OSError, ValueError) as e:
            raise ReplayError(f"calibration {cal}: {e}") from None
        cal_source = str(cal)
    init = None
    start = p.parent / NAV_START_FILE
    if start.is_file():
        try:
            init = StrategyInit(**json.loads(start.read_text()))
        except (ValueError, TypeError) as e:
            raise ReplayError(f"{start}: {e}") from None
    heading_cal = None
    hc_path = p.parent / HEADING_CAL_FILE
    if hc_path.is_file():
        from app.nav.calibration_io import read_heading_calibration  # scipy: not at import (report --help)
        from app.nav.heading_cal import HeadingCalError

        try:
            heading_cal = read_heading_calibration(hc_path)
        except HeadingCalError as e:
            raise ReplayError(str(e)) from None
    truth, truth_source = find_truth(p, contents)
    return ReplayInput(heading_cal=heading_cal, log_path=p, contents=contents, cfg=cfg, config_source=source,
                       logged_strategies=_logged_strategies(contents), transitions=logged_transitions(contents),
                       param_changes=logged_param_changes(contents.texts),
                       noise=noise, calibration_source=cal_source, init=init, truth=truth, truth_source=truth_source,
                       params=dict(params or {}))


def write_nav_start(path: Path, init: StrategyInit) -> None:
    """The navigation start a run was given, for its replay (floats written repr-exact by json)."""
    path.write_text(json.dumps(asdict(init), indent=2) + "\n")


# --------------------------------------------------------------------------------------------------
# Replaying
# --------------------------------------------------------------------------------------------------


def replay(inp: ReplayInput, strategies: Sequence[str] | None = None, *, tol_m: float = 1e-9,
           progress: Callable[[int, int], None] | None = None, progress_every: int = 10_000) -> ReplayResult:
    """Feed the logged steps through a fresh ``VehicleTick`` (no pilot: the logged commands) and compare
    every strategy that was logged with its logged estimate. ``strategies`` defaults to the logged ones;
    the first is the one the strategies restart from after the circle manoeuvre (as the app's first)."""
    from app.vehicle import VehicleTick  # the filters and scipy: not at import (report --help)

    names = tuple(strategies) if strategies else inp.logged_strategies
    if not names:
        raise ReplayError(f"{inp.log_path}: the log holds no estimates: name the strategies to replay")
    tick = VehicleTick(inp.cfg, strategies=names, steer_on=names[0], pilot=False, noise=inp.noise,
                       init=inp.init, origin=inp.origin, heading_cal=inp.heading_cal)
    steps = inp.contents.steps
    n = len(steps)
    times: list[float] = []
    est = np.full((n, len(names), EST_SMALL), np.nan)  # the tick writes sample k's estimates into est[k]
    tick.bind_rows(est)
    pending = sorted(inp.transitions, key=lambda tr: tr.t_s)
    changes = sorted(inp.param_changes, key=lambda c: c[0])
    next_change = changes[0][0] + _T_RECORD_TOL_S if changes else math.inf
    next_tr = pending[0].t_s - _T_TEXT_TOL_S if pending else math.inf
    jc = 0
    j = 0
    prev_t = math.nan
    skipped = 0
    ids = []
    used = 0
    step = tick.step
    for s in steps:
        imu = s.imu
        ti = imu.t_s
        if ti > next_change:
            while jc < len(changes) and changes[jc][0] + _T_RECORD_TOL_S < ti:  # between the samples it came between
                res_ev = tick.apply(changes[jc][1])
                if not res_ev.accepted:  # the onboard tick took it: a replay config that refuses it is said
                    raise ReplayError(f"{inp.log_path}: the parameter change at t = {changes[jc][0]:.2f} s, "
                                      f"accepted onboard, is refused with this config: {res_ev.text}")
                jc += 1
            next_change = changes[jc][0] + _T_RECORD_TOL_S if jc < len(changes) else math.inf
        if ti >= next_tr:
            while j < len(pending) and pending[j].t_s <= ti + _T_TEXT_TOL_S:
                tr = pending[j]
                # the exact sample time the two-decimal text names (this sample or the one before)
                exact = ti if abs(ti - tr.t_s) <= _T_TEXT_TOL_S else (
                    prev_t if math.isfinite(prev_t) and abs(prev_t - tr.t_s) <= _T_TEXT_TOL_S else tr.t_s)
                tick.replay_transition(exact, tr.to_state)
                j += 1
            next_tr = pending[j].t_s - _T_TEXT_TOL_S if j < len(pending) else math.inf
        prev_t = ti
        cmd = s.command
        if cmd is None:  # the sample the log was cut after, or one logged without its command
            skipped += 1
            continue
        out = step(imu, s.gps, s.depth, command=cmd)
        times.append(ti)
        if out.current_id is not None:
            ids.append(out.current_id)
        used += 1
        if progress is not None and used % progress_every == 0:
            progress(used, n)
    if progress is not None:
        progress(used, n)
    builders = {name: tick.estimators.get(name) for name in names}
    res = ReplayResult(strategies=names, t_s=np.array(times, dtype=float),
                       rows={name: est[:used, k] for k, name in enumerate(names)}, steps=used,
                       skipped_no_command=skipped, current_ids=ids, counters=tick.counters, builders=builders)
    res.diffs = compare(inp.contents, res, tol_m=tol_m, tracks=inp.logged_tracks())
    return res


def logged_tracks(contents: TlogContents) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per logged strategy: its estimates' times (to 0.1 ms, increasing; of several at one time the last
    logged), north and east, as arrays (what ``compare`` matches the replay against)."""
    out = {}
    for name, ests in contents.nav_by_strategy().items():
        lt = np.round(np.array([e.t_s for e in ests], dtype=float), 4)
        ln = np.array([e.north_m for e in ests], dtype=float)
        le = np.array([e.east_m for e in ests], dtype=float)
        if len(lt) > 1 and not bool(np.all(lt[1:] > lt[:-1])):  # out of order or repeated: the last logged
            lt, last = np.unique(lt[::-1], return_index=True)
            last = len(ln) - 1 - last
            ln, le = ln[last], le[last]
        out[name] = (lt, ln, le)
    return out


def compare(contents: TlogContents, res: ReplayResult, *, tol_m: float = 1e-9,
            tracks: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None) -> dict[str, StrategyDiff]:
    """Each replayed strategy the log also holds: the largest horizontal difference, and the first sample
    over ``tol_m`` (the estimate moved from there on). ``tracks``: ``logged_tracks(contents)`` already made."""
    logged = tracks if tracks is not None else logged_tracks(contents)
    out: dict[str, StrategyDiff] = {}
    for name in res.strategies:
        if name not in logged:
            continue
        keys, ln, le = logged[name]
        rows = res.rows[name]
        rt = np.round(res.t_s, 4)
        at = np.clip(np.searchsorted(keys, rt), 0, max(len(keys) - 1, 0))
        ok = (rows[:, Est.T] == rows[:, Est.T]) & (keys[at] == rt) if len(keys) else np.zeros(len(rt), bool)
        idx = np.flatnonzero(ok)
        rn, re_ = rows[idx, Est.NORTH], rows[idx, Est.EAST]
        d = np.hypot(ln[at[idx]] - rn, le[at[idx]] - re_)
        bad = ~np.isfinite(d)
        d[bad] = np.where(np.isfinite(ln[at[idx]][bad]) != np.isfinite(rn[bad]), math.inf, 0.0)
        worst, worst_t = 0.0, math.nan
        if len(d) and d.max() > 0.0:
            w = int(np.argmax(d))
            worst, worst_t = float(d[w]), float(res.t_s[idx[w]])
        over = np.flatnonzero(d > tol_m)
        first = None if not len(over) else (int(idx[over[0]]), float(res.t_s[idx[over[0]]]), float(d[over[0]]))
        out[name] = StrategyDiff(strategy=name, compared=len(idx), worst_m=worst, worst_t_s=worst_t,
                                 first_over_index=None if first is None else first[0],
                                 first_over_t_s=None if first is None else first[1],
                                 first_over_m=None if first is None else first[2], tol_m=tol_m)
    return out


# --------------------------------------------------------------------------------------------------
# Judging the replayed estimate
# --------------------------------------------------------------------------------------------------


def metrics_against_truth(truth: np.ndarray, res: ReplayResult) -> dict[str, Any]:
    """Each strategy on the truth's rows (the truth's own rate) where it has an estimate (app.runlog)."""
    return on_truth({name: res.started(name) for name in res.strategies}, truth)


def metrics_against_gps(inp: ReplayInput, res: ReplayResult) -> dict[str, Any]:
    """Without truth: each strategy's estimate of the sample before each valid fix against that fix (the GPS's
    own error, a few metres, is in these figures; app.runlog)."""
    t, ne = fixes_ne(inp.contents.gps, inp.origin)
    return metrics_against_fixes({name: res.started(name) for name in res.strategies}, t, ne)

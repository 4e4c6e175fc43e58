"""Recordings made without the app -> a run folder ``hrc-auv replay`` (and report, calibrate, identify-current)
takes as it takes the app's.

The timeline is the MTi's, as onboard: SampleTimeFine unwrapped by the driver's code. The GPS fixes and the
autopilot's outputs are on UTC; each goes on the MTi's timeline by ``offset_s``, the UTC (seconds of the day)
at which the MTi's clock read zero: ``t_s = utc_s - offset_s``, the GPS's less its configured latency as the
driver places a fix. When the MTi sends UtcTime, the offset is the median of (UtcTime - t_s) over its samples;
otherwise the caller gives it, or asks for it to be estimated (``offset_s="auto"``): the MTi's heading
turns are matched with the autopilot's logged yaw (its ATTITUDE, when the tlog holds at least
``MIN_YAW_RECORDS``) or else with the GPS course over ground at speed (``tools.trials.offset``). The GPS
course's estimate gives ``offset_s`` less the GPS latency, so the fixes land where their course matches.
When the autopilot log keeps a clock of its own (a ground station's computer, an autopilot's), it takes
``autopilot_offset_s`` instead: its own time of day at the MTi's clock zero, given or estimated from its
yaw alone (``estimate_autopilot_offset``); ``offset_s="auto"`` then matches the GPS course alone.

The run folder, as the app's recorder writes it (``drivers.tlog``): ``run.tlog`` with, per MTi sample, the
fixes placed up to it, the sample, and the autopilot's command in force (the last servo output before it);
``config.json`` (the config given, or the default); ``summary.json``: the sources, the counts, the offset and
how it was found, and what was skipped, by reason. The mission origin is the first valid fix.

Without an autopilot log the commands are unknown: each sample is logged with a command of NaN rpm and
angles (``UNKNOWN_COMMAND``), so the replay runs. The INS (``ins``) does not use the command; the
model-aided strategies (``MODEL_AIDED``) reject every unknown command, flag each estimate REJECTED_INPUT
and keep their GPS aiding only, so their estimates are not the paper's; ``summary.json`` and the printout
say so.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, load_config
from app.placement import PLACEMENT_TOL_S as TOL
from app.replay import CONFIG_FILE
from drivers.tlog import CommandColumns, ImuColumns, TlogWriter
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix
from tools.trials.mt_manager import read_mti
from tools.trials.offset import OffsetEstimate, estimate_shift
from tools.trials.readers import (
    AutopilotLog,
    MtiCapture,
    NmeaLog,
    TrialInputError,
    read_autopilot_log,
    read_nmea_log,
)

LOG_FILE = "run.tlog"
SUMMARY_FILE = "summary.json"
MODEL_AIDED = ("mains", "baseline", "vdnm-open-loop")  # the strategies whose vehicle model needs the commands
COMMAND_FREE = ("ins",)  # the strategies that run on the samples alone
STRATEGY_ORDER = ("baseline", "ins", "mains")  # what to replay on a run with commands
AUTO = "auto"
UNKNOWN_COMMAND = ActuatorCommand(t_s=math.nan, thruster_rpm=math.nan, rudder_rad=math.nan,
                                  stern_plane_rad=math.nan, thruster_on=False)  # no autopilot log
MIN_YAW_RECORDS = 100  # ATTITUDE records for the autopilot's yaw to be the offset's reference
MIN_COURSE_SPEED_MPS = 0.5  # a GPS course below this speed is noise, not the vehicle's heading


@dataclass
class ImportResult:
    out_dir: Path
    log_path: Path
    samples: int
    fixes: int
    commands: int
    offset_s: float
    alignment: str  # "utc" (the MTi's UtcTime), "offset" (given) or "auto" (estimated)
    estimate: OffsetEstimate | None = None  # how the offset was estimated (alignment "auto")
    skipped: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    autopilot_offset_s: float | None = None  # the autopilot log's (None: no log)
    autopilot_alignment: str | None = None  # "gps" (offset_s serves it), "offset" (given) or "auto" (estimated)
    autopilot_estimate: OffsetEstimate | None = None


def _config(config: str | Path | None) -> Config:
    try:
        return load_config(config) if config is not None else load_config()
    except ConfigError as e:
        raise TrialInputError(f"config {config}: {e}") from None


def utc_offset_s(mti: MtiCapture) -> float | None:
    """The UTC of day at the MTi's clock zero, from its UtcTime packets (None without them)."""
    u = np.asarray(mti.utc_of_day_s, dtype=np.float64)
    d = (u - ImuColumns.of(mti.samples).t_s)[np.isfinite(u)]
    return statistics.median(d.tolist()) if len(d) else None


def estimate_offset(mti: MtiCapture, nmea: NmeaLog, ap: AutopilotLog | None, *,
                    gps_latency_s: float = 0.0) -> tuple[float, OffsetEstimate]:
    """The offset (the UTC of day at the MTi's clock zero) from the heading turns (module docstring), and
    the estimate it came from."""
    cols = ImuColumns.of(mti.samples)
    t, psi = cols.t_s, cols.heading_rad
    if ap is not None and len(ap.yaw_t_s) >= MIN_YAW_RECORDS:
        yaw = "ATT" if ap.source == "RCOU" else "ATTITUDE"  # a DataFlash log's, a tlog's
        est = estimate_shift(t, psi, np.array(ap.yaw_t_s), np.array(ap.yaw_rad),
                             source=f"{ap.path} ({yaw} yaw) against {mti.path}")
        return est.shift_s, est
    fx = nmea.fixes
    course = np.radians([f.course_deg for f in fx])
    ok = np.array([f.valid and f.speed_mps >= MIN_COURSE_SPEED_MPS for f in fx])
    est = estimate_shift(t, psi, np.array([f.t_s for f in fx]), course, ref_ok=ok,
                         source=f"{nmea.path} (GPS course) against {mti.path}")
    return est.shift_s - gps_latency_s, est


def estimate_autopilot_offset(mti: MtiCapture, ap: AutopilotLog) -> tuple[float, OffsetEstimate]:
    """The autopilot log's clock offset on its own (its time of day at the MTi's clock zero), from its logged yaw
    (ATTITUDE in a tlog, ATT in a DataFlash log) against the MTi's heading; refused without ``MIN_YAW_RECORDS``
    of them (a CSV of commands has none)."""
    yaw = "ATT" if ap.source == "RCOU" else "ATTITUDE"
    if len(ap.yaw_t_s) < MIN_YAW_RECORDS:
        raise TrialInputError(f"{ap.path}: {len(ap.yaw_t_s)} {yaw} records with a yaw ({MIN_YAW_RECORDS} needed): "
                              "the autopilot's clock offset is estimated from its logged yaw (ATTITUDE in a tlog, "
                              "ATT in a DataFlash log); give autopilot_offset_s in seconds")
    cols = ImuColumns.of(mti.samples)
    est = estimate_shift(cols.t_s, cols.heading_rad, np.array(ap.yaw_t_s), np.array(ap.yaw_rad),
                         source=f"{ap.path} ({yaw} yaw) against {mti.path}")
    return est.shift_s, est


def _estimate_summary(e: OffsetEstimate | None) -> dict[str, Any] | None:
    return None if e is None else {
        "source": e.source, "shift_s": e.shift_s, "std_error_s": e.std_error_s, "correlation": e.correlation,
        "runner_up": e.runner_up, "intervals": e.intervals, "searched_s": list(e.searched_s)}


def _finite_offset(name: str, value: float | str) -> float:
    if isinstance(value, str) or not math.isfinite(value):
        raise TrialInputError(f"{name} {value!r}: a finite number of seconds or {AUTO!r} is expected")
    return float(value)


def _with_origin(cfg: Config, origin: Origin) -> Config:
    """The config with the mission origin at ``origin``: the run's NED plane (the replay takes it from the
    config when the log holds no GPS_GLOBAL_ORIGIN, as a log of samples only does)."""
    gps = cfg.sensors.gps.model_copy(update={"origin_lat_deg": origin.lat_deg, "origin_lon_deg": origin.lon_deg})
    return cfg.model_copy(update={"sensors": cfg.sensors.model_copy(update={"gps": gps})})


def _on_timeline(fixes: list[GpsFix], offset_s: float, latency_s: float) -> list[GpsFix]:
    return [replace(f, t_s=f.t_s - offset_s - latency_s) for f in fixes]


def _positions(values: list[float], sorted_times: np.ndarray, *, side: str) -> np.ndarray:
    """For each value, where it goes among ``sorted_times`` (``np.searchsorted``): the first index whose time is at
    or after it (``side="left"``), or after it (``"right"``); a time series not in order is searched as the
    write loop did, one step at a time (a run's clocks are monotonic, so this is the rare case)."""
    v = np.asarray(values, dtype=np.float64)
    if len(sorted_times) < 2 or bool(np.all(np.diff(sorted_times) >= 0)):
        return np.searchsorted(sorted_times, v, side=side)  # type: ignore[call-overload]
    out, j = [], 0
    for x in v.tolist():
        while j < len(sorted_times) and (sorted_times[j] < x if side == "left" else sorted_times[j] <= x):
            j += 1
        out.append(j)
    return np.array(out, dtype=np.int64)


def import_run(mti_path: str | Path, gps_path: str | Path, out_dir: str | Path, *,
               autopilot_path: str | Path | None = None, offset_s: float | str | None = None,
               autopilot_offset_s: float | str | None = None,
               config: str | Path | None = None, pwm_map: str | Path | None = None,
               progress: Callable[[str], None] | None = None) -> ImportResult:
    """Read the recordings, align them, write the run folder (module docstring). ``offset_s``: the UTC of day
    (s) at the MTi's clock zero, needed when the MTi capture holds no UtcTime (and then taken over it), or
    ``"auto"``: estimated from the heading turns. ``autopilot_offset_s``: the autopilot log's own time of day
    at the MTi's clock zero, when its clock (a ground station's, the autopilot's) is not the GPS's, or
    ``"auto"``: estimated from its logged yaw; None: the autopilot log is on the GPS's clock (``offset_s``
    serves both). ``pwm_map``: a vehicle file whose ``links.autopilot`` PWM maps turn the autopilot's PWM
    into commands (default: ``config``'s)."""
    say = progress or (lambda _m: None)
    cfg = _config(config)
    if autopilot_offset_s is not None and autopilot_path is None:
        raise TrialInputError(f"autopilot_offset_s {autopilot_offset_s!r}: given without an autopilot log")
    ap_off_given = None if autopilot_offset_s in (None, AUTO) else _finite_offset("autopilot_offset_s",
                                                                                  autopilot_offset_s)  # type: ignore[arg-type]
    say(f"reading the MTi recording {mti_path}")
    mti = read_mti(mti_path, rate_hz=cfg.sensors.ahrs.rate_hz)  # a raw Xbus capture or MT Manager's export
    say(f"reading the NMEA log {gps_path}")
    nmea = read_nmea_log(gps_path)
    ap: AutopilotLog | None = None
    if autopilot_path is not None:
        say(f"reading the autopilot log {autopilot_path}")
        pwm = cfg.links.autopilot if pwm_map is None else _config(pwm_map).links.autopilot
        ap = read_autopilot_log(autopilot_path, pwm)
    estimate: OffsetEstimate | None = None
    if offset_s == AUTO:
        say("estimating the clock offset from the heading turns")
        # with a clock of its own, the autopilot's yaw says nothing of the GPS's: the GPS course alone
        off, estimate = estimate_offset(mti, nmea, ap if autopilot_offset_s is None else None,
                                        gps_latency_s=cfg.links.gps.latency_s)
        alignment = "auto"
    elif offset_s is not None:
        off, alignment = _finite_offset("offset_s", offset_s), "offset"
    else:
        got = utc_offset_s(mti)
        if got is None:
            raise TrialInputError(f"{mti.path}: the MTi capture holds no UtcTime, so its clock cannot be put on UTC: "
                                  "give offset_s, the UTC of day (s) at which the MTi's SampleTimeFine read zero")
        off, alignment = got, "utc"
    ap_estimate: OffsetEstimate | None = None
    if autopilot_offset_s == AUTO:
        assert ap is not None
        say("estimating the autopilot log's clock offset from its yaw")
        ap_off, ap_estimate = estimate_autopilot_offset(mti, ap)
        ap_alignment = "auto"
    elif ap_off_given is not None:
        ap_off, ap_alignment = ap_off_given, "offset"
    else:
        ap_off, ap_alignment = off, "gps"  # one clock: the GPS's offset serves the autopilot log
    return write_run(Path(out_dir), cfg, mti, nmea, ap, off, alignment, config_source=str(config or "default"),
                     estimate=estimate, pwm_source=str(pwm_map or config or "default"),
                     autopilot_offset_s=ap_off, autopilot_alignment=ap_alignment, autopilot_estimate=ap_estimate)


def write_run(out: Path, cfg: Config, mti: MtiCapture, nmea: NmeaLog, ap: AutopilotLog | None, offset_s: float,
              alignment: str, *, config_source: str = "", estimate: OffsetEstimate | None = None,
              pwm_source: str = "", autopilot_offset_s: float | None = None, autopilot_alignment: str = "gps",
              autopilot_estimate: OffsetEstimate | None = None) -> ImportResult:
    """The run folder from streams already read (``import_run``); ``autopilot_offset_s`` None: ``offset_s``."""
    ap_off = offset_s if autopilot_offset_s is None else autopilot_offset_s
    skipped: Counter[str] = Counter()
    skipped.update(mti.skipped)
    skipped.update(nmea.skipped)
    samples = ImuColumns.of(mti.samples)
    fixes = _on_timeline(nmea.fixes, offset_s, cfg.links.gps.latency_s)
    cmd_t = np.zeros(0)
    notes: list[str] = []
    if ap is not None:
        skipped.update(ap.skipped)
        cmd_t = np.array([c.t_s for c in ap.commands], dtype=np.float64) - ap_off
        first = float(cmd_t[0]) - TOL
        keep = samples.t_s >= first
        before = int(np.count_nonzero(~keep))
        if before:
            skipped["mti: sample before the autopilot's first output"] = before
            samples = samples.take(keep)
        if not len(samples):
            raise TrialInputError(f"{ap.path}: the autopilot's outputs start after the MTi's last sample with "
                                  f"its offset {ap_off:.3f} s: the streams do not overlap")
    else:
        notes.append("no autopilot log: the commands are unknown (logged as NaN); replay the INS ("
                     + ", ".join(COMMAND_FREE) + "): the model-aided strategies (" + ", ".join(MODEL_AIDED)
                     + ") reject every unknown command and keep their GPS aiding only (each estimate flagged "
                     "REJECTED_INPUT)")
    t_samples = samples.t_s
    t0, t1 = float(t_samples[0]), float(t_samples[-1])
    n_before = sum(f.t_s < t0 - TOL for f in fixes)
    n_after = sum(f.t_s > t1 + TOL for f in fixes)
    if n_before:
        skipped["gps: fix before the first MTi sample"] = n_before
    if n_after:
        skipped["gps: fix after the last MTi sample"] = n_after
    fixes = [f for f in fixes if t0 - TOL <= f.t_s <= t1 + TOL]
    if not fixes:
        raise TrialInputError(f"{nmea.path}: no fix falls within the MTi's samples (t = {t0:.2f} .. {t1:.2f} s on "
                              f"the MTi's clock, offset_s = {offset_s:.3f}): the streams do not overlap")
    valid = [f for f in fixes if f.valid]
    if not valid:
        raise TrialInputError(f"{nmea.path}: no valid fix (quality > 0 with a position) within the MTi's samples")
    origin = Origin(valid[0].lat_deg, valid[0].lon_deg, valid[0].alt_m if math.isfinite(valid[0].alt_m) else 0.0)
    cfg = _with_origin(cfg, origin)
    out.mkdir(parents=True, exist_ok=True)
    log = out / LOG_FILE
    # per sample, as the app's recorder logs a tick: the fixes placed up to it, the sample, the command in force
    # (the last output at or before it); from columns, without an object per sample (TlogWriter.write_ticks)
    # fix k goes before sample fix_at[k]: the first at or after it, within the tick's tolerance (a UTC less the
    # offset lands 1e-11 s either side of its sample's time; one sample late otherwise, as the round trip saw)
    fix_at = _positions([f.t_s - TOL for f in fixes], t_samples, side="left")
    n = len(samples)
    if ap is not None:
        in_force = np.maximum(_positions((t_samples + TOL).tolist(), cmd_t, side="right") - 1, 0)
        cmds = CommandColumns.of(ap.commands)
        logged = CommandColumns(cmds.rudder_rad[in_force], cmds.stern_plane_rad[in_force],
                                cmds.thruster_rpm[in_force], cmds.thruster_on[in_force])
    else:
        nan = np.full(n, math.nan)
        logged = CommandColumns(nan, nan, nan, np.zeros(n, dtype=bool))  # UNKNOWN_COMMAND's values
    n_cmd = n if ap is not None else 0
    with TlogWriter(log, origin=origin) as w:
        w.write_ticks(samples, logged, fixes, fix_at)
    (out / CONFIG_FILE).write_text(cfg.model_dump_json(indent=2) + "\n")
    summary = {
        "sources": {"mti": str(mti.path), "gps": str(nmea.path), "autopilot": str(ap.path) if ap else None,
                    "config": config_source},
        "autopilot": None if ap is None else {
            "commands_from": ap.source, "pwm_maps": None if ap.source == "CSV" else pwm_source,
            "attitude_records": len(ap.yaw_t_s), "rejects": [[k, n] for k, n in ap.rejects],
            "where_unit": ap.at_unit, "clock_steps": [[w, d] for w, d in ap.clock_steps]},
        "gps": {"receive_time_lines": nmea.receive_time_lines, "midnight_rollovers": nmea.midnight_rollovers,
                "clock_steps": [[w, d] for w, d in nmea.clock_steps], "rejects": [[k, w] for k, w in nmea.rejects]},
        "mti": {"format": mti.source, "rate_hz": mti.rate_hz, "rate_from": mti.rate_source,
                "ignored_columns": mti.ignored_columns,
                "output_config": [[f"0x{x:04X}", r] for x, r in mti.output_config], "utc_date": mti.utc_date,
                "rejects": [[k, o] for k, o in mti.rejects]},
        "time": {"alignment": alignment, "offset_s": offset_s, "t_first_s": t0, "t_last_s": t1,
                 "utc_offset_s": utc_offset_s(mti), "estimate": _estimate_summary(estimate),
                 "autopilot": None if ap is None else {
                     "alignment": autopilot_alignment, "offset_s": ap_off, "less_gps_offset_s": ap_off - offset_s,
                     "estimate": _estimate_summary(autopilot_estimate)}},
        "origin": {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg, "alt_m": origin.alt_m},
        "written": {"samples": len(samples), "fixes": len(fixes), "commands": n_cmd,
                    "commands_unknown": 0 if ap is not None else n},
        "strategies": list(STRATEGY_ORDER) if ap is not None else list(COMMAND_FREE),
        "skipped": dict(sorted(skipped.items())),
        "notes": notes,
    }
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    return ImportResult(out_dir=out, log_path=log, samples=len(samples), fixes=len(fixes), commands=n_cmd,
                        offset_s=offset_s, alignment=alignment, estimate=estimate, skipped=skipped, notes=notes,
                        summary=summary, autopilot_offset_s=ap_off if ap is not None else None,
                        autopilot_alignment=autopilot_alignment if ap is not None else None,
                        autopilot_estimate=autopilot_estimate)

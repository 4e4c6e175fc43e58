"""The ground station's parameter table: the field-tunable settings of the config schema as MAVLink parameters.

Each entry maps a MAVLink param id (at most 16 characters) to one config key, with a scale between the
parameter's unit and the config's (``CID_RUDDER_DEG`` is degrees over ``mission.current_id_rudder_rad``;
booleans are 0/1). Bounds, unit and description come from the pydantic schema's field metadata
(``app.config.P``), never retyped here, so a parameter refuses exactly what a config file would. Every value
is served as MAV_PARAM_TYPE_REAL32 (MAVSDK decodes integer types bytewise); integer and boolean
parameters refuse fractional values.

Only settings one would tune in the field are here: guidance, the control loops' gains, the mission's
manoeuvre and failsafe settings. Never the vehicle model (``vehicle.*``), the environment or sensor models,
file paths or URIs: nothing on the ground-station link may change a file path, a URI or the numbers that
define the model.

Accepted values persist in a TOML parameter file (``ID = value`` lines, ``links.gcs.param_file``) that a
restart reads back over the config (``read_param_file`` then ``config_with_params``).

Pure apart from the two file functions at the end; no pymavlink.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel

from app.config import Config, ConfigError, field_bounds, replace

PARAM_ID_MAX_LEN = 16  # MAVLink PARAM_VALUE.param_id is char[16], not null-terminated when full
DEG_PER_RAD = math.degrees(1.0)
# a value that came through a float32 field may sit this far (relative) beyond a bound it was served at
_FLOAT32_REL_EPS = 2.0**-23

Kind = Literal["float", "int", "bool"]

# (param id, config key, scale = parameter value / config value, the parameter's unit when scaled)
_TABLE: tuple[tuple[str, str, float, str], ...] = (
    # heading loop: heading error (rad) -> rudder (rad)
    ("HDG_KP", "control.heading.kp", 1.0, ""),
    ("HDG_KI", "control.heading.ki", 1.0, ""),
    ("HDG_KD", "control.heading.kd", 1.0, ""),
    ("HDG_FF", "control.heading.feedforward", 1.0, ""),
    ("HDG_RATE_DPS", "guidance.heading_rate_limit_degps", 1.0, ""),
    # depth loop: depth error (m) -> pitch reference (rad)
    ("DEP_KP", "control.depth.kp", 1.0, ""),
    ("DEP_KI", "control.depth.ki", 1.0, ""),
    ("DEP_KD", "control.depth.kd", 1.0, ""),
    ("DEP_PMAX_DEG", "control.depth.output_limit", DEG_PER_RAD, "deg"),
    # pitch loop: pitch error (rad) -> stern plane (rad)
    ("PIT_KP", "control.pitch.kp", 1.0, ""),
    ("PIT_KI", "control.pitch.ki", 1.0, ""),
    ("PIT_KD", "control.pitch.kd", 1.0, ""),
    # guidance
    ("LOS_LOOK_M", "guidance.lookahead_m", 1.0, ""),
    ("WP_RADIUS_M", "guidance.acceptance_radius_m", 1.0, ""),
    ("WP_MIN_LEG_M", "guidance.min_leg_m", 1.0, ""),
    ("WP_RANGE_MAX_M", "guidance.max_range_m", 1.0, ""),
    ("DEPTH_MAX_M", "guidance.max_depth_m", 1.0, ""),
    ("DEPTH_RATE_MPS", "guidance.depth_rate_limit_mps", 1.0, ""),
    # corners flown as fillets, the current in guidance (0/1 switches, then their settings)
    ("WP_FILLET", "guidance.fillet_turns", 1.0, ""),
    ("WP_LOOP", "guidance.loop_turns", 1.0, ""),
    ("TURN_MARGIN", "guidance.turn_radius_margin", 1.0, ""),
    ("TURN_SPD_MPS", "guidance.turn_speed_mps", 1.0, ""),
    ("TURN_RESTART_M", "guidance.restart_straight_m", 1.0, ""),
    ("PLAN_CUR_MPS", "guidance.plan_current_mps", 1.0, ""),
    ("CUR_FF", "guidance.current_feedforward", 1.0, ""),
    ("CUR_STD_MAX", "guidance.current_std_max_mps", 1.0, ""),
    ("ILOS_ENABLE", "guidance.integral_los", 1.0, ""),
    ("ILOS_GAIN", "guidance.ilos_gain", 1.0, ""),
    ("ILOS_BAND_M", "guidance.ilos_band_m", 1.0, ""),
    ("ILOS_LIM_M", "guidance.ilos_limit_m", 1.0, ""),
    # thruster
    ("THR_RPM", "control.thruster_rpm", 1.0, ""),
    ("THR_RPM_PER_MPS", "control.rpm_per_mps", 1.0, ""),
    # the circle manoeuvre and the current identification from it
    ("CID_ENABLE", "mission.current_id_enable", 1.0, ""),
    ("CID_DURATION_S", "mission.current_id_duration_s", 1.0, ""),
    ("CID_TURNS", "mission.current_id_turns", 1.0, ""),
    ("CID_RUDDER_DEG", "mission.current_id_rudder_rad", DEG_PER_RAD, "deg"),
    ("CID_RPM", "mission.current_id_rpm", 1.0, ""),
    ("CID_SETTLE_S", "nav.current_id.settle_s", 1.0, ""),
    # the surface transit after the circle, before the dive (the heading offset A learnt at its end)
    ("TRANSIT_S", "mission.transit_s", 1.0, ""),
    # mission ending, stops and failsafes
    ("SURF_DEPTH_M", "mission.surface_depth_m", 1.0, ""),
    ("LOITER_DEF_S", "mission.default_loiter_s", 1.0, ""),
    ("ABORT_PLANE_DEG", "mission.abort_stern_plane_rad", DEG_PER_RAD, "deg"),
    ("FS_NAV_LOSS_S", "mission.nav_loss_abort_s", 1.0, ""),
    ("FS_GCS_TIMEOUT_S", "links.gcs.failsafe_timeout_s", 1.0, ""),
    ("FS_GCS_ACTION", "links.gcs.failsafe_action", 1.0, ""),
)

# sections that define the model, the sensors or the transports: never reachable from the link
FORBIDDEN_SECTIONS = ("vehicle", "environment", "sensors", "sim")


class ParamError(ConfigError):
    """A parameter value refused (or a parameter file); the message names the id, the value and the range."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter. Bounds are the schema's, in the *config's* unit (``lo``/``hi``, None when open-ended)."""

    id: str
    path: tuple[str, ...]
    scale: float  # parameter value = config value * scale
    kind: Kind
    lo: float | None
    hi: float | None
    lo_open: bool  # gt rather than ge
    hi_open: bool  # lt rather than le
    unit: str  # the parameter's unit
    description: str

    @property
    def key(self) -> str:
        return ".".join(self.path)

    def to_param(self, config_value: Any) -> float:
        """The config's value in the parameter's unit (rounded to 12 digits when scaled, so that 20 deg set is
        20 deg served, not 20.000000000000004)."""
        v = float(config_value)
        return v if self.scale == 1.0 else float(f"{v * self.scale:.12g}")

    @property
    def param_lo(self) -> float | None:
        return None if self.lo is None else self.to_param(self.lo)

    @property
    def param_hi(self) -> float | None:
        return None if self.hi is None else self.to_param(self.hi)

    def range_text(self) -> str:
        if self.kind == "bool":
            return "0 or 1"
        lo, hi = self.param_lo, self.param_hi
        text = (f"{'(' if self.lo_open else '['}{'-inf' if lo is None else f'{lo:g}'}, "
                f"{'inf' if hi is None else f'{hi:g}'}{')' if self.hi_open else ']'}")
        if self.kind == "int":
            text = "an integer in " + text
        return text + (f" {self.unit}" if self.unit and self.unit != "-" else "")

    def refusal(self, value: float, why: str = "") -> ParamError:
        how = f" ({why})" if why else ""
        return ParamError(f"{self.id} = {value:g} refused{how}: allowed {self.range_text()}")

    def check(self, value: float) -> Any:
        """The config value for the parameter value ``value``, or ParamError naming id, value and range."""
        if isinstance(value, bool):
            value = float(value)
        if not isinstance(value, int | float):
            raise ParamError(f"{self.id} = {value!r} refused (not a number): allowed {self.range_text()}")
        v = float(value)
        if not math.isfinite(v):
            raise self.refusal(v, "not a finite number")
        if self.kind != "float" and v != round(v):
            raise self.refusal(v, "not an integer")
        c = v / self.scale
        c = self._snap(c)
        if self.lo is not None and (c < self.lo or (self.lo_open and c == self.lo)):
            raise self.refusal(v)
        if self.hi is not None and (c > self.hi or (self.hi_open and c == self.hi)):
            raise self.refusal(v)
        if self.kind == "bool":
            return bool(round(c))
        if self.kind == "int":
            return round(c)
        return c

    def _snap(self, c: float) -> float:
        """A value a float32 field carried back from the bound it was served at is the bound."""
        for b in (self.lo, self.hi):
            if b is not None and c != b and abs(c - b) <= 4.0 * _FLOAT32_REL_EPS * max(abs(b), 1e-30):
                return b
        return c


def _schema_field(path: tuple[str, ...]) -> Any:
    cls: Any = Config
    for part in path[:-1]:
        cls = cls.model_fields[part].annotation
    if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or path[-1] not in cls.model_fields:
        raise KeyError(".".join(path))
    return cls.model_fields[path[-1]]


def _spec(param_id: str, key: str, scale: float, unit: str) -> ParamSpec:
    if len(param_id) > PARAM_ID_MAX_LEN:
        raise ValueError(f"parameter id {param_id!r} is longer than {PARAM_ID_MAX_LEN} characters")
    path = tuple(key.split("."))
    if path[0] in FORBIDDEN_SECTIONS:
        raise ValueError(f"parameter {param_id}: {key} is not field-tunable (the model, sensors or simulation)")
    info = _schema_field(path)
    ann = info.annotation
    if ann is bool:
        kind: Kind = "bool"
    elif ann is int:
        kind = "int"
    elif ann is float:
        kind = "float"
    else:  # strings (paths, URIs), literals, tuples: never on the link
        raise ValueError(f"parameter {param_id}: {key} of type {ann} cannot be a MAVLink parameter")
    lo_v, lo_open, hi_v, hi_open = field_bounds(info)
    lo = None if lo_v is None else float(lo_v)
    hi = None if hi_v is None else float(hi_v)
    if kind == "bool":
        lo, hi = 0.0, 1.0
    schema_unit = str(info.json_schema_extra.get("unit", "")) if isinstance(info.json_schema_extra, dict) else ""
    if scale != 1.0 and not unit:
        raise ValueError(f"parameter {param_id}: a scaled parameter names its own unit")
    if kind == "bool":
        schema_unit = "0/1"
    desc = f"{key}: {info.description or ''}".strip()
    if scale != 1.0:
        desc += f" (in {unit}; the config holds {schema_unit})"
    return ParamSpec(id=param_id, path=path, scale=scale, kind=kind, lo=lo, hi=hi, lo_open=lo_open,
                     hi_open=hi_open, unit=unit or schema_unit, description=desc)


SPECS: tuple[ParamSpec, ...] = tuple(_spec(*row) for row in _TABLE)
_BY_ID: dict[str, int] = {s.id: i for i, s in enumerate(SPECS)}
if len(_BY_ID) != len(SPECS):
    raise ValueError("duplicate parameter ids in app/params.py")


def spec_of(param_id: str) -> ParamSpec:
    i = _BY_ID.get(param_id)
    if i is None:
        raise ParamError(f"unknown parameter {param_id!r}: not one of this vehicle's {len(SPECS)} parameters")
    return SPECS[i]


def shortest_float32(x: float) -> float:
    """The shortest decimal that rounds to the same float32 as ``x``: a value a ground station typed as 0.6
    arrives as float32 0.60000002384 and is taken as 0.6."""
    if not math.isfinite(x):
        return x
    f32 = struct.unpack("<f", struct.pack("<f", x))[0]
    for digits in range(1, 10):
        cand = float(f"{f32:.{digits}g}")
        try:
            if struct.unpack("<f", struct.pack("<f", cand))[0] == f32:
                return cand
        except OverflowError:  # near FLT_MAX a rounded decimal can lie beyond float32 (make fuzz: PARAM_SET 3.4e38)
            continue
    return f32


def _nest(path: tuple[str, ...], value: Any, into: dict[str, Any]) -> None:
    d = into
    for part in path[:-1]:
        d = d.setdefault(part, {})
    d[path[-1]] = value


def overrides_for(values: Mapping[str, float]) -> dict[str, Any]:
    """The nested config overrides (``app.vehicle.SetParams``, ``app.config.replace``) for parameter values;
    ParamError for an unknown id or a value out of range."""
    out: dict[str, Any] = {}
    for pid, v in values.items():
        s = spec_of(pid)
        _nest(s.path, s.check(v), out)
    return out


def config_with_params(cfg: Config, values: Mapping[str, float]) -> Config:
    """``cfg`` with parameter values applied (a restart: the parameter file over the loaded config)."""
    return replace(cfg, overrides_for(values)) if values else cfg


class ParamTable:
    """The parameters and their present values, in a stable index order (``SPECS``)."""

    def __init__(self, values: Mapping[str, float]) -> None:
        self._values = [float(values[s.id]) for s in SPECS]

    @classmethod
    def from_config(cls, cfg: Config) -> ParamTable:
        vals = {}
        for s in SPECS:
            v: Any = cfg
            for part in s.path:
                v = getattr(v, part)
            vals[s.id] = s.to_param(v)
        return cls(vals)

    @property
    def entries(self) -> tuple[ParamSpec, ...]:
        return SPECS

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(s.id for s in SPECS)

    def __len__(self) -> int:
        return len(SPECS)

    def __contains__(self, param_id: object) -> bool:
        return param_id in _BY_ID

    def index_of(self, param_id: str) -> int:
        """The parameter's index (PARAM_VALUE.param_index); ParamError when unknown."""
        spec_of(param_id)
        return _BY_ID[param_id]

    def spec(self, param_id: str) -> ParamSpec:
        return spec_of(param_id)

    def value(self, param_id: str) -> float:
        return self._values[self.index_of(param_id)]

    def values(self) -> dict[str, float]:
        return {s.id: v for s, v in zip(SPECS, self._values, strict=True)}

    def check(self, param_id: str, value: float) -> dict[str, Any]:
        """The nested config overrides that set ``param_id`` to ``value``; ParamError naming the id, the
        value refused and the allowed range with its unit."""
        s = spec_of(param_id)
        out: dict[str, Any] = {}
        _nest(s.path, s.check(value), out)
        return out

    def set(self, param_id: str, value: float) -> None:
        """Take a value the vehicle accepted (checked again: the table never holds a value out of range)."""
        s = spec_of(param_id)
        self._values[_BY_ID[param_id]] = s.to_param(s.check(value))


# --------------------------------------------------------------------------------------------------
# The parameter file
# --------------------------------------------------------------------------------------------------


def read_param_file(path: str | Path) -> dict[str, float]:
    """``ID = value`` lines of a TOML parameter file; a missing file is an empty dict. An unknown id, a value
    out of range or a file that is not TOML is a ParamError naming the file (and the id and the range)."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        return {}
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as e:
        # tomllib decodes the bytes first and recurses per nested array: both mean "not TOML" too (make fuzz)
        raise ParamError(f"parameter file {p}: not valid TOML: {e}") from None
    except OSError as e:
        raise ParamError(f"parameter file {p}: cannot read it: {e}") from None
    out: dict[str, float] = {}
    for pid, v in data.items():
        if pid not in _BY_ID:
            raise ParamError(f"parameter file {p}: unknown parameter {pid!r} (value {v!r}): not one of this "
                             f"vehicle's parameters; remove the line")
        if isinstance(v, bool):
            v = float(v)
        if not isinstance(v, int | float):
            raise ParamError(f"parameter file {p}: {pid} = {v!r} is not a number; allowed "
                             f"{SPECS[_BY_ID[pid]].range_text()}")
        try:
            v = float(v)
        except OverflowError:  # a TOML integer has no size limit; float() of 10**400 raises (make fuzz)
            raise ParamError(f"parameter file {p}: {pid} is an integer beyond any float; allowed "
                             f"{SPECS[_BY_ID[pid]].range_text()}") from None
        try:
            SPECS[_BY_ID[pid]].check(v)
        except ParamError as e:
            raise ParamError(f"parameter file {p}: {e}") from None
        out[pid] = v
    return out


def write_param_file(path: str | Path, values: Mapping[str, float]) -> None:
    """Write ``values`` atomically: a temporary file beside ``path``, then ``os.replace`` (a crash leaves the
    old file or the new one, never half of one)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# HRC-AUV parameters set from a ground station (PARAM_SET); read over the config at start.",
             "# Ids, units and ranges: app/params.py. An unknown id or a value out of range stops the start.", ""]
    for pid, v in values.items():
        s = spec_of(pid)
        fv = float(v)
        if not math.isfinite(fv):
            raise ParamError(f"{pid} = {fv} cannot be written: not a finite number")
        lines.append(f"{pid} = {fv!r}  # {s.unit}" if s.unit and s.unit != "-" else f"{pid} = {fv!r}")
    text = "\n".join(lines) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def parse_param_args(items: Sequence[str], option: str = "--param") -> dict[str, float]:
    """``NAME=VALUE`` command-line items (``hrc-auv run --param``, ``hrc-auv replay --param``) as id -> value,
    ids upper-cased; ParamError for an item that is not NAME=VALUE or a value that is not a number (the ids and
    ranges are checked where the values are applied)."""
    out: dict[str, float] = {}
    for it in items:
        name, sep, value = it.partition("=")
        if not sep or not name.strip():
            raise ParamError(f"{option} {it!r}: expected NAME=VALUE, e.g. CID_DURATION_S=120")
        try:
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise ParamError(f"{option} {it!r}: {value!r} is not a number") from None
    return out

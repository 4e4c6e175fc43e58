"""The ground station's parameter table: ids, bounds taken from the schema, refusals naming the range, the
parameter file's round trip and its refusals."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pydantic import BaseModel

from app.config import Config, load_config
from app.config import replace as cfg_replace
from app.params import (
    FORBIDDEN_SECTIONS,
    PARAM_ID_MAX_LEN,
    ParamError,
    ParamTable,
    config_with_params,
    overrides_for,
    read_param_file,
    shortest_float32,
    write_param_file,
)

CFG = load_config()
REQUIRED = {
    "HDG_KP": "control.heading.kp", "HDG_KI": "control.heading.ki", "HDG_KD": "control.heading.kd",
    "HDG_RATE_DPS": "guidance.heading_rate_limit_degps", "LOS_LOOK_M": "guidance.lookahead_m",
    "WP_RADIUS_M": "guidance.acceptance_radius_m", "CID_ENABLE": "mission.current_id_enable",
    "CID_DURATION_S": "mission.current_id_duration_s", "CID_RUDDER_DEG": "mission.current_id_rudder_rad",
    "DEPTH_MAX_M": "guidance.max_depth_m", "FS_GCS_TIMEOUT_S": "links.gcs.failsafe_timeout_s",
    "FS_GCS_ACTION": "links.gcs.failsafe_action",
}


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def schema_field(key: str):  # the schema walked independently of app/params.py
    cls: type[BaseModel] = Config
    parts = key.split(".")
    for p in parts[:-1]:
        cls = cls.model_fields[p].annotation  # type: ignore[assignment]
    return cls.model_fields[parts[-1]]


def test_ids_and_the_keys_they_map_to() -> None:
    """GIVEN the table WHEN listed THEN the ids users count on are there, on the keys they mean, every id fits
    MAVLink's 16 characters, the order is stable, and nothing reaches the model, the sensors, paths or URIs."""
    t = ParamTable.from_config(CFG)
    keys = {s.id: s.key for s in t.entries}
    for pid, key in REQUIRED.items():
        assert keys.get(pid) == key, pid
    assert len(set(t.ids)) == len(t.ids)
    assert all(len(pid) <= PARAM_ID_MAX_LEN and pid.isupper() for pid in t.ids)
    assert [t.index_of(pid) for pid in t.ids] == list(range(len(t)))
    assert ParamTable.from_config(CFG).ids == t.ids  # stable index order
    for s in t.entries:
        assert s.path[0] not in FORBIDDEN_SECTIONS, s.key
        assert schema_field(s.key).annotation in (float, int, bool), s.key  # no str (paths, URIs), no tuples
    assert {"CID_RPM", "THR_RPM", "SURF_DEPTH_M", "DEP_KP", "PIT_KP"} <= set(t.ids)


def test_bounds_units_and_values_come_from_the_schema() -> None:
    """GIVEN every parameter WHEN compared with its schema field THEN the bounds are the field's ge/gt/le/lt
    through the scale, the unit is the field's (scaled ones name theirs), and the value is the config's."""
    t = ParamTable.from_config(CFG)
    for s in t.entries:
        info = schema_field(s.key)
        meta = {k: getattr(m, k) for m in info.metadata for k in ("ge", "gt", "le", "lt") if getattr(m, k, None)
                is not None}
        if info.annotation is bool:
            assert (s.lo, s.hi, s.kind) == (0.0, 1.0, "bool")
        else:
            assert s.lo == meta.get("ge", meta.get("gt")) and s.lo_open == ("gt" in meta), s.id
            assert s.hi == meta.get("le", meta.get("lt")) and s.hi_open == ("lt" in meta), s.id
            if s.scale == 1.0:
                assert s.unit == info.json_schema_extra["unit"], s.id
        v = CFG
        for part in s.path:
            v = getattr(v, part)
        assert t.value(s.id) == pytest.approx(float(v) * s.scale, rel=1e-11), s.id  # 12 digits
    rate = t.spec("HDG_RATE_DPS")
    assert t.value("HDG_RATE_DPS") == 0.8 and rate.hi == 4.0 and rate.unit == "deg/s"
    rud = t.spec("CID_RUDDER_DEG")
    assert rud.unit == "deg" and rud.param_hi == pytest.approx(math.degrees(0.5236), rel=1e-9)
    assert t.value("CID_RUDDER_DEG") == pytest.approx(math.degrees(CFG.mission.current_id_rudder_rad))


def test_values_refused_name_the_id_the_value_and_the_range() -> None:
    t = ParamTable.from_config(CFG)
    cases = {("HDG_RATE_DPS", 5.0): "(0, 4] deg/s", ("HDG_RATE_DPS", 0.0): "(0, 4] deg/s",
             ("FS_GCS_ACTION", 1.5): "[0, 2]", ("FS_GCS_ACTION", 3.0): "[0, 2]", ("CID_ENABLE", 2.0): "0 or 1",
             ("CID_ENABLE", 0.5): "0 or 1", ("FS_GCS_TIMEOUT_S", 0.5): "[1, 600] s",
             ("HDG_KP", math.nan): "[0, 1000]", ("DEPTH_MAX_M", math.inf): "(0, 10] m",
             ("CID_RUDDER_DEG", 31.0): "deg"}
    for (pid, v), rng in cases.items():
        with pytest.raises(ParamError) as e:
            t.check(pid, v)
        msg = str(e.value)
        assert pid in msg and rng in msg and f"{v:g}" in msg, msg
    with pytest.raises(ParamError, match="unknown parameter 'NOPE'"):
        t.check("NOPE", 1.0)


def test_accepted_values_are_config_overrides_the_schema_takes() -> None:
    """GIVEN accepted values WHEN turned into overrides THEN app.config.replace takes them (scaled, integer and
    boolean ones as the config's types), and every present value round-trips to the same config."""
    t = ParamTable.from_config(CFG)
    assert t.check("CID_RUDDER_DEG", 20.0) == {"mission": {"current_id_rudder_rad": pytest.approx(math.radians(20))}}
    assert t.check("FS_GCS_ACTION", 2.0) == {"links": {"gcs": {"failsafe_action": 2}}}
    assert t.check("CID_ENABLE", 0.0) == {"mission": {"current_id_enable": False}}
    new = cfg_replace(CFG, overrides_for({"HDG_KP": 0.9, "CID_RUDDER_DEG": 20.0, "FS_GCS_ACTION": 1.0}))
    assert new.control.heading.kp == 0.9 and new.links.gcs.failsafe_action == 1
    assert ParamTable.from_config(new).value("CID_RUDDER_DEG") == 20.0  # served as set, not 20.000000000000004
    same = config_with_params(CFG, t.values())
    assert ParamTable.from_config(same).values() == pytest.approx(t.values(), rel=1e-12)


def test_values_through_float32_are_taken_as_typed() -> None:
    """GIVEN values that crossed a REAL32 field WHEN checked THEN 0.6 is 0.6, and a value served at a bound
    comes back accepted at that bound."""
    t = ParamTable.from_config(CFG)
    assert shortest_float32(f32(0.6)) == 0.6 and shortest_float32(f32(7.3)) == 7.3
    for pid in ("CID_RUDDER_DEG", "ABORT_PLANE_DEG", "DEP_PMAX_DEG"):
        s = t.spec(pid)
        for bound, closed in ((s.param_lo, not s.lo_open), (s.param_hi, not s.hi_open)):
            if bound is not None and closed:
                t.check(pid, shortest_float32(f32(bound)))


def test_parameter_file_round_trip_and_restart(tmp_path: Path) -> None:
    """GIVEN values written to the parameter file WHEN read back at a restart THEN the config carries them, the
    write left no temporary file, and a missing file is no parameters."""
    path = tmp_path / "sub" / "params.toml"
    assert read_param_file(path) == {}
    t = ParamTable.from_config(CFG)
    t.set("HDG_KP", 0.75)
    t.set("CID_RUDDER_DEG", 22.5)
    write_param_file(path, t.values())
    assert read_param_file(path) == t.values()
    assert [p.name for p in path.parent.iterdir()] == ["params.toml"]
    restarted = config_with_params(load_config(), read_param_file(path))
    t2 = ParamTable.from_config(restarted)
    assert t2.value("HDG_KP") == 0.75 and t2.value("CID_RUDDER_DEG") == 22.5
    assert restarted.control.heading.kp == 0.75


def test_a_bad_parameter_file_is_refused_naming_the_file_the_id_and_the_range(tmp_path: Path) -> None:
    path = tmp_path / "params.toml"
    path.write_text("HDG_KP = 0.7\nHDG_RATE_DPS = 9.0\n")
    with pytest.raises(ParamError) as e:
        read_param_file(path)
    assert str(path) in str(e.value) and "HDG_RATE_DPS" in str(e.value) and "(0, 4] deg/s" in str(e.value)
    path.write_text("HDG_KP = 0.7\nVEHICLE_MASS = 3\n")
    with pytest.raises(ParamError, match="unknown parameter 'VEHICLE_MASS'") as e:
        read_param_file(path)
    assert str(path) in str(e.value)
    path.write_text("HDG_KP = \n")
    with pytest.raises(ParamError, match="not valid TOML"):
        read_param_file(path)

"""Security of the ground-station link without sockets: the signing key file and its refusals, the signing
timestamp across restarts, mission writes from a system not allowed, and no parameter that can reach a file
path, a URI, the link's own settings or the model (docs/ground-station.md). The signing on real UDP sockets:
tests/system/test_gcs_signing_udp.py."""

from __future__ import annotations

import asyncio
import hashlib
import typing
from pathlib import Path

import pytest
from mavlink_loopback import Stack, mission_item_int, serving
from pydantic import BaseModel
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app import params as params_module
from app.config import Config, load_config
from app.mission_files import waypoint
from app.vehicle import UploadMission
from drivers.mavlink_signing import (
    KEY_LEN,
    STATE_FILE_NAME,
    TIMESTAMP_UNITS_PER_S,
    MavlinkSigning,
    Refusal,
    SigningKeyError,
    load_key,
    wall_timestamp,
)

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
DAY_S = 86400.0


def test_key_file_a_passphrase_as_mavproxy_hashes_it_or_32_raw_bytes(tmp_path: Path) -> None:
    """GIVEN key files WHEN read THEN a passphrase line (with or without its line end, even one that makes the
    file 32 bytes long) is its SHA-256, as MAVProxy's ``signing key``; 32 binary bytes are the key; the
    key length is pymavlink's SETUP_SIGNING.secret_key."""
    assert KEY_LEN == 32
    f = tmp_path / "k"
    for text in ("sea trial 7\n", "sea trial 7", "sea trial 7\r\n"):
        f.write_bytes(text.encode())
        assert load_key(f) == hashlib.sha256(b"sea trial 7").digest()
    f.write_bytes(b"x" * 31 + b"\n")  # 32 bytes, but a passphrase
    assert load_key(f) == hashlib.sha256(b"x" * 31).digest()
    raw = bytes(range(200, 232))
    f.write_bytes(raw)
    assert load_key(f) == raw


@pytest.mark.parametrize(("content", "why"), [
    (None, "not found"), (b"", "empty"), (b" \n", "empty"), (b"\x00\x01\xfe" * 5, "15 bytes"),
    (bytes(32), "all-zero"), (b"two\nlines\n", "not one line"),
])
def test_a_bad_key_file_is_refused_naming_the_file_and_why(tmp_path: Path, content: bytes | None,
                                                           why: str) -> None:
    f = tmp_path / "vehicle.key"
    if content is not None:
        f.write_bytes(content)
    with pytest.raises(SigningKeyError) as e:
        load_key(f)
    assert str(f) in str(e.value) and why in str(e.value)


def test_the_signing_timestamp_never_goes_back_across_restarts(tmp_path: Path, caplog: pytest.LogCaptureFixture
                                                               ) -> None:
    """GIVEN a vehicle that signed and heard a ground station, saved its state and restarts with its clock a day
    in the past (a companion computer without a real-time clock) THEN its first timestamp is beyond every one
    it sent, the ground station's old frames are replays; an unreadable state file is said and the wall clock
    is the start; with a correct clock the start is the wall clock."""
    state = tmp_path / STATE_FILE_NAME
    now = [1.75e9]
    key = bytes(range(32))
    s1 = MavlinkSigning(key, state_file=state, clock=lambda: now[0])
    sent = [s1.next_timestamp() for _ in range(1000)]
    assert sent == sorted(set(sent)) and sent[0] == wall_timestamp(now[0])
    s1.streams[(1, 255, 190)] = sent[-1] - 5  # a stream heard
    s1.save()
    now[0] -= DAY_S
    s2 = MavlinkSigning(key, state_file=state, clock=lambda: now[0])
    assert s2.next_timestamp() > sent[-1]
    assert s2.streams == {(1, 255, 190): sent[-1] - 5}
    now[0] += 2 * DAY_S  # clock right again: the wall clock leads
    assert MavlinkSigning(key, state_file=state, clock=lambda: now[0]).timestamp == wall_timestamp(now[0])
    state.write_text("{not json")
    s3 = MavlinkSigning(key, state_file=state, clock=lambda: now[0])
    assert s3.timestamp == wall_timestamp(now[0]) and "unreadable" in caplog.text


def test_the_checks_refuse_in_the_specs_order() -> None:
    """GIVEN frames built by pymavlink WHEN checked THEN an unsigned command is UNSIGNED (accepted when signing
    is not required), an unsigned RADIO_STATUS passes, a bad signature never creates or moves a stream, a
    replay is a REPLAY, a new stream a minute and more behind is TOO_OLD, a MAVLink 1 frame is unsigned."""
    key, wrong = bytes(range(32)), bytes(range(1, 33))
    t0 = 1.75e9
    sig = MavlinkSigning(key, clock=lambda: t0)

    def frame(k: bytes | None, ts: int = 0, link: int = 1, msg: typing.Any = None, v1: bool = False) -> bytes:
        m = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        if k is not None:
            m.signing.secret_key, m.signing.sign_outgoing, m.signing.link_id, m.signing.timestamp = k, True, link, ts
        msg = msg or mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        return bytes(msg.pack(m, force_mavlink1=v1))

    now = wall_timestamp(t0)
    assert sig.check(frame(None)) is Refusal.UNSIGNED
    assert sig.check(frame(None, v1=True)) is Refusal.UNSIGNED
    assert sig.check(frame(None, msg=mavlink.MAVLink_radio_status_message(200, 190, 100, 5, 5, 0, 0))) is None
    assert sig.check(frame(wrong, now + 10**9)) is Refusal.BAD_SIGNATURE and not sig.streams
    assert sig.check(frame(key, now)) is None and sig.streams == {(1, 255, 190): now}
    assert sig.check(frame(key, now)) is Refusal.REPLAY
    assert sig.check(frame(key, now + 1)) is None
    late = now - 61 * TIMESTAMP_UNITS_PER_S
    assert sig.check(frame(key, late, link=2)) is Refusal.TOO_OLD
    assert sig.check(frame(key, now - 59 * TIMESTAMP_UNITS_PER_S, link=2)) is None  # within the minute
    assert MavlinkSigning(key, require_signed=False, clock=lambda: t0).check(frame(None)) is None


def test_mission_writes_from_a_system_not_allowed_are_ignored_and_counted() -> None:
    """GIVEN a ground station not in links.gcs.allowed_sysids WHEN it uploads a mission (MISSION_COUNT,
    MISSION_ITEM_INT) and clears it THEN no MISSION_REQUEST_INT or MISSION_ACK answers it, the mission held
    stays, and each message is counted as an ignored command."""
    async def scenario() -> None:
        s = Stack(CFG, gcs_sysid=77)
        gcs = s.gcs[0]
        lat, lon = CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg
        held = (waypoint(0, lat + 0.003, lon, 2.0), waypoint(1, lat + 0.006, lon, 2.0))
        assert s.vehicle.apply(UploadMission(held, source="test")).accepted
        before = s.vehicle.mission_items  # as the vehicle holds them (placed on its plane)
        async with serving(s.service):
            await gcs.expect("HEARTBEAT")
            gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
            gcs.send(mission_item_int(0, lat + 0.001, lon, 2.0))
            gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
            await asyncio.sleep(0.2)
            for name in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                assert not gcs.matching(name, start=0), name
            assert s.vehicle.mission_items == before and len(before) == 2 and s.service.stats.ignored_commands == 3
            assert s.service.stats.mission.uploads == 0 and s.service.stats.ignored_sysids[77] >= 3
        s.close()

    asyncio.run(asyncio.wait_for(scenario(), 10.0))


def _is_text(ann: typing.Any) -> bool:
    """A str anywhere in a field's type (str, str | None, tuple[str, ...], Literal of strings)."""
    if ann is str:
        return True
    if typing.get_origin(ann) is typing.Literal:
        return any(isinstance(a, str) for a in typing.get_args(ann))
    return any(_is_text(a) for a in typing.get_args(ann))


def _walk(path: tuple[str, ...]) -> typing.Any:
    """The schema field at ``path``, walked from app/config.py's Config (independently of app/params.py)."""
    cls: typing.Any = Config
    for part in path[:-1]:
        cls = cls.model_fields[part].annotation
        assert isinstance(cls, type) and issubclass(cls, BaseModel), path
    return cls.model_fields[path[-1]]


FORBIDDEN_WORDS = ("path", "uri", "file", "key", "signing", "sysid", "compid", "port")


def test_no_parameter_reaches_a_path_a_uri_the_link_settings_or_the_model() -> None:
    """GIVEN app/params.py's table WHEN each entry is walked down app/config.py's schema THEN none is a text field
    (paths, URIs, names, literals), none has a path, URI, file, key, signing, sysid or port in its key, none is
    in a FORBIDDEN_SECTIONS section (the model, the environment, the sensors, the simulation); and the
    table's builder refuses such an entry outright."""
    rows = params_module._TABLE
    assert len(rows) == len(params_module.SPECS) > 20
    for pid, key, _, _ in rows:
        path = tuple(key.split("."))
        info = _walk(path)
        assert not _is_text(info.annotation), (pid, key, info.annotation)
        assert info.annotation in (float, int, bool), (pid, key)
        assert not any(w in part for part in path for w in FORBIDDEN_WORDS), (pid, key)
        assert path[0] not in params_module.FORBIDDEN_SECTIONS, (pid, key)
    assert {"vehicle", "environment", "sensors", "sim"} <= set(params_module.FORBIDDEN_SECTIONS)
    for key in ("links.gcs.param_file", "links.gcs.signing_key_file", "links.mti_uri", "vehicle.hull.length_m",
                "sensors.gps.hdop", "links.gcs.allowed_sysids", "vehicle.name"):
        with pytest.raises(ValueError):
            params_module._spec("X", key, 1.0, "")

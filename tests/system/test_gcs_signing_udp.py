"""MAVLink 2 signing on the ground-station face, on real UDP sockets on 127.0.0.1: the vehicle's GcsService on a
signed MavlinkLink, ground stations that are pymavlink connections with pymavlink's own signing (what MAVProxy's
``signing key`` uses) or none, and ``hrc-auv gcs --signing-key``. A signed ground station commands the vehicle;
an unsigned one, one with the wrong key, a replayed frame and a stale new stream are refused, counted, said once
per burst and never answered; what the vehicle sends verifies with the key; signing off is as before."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from test_mavlink_link import free_port

from app.config import load_config
from app.params import ParamTable
from app.root import App
from app.services.bus import Bus
from app.services.gcs import GcsService
from app.startup import AppError
from drivers.mavlink_link import MavlinkLink
from drivers.mavlink_signing import (
    SIGNATURE_LEN,
    TIMESTAMP_LEN,
    TIMESTAMP_UNITS_PER_S,
    MavlinkSigning,
    frame_fields,
    key_from_passphrase,
    wall_timestamp,
)
from tests.unit.mavlink_loopback import TickVehicle, serving
from tools.cli import main as cli_main
from tools.gcs import GcsClient, GcsTimeoutError

mav = mavutil.mavlink
PASSPHRASE = "the sea is wide"
KEY = key_from_passphrase(PASSPHRASE)
WRONG_KEY = key_from_passphrase("the sea is narrow")
CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = mav.MAV_RESULT_ACCEPTED
QUIET_S = 0.5  # how long a refused command is given to (not) get an answer


class Vehicle:
    """The ground-station face on one real UDP link, in this event loop, in front of a real VehicleTick."""

    def __init__(self, uri: str, signing: MavlinkSigning | None) -> None:
        self.bus = Bus()
        self.vehicle = TickVehicle(CFG, self.bus)
        g = CFG.links.gcs
        self.signing = signing
        self.link = MavlinkLink(uri, source_system=g.sysid, source_component=g.compid, name="gcs", signing=signing)
        self.service = GcsService(self.vehicle, [self.link], self.bus, CFG, ParamTable.from_config(CFG), None,
                                  signing=signing)

    @property
    def refused(self) -> dict[str, int]:
        return self.link.stats.signing_refused


@contextlib.asynccontextmanager
async def vehicle_on(uri: str, signing: MavlinkSigning | None) -> AsyncIterator[Vehicle]:
    v = Vehicle(uri, signing)
    async with v.link, serving(v.service):
        yield v


class Peer:
    """A ground station: a pymavlink udpout connection to the vehicle's udpin port, signing with ``key`` (none:
    unsigned), read without blocking the loop. Everything it accepts is kept in ``received``."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255, link_id: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=mav.MAV_COMP_ID_MISSIONPLANNER)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=link_id)
        self.received: list[Any] = []

    def close(self) -> None:
        self.conn.close()

    def send(self, msg: Any) -> bytes:
        """Send (signed when keyed); the frame's bytes, for a replay."""
        self.conn.mav.send(msg)
        return bytes(msg.get_msgbuf())

    def write(self, frame: bytes) -> None:
        self.conn.write(frame)

    def command(self, command: int, *params: float) -> bytes:
        p = [*params] + [0.0] * (7 - len(params))
        return self.send(self.conn.mav.command_long_encode(1, 1, command, 0, *p))

    def heartbeat(self) -> None:
        self.send(self.conn.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    async def expect(self, name: str, cond: Callable[[Any], bool] | None = None, timeout_s: float = 2.0,
                     start: int = 0) -> Any | None:
        """The first ``name`` received at or after index ``start`` within ``timeout_s``, else None."""
        deadline = time.monotonic() + timeout_s
        while True:
            for m in self.received[start:]:
                if m.get_type() == name and (cond is None or cond(m)):
                    return m
            if time.monotonic() >= deadline:
                return None
            await self.drain()
            await asyncio.sleep(0.01)

    async def drain(self) -> None:
        while (m := self.conn.recv_msg()) is not None:
            if m.get_type() != "BAD_DATA":
                self.received.append(m)

    def texts(self) -> list[str]:
        """The STATUSTEXTs received, MAVLink 2 chunks (one id, the last shorter than 50 bytes) joined."""
        out: list[str] = []
        parts: dict[int, list[str]] = {}
        for m in self.received:
            if m.get_type() == "STATUSTEXT":
                parts.setdefault(m.id, []).append(m.text)
                if m.id == 0 or len(m.text) < 50:
                    out.append("".join(parts.pop(m.id)))
        return out

    async def expect_text(self, word: str, timeout_s: float = 2.0) -> str | None:
        deadline = time.monotonic() + timeout_s
        while not (found := [t for t in self.texts() if word in t]) and time.monotonic() < deadline:
            await self.drain()
            await asyncio.sleep(0.01)
        return found[0] if found else None


@contextlib.contextmanager
def peers(*made: Peer) -> Any:
    try:
        yield made
    finally:
        for p in made:
            p.close()


def signed_arm(key: bytes, link_id: int, timestamp: int) -> bytes:
    """An ARM from 255/190 signed by pymavlink with this key, link id and timestamp."""
    m = mav.MAVLink(None, srcSystem=255, srcComponent=mav.MAV_COMP_ID_MISSIONPLANNER)
    m.signing.secret_key, m.signing.sign_outgoing = key, True
    m.signing.link_id, m.signing.timestamp = link_id, timestamp
    return bytes(mav.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(m))


def run(coro_fn: Callable[[], Any], timeout_s: float = 20.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


async def armed_by(peer: Peer, arm: float = 1.0) -> Any | None:
    """The COMMAND_ACK of an arm (or disarm) sent by ``peer``, or None when none came."""
    mark = len(peer.received)
    peer.command(ARM, arm)
    return await peer.expect("COMMAND_ACK", lambda m: m.command == ARM, start=mark)


def test_a_signed_ground_station_commands_and_everything_the_vehicle_sends_verifies() -> None:
    """GIVEN a vehicle with a key and a ground station with the same passphrase WHEN it arms THEN ACCEPTED and
    armed; every frame the vehicle sent it is signed, its signature is SHA-256(key + frame)[:6] (checked here
    by hand, and by pymavlink on receipt), its timestamps rise and sit at the wall clock (10 us since 2015)."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(f"udpin:127.0.0.1:{port}", MavlinkSigning(KEY)) as v:
            with peers(Peer(port, KEY)) as (gcs,):
                gcs.heartbeat()
                assert await gcs.expect("HEARTBEAT") is not None
                ack = await armed_by(gcs)
                assert ack is not None and ack.result == ACCEPTED and v.vehicle.tick.armed
                await gcs.expect("HEARTBEAT", lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                now = wall_timestamp(time.time())
                stamps = []
                for m in gcs.received:
                    buf = bytes(m.get_msgbuf())
                    assert m.get_signed() and frame_fields(buf)[3], m
                    assert hashlib.sha256(KEY + buf[:-SIGNATURE_LEN]).digest()[:SIGNATURE_LEN] == buf[-SIGNATURE_LEN:]
                    assert buf[-13] == v.link.link_id
                    stamps.append(int.from_bytes(buf[-12:-12 + TIMESTAMP_LEN], "little"))
                assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
                assert abs(stamps[-1] - now) < 5 * TIMESTAMP_UNITS_PER_S
                assert not v.refused and v.service.stats.commands["ACCEPTED"] == 1

    run(scenario)


def test_unsigned_and_wrongly_signed_are_refused_counted_and_said_once_per_burst() -> None:
    """GIVEN a signed vehicle WHEN an unsigned ground station (255) and one with the wrong key (245) arm and
    set a parameter, again and again THEN no COMMAND_ACK or PARAM_VALUE for them, not armed, HDG_KP unchanged;
    the link counts them by reason and sender, GcsStats too; the signed station gets one STATUSTEXT for the
    burst, not one per message; its heartbeats alone keep the GCS link (the strangers' never count); an
    unsigned RADIO_STATUS (the radio's) is let in; SETUP_SIGNING is refused with a STATUSTEXT."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(f"udpin:127.0.0.1:{port}", MavlinkSigning(KEY)) as v:
            with peers(Peer(port), Peer(port, WRONG_KEY, sysid=245), Peer(port, KEY)) as (bare, wrong, good):
                good.heartbeat()
                assert await good.expect("HEARTBEAT") is not None
                kp = v.service.params.value("HDG_KP")
                for _ in range(5):
                    for p in (bare, wrong):
                        p.heartbeat()
                        p.command(ARM, 1.0)
                        p.send(p.conn.mav.param_set_encode(1, 1, b"HDG_KP", 0.9, mav.MAV_PARAM_TYPE_REAL32))
                    await asyncio.sleep(0.05)
                for p in (bare, wrong):
                    assert await p.expect("COMMAND_ACK", timeout_s=QUIET_S) is None
                    assert await p.expect("PARAM_VALUE", timeout_s=0.0) is None
                assert not v.vehicle.tick.armed and v.service.params.value("HDG_KP") == kp
                assert v.refused["unsigned"] == 15 and v.refused["bad_signature"] == 15, v.refused
                assert v.link.stats.signing_refused_sysids == {255: 15, 245: 15}
                text = await good.expect_text("signing: refused")
                assert text is not None and "from system(s) 245, 255" in text, text
                st = v.service.stats
                assert st.signing_refused == {"unsigned": 15, "bad_signature": 15}
                assert st.signing_refused_sysids == {255: 15, 245: 15}
                assert st.commands.total() == 0 and st.received == 1  # only the good heartbeat got through
                # more refusals within the period: counted at once, said at the next period, not per message
                bare.command(ARM, 1.0)
                await asyncio.sleep(0.3)
                await good.drain()
                assert st.signing_refused["unsigned"] == 16
                assert sum("signing: refused" in t for t in good.texts()) == 1  # < SIGNING_TEXT_PERIOD_S on
                # the radio's own unsigned report is let in; SETUP_SIGNING over the link is refused
                bare.send(bare.conn.mav.radio_status_encode(200, 190, 100, 5, 5, 0, 0))
                good.send(good.conn.mav.setup_signing_encode(1, 1, [0] * 32, 0))
                assert await good.expect_text("SETUP_SIGNING refused") is not None
                assert v.link.stats.unsigned_accepted == 1 and st.setup_signing_refused == 1
                assert v.service.summary()["signing_refused"] == {"unsigned": 16, "bad_signature": 15}

    run(scenario)


def test_replays_stale_streams_and_forged_timestamps_are_refused_and_lock_nobody_out() -> None:
    """GIVEN a signed ground station that armed and disarmed WHEN its ARM frame is sent again byte for byte
    THEN refused as a replay (no ACK, still disarmed); a correctly signed frame of a new stream two minutes old
    is refused as too old; a frame with a bad signature and the largest timestamp does not move the station's
    stream (pymavlink's own check would have: the next real command would then be refused), so its next
    command is ACCEPTED."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(f"udpin:127.0.0.1:{port}", MavlinkSigning(KEY)) as v:
            with peers(Peer(port, KEY, link_id=3)) as (gcs,):
                arm_frame = gcs.command(ARM, 1.0)
                assert await gcs.expect("COMMAND_ACK", lambda m: m.result == ACCEPTED) is not None
                mark = len(gcs.received)
                gcs.command(ARM, 0.0)
                assert await gcs.expect("COMMAND_ACK", start=mark) is not None and not v.vehicle.tick.armed
                mark = len(gcs.received)
                gcs.write(arm_frame)  # the replay
                stale = wall_timestamp(time.time() - 120.0)
                gcs.write(signed_arm(KEY, link_id=9, timestamp=stale))  # a new stream, too old
                gcs.write(signed_arm(WRONG_KEY, link_id=3, timestamp=(1 << 48) - 2))  # forged, on gcs's stream
                assert await gcs.expect("COMMAND_ACK", timeout_s=QUIET_S, start=mark) is None
                assert not v.vehicle.tick.armed
                assert v.refused == {"replay": 1, "too_old": 1, "bad_signature": 1}, v.refused
                assert await armed_by(gcs) is not None and v.vehicle.tick.armed  # not locked out

    run(scenario)


def test_signing_off_is_as_before() -> None:
    """GIVEN no key (links.gcs.signing_key_file empty) WHEN an unsigned ground station arms THEN ACCEPTED, the
    vehicle's frames are unsigned MAVLink 2, nothing is refused or counted as signing."""
    port = free_port()

    async def scenario() -> None:
        assert MavlinkSigning.from_config(CFG.links.gcs, "out/params.toml") is None
        async with vehicle_on(f"udpin:127.0.0.1:{port}", None) as v:
            with peers(Peer(port)) as (gcs,):
                ack = await armed_by(gcs)
                assert ack is not None and ack.result == ACCEPTED and v.vehicle.tick.armed
                assert all(not frame_fields(bytes(m.get_msgbuf()))[3] for m in gcs.received)
                assert bytes(gcs.received[0].get_msgbuf())[0] == mav.PROTOCOL_MARKER_V2
                st = v.link.stats
                assert not st.signing_refused and st.unsigned_accepted == 0 and st.bad_frames == 0
                assert v.service.summary()["signing"] is False and not v.service.stats.signing_refused

    run(scenario)


def test_gcs_client_and_the_cli_talk_to_a_signed_vehicle_with_its_key_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN a signed vehicle sending to udpout WHEN ``GcsClient(signing_key=...)`` and ``hrc-auv gcs params
    --signing-key FILE`` (the passphrase in a file) connect THEN they read and set parameters; with the wrong key
    the client never sees a verified HEARTBEAT (connect times out); a key file that is not one is refused with
    exit 2 naming it."""
    port = free_port()
    key_file = tmp_path / "gcs.key"
    key_file.write_text(PASSPHRASE + "\n")
    bad_file = tmp_path / "bad.key"
    bad_file.write_bytes(b"\x00\xff" * 7)

    def with_client(key: bytes) -> float:
        with GcsClient(f"udpin:127.0.0.1:{port}", signing_key=key, timeout_s=0.5) as c:
            c.connect(timeout_s=3.0)
            return c.param_set("HDG_KP", 0.7)

    def wrong_client() -> None:
        with GcsClient(f"udpin:127.0.0.1:{port}", signing_key=WRONG_KEY) as c, \
                pytest.raises(GcsTimeoutError):
            c.connect(timeout_s=1.0)

    async def cli(*argv: str) -> tuple[int, str, str]:
        """``hrc-auv gcs params ...`` as the command line runs it (its main, in a thread: it blocks)."""
        rc = await asyncio.to_thread(cli_main, ["gcs", "params", *argv])
        out, err = capsys.readouterr()
        return rc, out, err

    async def scenario() -> None:
        async with vehicle_on(f"udpout:127.0.0.1:{port}", MavlinkSigning(KEY)) as v:
            assert await asyncio.to_thread(with_client, KEY) == pytest.approx(0.7)
            await asyncio.to_thread(wrong_client)
            assert v.refused.get("bad_signature", 0) >= 1  # the wrong client's heartbeats
            rc, out, err = await cli("--link", f"udpin:127.0.0.1:{port}", "--signing-key", str(key_file),
                                     "--connect-timeout-s", "5")
            assert rc == 0 and "HDG_KP" in out, err
            rc, _, err = await cli("--signing-key", str(bad_file))
            assert rc == 2 and str(bad_file) in err and "32 bytes" in err

    run(scenario, 40.0)


def test_the_app_refuses_a_bad_key_file_at_start(tmp_path: Path) -> None:
    """GIVEN links.gcs.signing_key_file naming a missing file, then a 5-byte binary file WHEN the app starts THEN
    it stops before opening anything with an AppError naming the file and the reason."""
    for content, why in ((None, "not found"), (b"\x01\x02\x03\x04\xff", "5 bytes")):
        key = tmp_path / "vehicle.key"
        if content is not None:
            key.write_bytes(content)
        cfg = load_config(profiles=["sitl"], overrides={"links": {"gcs": {"signing_key_file": str(key)}}})
        app = App(cfg, run_dir=tmp_path, strategies=("mains",), params=ParamTable.from_config(cfg),
                  param_file=tmp_path / "params.toml")
        with pytest.raises(AppError) as e:
            asyncio.run(app.run())
        assert str(key) in str(e.value) and why in str(e.value)

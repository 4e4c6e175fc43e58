"""In-memory MAVLink for the ground-station face's unit tests: a link pair with the MavlinkLink API, a scripted
ground station on one end, and a VehicleView backed by a real VehicleTick.

``loopback_pair()`` gives two ``LoopbackLink`` ends: ``send(msg)`` packs with pymavlink into MAVLink 2 bytes
(each end with its own sysid, compid and sequence) and the other end parses them with pymavlink, one event-loop
turn later, like a datagram. Knobs on the sending end: ``drop_if`` (the packet is lost), ``duplicate_if`` (it
arrives twice), ``hold_if`` (it arrives after the next packet: reordering) and ``connected = False`` (everything
lost: a cut link). Nothing of the protocol is mocked: the service under test sees real pymavlink messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Iterable
from typing import Any

import drivers  # noqa: F401  (MAVLink 2)
from app.config import Config
from app.params import ParamTable
from app.services.bus import Bus, Topic
from app.services.gcs import GcsService
from app.services.status import DeviceHealth, VehicleStatus
from app.vehicle import EventResult, TickOutput, VehicleEvent, VehicleTick
from drivers.mavlink_link import LinkStats, message_filter
from drivers.subscription import Subscription
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GpsFix, ImuSample, MissionItem

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

Pred = Callable[[Any], bool]


class LoopbackLink:
    """One end of an in-memory MAVLink link (the part of ``drivers.mavlink_link.MavlinkLink`` the services use)."""

    def __init__(self, uri: str, source_system: int, source_component: int) -> None:
        self.uri = uri
        self.source_system = source_system
        self.source_component = source_component
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.peer: LoopbackLink | None = None
        self.stats = LinkStats()
        self.connected = True
        self.drop_if: Pred | None = None
        self.duplicate_if: Pred | None = None
        self.hold_if: Pred | None = None
        self.dropped = 0
        self._held: list[bytes] = []
        self._subs: list[Subscription[Any]] = []

    def send(self, msg: Any) -> bool:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.sent += 1
        if not self.connected or (self.drop_if is not None and self.drop_if(msg)):
            self.dropped += 1
            return True  # sent, and lost on the way
        if self.hold_if is not None and self.hold_if(msg):
            self._held.append(buf)
            return True
        copies = 2 if self.duplicate_if is not None and self.duplicate_if(msg) else 1
        for _ in range(copies):
            self._deliver(buf)
        held, self._held = self._held, []
        for b in held:
            self._deliver(b)
        return True

    def _deliver(self, buf: bytes) -> None:
        peer = self.peer
        if peer is not None:
            asyncio.get_running_loop().call_soon(peer._feed, buf)

    def _feed(self, buf: bytes) -> None:
        for msg in self.mav.parse_buffer(buf) or []:
            if msg.get_type() == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            self.stats.received += 1
            for sub in list(self._subs):
                sub.offer(msg)

    def subscribe(self, types: Iterable[str] | str | None = None, *, sysid: int | None = None,
                  compid: int | None = None, maxsize: int = 256) -> Subscription[Any]:
        sub: Subscription[Any] = Subscription(message_filter(types, sysid, compid), maxsize, self._subs.remove)
        self._subs.append(sub)
        return sub

    def close(self) -> None:
        for sub in list(self._subs):
            sub.close()


def loopback_pair(vehicle: tuple[int, int] = (1, 1), gcs: tuple[int, int] = (255, 190),
                  uri: str = "loop:gcs") -> tuple[LoopbackLink, LoopbackLink]:
    """(the vehicle's end, the ground station's end)."""
    a = LoopbackLink(uri, *vehicle)
    b = LoopbackLink(uri + "-peer", *gcs)
    a.peer, b.peer = b, a
    return a, b


def once(pred: Pred) -> Pred:
    """A knob predicate that fires on the first message matching ``pred`` only."""
    fired = False

    def p(msg: Any) -> bool:
        nonlocal fired
        if not fired and pred(msg):
            fired = True
            return True
        return False

    return p


def is_type(name: str, **fields: Any) -> Pred:
    return lambda m: m.get_type() == name and all(getattr(m, k) == v for k, v in fields.items())


# --------------------------------------------------------------------------------------------------
# A scripted ground station
# --------------------------------------------------------------------------------------------------


class Gcs:
    """The ground-station end: sends what QGC / MAVProxy / MAVSDK send, keeps everything received.

    ``expect`` looks at what arrived since the last ``send`` (so a fast answer is never missed)."""

    def __init__(self, link: LoopbackLink, target: tuple[int, int] = (1, 1)) -> None:
        self.link = link
        self.target_system, self.target_component = target
        self.received: list[Any] = []
        self.mark = 0
        self._sub = link.subscribe(maxsize=100000)
        self._arrived = asyncio.Event()
        self._pump = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        async for m in self._sub:
            self.received.append(m)
            self._arrived.set()

    def close(self) -> None:
        self._pump.cancel()
        self._sub.close()

    def send(self, msg: Any) -> None:
        self.mark = len(self.received)
        self.link.send(msg)

    def heartbeat(self) -> None:
        self.link.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                         mavlink.MAV_STATE_ACTIVE, 3))

    def matching(self, name: str, cond: Pred | None = None, start: int | None = None) -> list[Any]:
        s = self.mark if start is None else start
        return [m for m in self.received[s:] if m.get_type() == name and (cond is None or cond(m))]

    async def expect(self, name: str, cond: Pred | None = None, timeout_s: float = 2.0,
                     start: int | None = None) -> Any:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            found = self.matching(name, cond, start)
            if found:
                return found[0]
            remaining = deadline - loop.time()
            if remaining <= 0:
                seen = sorted({m.get_type() for m in self.received[self.mark if start is None else start:]})
                raise AssertionError(f"no {name} within {timeout_s} s; received meanwhile: {seen}")
            self._arrived.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    async def next_of(self, names: Iterable[str], cursor: int, timeout_s: float = 2.0) -> tuple[Any, int]:
        """The first message of these types at or after ``cursor`` in ``received``, and the cursor past it."""
        wanted = set(names)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            for i in range(cursor, len(self.received)):
                if self.received[i].get_type() in wanted:
                    return self.received[i], i + 1
            cursor = len(self.received)
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise AssertionError(f"no {sorted(wanted)} within {timeout_s} s")
            self._arrived.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    def texts(self, start: int | None = None) -> list[str]:
        """STATUSTEXTs received since ``start`` (default: the last send), chunks joined (MAVLink 2: a text of
        chunks shares an id; the last chunk is shorter than 50 bytes)."""
        out: list[str] = []
        parts: dict[int, list[str]] = {}
        for m in self.received[self.mark if start is None else start:]:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id == 0:
                out.append(m.text)
                continue
            parts.setdefault(m.id, []).append(m.text)
            if len(m.text) < 50:
                out.append("".join(parts.pop(m.id)))
        return out

    async def expect_text(self, cond: Callable[[str], bool], timeout_s: float = 2.0,
                          start: int | None = None) -> str:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            found = [t for t in self.texts(start) if cond(t)]
            if found:
                return found[0]
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise AssertionError(f"no such STATUSTEXT within {timeout_s} s; got {self.texts(start)}")
            self._arrived.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    def command_long(self, command: int, *params: float, target: tuple[int, int] | None = None) -> None:
        p = [*params] + [0.0] * (7 - len(params))
        ts, tc = target if target is not None else (self.target_system, self.target_component)
        self.send(mavlink.MAVLink_command_long_message(ts, tc, command, 0, *p))

    async def command(self, command: int, *params: float, timeout_s: float = 2.0) -> int:
        """COMMAND_LONG and its COMMAND_ACK's result."""
        self.command_long(command, *params)
        ack = await self.expect("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        self.mark = self.received.index(ack)  # what follows the answer: sent after the command took effect
        return int(ack.result)


# --------------------------------------------------------------------------------------------------
# The vehicle: a real VehicleTick behind the VehicleView protocol
# --------------------------------------------------------------------------------------------------


def imu_sample(t_s: float, heading_rad: float = 0.3) -> ImuSample:
    return ImuSample(t_s=t_s, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.01, pitch_rad=-0.02, heading_rad=heading_rad,
                     gyro_frd_radps=(0.0, 0.0, 0.001), accel_frd_mps2=(0.0, 0.0, -9.81))


class TickVehicle:
    """``VehicleView`` around a real ``VehicleTick`` (what app/services/nav.py does, without devices): events go
    to ``tick.apply``, the notices they make to ``Topic.NOTICE`` at once; ``step`` runs AHRS samples and
    publishes their mission transitions and reports on ``Topic.MISSION`` as the nav service does."""

    def __init__(self, cfg: Config, bus: Bus) -> None:
        self.tick = VehicleTick(cfg)
        self.bus = bus
        self.events: list[tuple[VehicleEvent, EventResult]] = []
        self.failsafe = ""
        self.gps: GpsFix | None = None
        self.battery_v = 24.5
        self._k = 0

    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.tick.mission_items

    def apply(self, event: VehicleEvent) -> EventResult:
        res = self.tick.apply(event)
        self.events.append((event, res))
        for n in self.tick.take_notices():
            self.bus.publish(Topic.NOTICE, n)
        return res

    def step(self, n: int = 1, *, fix: bool = False) -> TickOutput:
        """``n`` AHRS samples at 100 Hz; ``fix``: a GPS fix 100 m north-east of the origin with the first."""
        out: TickOutput | None = None
        for i in range(n):
            t = self._k * 0.01
            self._k += 1
            gps: tuple[GpsFix, ...] = ()
            if fix and i == 0:
                o = self.tick.origin
                lat, lon = o.to_geodetic(100.0, 100.0)
                self.gps = GpsFix(t_s=t, lat_deg=lat, lon_deg=lon, alt_m=0.5, fix_quality=1, num_sats=9, hdop=0.9,
                                  speed_mps=0.1, course_deg=45.0)
                gps = (self.gps,)
            out = self.tick.step(imu_sample(t), gps)
            m = out.mission
            if out.notices or (m is not None and (m.transitions or m.reports)):
                self.bus.publish(Topic.MISSION, out)
                for note in out.notices:
                    self.bus.publish(Topic.NOTICE, note)
        assert out is not None
        return out

    def status(self) -> VehicleStatus:
        tick = self.tick
        est = tick.estimate
        m = tick.last_mission
        up = DeviceHealth(present=True, enabled=True, healthy=True)
        o = tick.origin
        hlat, hlon = (o.to_geodetic(*tick.home) if tick.home is not None else (o.lat_deg, o.lon_deg))
        var = float(est.covariance[-1, -1]) if est is not None and est.covariance is not None else math.nan
        return VehicleStatus(
            t_s=tick.t_s, state=tick.state, armed=tick.armed, current_seq=m.current_seq if m is not None else -1,
            mission_count=len(tick.mission_items), estimate=est, imu=tick.last_imu, gps=self.gps,
            depth_m=tick.depth_m, command=tick.last_command, battery_v=self.battery_v, ahrs=up,
            gps_health=DeviceHealth(present=True, enabled=True, healthy=self.gps is not None),
            depth=DeviceHealth(present=True, enabled=True, healthy=False, detail="no depth reading"),
            autopilot=up, origin=Origin(o.lat_deg, o.lon_deg), home_lat_deg=hlat, home_lon_deg=hlon,
            failsafe=self.failsafe, current_speed_var_m2ps2=var)


class SkippingClock:
    """``time.monotonic()`` plus a skip: ``advance(s)`` makes ``s`` seconds pass at once for a service built with
    ``clock=`` (its timeouts, not the event loop's sleeps)."""

    def __init__(self) -> None:
        self.skipped_s = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.skipped_s

    def advance(self, seconds: float) -> None:
        self.skipped_s += seconds


@contextlib.asynccontextmanager
async def serving(service: Any) -> AsyncIterator[asyncio.Task[None]]:
    """``service.run()`` in a task for the block's duration; an exception it raised fails the test."""
    task = asyncio.get_running_loop().create_task(service.run())
    await asyncio.sleep(0)
    try:
        yield task
        if task.done():
            task.result()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


# --------------------------------------------------------------------------------------------------
# The whole stack of a test: config, bus, vehicle, the service on one or more loopback links
# --------------------------------------------------------------------------------------------------


class Stack:
    """A GcsService on loopback links in front of a TickVehicle (build it inside a running event loop)."""

    def __init__(self, cfg: Config, param_file: Any = None, n_links: int = 1, gcs_sysid: int = 255,
                 **service_kwargs: Any) -> None:
        self.cfg = cfg
        self.bus = Bus()
        self.vehicle = TickVehicle(cfg, self.bus)
        self.params = ParamTable.from_config(cfg)
        g = cfg.links.gcs
        pairs = [loopback_pair((g.sysid, g.compid), (gcs_sysid, 190), uri=f"loop:gcs{i}") for i in range(n_links)]
        self.links = [a for a, _ in pairs]
        self.peers = [b for _, b in pairs]
        self.service = GcsService(self.vehicle, self.links, self.bus, cfg, self.params, param_file, **service_kwargs)
        self.gcs = [Gcs(b, (g.sysid, g.compid)) for b in self.peers]

    def close(self) -> None:
        for g in self.gcs:
            g.close()


def mission_item_int(seq: int, lat_deg: float, lon_deg: float, depth_m: float, *, command: int = 16,
                     frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, params: tuple[float, ...] = (0.0, 0.0, 0.0,
                                                                                                     math.nan),
                     target: tuple[int, int] = (1, 1), mission_type: int = 0) -> Any:
    """A waypoint as QGroundControl sends it: frame 3, alt = -depth, a null (NaN) yaw."""
    return mavlink.MAVLink_mission_item_int_message(target[0], target[1], seq, frame, command, 0, 1, *params,
                                                    round(lat_deg * 1e7), round(lon_deg * 1e7), -depth_m,
                                                    mission_type)

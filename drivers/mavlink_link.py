"""One MAVLink 2 link (serial, UDP or TCP) driven by pymavlink from asyncio without blocking the loop.

The pymavlink connection (``mavutil.mavlink_connection``) is opened in an executor thread (a TCP connect or
a serial open may block) and then read only when the loop says its file descriptor is readable
(``loop.add_reader``): UDP and TCP sockets are non-blocking, the serial port is opened with ``timeout=0``
and written with ``write_timeout=0``. Received bytes go through pymavlink's parser with robust parsing:
a bad CRC or garbage becomes a counted BAD_DATA, never an exception. A TCP or serial link that drops is
reopened by ``run()``, the link's upkeep, which its owner runs in its TaskGroup; UDP has no connection to
lose. Link loss toward a *peer* (no heartbeat) is the job of the device class on top
(``drivers/autopilot.py``), which reads ``last_heard``.

MAVLink 2 signing (``signing=``, ``drivers/mavlink_signing.py``): what the link sends is signed by pymavlink
on the connection's own MAVLink object; what it receives is parsed by a second MAVLink object that has no key
(so pymavlink only frames it) and every frame is then checked by ``MavlinkSigning.check``: a refused one is
counted by reason and by sender (``LinkStats.signing_refused``) and reaches no subscriber, nor
``last_heard``. Without ``signing`` the link is what it always was.

Received messages reach consumers through ``subscribe()``: a bounded queue per subscriber
(``drivers.subscription.Subscription``), filtered by message type, source system and component, iterated
with ``async for``. When a slow subscriber's queue is full the oldest message is dropped and counted, so one
consumer cannot stall the link. A driver that must see a message before any task wakes (to stamp it on the
timeline it arrived on) ``listen()``s instead: its callback runs in the reader's own callback, as the message is parsed.

Wall clock: ``last_heard`` and the statistics' times are ``time.monotonic()`` seconds (timers facing
links are on the wall clock: docs/architecture.md, 'Timelines'), not the navigation timeline.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from drivers.mavframe import FramePacker
from drivers.mavlink_signing import MavlinkSigning, frame_fields
from drivers.subscription import Subscription, SubscriptionClosedError
from drivers.uri import Uri, UriKind, parse_uri

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

log = logging.getLogger(__name__)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before drivers set MAVLINK20
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)

_MAX_DATAGRAMS_PER_WAKEUP = 64  # drain a burst but give other callbacks their turn
_READ_CHUNK = 4096
_HEADER_LEN_V1 = 6
_MAX_OUT_BUFFER = 65536  # bytes queued toward a slow TCP / serial peer before frames are dropped


_PACKERS: dict[type, FramePacker | None] = {}  # per message class: its packer, None where pymavlink packs
_UNKNOWN = object()


def _packer_for(cls: type) -> FramePacker | None:
    """A message class's packer when its frames are MAVLink 2 (its dialect module's wire version), else None."""
    module = sys.modules.get(cls.__module__)
    if getattr(module, "WIRE_PROTOCOL_VERSION", None) != "2.0":
        return None
    return FramePacker(cls)


class LinkError(ConnectionError):
    """A link could not be opened or used; the message names the URI and the cause."""


@dataclass
class LinkStats:
    """Counters of one link. Bad frames are counted and skipped, never fatal."""

    received: int = 0  # good messages
    sent: int = 0
    bad_frames: int = 0  # BAD_DATA from pymavlink: bad CRC, garbage, unknown or malformed frames
    send_failures: int = 0  # a send the transport refused (link down, buffer full, no peer yet)
    dropped: int = 0  # messages a full subscriber queue had to drop (oldest first)
    reconnects: int = 0  # TCP / serial reopened after a loss
    opened_at_s: float = math.nan  # monotonic
    last_heard_s: float = math.nan  # monotonic time of the last good message from anyone
    by_type: dict[str, int] = field(default_factory=dict)
    # signing on: frames refused, by reason (``Refusal`` values) and by sending system; unsigned frames let in
    # (RADIO_STATUS from the radio, everything when signing is not required)
    signing_refused: dict[str, int] = field(default_factory=dict)
    signing_refused_sysids: dict[int, int] = field(default_factory=dict)
    unsigned_accepted: int = 0


def message_filter(types: Iterable[str] | str | None = None, sysid: int | None = None,
                   compid: int | None = None) -> Callable[[Any], bool]:
    """A predicate on pymavlink messages: type name in ``types``, from ``sysid`` / ``compid``."""
    wanted = {types} if isinstance(types, str) else (set(types) if types is not None else None)

    def accept(msg: Any) -> bool:
        if wanted is not None and msg.get_type() not in wanted:
            return False
        if sysid is not None and msg.get_srcSystem() != sysid:
            return False
        return compid is None or msg.get_srcComponent() == compid

    return accept


class MavlinkLink:
    """An async MAVLink 2 endpoint on one transport URI (``serial:``, ``udpin:``, ``udpout:``, ``tcp:``)."""

    def __init__(self, uri: str | Uri, *, source_system: int, source_component: int, name: str = "mavlink",
                 reconnect_interval_s: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 signing: MavlinkSigning | None = None, link_id: int = 1) -> None:
        self.uri = parse_uri(uri) if isinstance(uri, str) else uri
        if not self.uri.is_serial and ":" in self.uri.host:
            raise LinkError(f"{name} link {self.uri}: pymavlink's UDP/TCP transports are IPv4 only")
        self.source_system = source_system
        self.source_component = source_component
        self.name = name
        self.reconnect_interval_s = reconnect_interval_s
        self.clock = clock
        self.signing = signing
        # the signature's link id: ours on this link (not 0, which pymavlink's post_message would replace
        # with a peer's)
        self.link_id = link_id
        self.stats = LinkStats()
        self._conn: Any = None
        self._rx: Any = None  # the MAVLink object that parses what arrives (keyless when signing)
        self._fd: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._subs: list[Subscription[Any]] = []
        self._listeners: list[tuple[Callable[[Any], bool], Callable[[Any], None]]] = []
        self._last_heard: dict[tuple[int, int], float] = {}
        self._lost = asyncio.Event()  # the transport failed: run() reopens it
        self._closing = False
        self._out = bytearray()
        self._writer_armed = False
        self.transport_up = False

    # -- lifecycle --------------------------------------------------------------------------------
    async def open(self) -> None:
        """Open the transport; LinkError names the URI and the cause when it cannot be opened."""
        self._loop = asyncio.get_running_loop()
        self._closing = False
        await self._connect()
        self.stats.opened_at_s = self.clock()

    async def close(self) -> None:
        self._closing = True
        self._lost.clear()
        self._drop_transport()
        for sub in list(self._subs):
            sub.close()

    async def __aenter__(self) -> MavlinkLink:
        await self.open()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.close()

    def _open_blocking(self) -> Any:
        u = self.uri
        if u.kind is UriKind.SERIAL:
            # mavserial directly: mavlink_connection would take a path with a colon (/dev/serial/by-path/...)
            # for a UDP address. pyserial opens it O_NONBLOCK with timeout=0; writes go through os.write.
            return mavutil.mavserial(u.path, baud=u.baudrate, source_system=self.source_system,
                                     source_component=self.source_component)
        if u.kind is UriKind.TCP:
            return mavutil.mavlink_connection(f"tcp:{u.host}:{u.port}", source_system=self.source_system,
                                              source_component=self.source_component, retries=1)
        return mavutil.mavlink_connection(f"{u.kind.value}:{u.host}:{u.port}", source_system=self.source_system,
                                          source_component=self.source_component)

    async def _connect(self) -> None:
        assert self._loop is not None
        try:
            conn = await self._loop.run_in_executor(None, self._open_blocking)
        except Exception as e:  # socket.error, serial.SerialException, ValueError from pymavlink
            raise LinkError(f"{self.name} link {self.uri}: cannot open: {e}") from e
        if self._closing:  # closed while the executor opened it (a reopen under way): not taken
            with contextlib.suppress(Exception):
                conn.close()
            raise LinkError(f"{self.name} link {self.uri}: closed while opening")
        conn.mav.robust_parsing = True
        rx = conn.mav
        if self.signing is not None:
            self.signing.setup(conn.mav, self.link_id)
            rx = type(conn.mav)(None, srcSystem=self.source_system, srcComponent=self.source_component)
            rx.robust_parsing = True
        fd = conn.port.fileno()
        self._conn = conn
        self._rx = rx
        self._fd = fd
        self._loop.add_reader(fd, self._on_readable)
        self.transport_up = True
        log.info("%s link %s open", self.name, self.uri)

    def _drop_transport(self) -> None:
        if self._fd is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)
            if self._writer_armed:
                with contextlib.suppress(Exception):
                    self._loop.remove_writer(self._fd)
        self._writer_armed = False
        self._out.clear()
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
        self._conn = None
        self._rx = None
        self._fd = None
        self.transport_up = False

    def _transport_lost(self, why: str) -> None:
        # the transport, not the peer: whether the peer is lost or back is its heartbeats' to say (the
        # autopilot driver's and the GCS face's events), so neither this nor the reopen is worded as one
        log.warning("%s link %s: transport failed (%s); reopening it", self.name, self.uri, why)
        self._drop_transport()
        if not self._closing:
            self._lost.set()

    async def run(self) -> None:
        """The link's upkeep, in its owner's TaskGroup until cancelled: a TCP or serial transport that failed is
        reopened every ``reconnect_interval_s`` until it opens or the link is closed. A link nobody runs stays
        down after a failure (tests and short-lived tools that need no reopening)."""
        while True:
            await self._lost.wait()
            self._lost.clear()
            await self._reopen()

    async def _reopen(self) -> None:
        # anything a reopen meets is logged and retried: the upkeep must not end while the link is wanted
        while not self._closing:
            await asyncio.sleep(self.reconnect_interval_s)
            try:
                await self._connect()
            except LinkError as e:
                log.debug("%s", e)
                continue
            except Exception:
                log.exception("%s link %s: reconnect failed unexpectedly; retrying", self.name, self.uri)
                continue
            self.stats.reconnects += 1
            log.info("%s link %s: transport reopened (waiting for the peer's messages)", self.name, self.uri)
            return

    # -- receive ----------------------------------------------------------------------------------
    def _on_readable(self) -> None:
        conn = self._conn
        if conn is None:
            return
        kind = self.uri.kind
        if kind in (UriKind.UDPIN, UriKind.UDPOUT):
            for _ in range(_MAX_DATAGRAMS_PER_WAKEUP):
                try:
                    data = conn.recv()  # mavudp: non-blocking, remembers the sender (udpin replies to it)
                except OSError as e:  # ICMP errors surface here; UDP has no connection to lose
                    log.debug("%s link %s: %s", self.name, self.uri, e)
                    return
                if not data:
                    return
                self._feed(data)
                self._discard_partial()
            return
        try:
            if kind is UriKind.TCP:
                data = conn.port.recv(_READ_CHUNK)
                if not data:
                    self._transport_lost("peer closed the connection")
                    return
            else:
                data = conn.port.read(max(1, conn.port.in_waiting))
        except (BlockingIOError, InterruptedError):
            return
        except Exception as e:  # ConnectionResetError, serial.SerialException, OSError (EIO on a gone pty)
            self._transport_lost(str(e) or type(e).__name__)
            return
        if data:
            self._feed(data)

    def _feed(self, data: bytes) -> None:
        conn = self._conn
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception as e:  # robust parsing should not raise; if pymavlink does, count and go on
            self.stats.bad_frames += 1
            log.debug("%s link %s: parse error %s", self.name, self.uri, e)
            return
        now = self.clock()
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.stats.bad_frames += 1
                continue
            if self.signing is not None and not self._signature_ok(msg):
                continue
            self.stats.received += 1
            self.stats.by_type[mtype] = self.stats.by_type.get(mtype, 0) + 1
            self.stats.last_heard_s = now
            self._last_heard[(msg.get_srcSystem(), msg.get_srcComponent())] = now
            with contextlib.suppress(Exception):
                conn.post_message(msg)  # keeps pymavlink's per-system bookkeeping (conn.messages)
            for accept, callback in list(self._listeners):
                if accept(msg):
                    try:
                        callback(msg)
                    except Exception:  # a listener's fault is its own: the message still reaches the others
                        log.exception("%s link %s: listener failed on %s", self.name, self.uri, mtype)
            for sub in list(self._subs):
                sub.offer(msg)

    def _signature_ok(self, msg: Any) -> bool:
        """The signing check of a received message's frame; a refusal is counted, never raised."""
        assert self.signing is not None
        buf = msg.get_msgbuf()
        try:
            refusal = self.signing.check(buf)
        except Exception:  # a frame pymavlink framed always checks; anything else is a bad frame, not a crash
            log.debug("%s link %s: signing check failed on %r", self.name, self.uri, bytes(buf), exc_info=True)
            self.stats.bad_frames += 1
            return False
        st = self.stats
        sysid, _, _, signed = frame_fields(buf)
        if refusal is not None:
            st.signing_refused[refusal.value] = st.signing_refused.get(refusal.value, 0) + 1
            st.signing_refused_sysids[sysid] = st.signing_refused_sysids.get(sysid, 0) + 1
            return False
        if not signed:
            st.unsigned_accepted += 1
        return True

    def _discard_partial(self) -> None:
        """A datagram holds whole frames: bytes left over are a cut frame, not the start of the next
        datagram's (which they would otherwise swallow)."""
        mav = self._rx
        if mav is not None and mav.buf_len() > 0:
            self.stats.bad_frames += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = _HEADER_LEN_V1 + 2  # what pymavlink's parser starts from

    def subscribe(self, types: Iterable[str] | str | None = None, *, sysid: int | None = None,
                  compid: int | None = None, maxsize: int = 256) -> Subscription[Any]:
        """Received messages of these types (all when None) from this system / component."""
        sub: Subscription[Any] = Subscription(message_filter(types, sysid, compid), maxsize, self._unsubscribe,
                                              self._count_drop)
        self._subs.append(sub)
        return sub

    def listen(self, callback: Callable[[Any], None], types: Iterable[str] | str | None = None, *,
               sysid: int | None = None, compid: int | None = None) -> Callable[[], None]:
        """``callback(msg)`` for each received message of these types from this system / component, as it is
        parsed (in the reader's callback, before any subscriber's task wakes); it must not block. For as long
        as the link lives, across reopens; returns the function that ends it."""
        entry = (message_filter(types, sysid, compid), callback)
        self._listeners.append(entry)

        def stop() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(entry)

        return stop

    def _unsubscribe(self, sub: Subscription[Any]) -> None:
        with contextlib.suppress(ValueError):
            self._subs.remove(sub)

    def _count_drop(self) -> None:
        self.stats.dropped += 1

    async def recv_match(self, types: Iterable[str] | str | None = None, *, sysid: int | None = None,
                         compid: int | None = None, condition: Callable[[Any], bool] | None = None,
                         timeout_s: float = 1.0) -> Any | None:
        """The next message matching, or None after ``timeout_s`` (the loop keeps running meanwhile)."""
        assert self._loop is not None
        deadline = self._loop.time() + timeout_s
        with self.subscribe(types, sysid=sysid, compid=compid, maxsize=1024) as sub:
            while True:
                remaining = deadline - self._loop.time()
                if remaining <= 0:
                    return None
                try:
                    msg = await sub.get(remaining)
                except (TimeoutError, SubscriptionClosedError):
                    return None
                if condition is None or condition(msg):
                    return msg

    def last_heard(self, sysid: int, compid: int | None = None) -> float | None:
        """Monotonic time of the last good message from ``sysid`` (and ``compid``), None if never."""
        if compid is not None:
            return self._last_heard.get((sysid, compid))
        times = [t for (s, _), t in self._last_heard.items() if s == sysid]
        return max(times) if times else None

    # -- send -------------------------------------------------------------------------------------
    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink object of this link: its ``*_encode`` methods build messages to send."""
        if self._conn is None:
            raise LinkError(f"{self.name} link {self.uri} is not open")
        return self._conn.mav

    def send(self, msg: Any) -> bool:
        """Pack (with this link's source ids and sequence) and send without blocking; False, counted, when
        the transport cannot take it (not open, udpin peer not heard yet, output buffer full)."""
        conn = self._conn
        if conn is None:
            self.stats.send_failures += 1
            return False
        kind = self.uri.kind
        if kind is UriKind.UDPIN and not conn.clients:
            self.stats.send_failures += 1  # a udpin link can answer only once it has heard a peer
            return False
        mav = conn.mav
        if self.signing is not None:
            # pymavlink signs with mav.signing.timestamp: the vehicle's one sequence, never behind the clock
            mav.signing.timestamp = self.signing.next_timestamp()
            return self._write(conn, kind, bytes(msg.pack(mav)))
        # unsigned: pymavlink's bytes from the message's own packer (``drivers.mavframe``), in half the time;
        # the message keeps its frame and header as ``pack`` leaves them (the recorder logs the frame sent)
        cls = type(msg)
        packer = _PACKERS.get(cls, _UNKNOWN)
        if packer is _UNKNOWN:
            packer = _PACKERS[cls] = _packer_for(cls)
        if packer is None:
            return self._write(conn, kind, bytes(msg.pack(mav)))
        seq, src, comp = mav.seq, mav.srcSystem, mav.srcComponent
        buf = packer.frame_of(seq, src, comp, msg)
        header = msg._header
        msg._header = type(header)(header.msgId, incompat_flags=0, compat_flags=0, mlen=buf[1], seq=seq,
                                   srcSystem=src, srcComponent=comp)
        msg._payload = buf[10:-2]
        msg._crc = buf[-2] | buf[-1] << 8
        msg._msgbuf = bytearray(buf)
        return self._write(conn, kind, buf)

    def send_packed(self, packer: FramePacker, *args: Any) -> bool:
        """``send(packer.msg_class(*args))`` without pymavlink's message object: the frame packed straight from
        the values (``drivers.mavframe``, pymavlink's bytes), for what goes out at the command rate. A signing
        link sends through pymavlink, which signs."""
        if self.signing is not None:
            return self.send(packer.msg_class(*args))
        conn = self._conn
        if conn is None:
            self.stats.send_failures += 1
            return False
        kind = self.uri.kind
        if kind is UriKind.UDPIN and not conn.clients:
            self.stats.send_failures += 1
            return False
        mav = conn.mav
        return self._write(conn, kind, packer.pack(mav.seq, mav.srcSystem, mav.srcComponent, *args))

    def _write(self, conn: Any, kind: UriKind, buf: bytes) -> bool:
        mav = conn.mav
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        if kind in (UriKind.UDPIN, UriKind.UDPOUT):
            conn.write(buf)  # mavudp.write: sendto each peer, never blocks
        elif not self._write_stream(buf):
            self.stats.send_failures += 1
            return False
        self.stats.sent += 1
        return True

    def _write_stream(self, buf: bytes) -> bool:
        """TCP / serial: write what the fd takes now, queue the rest behind an add_writer callback."""
        if len(self._out) + len(buf) > _MAX_OUT_BUFFER:
            return False  # the peer is not draining; drop whole frames rather than cut one
        self._out += buf
        self._flush_out()
        return True

    def _flush_out(self) -> None:
        fd = self._fd
        if fd is None or not self._out:
            return
        try:
            n = os.write(fd, self._out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as e:
            self._transport_lost(f"write failed: {e}")
            return
        del self._out[:n]
        assert self._loop is not None
        if self._out and not self._writer_armed:
            self._loop.add_writer(fd, self._flush_out)
            self._writer_armed = True
        elif not self._out and self._writer_armed:
            self._loop.remove_writer(fd)
            self._writer_armed = False

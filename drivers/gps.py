"""The async GPS device: reads NMEA from a serial port (pyserial-asyncio-fast), yields ``GpsFix`` placed on
the navigation timeline, and reopens the port when it disappears and comes back.

Navigation timeline. The driver is given ``clock() -> float``, the navigation-timeline time "now"
(in the app, the ``t_s`` of the latest IMU sample: MTi SampleTimeFine unwrapped; in tests any
monotonic function). Each read chunk is stamped with ``clock()`` on arrival; an epoch's reception time
``t_rx`` is that of the chunk holding its first sentence. Reception jitters (serial buffering, the
event loop) but never comes *before* the data, so ``NavTimeMapper`` estimates the offset between the
receiver's UTC and the timeline as the minimum of ``t_rx - utc`` over the last ``time_window_epochs``
epochs, and places a fix at ``t_s = utc + offset - latency_s``, where ``latency_s`` (config) is the
receiver's minimum delay from fix validity to the first byte, which cannot be observed without a PPS
line. A fix without UTC time falls back to ``t_rx - latency_s``. An offset that jumps by more than
``time_reset_s`` (a restarted clock, a stalled reader) restarts the estimate. If ``clock()`` returns
NaN (no IMU sample yet) the fix cannot be placed; it is dropped and counted (``unplaced_fixes``).

Connection. The port comes from a transport URI ``serial:/dev/ttyX:4800`` (``drivers.uri``). After
opening, the input buffer is flushed (bytes queued before we listened are stale). A port whose read fails
(a pty whose master closed, an unplugged USB adapter: EIO), ends, or stays silent for ``stale_timeout_s``
is closed (the epoch it cut is emitted) and reopened every ``reconnect_interval_s`` until the path opens
again: logged at debug level and counted in ``stats``, never reported as a return, because an open port is
not a GPS.

Events (``drivers.device_events``) speak of fixes: ``up`` at the first good fix (``GpsFix.valid``);
``lost`` once, when no good fix has come for ``stale_timeout_s`` (sentences without a position count as
none: an antenna lost, a receiver that lost its fix) or the port failed; ``regained`` once, at the first
good fix after that, with the outage's length ("a good fix after 90.3 s without"). Each is kept in
``events``, passed to ``on_event``, and logged on the ``drivers.gps`` logger.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from enum import StrEnum

import serial_asyncio_fast

from drivers.device_events import LATE_BYTES_WAIT_S, DeviceEvent, LinkCounters
from drivers.nmea import GpsFixCombiner, NmeaCounters, NmeaStreamDecoder
from drivers.uri import Uri, UriError, parse_uri
from drivers.vocab.link_settings import GpsLinkConfig
from drivers.vocab.messages import GpsFix

log = logging.getLogger(__name__)

READ_CHUNK_BYTES = 4096


class NavTimeMapper:
    """Maps (receiver UTC time of day, navigation-timeline reception time) to the fix's ``t_s``."""

    def __init__(self, window_epochs: int = 16, latency_s: float = 0.0, reset_s: float = 1.0) -> None:
        self._offsets: deque[float] = deque(maxlen=window_epochs)
        self.latency_s = latency_s
        self.reset_s = reset_s
        self.resets = 0
        self._last_utc = math.nan
        self._day_s = 0.0

    @property
    def offset_s(self) -> float:
        """Current estimate of (timeline - UTC), NaN before the first epoch."""
        return min(self._offsets) if self._offsets else math.nan

    def _unwrap(self, utc_s: float) -> float:
        if math.isfinite(self._last_utc):
            if utc_s < self._last_utc - 43200.0:
                self._day_s += 86400.0  # past midnight
            elif utc_s > self._last_utc + 43200.0:
                self._day_s -= 86400.0  # a late epoch from before midnight
        self._last_utc = utc_s
        return utc_s + self._day_s

    def place(self, utc_time_s: float, t_rx_s: float) -> float:
        if not math.isfinite(t_rx_s):
            return math.nan
        if not math.isfinite(utc_time_s):
            return t_rx_s - self.latency_s
        u = self._unwrap(utc_time_s)
        off = t_rx_s - u
        if self._offsets and abs(off - min(self._offsets)) > self.reset_s:
            self._offsets.clear()
            self.resets += 1
        self._offsets.append(off)
        return u + min(self._offsets) - self.latency_s


class LinkEventKind(StrEnum):
    UP = "up"  # the first good fix
    LOST = "lost"  # no good fix for stale_timeout_s, or the port failed, while up: once per outage
    REGAINED = "regained"  # the first good fix after a loss, with the outage's length
    OPEN_FAILED = "open_failed"  # the port cannot be opened before the GPS was ever up (first of a series)


LinkEvent = DeviceEvent  # kind: a LinkEventKind


@dataclass
class GpsStats(LinkCounters):
    fixes: int = 0
    good_fixes: int = 0  # with a position (GpsFix.valid), placed or not: what makes the GPS up
    unplaced_fixes: int = 0
    nmea: NmeaCounters = field(default_factory=NmeaCounters)


class GpsDevice:
    """``async for fix in GpsDevice(uri, clock, cfg).fixes(): ...`` runs until ``close()`` or cancellation.
    ``cfg`` is the driver's link section (the app's ``links.gps``)."""

    def __init__(self, uri: str, clock: Callable[[], float], cfg: GpsLinkConfig | None = None, *,
                 on_event: Callable[[LinkEvent], None] | None = None) -> None:
        self.cfg = cfg if cfg is not None else GpsLinkConfig()
        parsed: Uri = parse_uri(uri)
        if not parsed.is_serial:
            raise UriError(f"GPS port {uri!r}: a serial URI is expected, e.g. serial:/dev/ttyUSB1:4800")
        self.uri = parsed
        self.clock = clock
        self.on_event = on_event
        self.decoder = NmeaStreamDecoder()
        self.combiner = GpsFixCombiner()
        self.mapper = NavTimeMapper(self.cfg.time_window_epochs, self.cfg.latency_s, self.cfg.time_reset_s)
        self.stats = GpsStats(nmea=self.decoder.counters)
        self.events: deque[LinkEvent] = deque(maxlen=200)
        self.connected = False  # the port is open (which says nothing of fixes: see ``up``)
        self.up = False  # good fixes are flowing: the last came less than stale_timeout_s ago
        self._ever_up = False
        self._last_good_s = math.nan  # monotonic wall time of the last good fix
        self._closing = False
        self._writer: asyncio.StreamWriter | None = None

    @property
    def port(self) -> str:
        return self.uri.path

    @property
    def in_outage(self) -> bool:
        """Lost and not yet regained."""
        return self._ever_up and not self.up

    def _event(self, kind: LinkEventKind, detail: str, level: int, silence_s: float = math.nan) -> None:
        ev = LinkEvent(kind, self.port, detail, time.time(), silence_s)
        self.events.append(ev)
        log.log(level, "GPS %s: %s%s", self.port, kind.value, f" ({detail})" if detail else "")
        if self.on_event is not None:
            self.on_event(ev)

    def close(self) -> None:
        """Stop: the ``fixes()`` iterator ends after the current read."""
        self._closing = True
        if self._writer is not None:
            self._writer.close()

    def _place(self, fix: GpsFix) -> GpsFix | None:
        t_s = self.mapper.place(fix.utc_time_s, fix.t_s)
        if not math.isfinite(t_s):
            self.stats.unplaced_fixes += 1
            return None
        self.stats.fixes += 1
        return dataclasses.replace(fix, t_s=t_s)

    def on_data(self, data: bytes, t_rx: float) -> list[GpsFix]:
        """One chunk read from the port at navigation time ``t_rx``: the fixes it completes, placed (the
        sentence path without the port, for ``fixes()`` and the fuzzer, ``tools/fuzz/surfaces.py``)."""
        self.stats.bytes_received += len(data)
        out = []
        for sentence in self.decoder.feed(data):
            for fix in self.combiner.push(sentence, t_rx):
                if fix.valid:
                    self.stats.good_fixes += 1
                placed = self._place(fix)
                if placed is not None:
                    out.append(placed)
        return out

    def on_loss(self) -> list[GpsFix]:
        """The port is gone: the epoch cut by the loss, placed (what arrived of it is still a measurement)."""
        self.decoder.finish()
        out = []
        for fix in self.combiner.flush():
            placed = self._place(fix)
            if placed is not None:
                out.append(placed)
        return out

    def _good_fix(self) -> None:
        """A fix with a position arrived (placed or not: the GPS works either way)."""
        now = time.monotonic()
        if not self._ever_up:
            self._ever_up = True
            self.up = True
            self._event(LinkEventKind.UP, f"a good fix, {self.uri.baudrate} Bd", logging.INFO)
        elif not self.up:
            self.up = True
            self.stats.regains += 1
            gap = now - self._last_good_s
            self._event(LinkEventKind.REGAINED, f"a good fix after {gap:.1f} s without", logging.WARNING, gap)
        self._last_good_s = now

    def _lose(self, why: str) -> None:
        """Declare the loss, once per outage: later port failures and reopens of the same outage are only
        counted and logged at debug level."""
        if self.up:
            self.up = False
            self.stats.losses += 1
            self._event(LinkEventKind.LOST, why, logging.WARNING, time.monotonic() - self._last_good_s)
        else:
            log.debug("GPS %s: %s (%s)", self.port, why, "still lost" if self.in_outage else "never up")

    def _fix_deadline_s(self) -> float:
        """Wall seconds until the loss is due if no good fix comes (inf when there is nothing to lose)."""
        if not self.up:
            return math.inf
        return self._last_good_s + self.cfg.stale_timeout_s - time.monotonic()

    async def fixes(self) -> AsyncIterator[GpsFix]:
        failures_in_row = 0
        stale = self.cfg.stale_timeout_s
        while not self._closing:
            try:
                reader, writer = await serial_asyncio_fast.open_serial_connection(
                    url=self.uri.path, baudrate=self.uri.baudrate)
            except OSError as e:  # serial.SerialException is an OSError
                self.stats.open_failures += 1
                if failures_in_row == 0 and not self._ever_up:
                    self._event(LinkEventKind.OPEN_FAILED, str(e), logging.WARNING)
                else:
                    log.debug("GPS %s: cannot open: %s", self.port, e)
                failures_in_row += 1
                # a port that cannot be opened has no fix either: the loss is due on time even so
                if self._fix_deadline_s() <= 0:
                    self._lose(f"the port cannot be opened: {e}")
                await asyncio.sleep(self.cfg.reconnect_interval_s)
                continue
            failures_in_row = 0
            self._writer = writer
            ser = writer.transport.get_extra_info("serial")
            if ser is not None:
                with contextlib.suppress(OSError):
                    ser.reset_input_buffer()  # bytes queued before we listened are stale
            self.connected = True
            self.stats.connects += 1
            if self.stats.connects == 1:
                log.info("GPS %s: port open at %d Bd", self.port, self.uri.baudrate)
            else:
                self.stats.reconnects += 1
                log.debug("GPS %s: port reopened (waiting for a good fix)", self.port)
            try:
                byte_deadline = time.monotonic() + stale
                while not self._closing:
                    wait_s = min(byte_deadline - time.monotonic(), self._fix_deadline_s())
                    try:
                        try:
                            # asyncio.timeout, not wait_for: no task of its own, so the fix reaches its consumer in
                            # the loop turn after its bytes (the SITL's lockstep relies on it coming before the next
                            # sample; the argument is app/services/nav.py's NavService.run_gps): nothing between
                            # this read and the yield below may suspend
                            async with asyncio.timeout(max(0.0, wait_s)):
                                data = await reader.read(READ_CHUNK_BYTES)
                        except TimeoutError:
                            # the bytes that came while the app itself stalled are judged before the silence
                            async with asyncio.timeout(LATE_BYTES_WAIT_S):
                                data = await reader.read(READ_CHUNK_BYTES)
                    except TimeoutError:
                        if time.monotonic() >= byte_deadline:
                            self.stats.stale_timeouts += 1
                            self._lose(f"no data for {stale:g} s")
                            break  # reopen: a port silent that long may be wedged
                        self._lose(f"no good fix for {stale:g} s")  # sentences flow, without a position
                        continue
                    except OSError as e:
                        self.stats.disconnects += 1
                        self._lose(f"port failed: {str(e) or type(e).__name__}")
                        break
                    if not data:
                        if not self._closing:
                            self.stats.disconnects += 1
                            self._lose("port failed: end of file")
                        break
                    byte_deadline = time.monotonic() + stale
                    good = self.stats.good_fixes
                    placed_fixes = self.on_data(data, self.clock())
                    if self.stats.good_fixes > good:
                        self._good_fix()  # said before the fix is handed on
                    for placed in placed_fixes:
                        yield placed
            finally:
                self.connected = False
                self._writer = None
                writer.close()
            for placed in self.on_loss():
                yield placed
            if not self._closing:
                await asyncio.sleep(self.cfg.reconnect_interval_s)

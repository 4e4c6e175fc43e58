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
opening, the input buffer is flushed (bytes queued before we listened are stale). The port counts as
lost when a read fails (a pty whose master closed, an unplugged USB adapter: EIO), returns end of file,
or stays silent for ``stale_timeout_s``; the driver then closes it, emits the open epoch, and retries
every ``reconnect_interval_s`` until the path opens again. Every change is a ``LinkEvent`` (kept in
``events``, passed to ``on_event``, and logged on the ``drivers.gps`` logger) and counted in ``stats``.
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

from app.config import Config, GpsLinkConfig
from app.messages import GpsFix
from drivers.device_events import DeviceEvent, LinkCounters
from drivers.nmea import GpsFixCombiner, NmeaCounters, NmeaStreamDecoder
from drivers.uri import Uri, UriError, parse_uri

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
    CONNECTED = "connected"  # first open
    RECONNECTED = "reconnected"  # open after a loss
    DISCONNECTED = "disconnected"  # read error or end of file
    STALE = "stale"  # open but silent for stale_timeout_s
    OPEN_FAILED = "open_failed"  # first failed attempt of a series (the rest are only counted)


LinkEvent = DeviceEvent  # kind: a LinkEventKind


@dataclass
class GpsStats(LinkCounters):
    fixes: int = 0
    unplaced_fixes: int = 0
    nmea: NmeaCounters = field(default_factory=NmeaCounters)


class GpsDevice:
    """``async for fix in GpsDevice(uri, clock).fixes(): ...`` runs until ``close()`` or cancellation."""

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
        self.connected = False
        self._closing = False
        self._writer: asyncio.StreamWriter | None = None
        self._lost_at: float | None = None  # monotonic wall time of the last loss, for the report

    @classmethod
    def from_config(cls, cfg: Config, clock: Callable[[], float], *,
                    on_event: Callable[[LinkEvent], None] | None = None) -> GpsDevice:
        return cls(cfg.links.gps_uri, clock, cfg.links.gps, on_event=on_event)

    @property
    def port(self) -> str:
        return self.uri.path

    def _event(self, kind: LinkEventKind, detail: str, level: int) -> None:
        ev = LinkEvent(kind, self.port, detail, time.time())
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
        sentence path without the port, for ``fixes()`` and the fuzzer, ``tools/fuzz_surfaces.py``)."""
        self.stats.bytes_received += len(data)
        out = []
        for sentence in self.decoder.feed(data):
            for fix in self.combiner.push(sentence, t_rx):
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

    def _lost(self, kind: LinkEventKind, detail: str) -> None:
        self.connected = False
        self._lost_at = time.monotonic()
        if kind is LinkEventKind.STALE:
            self.stats.stale_timeouts += 1
        else:
            self.stats.disconnects += 1
        self._event(kind, detail, logging.WARNING)

    async def fixes(self) -> AsyncIterator[GpsFix]:
        failures_in_row = 0
        while not self._closing:
            try:
                reader, writer = await serial_asyncio_fast.open_serial_connection(
                    url=self.uri.path, baudrate=self.uri.baudrate)
            except OSError as e:  # serial.SerialException is an OSError
                self.stats.open_failures += 1
                if failures_in_row == 0:
                    self._event(LinkEventKind.OPEN_FAILED, str(e), logging.WARNING)
                failures_in_row += 1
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
                self._event(LinkEventKind.CONNECTED, f"{self.uri.baudrate} Bd", logging.INFO)
            else:
                self.stats.reconnects += 1
                away = time.monotonic() - self._lost_at if self._lost_at is not None else math.nan
                self._event(LinkEventKind.RECONNECTED, f"after {away:.1f} s", logging.WARNING)
            try:
                while not self._closing:
                    try:
                        # asyncio.timeout, not wait_for: no task of its own, so the fix reaches its consumer in the
                        # loop turn after its bytes (the SITL's lockstep relies on it coming before the next sample)
                        async with asyncio.timeout(self.cfg.stale_timeout_s):
                            data = await reader.read(READ_CHUNK_BYTES)
                    except TimeoutError:
                        self._lost(LinkEventKind.STALE, f"no data for {self.cfg.stale_timeout_s:g} s")
                        break
                    except OSError as e:
                        self._lost(LinkEventKind.DISCONNECTED, str(e) or type(e).__name__)
                        break
                    if not data:
                        if not self._closing:
                            self._lost(LinkEventKind.DISCONNECTED, "end of file")
                        break
                    for placed in self.on_data(data, self.clock()):
                        yield placed
            finally:
                self.connected = False
                self._writer = None
                writer.close()
            for placed in self.on_loss():
                yield placed
            if not self._closing:
                await asyncio.sleep(self.cfg.reconnect_interval_s)

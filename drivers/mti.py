"""The async Xsens MTi device: opens the serial port, configures the unit over Xbus, then yields ``ImuSample``
in NED/FRD on the navigation timeline (one at a time, ``samples()``, or each read's together, ``batches()``),
reopening the port when it disappears and comes back.

The port is a non-blocking fd (pyserial sets the line up) read by the event loop's reader callback
(``loop.add_reader``): one read takes all the port holds, its frames are decoded there and the MTData2 of the
layout configured go through ``drivers.xbus.ImuFrameDecoder`` (one struct call each). While measuring, the
samples reach the consumer in that callback (``run(on_batch)``), or through a queue (``batches()``,
``samples()``). pyserial-asyncio-fast's transport and stream reader cost more CPU per frame than the bare fd
(``hrc-auv bench xbus``, the transport rows), and its per-read timeout context (``asyncio.timeout``) more again.

Configuration, each step acknowledged or retried (``links.mti``: ``ack_timeout_s`` per try, ``retries``
tries): GoToConfig -> ReqDID -> ReqProductCode -> ReqFWRev -> SetOutputConfiguration (the packets of
``drivers.xbus.IMU_XDIS`` at ``sensors.ahrs.rate_hz``; the ack must echo that configuration) ->
GoToMeasurement. An Error message in answer fails the step at once with its code. A WakeUp from the
device (it has just powered up) is answered with WakeUpAck so it stays in Config state; if one arrives
while measuring, the device rebooted and is configured again.

Time: ``t_s`` is SampleTimeFine unwrapped (``drivers.xbus.SampleTimeUnwrapper``), kept across
reconnects, so a cable pull does not move the timeline. ENU -> NED/FRD happens here, once, in
``drivers.xbus`` (``ImuFrameDecoder``, the generic ``imu_sample_from_mtdata2`` for any other layout).

Connection: the URI is ``serial:/dev/ttyX:BAUD`` (``drivers.uri``). After opening, the input buffer is
flushed (bytes queued before we listened are stale). A read that fails (EIO from an unplugged adapter or a
pty whose master closed) or ends closes the port, and the driver retries every ``reconnect_interval_s``
until the path opens again. No MTData2 for ``stale_timeout_s`` while measuring means the device stopped
(reset, left measurement): it is configured again on the same port, and the port is reopened if that
fails. Those reopens and configurations are logged at debug level and counted in ``stats``; none is
reported as a return, because a port open and a device configured are not samples.

Events (``drivers.device_events``) speak of samples: ``up`` at the first sample; ``lost`` once, when the
samples stop (silent for ``stale_timeout_s``, the port failed, or the device rebooted); ``regained`` once,
at the first sample after that, with the outage's length (wall clock, times ``time_scale``). Besides, the first
failure of a series to open the port or to configure the device before it was ever up, and an Error
message while measuring. Each is kept in ``events``, passed to ``on_event``, logged on the ``drivers.mti``
logger.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import select
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from enum import StrEnum

import serial

from drivers.device_events import APP_STALL_S, LATE_BYTES_WAIT_S, DeviceEvent, LinkCounters
from drivers.uri import Uri, UriError, parse_uri
from drivers.vocab.link_settings import MtiLinkConfig
from drivers.vocab.messages import ImuSample
from drivers.xbus import (
    IMU_XDIS,
    MID,
    SAMPLE_TIME_FINE_HZ,
    ImuFrameDecoder,
    SampleTimeUnwrapper,
    XbusCounters,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_device_id,
    decode_error,
    decode_firmware_rev,
    decode_output_configuration,
    decode_product_code,
    encode_frame,
    encode_output_configuration,
    mid_name,
)

log = logging.getLogger(__name__)

READ_BYTES = 65536  # one read takes everything a port's buffer holds
CLOSE_TIMEOUT_S = 1.0


class MtiEventKind(StrEnum):
    UP = "up"  # the first sample
    LOST = "lost"  # the samples stopped (stale, port failed, device rebooted): once per outage
    REGAINED = "regained"  # the first sample after a loss, with the outage's length
    CONFIG_FAILED = "config_failed"  # first refused or unacknowledged configuration of a series, before up
    DEVICE_ERROR = "device_error"  # an Error message arrived while measuring
    OPEN_FAILED = "open_failed"  # first failed attempt of a series to open the port, before up


MtiEvent = DeviceEvent  # kind: an MtiEventKind


@dataclass
class MtiStats(LinkCounters):
    config_failures: int = 0
    config_retries: int = 0  # messages sent again after an ack timeout
    device_errors: int = 0
    device_reboots: int = 0
    samples: int = 0
    bad_payloads: int = 0  # checksum-valid MTData2 that does not decode (or lacks time/orientation)
    partial_frames_flushed: int = 0  # partial frames whose rest never came (MtiLinkConfig.partial_frame_timeout_s)
    xbus: XbusCounters = field(default_factory=XbusCounters)


@dataclass(frozen=True, slots=True)
class MtiInfo:
    """What the device said about itself during the last configuration."""

    device_id: int
    product_code: str
    firmware: str


class MtiConfigError(Exception):
    """A configuration step failed: the text names the message, what came back, and how many tries."""


class _LinkLostError(Exception):
    pass


class _Link:
    """One open port: its non-blocking fd read by the event loop's reader callback, everything available in one
    read, decoded there. While measuring, the leading MTData2 frames of a read go to ``sink`` in the callback
    itself (the samples reach their consumer without a task switch); the rest, and every frame while
    configuring, queue in ``frames`` for the driver's task, which waits on a future the callback or a timer
    resolves (woken by a sink-mode read only when it left work or a partial frame).

    The timer is armed lazily: a wait that ends before the armed deadline keeps it (the stale deadline moves
    forward with every sample, and re-arming it per sample would cost a heap operation each time), and a timer
    that fires before the waiter's own deadline only re-arms it."""

    def __init__(self, ser: serial.Serial, loop: asyncio.AbstractEventLoop, decoder: XbusStreamDecoder,
                 stats: MtiStats, partial_frame_timeout_s: float) -> None:
        self.ser = ser
        self.fd: int = ser.fileno()
        self.loop = loop
        self.decoder = decoder
        self.stats = stats
        self.partial_frame_timeout_s = partial_frame_timeout_s
        self.frames: deque[XbusFrame] = deque()
        # takes the frames of a read while the task has none queued; returns how many it took (from the first)
        self.sink: Callable[[list[XbusFrame]], int] | None = None
        self.failure: str | None = None  # why the port failed or ended; set once
        self._partial_wait = False  # the task waits for the rest of a partial frame: any bytes wake it
        self._waiter: asyncio.Future[float | None] | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = math.inf
        self._out = bytearray()
        self._writing = False
        loop.add_reader(self.fd, self._on_readable)

    # -- the port -----------------------------------------------------------------------------------

    def _take(self, readable: bool = False) -> bool:
        """Read and decode what the port holds now; False when it held nothing (or failed). The line is set up
        with VMIN = VTIME = 0, so an empty port reads as b"": the end of the port only when the loop said
        it was ``readable`` and it still is (a device gone, as pyserial judges it)."""
        try:
            data = os.read(self.fd, READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as e:  # EIO: an unplugged adapter, a pty whose master closed
            self._fail(str(e) or type(e).__name__)
            return False
        if not data:
            # the loop's word can be stale by the time its callback runs (and a pty has been seen to wake a reader
            # with nothing to read): as pyserial judges it, the port has ended when it is readable now and still
            # reads nothing
            if readable and select.select([self.fd], [], [], 0)[0]:
                try:
                    data = os.read(self.fd, READ_BYTES)
                except (BlockingIOError, InterruptedError):
                    return False
                except OSError as e:
                    self._fail(str(e) or type(e).__name__)
                    return False
                if not data:
                    self._fail("end of file")
            if not data:
                return False
        self.stats.bytes_received += len(data)
        new = self.decoder.feed(data)
        if new:
            sink = self.sink
            if sink is not None and not self.frames:
                taken = sink(new)
                if taken < len(new):
                    self.frames.extend(new[taken:])
            else:
                self.frames.extend(new)
        return True

    def _on_readable(self) -> None:
        if self._take(readable=True) and (self.sink is None or self.frames or self._partial_wait
                                          or self.decoder.buffered_bytes):
            self._wake(None)

    def _fail(self, why: str) -> None:
        if self.failure is None:
            self.failure = why
            self._detach()
        self._wake(None)

    def _detach(self) -> None:
        with contextlib.suppress(Exception):
            self.loop.remove_reader(self.fd)
        if self._writing:
            with contextlib.suppress(Exception):
                self.loop.remove_writer(self.fd)
            self._writing = False
        if self._timer is not None:
            self._timer.cancel()
            self._timer, self._timer_at = None, math.inf

    def send(self, mid: int, data: bytes = b"") -> None:
        if self.failure is not None:
            return
        self._out += encode_frame(mid, data)
        self._flush()

    def _flush(self) -> None:
        try:
            n = os.write(self.fd, self._out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as e:
            self._fail(str(e) or type(e).__name__)
            return
        del self._out[:n]
        if self._out and not self._writing:
            self.loop.add_writer(self.fd, self._flush)
            self._writing = True
        elif not self._out and self._writing:
            self.loop.remove_writer(self.fd)
            self._writing = False

    def shut(self) -> None:
        """Stop reading now (``MtiDevice.close``): the waiting task wakes and finds the link ended."""
        self._fail("closed")

    async def close(self) -> None:
        self._fail("closed")
        with contextlib.suppress(Exception):
            self.ser.close()

    # -- waiting ------------------------------------------------------------------------------------

    def _wake(self, value: float | None) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(value)

    def _on_timer(self) -> None:
        at, self._timer, self._timer_at = self._timer_at, None, math.inf
        self._wake(at)

    async def _wait(self, timeout_s: float) -> bool:
        """Until bytes come or the port fails (True), or ``timeout_s`` passes (False)."""
        loop = self.loop
        when = loop.time() + timeout_s
        while True:
            if self._timer_at > when:
                if self._timer is not None:
                    self._timer.cancel()
                self._timer, self._timer_at = loop.call_at(when, self._on_timer), when
            fut: asyncio.Future[float | None] = loop.create_future()
            self._waiter = fut
            try:
                fired = await fut
            finally:
                self._waiter = None
            if fired is None:
                return True
            if fired >= when:
                return False

    async def read_frames(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for bytes (decoded into ``frames``). Raises TimeoutError, or
        _LinkLostError when the port failed or ended."""
        if self.failure is None:
            # a partial frame held: wait only as long as its rest can take (MtiLinkConfig.partial_frame_timeout_s)
            partial = self.decoder.buffered_bytes > 0 and self.partial_frame_timeout_s < timeout_s
            self._partial_wait = partial
            try:
                # the timer and the bytes fall due together when this process ran late (a loaded machine, a
                # pause): the timer can win, though the bytes wait in the port; they are taken before a silence
                # or a truncated frame is judged, or a stall of ours would pass for the device's
                late = (not await self._wait(self.partial_frame_timeout_s if partial else timeout_s)
                        and not self._take() and self.failure is None and not await self._wait(LATE_BYTES_WAIT_S))
            finally:
                self._partial_wait = False
            if late:
                if partial:
                    # its rest is not coming: judge it (truncated) and take the frames hidden in the bytes it
                    # claimed
                    self.stats.partial_frames_flushed += 1
                    self.frames.extend(self.decoder.finish())
                    return
                raise TimeoutError
        if self.failure is not None and not self.frames:
            raise _LinkLostError(self.failure)


class MtiDevice:
    """``async for s in MtiDevice(uri, cfg, output_rate_hz=100): ...`` runs until ``close()`` or cancellation;
    breaking out of the loop closes the port. ``cfg`` is the driver's link section (the app's ``links.mti``),
    ``output_rate_hz`` the rate it configures the device for (the app's ``sensors.ahrs.rate_hz``)."""

    def __init__(self, uri: str, cfg: MtiLinkConfig | None = None, *, output_rate_hz: float = 100.0,
                 xdis: tuple[int, ...] = IMU_XDIS, on_event: Callable[[MtiEvent], None] | None = None,
                 time_scale: float = 1.0) -> None:
        self.cfg = cfg if cfg is not None else MtiLinkConfig()
        parsed: Uri = parse_uri(uri)
        if not parsed.is_serial:
            raise UriError(f"MTi port {uri!r}: a serial URI is expected, e.g. serial:/dev/ttyUSB0:115200")
        rate = float(output_rate_hz)
        if not (rate.is_integer() and 1 <= rate < 0xFFFF):
            raise ValueError(f"MTi output rate {output_rate_hz} Hz: SetOutputConfiguration takes a whole number "
                             f"of Hz in [1, 65534]")
        self.uri = parsed
        self.output_rate_hz = int(rate)
        self.xdis = xdis
        self.on_event = on_event
        self.decoder = XbusStreamDecoder()
        self.frame_decoder = ImuFrameDecoder(xdis)
        # the counter cross-check needs the message period; PacketCounter is in every default configuration
        self.unwrapper = SampleTimeUnwrapper(period_ticks=round(SAMPLE_TIME_FINE_HZ / self.output_rate_hz))
        self.time_scale = time_scale  # sensor seconds per wall second (accelerated SITL), for outage lengths
        self._last_sample_wall: float | None = None  # monotonic
        self.up = False  # samples are flowing
        self.stats = MtiStats(xbus=self.decoder.counters)
        self.events: deque[MtiEvent] = deque(maxlen=200)
        self.info: MtiInfo | None = None
        self.measuring = False
        self._closing = False
        self._link: _Link | None = None
        self._on_batch: Callable[[list[ImuSample]], None] = lambda _b: None  # run()'s consumer
        self._consumer_error: Exception | None = None
        self._last_sample_loop_s = -math.inf  # loop time of the last sample (or of the configuration's end)
        self._loop_time: Callable[[], float] = time.monotonic  # run()'s loop's clock

    @property
    def port(self) -> str:
        return self.uri.path

    def __aiter__(self) -> AsyncIterator[ImuSample]:
        return self.samples()

    def close(self) -> None:
        """Stop: the ``samples()`` and ``batches()`` iterators end at once."""
        self._closing = True
        if self._link is not None:
            self._link.shut()

    @property
    def in_outage(self) -> bool:
        """Lost and not yet regained."""
        return self._last_sample_wall is not None and not self.up

    def _event(self, kind: MtiEventKind, detail: str, level: int, silence_s: float = math.nan) -> None:
        ev = MtiEvent(kind, self.port, detail, time.time(), silence_s)
        self.events.append(ev)
        log.log(level, "MTi %s: %s%s", self.port, kind.value, f" ({detail})" if detail else "")
        if self.on_event is not None:
            self.on_event(ev)

    # -- configuration -----------------------------------------------------------------------------

    def _handle_unsolicited(self, link: _Link, f: XbusFrame) -> None:
        """A frame nobody asked for while configuring: answer a WakeUp (keeps the device in Config)."""
        if f.mid == MID.WAKE_UP:
            link.send(MID.WAKE_UP_ACK)

    async def _request(self, link: _Link, mid: MID, data: bytes, answer: MID) -> XbusFrame:
        """Send one message and wait for its answer, ``retries`` tries of ``ack_timeout_s``."""
        tries = self.cfg.retries
        loop = asyncio.get_running_loop()
        for attempt in range(tries):
            if attempt:
                self.stats.config_retries += 1
            link.send(mid, data)
            deadline = loop.time() + self.cfg.ack_timeout_s
            while True:
                while link.frames:
                    f = link.frames.popleft()
                    if f.mid == answer:
                        return f
                    if f.mid == MID.ERROR:
                        code, name = decode_error(f.data) if f.data else (-1, "no code")
                        raise MtiConfigError(f"{mid_name(mid)} refused: Error 0x{code:02X} {name}")
                    self._handle_unsolicited(link, f)
                left = deadline - loop.time()
                if left <= 0:
                    break
                with contextlib.suppress(TimeoutError):
                    await link.read_frames(left)
        raise MtiConfigError(f"no {mid_name(answer)} to {mid_name(mid)} after {tries} tries of "
                             f"{self.cfg.ack_timeout_s:g} s")

    async def _configure(self, link: _Link) -> None:
        self.measuring = False
        await self._request(link, MID.GO_TO_CONFIG, b"", MID.GO_TO_CONFIG_ACK)
        try:
            did = decode_device_id((await self._request(link, MID.REQ_DID, b"", MID.DEVICE_ID)).data)
            code = decode_product_code((await self._request(link, MID.REQ_PRODUCT_CODE, b"",
                                                            MID.PRODUCT_CODE)).data)
            fw = decode_firmware_rev((await self._request(link, MID.REQ_FW_REV, b"", MID.FIRMWARE_REV)).data)
        except XbusError as e:
            raise MtiConfigError(f"device identification: {e}") from None
        self.info = MtiInfo(did, code, fw)
        wanted = [(x, self.output_rate_hz) for x in self.xdis]
        ack = await self._request(link, MID.SET_OUTPUT_CONFIGURATION, encode_output_configuration(wanted),
                                  MID.SET_OUTPUT_CONFIGURATION_ACK)
        try:
            got = decode_output_configuration(ack.data)
        except XbusError as e:
            raise MtiConfigError(f"SetOutputConfigurationAck: {e}") from None
        if [tuple(g) for g in got] != wanted:
            shown = ", ".join(f"0x{x:04X}@{r}" for x, r in got)
            raise MtiConfigError(f"SetOutputConfigurationAck echoes [{shown}], not the configuration sent")
        await self._request(link, MID.GO_TO_MEASUREMENT, b"", MID.GO_TO_MEASUREMENT_ACK)
        self.measuring = True

    # -- measuring ---------------------------------------------------------------------------------

    def _sample(self, f: XbusFrame) -> ImuSample | None:
        try:
            s = self.frame_decoder.sample(f.data, self.unwrapper)
        except XbusError as e:
            self.stats.bad_payloads += 1
            if self.stats.bad_payloads <= 10 or self.stats.bad_payloads % 1000 == 0:
                log.warning("MTi %s: MTData2 at byte %d skipped (%d so far): %s", self.port, f.offset,
                            self.stats.bad_payloads, e)
            return None
        self.stats.samples += 1
        return s

    def _describe(self) -> str:
        info = self.info
        what = f"{info.product_code} #{info.device_id:08X} fw {info.firmware}, " if info else ""
        return f"{what}{self.output_rate_hz} Hz, {self.uri.baudrate} Bd"

    def _configured(self) -> None:
        """Configured and measuring: the samples should follow (they, not this, make the device up again)."""
        self.stats.connects += 1
        if self._last_sample_wall is not None:
            # configured again after an outage: if the device rebooted meanwhile (its clock and counter from 0),
            # its first sample goes this long after the last one on the timeline (SampleTimeUnwrapper.resync)
            self.unwrapper.resync((time.monotonic() - self._last_sample_wall) * self.time_scale)
        if self.stats.connects == 1:
            log.info("MTi %s: configured: %s", self.port, self._describe())
        else:
            self.stats.reconnects += 1
            log.debug("MTi %s: configured again (waiting for samples)", self.port)

    def _sample_flowing(self) -> None:
        """Samples arrived: the device is up (the first time) or regained (after a loss)."""
        now = time.monotonic()
        if self._last_sample_wall is None:
            self.up = True
            self._event(MtiEventKind.UP, self._describe(), logging.INFO)
        elif not self.up:
            self.up = True
            self.stats.regains += 1
            # on the wall clock, as the app lived it (scaled like the resync in _configured): the sample timeline
            # would not do, a rebooted device's clock restarts and a lockstep simulator's stops while it stalls
            gap = (now - self._last_sample_wall) * self.time_scale
            self._event(MtiEventKind.REGAINED, f"samples after {gap:.1f} s without; {self._describe()}",
                        logging.WARNING, gap)
        self._last_sample_wall = now

    def _lose(self, why: str) -> None:
        """Declare the loss, once per outage: the rest of the outage's failures are counted and logged at debug."""
        self.measuring = False
        if self.up:
            self.up = False
            self.stats.losses += 1
            silence = ((time.monotonic() - self._last_sample_wall) * self.time_scale
                       if self._last_sample_wall is not None else math.nan)
            self._event(MtiEventKind.LOST, why, logging.WARNING, silence)
        else:
            log.debug("MTi %s: %s (%s)", self.port, why, "still lost" if self.in_outage else "never up")

    async def samples(self) -> AsyncIterator[ImuSample]:
        """Connect, configure and yield samples for as long as the device is not closed (``batches()``, one
        sample at a time)."""
        async with contextlib.aclosing(self.batches()) as batches:
            async for batch in batches:
                for s in batch:
                    yield s
                    if self._closing:
                        return

    async def batches(self) -> AsyncIterator[list[ImuSample]]:
        """The samples each read of the port brought (in order; a list is never empty), for as long as the
        device is not closed: ``run()`` in a task of its own, its batches handed over through a queue."""
        loop = asyncio.get_running_loop()
        queue: deque[list[ImuSample]] = deque()
        waiter: list[asyncio.Future[None] | None] = [None]

        def put(batch: list[ImuSample]) -> None:
            queue.append(batch)
            w = waiter[0]
            if w is not None and not w.done():
                w.set_result(None)

        runner = asyncio.ensure_future(self.run(put))
        runner.add_done_callback(lambda _t: put([]))  # an empty batch: the end
        try:
            while True:
                while not queue:
                    waiter[0] = loop.create_future()
                    try:
                        await waiter[0]
                    finally:
                        waiter[0] = None
                batch = queue.popleft()
                if not batch:
                    break
                yield batch
                if self._closing:
                    break
            if runner.done():
                runner.result()  # its failure, raised here
        finally:
            if not runner.done():  # the consumer stopped: run() ends, its port closed (the device can run again)
                runner.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await runner

    def _open_port(self) -> serial.Serial:
        """The port opened non-blocking (pyserial sets the line up: raw, the baud rate), its input flushed."""
        ser = serial.Serial(self.uri.path, self.uri.baudrate, timeout=0, write_timeout=0)
        with contextlib.suppress(OSError):
            ser.reset_input_buffer()  # bytes queued before we listened are stale
        return ser

    def _deliver(self, batch: list[ImuSample]) -> None:
        self._last_sample_loop_s = self._loop_time()
        self._sample_flowing()
        self._on_batch(batch)

    def _sink(self, frames: list[XbusFrame]) -> int:
        """The reader callback's: the leading MTData2 frames of a read into samples, to the consumer now; a
        failure of the consumer ends ``run()`` with it."""
        batch: list[ImuSample] = []
        n = 0
        for f in frames:
            if f.mid != MID.MT_DATA2:
                break
            n += 1
            s = self._sample(f)
            if s is not None:
                batch.append(s)
        if batch:
            try:
                self._deliver(batch)
            except Exception as e:  # raised by run(), in its task
                self._consumer_error = e
                if self._link is not None:
                    self._link.shut()
        return n

    async def run(self, on_batch: Callable[[list[ImuSample]], None]) -> None:
        """Connect, configure and call ``on_batch(samples)`` with the samples of each read of the port (in
        order; never empty) for as long as the device is not closed; ``on_batch`` runs in the reader's callback
        (it must not block) and its exception ends ``run()``. The cheapest way in: no task switch per read."""
        self._on_batch = on_batch
        self._consumer_error = None
        failures_in_row = 0
        config_failures_in_row = 0
        loop = asyncio.get_running_loop()
        self._loop_time = loop.time
        stale_s = self.cfg.stale_timeout_s
        while not self._closing:
            try:
                ser = await loop.run_in_executor(None, self._open_port)
            except OSError as e:  # serial.SerialException is an OSError
                self.stats.open_failures += 1
                if failures_in_row == 0 and self._last_sample_wall is None:
                    self._event(MtiEventKind.OPEN_FAILED, str(e), logging.WARNING)
                else:
                    log.debug("MTi %s: cannot open: %s", self.port, e)
                failures_in_row += 1
                await asyncio.sleep(self.cfg.reconnect_interval_s)
                continue
            failures_in_row = 0
            if self._closing:  # closed while the executor opened it
                ser.close()
                break
            link = _Link(ser, loop, self.decoder, self.stats, self.cfg.partial_frame_timeout_s)
            self._link = link
            try:
                while not self._closing:
                    try:
                        link.sink = None  # configuring: every frame to the task
                        await self._configure(link)
                    except MtiConfigError as e:
                        self.stats.config_failures += 1
                        # the rest of a series is only counted; so is every one of an outage (declared already)
                        if config_failures_in_row == 0 and self._last_sample_wall is None:
                            self._event(MtiEventKind.CONFIG_FAILED, str(e), logging.ERROR)
                        else:
                            log.debug("MTi %s: configuration failed: %s", self.port, e)
                        config_failures_in_row += 1
                        break  # reopen the port: the device may be booting or another program holds it
                    config_failures_in_row = 0
                    self._configured()
                    # measure until the device goes silent or reboots (then configure again) or the
                    # link is lost (_LinkLostError)
                    # the stale clock: from the end of the configuration, then from each sample (_deliver)
                    self._last_sample_loop_s = loop.time()
                    frames = link.frames
                    link.sink = self._sink
                    while not self._closing:
                        if not frames:
                            now = loop.time()
                            left = self._last_sample_loop_s + stale_s - now
                            if left < -APP_STALL_S:  # the app did not run at the deadline: not the device's silence
                                self._app_stalled(-left)
                                continue
                            if left <= 0:
                                self._stale()
                                break
                            with contextlib.suppress(TimeoutError):
                                await link.read_frames(left)
                            continue
                        # the frames of one read together, up to a frame that changes the device's state
                        batch: list[ImuSample] = []
                        control = None
                        while frames:
                            f = frames.popleft()
                            if f.mid == MID.MT_DATA2:
                                s = self._sample(f)
                                if s is not None:
                                    batch.append(s)
                            elif f.mid == MID.WAKE_UP or f.mid == MID.ERROR:
                                control = f
                                break
                        if batch:
                            self._deliver(batch)
                        if control is None:
                            continue
                        if control.mid == MID.WAKE_UP:
                            self._rebooted(link)
                            break
                        self.stats.device_errors += 1
                        code, name = decode_error(control.data) if control.data else (-1, "no code")
                        self._event(MtiEventKind.DEVICE_ERROR, f"Error 0x{code:02X} {name}", logging.WARNING)
            except _LinkLostError as e:
                if self._consumer_error is not None:
                    raise self._consumer_error from None
                if not self._closing:
                    self.stats.disconnects += 1
                    self._lose(f"port failed: {e}")
            finally:
                link.sink = None
                self.measuring = False
                self._link = None
                await link.close()
                self.decoder.finish()  # a frame cut by the loss counts as truncated
            if not self._closing:
                await asyncio.sleep(self.cfg.reconnect_interval_s)

    def _app_stalled(self, late_s: float) -> None:
        """The stale timer fired ``late_s`` past its deadline: the app itself stalled; the clock restarts now."""
        self.stats.app_stalls += 1
        self._last_sample_loop_s = self._loop_time()
        log.info("MTi %s: the app did not run for %.2f s past the silence deadline: its clock restarts",
                 self.port, late_s)

    def _stale(self) -> None:
        self.stats.stale_timeouts += 1
        self._lose(f"no MTData2 for {self.cfg.stale_timeout_s:g} s")

    def _rebooted(self, link: _Link) -> None:
        self.stats.device_reboots += 1
        link.send(MID.WAKE_UP_ACK)  # keep it in Config state for the configuration that follows
        link.frames.clear()
        self._lose("the device rebooted: WakeUp while measuring")

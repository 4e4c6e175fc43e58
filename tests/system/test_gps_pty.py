"""The GPS driver against the GPS emulator over a real pseudo-terminal: fixes arrive as handed over (to the
formatted resolution) and placed on the navigation timeline. Its events speak of good fixes, not of the port:
an outage (a port unplugged and plugged back, a receiver silent for many stale timeouts, sentences without a
position) is one "lost" and one "regained", the return declared at the first good fix after it, with the
outage's length, however often the port was reopened on the way."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from drivers.gps import GpsDevice, LinkEvent, LinkEventKind
from drivers.nmea import KNOT_MPS
from drivers.vocab.link_settings import GpsLinkConfig
from drivers.vocab.messages import GpsFix
from sim.gps_emulator import GpsEmulator

LATENCY_S = 0.25  # what the test's "receiver" takes from fix validity to its first byte
JITTER_S = [0.0, 0.07, 0.03, 0.11, 0.02, 0.05, 0.09]  # extra reception delay per epoch (serial, loop)


def _fix(k: int) -> GpsFix:
    return GpsFix(t_s=100.0 + k, lat_deg=23.1536 + 1.234567e-5 * k, lon_deg=-82.3589 - 0.987654e-5 * k,
                  alt_m=-0.12, fix_quality=1, num_sats=9, hdop=0.9, speed_mps=1.8 + 0.01 * k,
                  course_deg=(350.0 + 7.3 * k) % 360.0, utc_time_s=86398.0 + k)  # crosses midnight


async def _until(cond: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
    async def poll() -> None:
        while not cond():
            await asyncio.sleep(0.005)

    try:
        await asyncio.wait_for(poll(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


def _kinds(events: list[LinkEvent]) -> list[LinkEventKind]:
    return [e.kind for e in events if e.kind is not LinkEventKind.OPEN_FAILED]


def test_fixes_over_a_pty_and_an_unplug_is_one_loss_and_one_return_at_the_next_fix(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """GIVEN the emulator at tmp/gps0 and the driver on serial:tmp/gps0:4800 with a navigation clock that
    reads each epoch LATENCY_S + jitter after the fix's t_s, WHEN four fixes are sent, the emulator is
    unplugged and plugged back, and three more are sent, THEN the driver yields all seven with positions
    equal to the emulator's formatting (1e-5 minute), on the timeline at the fixes' own t_s (the jitter
    filtered out), and loses no sentence; it reports up at the first fix, lost at the unplug, nothing when
    the port opens again, and regained at the first fix after, with the time without one."""
    emu = GpsEmulator(tmp_path / "gps0")
    emu.open()
    nav_now = [math.nan]
    events: list[LinkEvent] = []
    cfg = GpsLinkConfig(reconnect_interval_s=0.05, stale_timeout_s=30.0, latency_s=LATENCY_S)
    dev = GpsDevice(f"serial:{emu.path}:4800", lambda: nav_now[0], cfg, on_event=events.append)
    got: list[GpsFix] = []
    unplugged_for: list[float] = []

    async def consume() -> None:
        async for fix in dev.fixes():
            got.append(fix)

    async def send(k: int) -> None:
        fix = _fix(k)
        nav_now[0] = fix.t_s + LATENCY_S + JITTER_S[k]
        before = dev.stats.bytes_received
        data = emu.send(fix)
        await _until(lambda: dev.stats.bytes_received >= before + len(data), f"epoch {k} to arrive")

    async def scenario() -> None:
        task = asyncio.create_task(consume())
        try:
            await _until(lambda: dev.connected, "the first connection")
            for k in range(4):
                await send(k)
            await _until(lambda: len(got) == 4, "four fixes")
            t_last = time.monotonic()
            emu.unplug()
            await _until(lambda: LinkEventKind.LOST in _kinds(events), "the loss to be reported")
            emu.plug()
            await _until(lambda: dev.connected and dev.stats.reconnects >= 1, "the port to open again")
            await asyncio.sleep(0.3)  # open, and nothing said: an open port is no fix
            assert _kinds(events) == [LinkEventKind.UP, LinkEventKind.LOST]
            unplugged_for.append(time.monotonic() - t_last)
            for k in range(4, 7):
                await send(k)
            await _until(lambda: len(got) == 7, "seven fixes")
            unplugged_for.append(time.monotonic() - t_last)
        finally:
            dev.close()
            emu.close()
            await asyncio.wait_for(task, 5.0)

    with caplog.at_level(logging.INFO, logger="drivers.gps"):
        asyncio.run(scenario())

    step_deg = 1e-5 / 60.0
    for k, fix in enumerate(got):
        sent = _fix(k)
        assert fix.t_s == pytest.approx(sent.t_s, abs=1e-9), f"epoch {k}: placed at {fix.t_s}"
        assert fix.utc_time_s == sent.utc_time_s % 86400.0
        q_lat = round(sent.lat_deg * 60e5) / 60e5  # what 5 decimals of minutes carry
        q_lon = -round(-sent.lon_deg * 60e5) / 60e5
        assert fix.lat_deg == pytest.approx(q_lat, abs=1e-12) and abs(fix.lat_deg - sent.lat_deg) <= step_deg / 2
        assert fix.lon_deg == pytest.approx(q_lon, abs=1e-12) and abs(fix.lon_deg - sent.lon_deg) <= step_deg / 2
        assert fix.speed_mps == pytest.approx(sent.speed_mps, abs=0.0005 * KNOT_MPS)
        assert fix.course_deg == pytest.approx(sent.course_deg, abs=0.005)
        assert (fix.alt_m, fix.num_sats, fix.hdop, fix.fix_quality) == (-0.12, 9, 0.9, 1)
    assert _kinds(events) == [LinkEventKind.UP, LinkEventKind.LOST, LinkEventKind.REGAINED]
    lost, back = events[-2], events[-1]
    assert lost.detail.startswith("port failed")
    # the outage runs from the last good fix before the unplug to the first after the plug
    assert unplugged_for[0] <= back.silence_s <= unplugged_for[1]
    assert back.detail == f"a good fix after {back.silence_s:.1f} s without"
    s = dev.stats
    assert (s.connects, s.reconnects, s.disconnects, s.fixes, s.losses, s.regains) == (2, 1, 1, 7, 1, 1)
    assert (s.nmea.good, s.nmea.bad_checksum, s.nmea.truncated, s.nmea.malformed) == (21, 0, 0, 0)
    assert emu.device.dropped_bytes == 0
    logged = [r.getMessage() for r in caplog.records if r.name == "drivers.gps" and r.levelno >= logging.INFO]
    assert sum("lost (port failed" in m for m in logged) == 1
    assert sum("regained (a good fix after" in m for m in logged) == 1
    assert not any("reopen" in m for m in logged)  # the reopen is at debug level only


async def _feed(emu: GpsEmulator, period_s: float, fixes: Callable[[int], GpsFix], stop: asyncio.Event) -> int:
    """Send an epoch every ``period_s`` until ``stop``; returns how many were sent."""
    k = 0
    while not stop.is_set():
        emu.send(fixes(k))
        k += 1
        await asyncio.sleep(period_s)
    return k


def test_a_receiver_silent_for_many_stale_timeouts_is_one_loss_and_one_return(tmp_path: Path) -> None:
    """GIVEN a driver with stale_timeout_s = 0.3 receiving a fix every 0.1 s WHEN the receiver goes silent
    for 1.5 s (five stale timeouts: the port is reopened each time) and then sends again THEN the driver
    reports exactly one loss ("no data for 0.3 s") and one return, at the first fix after the silence, with
    the outage's length (the silence, to a period and the loop's slack), and fixes flow again."""
    emu = GpsEmulator(tmp_path / "gps0", talker="GN")
    emu.open()
    cfg = GpsLinkConfig(reconnect_interval_s=0.05, stale_timeout_s=0.3)
    dev = GpsDevice(f"serial:{emu.path}:9600", lambda: 5.0, cfg)
    got: list[GpsFix] = []
    silence_s = 1.5

    async def consume() -> None:
        async for fix in dev.fixes():
            got.append(fix)

    async def scenario() -> None:
        task = asyncio.create_task(consume())
        stop = asyncio.Event()
        try:
            await _until(lambda: dev.connected, "the first connection")
            feeder = asyncio.create_task(_feed(emu, 0.1, _fix, stop))
            await _until(lambda: len(got) >= 5, "five fixes")
            emu.silent = True
            await asyncio.sleep(silence_s)
            assert [e.kind for e in dev.events] == [LinkEventKind.UP, LinkEventKind.LOST]
            emu.silent = False
            n = len(got)
            await _until(lambda: len(got) >= n + 5, "five fixes after the silence")
            stop.set()
            await feeder
        finally:
            dev.close()
            emu.close()
            await asyncio.wait_for(task, 5.0)

    asyncio.run(scenario())
    assert [e.kind for e in dev.events] == [LinkEventKind.UP, LinkEventKind.LOST, LinkEventKind.REGAINED]
    lost, back = dev.events[1], dev.events[2]
    assert lost.detail == "no data for 0.3 s" and lost.silence_s >= 0.3
    assert silence_s <= back.silence_s <= silence_s + 0.6, back
    s = dev.stats
    assert s.stale_timeouts >= 3 and s.reconnects >= 3  # reopened again and again, silently
    assert (s.losses, s.regains) == (1, 1)
    assert got[0].lat_deg == pytest.approx(_fix(0).lat_deg, abs=1e-5 / 60 / 2)


def test_sentences_without_a_position_are_a_loss_and_the_next_good_fix_the_return(tmp_path: Path) -> None:
    """GIVEN a driver with stale_timeout_s = 0.3 receiving a good fix every 0.1 s WHEN the receiver goes on
    sending every 0.1 s but without a position (quality 0: the antenna lost) for 1.2 s, then with one again
    THEN one loss ("no good fix for 0.3 s") while the port stays open (bytes flow: no stale, no reopen), and
    one return at the first good fix, with the time without one."""
    emu = GpsEmulator(tmp_path / "gps0")
    emu.open()
    cfg = GpsLinkConfig(reconnect_interval_s=0.05, stale_timeout_s=0.3)
    dev = GpsDevice(f"serial:{emu.path}:4800", lambda: 5.0, cfg)
    got: list[GpsFix] = []
    no_fix = [False]

    def fixes(k: int) -> GpsFix:
        f = _fix(k)
        return dataclasses.replace(f, fix_quality=0, num_sats=0) if no_fix[0] else f

    async def consume() -> None:
        async for fix in dev.fixes():
            got.append(fix)

    async def scenario() -> None:
        task = asyncio.create_task(consume())
        stop = asyncio.Event()
        try:
            await _until(lambda: dev.connected, "the first connection")
            feeder = asyncio.create_task(_feed(emu, 0.1, fixes, stop))
            await _until(lambda: len(got) >= 5, "five fixes")
            no_fix[0] = True
            await asyncio.sleep(1.2)
            no_fix[0] = False
            await _until(lambda: len(dev.events) >= 3, "the return")
            stop.set()
            await feeder
        finally:
            dev.close()
            emu.close()
            await asyncio.wait_for(task, 5.0)

    asyncio.run(scenario())
    assert [e.kind for e in dev.events] == [LinkEventKind.UP, LinkEventKind.LOST, LinkEventKind.REGAINED]
    assert dev.events[1].detail == "no good fix for 0.3 s"
    assert 1.2 <= dev.events[2].silence_s <= 1.2 + 0.6
    s = dev.stats
    assert (s.stale_timeouts, s.reconnects, s.losses, s.regains) == (0, 0, 1, 1)
    assert any(not f.valid for f in got)  # the fixes without a position still reached the consumer


def test_a_stall_of_the_app_itself_is_not_a_silent_receiver(tmp_path: Path) -> None:
    """GIVEN a driver with stale_timeout_s = 0.3 and a receiver sending a fix every 0.05 s from its own thread
    WHEN the app's event loop stalls for 0.8 s (a loaded machine, a compile: longer than the stale timeout)
    while the receiver goes on THEN no loss is declared: the read's timer and the bytes that came meanwhile
    fall due in the same loop turn, and the bytes are taken before the silence is judged (a loss here would
    change a lockstep run under load)."""
    emu = GpsEmulator(tmp_path / "gps0", talker="GN")
    emu.open()
    cfg = GpsLinkConfig(reconnect_interval_s=0.05, stale_timeout_s=0.3)
    dev = GpsDevice(f"serial:{emu.path}:9600", lambda: 5.0, cfg)
    got: list[GpsFix] = []
    stop = threading.Event()

    def receiver() -> None:  # a thread: it must go on while the loop is stalled
        k = 0
        while not stop.wait(0.05):
            emu.send(_fix(k))
            k += 1

    async def consume() -> None:
        async for fix in dev.fixes():
            got.append(fix)

    async def scenario() -> None:
        task = asyncio.create_task(consume())
        feeder = threading.Thread(target=receiver, daemon=True)
        try:
            await _until(lambda: dev.connected, "the first connection")
            feeder.start()
            await _until(lambda: len(got) >= 5, "five fixes")
            time.sleep(0.8)  # the stall: the loop runs nothing, the receiver's bytes queue in the pty
            n = len(got)
            await _until(lambda: len(got) >= n + 5, "five fixes after the stall")
        finally:
            stop.set()
            if feeder.is_alive():
                feeder.join(5.0)
            dev.close()
            emu.close()
            await asyncio.wait_for(task, 5.0)

    asyncio.run(scenario())
    assert [e.kind for e in dev.events] == [LinkEventKind.UP], dev.events
    assert (dev.stats.losses, dev.stats.stale_timeouts) == (0, 0)

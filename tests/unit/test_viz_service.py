"""The live-view service (app/services/viz.py) on the bus: a stalled rerun never holds up the 100 Hz
publisher (the service's queue drops its oldest, counted), a sink that cannot open is said once, and a
saved recording holds the decimated frames."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from app.services.bus import Bus, Topic
from app.services.nav import TickRecord
from app.services.viz import VizService
from app.vehicle import Notice, Severity, TickOutput
from app.viz import RerunTarget, VizError
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, ImuSample, NavEstimate

ORIGIN = Origin(59.0, 10.0)


def _record(k: int) -> TickRecord:
    t = 0.01 * k
    imu = ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.1,
                    gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
    est = NavEstimate(t_s=t, strategy="mains", north_m=t, east_m=0.0, heading_rad=0.1, u_mps=1.0, v_mps=0.0,
                      r_radps=0.0, current_speed_mps=0.1, current_dir_rad=0.0, std_north_m=1.0, std_east_m=1.0)
    cmd = ActuatorCommand(t_s=t, thruster_rpm=500.0, rudder_rad=0.0, stern_plane_rad=0.0)
    out = TickOutput(t_s=t, command=cmd, nav={"mains": est}, mission=None, gps=None, depth_m=1.0)
    return TickRecord(imu, (), (), out)


class StalledRec:
    """A recording stream whose every call blocks until released (a viewer that stopped reading)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.calls = 0

    def _block(self, *_a: Any, **_k: Any) -> None:
        self.calls += 1
        self.release.wait(10.0)

    set_time = log = _block

    def flush(self, **_k: Any) -> None:
        pass

    def disconnect(self) -> None:
        pass


async def _publish(bus: Bus, n: int) -> float:
    """n samples at the tick's pace (a loop turn between them); the longest publish, s."""
    worst = 0.0
    for k in range(n):
        t0 = time.perf_counter()
        bus.publish(Topic.RECORD, _record(k))
        worst = max(worst, time.perf_counter() - t0)
        await asyncio.sleep(0.001)
    return worst


def test_a_stalled_sink_never_blocks_the_publisher_and_drops_are_counted() -> None:
    pytest.importorskip("rerun")
    stalled = StalledRec()

    async def main() -> tuple[float, dict[str, int], VizService]:
        bus = Bus()
        viz = VizService(bus, RerunTarget("save", "unused.rrd"), ["mains"], ORIGIN, opener=lambda: stalled,
                         batch_s=0.01, maxlen=50)
        task = asyncio.create_task(viz.run())
        worst = await _publish(bus, 600)
        drops = bus.drops()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        stalled.release.set()
        viz.close(timeout_s=5.0)
        return worst, drops, viz

    worst, drops, viz = asyncio.run(main())
    assert stalled.calls >= 1  # the worker got a batch and is stuck in it
    # a publish waiting on the stalled sink would take its whole stall (10 s); the margin is for a loaded machine
    assert worst < 0.05, f"a publish took {worst * 1e3:.1f} ms"
    key = "viz/record+mission+notice+link+event"
    assert drops.get(key, 0) >= 600 - 50 - 100, drops  # all but the queue and the first batch
    assert viz._thread is not None and not viz._thread.is_alive()


def test_a_sink_that_cannot_open_is_said_once_and_the_rest_runs_on(caplog: pytest.LogCaptureFixture) -> None:
    def refuse() -> Any:
        raise VizError("no rerun viewer at rerun+http://127.0.0.1:1/proxy")

    async def main() -> int:
        bus = Bus()
        viz = VizService(bus, RerunTarget("connect", "rerun+http://127.0.0.1:1/proxy"), ["mains"], ORIGIN,
                         opener=refuse, batch_s=0.01)
        task = asyncio.create_task(viz.run())
        await _publish(bus, 100)
        await asyncio.wait_for(task, 2.0)  # ended on its own, without raising
        assert viz.failed
        return sum(bus.drops().values())

    with caplog.at_level(logging.WARNING, logger="app.services.viz"):
        asyncio.run(main())
    said = [r for r in caplog.records if "live view is off" in r.getMessage()]
    assert len(said) == 1


async def _until(done: Callable[[], bool], timeout_s: float = 30.0) -> None:
    """Poll ``done`` on the loop (the service's batches go out every ``batch_s``) until it holds or the timeout
    passes; the test's assertions then say what was missing."""
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)


def test_saved_recording_holds_the_decimated_frames_and_the_events(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    out = tmp_path / "app" / "run.rrd"

    async def main() -> VizService:
        bus = Bus()
        viz = VizService(bus, RerunTarget("save", str(out)), ["mains"], ORIGIN, batch_s=0.01)
        task = asyncio.create_task(viz.run())
        # the sink opens in the worker: waited for by its state, not by a fixed sleep (on a loaded machine the
        # open takes longer than any sleep chosen here, and the samples would queue behind it)
        await _until(lambda: viz.logger is not None or viz.failed)
        for k in range(300):
            bus.publish(Topic.RECORD, _record(k))
            if k == 150:
                bus.publish(Topic.NOTICE, Notice(1.5, Severity.WARNING, "AHRS stale"))
            await asyncio.sleep(0)
        await _until(lambda: viz.samples >= 300 or viz.failed)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        viz.close(timeout_s=5.0)
        return viz

    viz = asyncio.run(main())
    assert not viz.failed and viz.logger is not None
    assert viz.samples == 300 and viz.logger.frames == 30
    rows: dict[str, int] = {}
    for line in RrdReader(out).store().summary().splitlines():
        if "static=False" in line:
            entity = line.split()[0]
            rows[entity] = rows.get(entity, 0) + int(line.split("rows=")[1].split()[0])
    assert rows["/series/heading/measured"] == 30
    assert rows["/map/mains/track"] == 30
    assert rows["/events"] == 1

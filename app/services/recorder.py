"""The run recorder: one MAVLink 2 tlog per run of everything the app took in and put out, readable by
pymavlink, MAVExplorer and ``drivers.tlog.read_tlog`` (the same format ``hrc-auv simulate`` writes).

Per AHRS sample, in the order the tick took them (``app.services.nav.TickRecord``), so a reader can give
the tick the same inputs in the same groups: the GPS fixes and depth readings handed to the tick with this
sample (each stamped with its own ``t_s``), the AHRS sample, the command, every strategy's estimate (all
of them at the AHRS rate; every ``FULL_EVERY``-th with the GLOBAL_POSITION_INT and current values that
people look at). The tick's inputs are logged without loss (``drivers.tlog``: float32 triples where
MAVLink has float32), so a replay can reproduce the estimates. Besides: every mission transition, item
report and notice as STATUSTEXT, every event applied to the tick (ground-station commands, missions,
parameters, failsafes) as a STATUSTEXT line, and every MAVLink message to and from each ground station
byte for byte with its own ids (``Topic.GCS``), stamped with the navigation time of the last sample.

Durability: what the bus queued is written every ``BATCH_S`` (0.1 s), the file flushed at least every
``flush_period_s`` (1 s) of wall time, so a kill -9 loses at most the last second; what was flushed reads
back up to the cut (``read_tlog`` reports the cut). The recorder reads the bus: if it ever falls behind, its
queue drops the oldest items and the drops are counted (``Bus.drops()``) and said in the log, never holding
up the 100 Hz path.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.geo import Origin
from app.services.bus import Bus, Topic
from app.services.status import AppliedEvent, GcsTraffic
from app.vehicle import Notice, TickOutput
from drivers.tlog import TlogWriter

log = logging.getLogger(__name__)

BATCH_S = 0.1  # how often the recorder writes what the bus queued (at 100 Hz: ten samples at a time)
FULL_EVERY = 10  # every 10th estimate (10 Hz) also as GLOBAL_POSITION_INT and NAMED_VALUE_FLOATs
RECORD_QUEUE = 2000  # 20 s of samples before the oldest are dropped


class Recorder:
    """Writes ``path`` from the bus until cancelled; ``close()`` flushes and closes it."""

    TOPICS = (Topic.RECORD, Topic.MISSION, Topic.NOTICE, Topic.EVENT, Topic.GCS)

    def __init__(self, bus: Bus, path: Path, origin: Origin, *, flush_period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = path
        self.bus = bus
        self.writer = TlogWriter(path, origin=origin)
        self.flush_period_s = flush_period_s
        self.clock = clock
        self.t_s = 0.0  # navigation time of the last sample written: the stamp of what has none
        self.samples = 0
        # one queue in publish order: an event is logged between the samples it came between
        self._sub = bus.subscribe_merged(self.TOPICS, "recorder", RECORD_QUEUE)
        self._last_flush = clock()
        self._closed = False

    async def run(self) -> None:
        sub = self._sub
        try:
            while True:
                # in batches: one wake-up every BATCH_S rather than one per AHRS sample (each costs a loop
                # turn, as much as writing the sample); the file is flushed at least every flush_period_s
                await asyncio.sleep(BATCH_S)
                while (item := sub.get_nowait()) is not None:
                    self._write(*item)
                now = self.clock()
                if now - self._last_flush >= self.flush_period_s:
                    self.writer.flush()
                    self._last_flush = now
        finally:
            self.close()

    def close(self) -> None:
        """Write what is queued, flush and close (idempotent: SIGTERM, normal end, a failed task)."""
        if self._closed:
            return
        self._closed = True
        while (item := self._sub.get_nowait()) is not None:
            self._write(*item)
        self.writer.close()
        self._sub.close()
        drops = {k: v for k, v in self.bus.drops().items() if k.startswith("recorder/")}
        if drops:
            log.warning("recorder: items dropped while it fell behind: %s", drops)

    # -- writing ----------------------------------------------------------------------------------
    def _write(self, topic: Topic, item: Any) -> None:
        w = self.writer
        t = self.t_s
        if topic is Topic.RECORD:
            self._write_step(item)
        elif topic is Topic.GCS:
            assert isinstance(item, GcsTraffic)
            w.write_message(t, item.msg)
        elif topic is Topic.NOTICE:
            assert isinstance(item, Notice)
            w.write_text(t, int(item.severity), item.text)
        elif topic is Topic.EVENT:
            assert isinstance(item, AppliedEvent)
            r = item.result
            w.write_text(t, 6, f"event {_event_text(item.event)} -> {r.outcome.name}: {r.text}")
        elif topic is Topic.MISSION:
            self._write_mission(item)

    def _write_step(self, rec: Any) -> None:
        w = self.writer
        for d in rec.depth:
            w.write_depth(d)
        for g in rec.gps:
            w.write_gps(g)
        w.write_imu(rec.imu)
        out: TickOutput = rec.out
        w.write_command(out.command)
        full = self.samples % FULL_EVERY == 0
        for est in out.nav.values():
            w.write_nav(est, full=full)
        self.t_s = rec.imu.t_s
        self.samples += 1

    def _write_mission(self, out: TickOutput) -> None:
        w, t = self.writer, self.t_s
        m = out.mission
        if m is not None:
            for tr in m.transitions:
                w.write_text(t, 5, f"mission: {tr}")
            for rep in m.reports:
                closest = f", closest {rep.closest_m:.1f} m" if math.isfinite(rep.closest_m) else ""
                w.write_text(t, 6, f"mission: item {rep.seq} {rep.outcome} at t={rep.t_s:.2f} s{closest}")
        if out.current_id is not None:
            c = out.current_id
            w.write_text(t, 5, f"current identified: {c.V_c_mps:.4f} m/s to {c.beta_c_deg:.2f} deg "
                         f"(se {c.V_c_se_mps:.4f} m/s, {c.beta_c_se_deg:.2f} deg)")


def _event_text(ev: Any) -> str:
    """One line for an event (a mission's items are logged by the ground-station traffic, not repeated here)."""
    from app.vehicle import UploadMission

    if isinstance(ev, UploadMission):
        return f"UploadMission({len(ev.items)} items, source={ev.source!r})"
    return repr(ev)

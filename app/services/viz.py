"""The live view (``--rerun``): what the app knows, logged to rerun (``app.viz``) from the bus.

Never on the 100 Hz path. The service reads one merged bus queue (``Bus.subscribe_merged``, bounded, drops
the oldest and counts them against ``viz/...`` in ``Bus.drops()``), like the recorder, and hands what it
drained every ``BATCH_S`` to its own worker thread, which makes the rerun calls. rerun can block (a spawn
starts a viewer, a connect waits for it, a flush to a viewer gone waits for its timeout): then the worker is
busy, the service stops draining, and the bus queue drops its oldest items; the tick never waits. The
thread is a daemon: a stalled rerun never holds up the app's exit.

A rerun failure (the viewer cannot be spawned, nothing listens at the URL, a write fails) is said once in
the log and ends the service; the app runs on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

from app.services.bus import Bus, Topic
from app.services.status import AppliedEvent
from app.vehicle import Notice, TickOutput
from app.viz import DECIMATE, RerunTarget, VizError, VizLogger, close_recording, open_recording, severity_level
from drivers.vocab.geo import Origin
from drivers.vocab.messages import MissionItem

log = logging.getLogger(__name__)

BATCH_S = 0.1  # how often the queued items go to the worker (at 100 Hz: ten samples, one of them drawn)
VIZ_QUEUE = 1000  # 10 s of samples before the oldest are dropped
CLOSE_TIMEOUT_S = 1.0  # what the app's shutdown gives the worker to flush


class VizService:
    """Logs the bus to a rerun recording until cancelled; ``close()`` flushes (bounded) and disconnects."""

    TOPICS = (Topic.RECORD, Topic.MISSION, Topic.NOTICE, Topic.LINK, Topic.EVENT)

    def __init__(self, bus: Bus, target: RerunTarget, strategies: Sequence[str], origin: Origin, *,
                 mission_items: Callable[[], Sequence[MissionItem]] | None = None, name: str = "run",
                 opener: Callable[[], Any] | None = None, batch_s: float = BATCH_S,
                 maxlen: int = VIZ_QUEUE) -> None:
        self.bus = bus
        self.target = target
        self.strategies = tuple(strategies)
        self.origin = origin
        self.mission_items = mission_items
        self.batch_s = batch_s
        self._opener = opener or (lambda: open_recording(target, self.strategies, name=name))
        self._sub = bus.subscribe_merged(self.TOPICS, "viz", maxlen)
        self._batches: queue.Queue[list[tuple[Topic, Any, bool]] | None] = queue.Queue()
        self._idle = threading.Event()  # the worker waits for a batch (set) or is logging one (clear)
        self._done = threading.Event()  # the worker has ended (closed the recording, or failed)
        self._failed = False
        self._items: Sequence[MissionItem] | None = None
        self._t_s = 0.0  # navigation time of the last sample: the stamp of what has none (link events)
        self._thread: threading.Thread | None = None
        self.logger: VizLogger | None = None
        self.batches = 0
        self.samples = 0  # AHRS samples seen (every DECIMATE-th drawn)
        if opener is None:
            _preload()

    @property
    def failed(self) -> bool:
        return self._failed

    async def run(self) -> None:
        self._thread = threading.Thread(target=self._work, name="viz", daemon=True)
        self._thread.start()
        sub = self._sub
        try:
            while not self._done.is_set():
                await asyncio.sleep(self.batch_s)
                if not self._idle.is_set():
                    continue  # rerun is busy (or still opening): the bus queue holds, then drops the oldest
                batch = []
                while (item := sub.get_nowait()) is not None:
                    topic, x = item
                    due = False
                    if topic is Topic.RECORD:
                        # decimated here: the worker (and its share of the GIL) sees one sample in ten,
                        # and the others only for the GPS fixes they carry
                        due = self.samples % DECIMATE == 0
                        self.samples += 1
                        if not due and not x.gps:
                            continue
                    batch.append((topic, x, due))
                if batch:
                    self._idle.clear()
                    self._batches.put(batch)
        finally:
            # no waiting here: a cancelled run is the app shutting down, and the outputs go neutral first
            self.stop()

    def stop(self) -> None:
        """Stop reading the bus and tell the worker to finish (does not wait)."""
        if not self._sub.closed:
            self._sub.close()
            self._batches.put(None)
            drops = {k: v for k, v in self.bus.drops().items() if k.startswith("viz/")}
            if drops:
                log.warning("viz: items dropped while rerun fell behind: %s", drops)

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """``stop()``, then let the worker flush what it has, waiting at most ``timeout_s``."""
        self.stop()
        if self._thread is not None:
            self._thread.join(timeout_s)

    # -- the worker thread ------------------------------------------------------------------------
    def _work(self) -> None:
        rec = None
        try:
            try:
                rec = self._opener()
            except VizError as e:
                self._fail(f"{e}")
                return
            self.logger = VizLogger(rec, self.strategies, origin=self.origin)
            if self.target.mode == "save":
                log.info("viz: rerun recording %s", self.target.arg)
            self._idle.set()
            while (batch := self._batches.get()) is not None:
                for topic, item, due in batch:
                    self._handle(topic, item, due)
                self.batches += 1
                self._idle.set()
        except Exception as e:  # whatever rerun raises: said once, the app runs on without the view
            self._fail(f"{type(e).__name__}: {e}")
        finally:
            if self.logger is not None:
                try:
                    self.logger.flush()
                except Exception as e:
                    if not self._failed:
                        self._fail(f"{type(e).__name__}: {e}")
            if rec is not None:
                close_recording(rec, timeout_s=CLOSE_TIMEOUT_S)
            self._done.set()

    def _fail(self, why: str) -> None:
        self._failed = True
        log.warning("viz: the live view is off for the rest of the run: %s", why)

    def _handle(self, topic: Topic, item: Any, due: bool) -> None:
        lg = self.logger
        assert lg is not None
        if topic is Topic.RECORD:
            self._t_s = item.imu.t_s
            for g in item.gps:
                lg.gps(g)
            if due:
                self._frame(lg, item)
        elif topic is Topic.MISSION:
            out: TickOutput = item
            m = out.mission
            if m is not None:
                for tr in m.transitions:
                    lg.event(tr.t_s, f"mission: {tr}", "INFO")
                for rep in m.reports:
                    closest = f", closest {rep.closest_m:.1f} m" if math.isfinite(rep.closest_m) else ""
                    lg.event(rep.t_s, f"mission: item {rep.seq} {rep.outcome}{closest}", "INFO")
            if out.current_id is not None:
                c = out.current_id
                lg.event(out.t_s, f"current identified: {c.V_c_mps:.4f} m/s to {c.beta_c_deg:.2f} deg", "INFO")
        elif topic is Topic.NOTICE:
            n: Notice = item
            lg.event(n.t_s, n.text, severity_level(int(n.severity)))
        elif topic is Topic.EVENT:
            ev: AppliedEvent = item
            lg.event(self._t_s, f"event {type(ev.event).__name__} -> {ev.result.outcome.name}: {ev.result.text}",
                     "DEBUG")
        elif topic is Topic.LINK:
            kind = getattr(item, "kind", "?")
            port = getattr(item, "port", "autopilot")
            detail = getattr(item, "detail", "")
            lg.event(self._t_s, f"link {port}: {kind}" + (f" ({detail})" if detail else ""), "DEBUG")

    def _frame(self, lg: VizLogger, rec: Any) -> None:
        out: TickOutput = rec.out
        if self.mission_items is not None:
            items = self.mission_items()
            if items is not self._items:  # a new mission was uploaded (or the first): redraw the plan
                self._items = items
                lg.waypoints(items)
        m = out.mission
        ref = m.reference.heading_ref_rad if m is not None and m.reference.thruster_on else math.nan
        lg.frame(out.t_s, nav=out.nav, heading_rad=rec.imu.heading_rad, command=out.command,
                 heading_ref_rad=ref, depth_m=out.depth_m, active_seq=m.current_seq if m is not None else -1)


def _preload() -> None:
    """Import rerun now, before the samples flow: an import holds the GIL for about a second, which in the
    worker thread would stall the tick (the worker then only opens the sink, which waits outside the GIL)."""
    with contextlib.suppress(ImportError):  # said by the worker, which cannot open the sink then
        import rerun.blueprint  # noqa: F401 (imports rerun too)

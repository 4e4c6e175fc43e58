"""The run recorder: one MAVLink 2 tlog per run of everything the app took in and put out, readable by
pymavlink, MAVExplorer and ``drivers.tlog.read_tlog`` (the same format ``hrc-auv simulate`` writes).

Per AHRS sample, in the order the tick took them (``app.services.nav.TickRecord``), so a reader can give
the tick the same inputs in the same groups: the GPS fixes and depth readings handed to the tick with this
sample (each stamped with its own ``t_s``), the AHRS sample, the command, every strategy's estimate (all
of them at the AHRS rate; every ``FULL_EVERY``-th with the GLOBAL_POSITION_INT and current values that
people look at). The tick's inputs are logged without loss (``drivers.tlog``: float32 triples where
MAVLink has float32), so a replay can reproduce the estimates. Besides: every mission transition, item
report and notice as STATUSTEXT, every event applied to the tick (ground-station commands, missions,
parameters, failsafes) as a STATUSTEXT line, and the MAVLink messages to and from the ground stations
byte for byte with their own ids (``Topic.GCS``), stamped with the navigation time of the last sample.

Ground-station traffic, once each. The ground-station face sends a copy of a message to every link (its
telemetry, its STATUSTEXTs); the log holds it once. A message sent on several links at once (the same frame
but for the link's sequence number and signature, the copies sent back to back with nothing else between)
is recorded once with link number 0 in its record's time (pymavlink's ``msg._link``); a message sent on one
link (an answer to that link's request, or every message when there is one link) and a message received
carry that link's number, 1 to 3 (the fourth link and later share 3), and the first record of each link is
a STATUSTEXT "ground station N: URI".
A STATUSTEXT that only repeats a notice the log holds already (``Topic.NOTICE``: the face says every notice
to the ground stations) is not recorded again.

Time. On the fixed epoch of ``drivers.tlog`` by default (the SITL, lockstep: the same bytes for the same
input). Given ``utc_clock`` (the vehicle: ``log.tlog_time = "utc"``), the records are stamped with UTC:
from that clock (the system's) from the start, and from the GPS once a valid fix gives its UTC time of day
(the date is the one that puts it nearest the stamping in force); again whenever the mapping from
navigation time to UTC has moved by more than ``UTC_RESTAMP_S``. Each mapping goes in the log as a
SYSTEM_TIME (and a STATUSTEXT saying where it came from), so the log reads back the same.

Writing: what the bus queued goes to the writer every ``BATCH_S`` (0.1 s); the writer queues the per-sample
records and packs them together, in bulk (``drivers.tlog.TlogWriter``: each stream's fields as numpy columns,
the frames in one compiled pass), at least every ``flush_period_s`` (1 s) of wall time, when the file is
flushed, so a kill -9 loses at most the last second; what was flushed reads back up to the cut (``read_tlog``
reports the cut). The recorder reads the bus: if it ever falls behind, its
queue drops the oldest items and the drops are counted (``Bus.drops()``) and said in the log, never holding
up the 100 Hz path.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.guidance.fillet import arc_text
from app.services.bus import Bus, Topic
from app.services.gcs_telemetry import statustext_chunks
from app.services.status import AppliedEvent, GcsTraffic
from app.vehicle import Notice, TickOutput, UploadMission
from drivers.tlog import TLOG_EPOCH_S, TLOG_LINK_MASK, TlogWriter
from drivers.vocab.geo import Origin

log = logging.getLogger(__name__)

BATCH_S = 0.1  # how often the recorder writes what the bus queued (at 100 Hz: ten samples at a time)
FULL_EVERY = 10  # every 10th estimate (10 Hz) also as GLOBAL_POSITION_INT and NAMED_VALUE_FLOATs
RECORD_QUEUE = 2000  # 20 s of samples before the oldest are dropped
# s, > 0 and at most a few seconds: a new UTC stamping is recorded when the GPS's mapping from navigation time
# to UTC has moved by more than this; above the GPS's placement jitter (ms), so a steady clock writes one,
# and small against the ~0.2 s per hour a 50 ppm clock drifts
UTC_RESTAMP_S = 0.05
# notices whose STATUSTEXTs may still come back from the ground-station face (it says each one at once): the
# oldest is forgotten past this, so a run without ground stations does not keep every notice
NOTICE_ECHOES_KEPT = 64
DAY_S = 86400.0


@dataclass
class _Outgoing:
    """One message the ground-station face sent, and the links it went to."""

    msg: Any
    key: bytes
    links: set[str] = field(default_factory=set)


def frame_key(buf: bytes) -> bytes:
    """A MAVLink frame without what each link sets on its own copy (sequence number, signature): equal for
    the copies of one message sent on several links."""
    if buf[:1] == b"\xfd" and len(buf) >= 10:
        n = buf[1]
        return buf[1:2] + bytes([buf[2] & 0xFE]) + buf[3:4] + buf[5:10 + n]
    if buf[:1] == b"\xfe" and len(buf) >= 6:
        return buf[1:2] + buf[3:6 + buf[1]]
    return buf


class Recorder:
    """Writes ``path`` from the bus until cancelled; ``close()`` flushes and closes it."""

    TOPICS = (Topic.RECORD, Topic.MISSION, Topic.NOTICE, Topic.EVENT, Topic.GCS)

    def __init__(self, bus: Bus, path: Path, origin: Origin, *, flush_period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, utc_clock: Callable[[], float] | None = None,
                 nav_clock: Callable[[], float] | None = None) -> None:
        self.path = path
        self.bus = bus
        self.writer = TlogWriter(path, origin=origin)
        self.flush_period_s = flush_period_s
        self.clock = clock
        self.t_s = 0.0  # navigation time of the last sample written: the stamp of what has none
        self.samples = 0
        self._outgoing: list[_Outgoing] = []  # the face's messages since the last other item
        self._links: dict[str, int] = {}  # ground-station URI -> its link number in the records
        self._notice_texts: deque[tuple[int, bytes]] = deque(maxlen=NOTICE_ECHOES_KEPT)
        # UTC stamping (the vehicle): utc_clock the system's (s since 1970), nav_clock the navigation time
        # of the sample being processed now (VehicleTick.nav_clock: NaN before the first)
        self.utc_clock = utc_clock
        self.nav_clock = nav_clock
        self.utc_source = ""  # "", "system clock", "GPS"
        # a system clock before the fixed epoch's date has not been set (a board without a real-time clock,
        # before NTP): its time is no UTC, the records stay on the fixed epoch until the GPS gives one
        if utc_clock is not None and utc_clock() >= TLOG_EPOCH_S:
            self._stamp_utc(0.0, utc_clock(), "system clock")  # what comes before the first sample: t_s 0 is now
        # one queue in publish order: an event is logged between the samples it came between
        self._sub = bus.subscribe_merged(self.TOPICS, "recorder", RECORD_QUEUE)
        self._last_flush = clock()
        self._closed = False

    async def run(self) -> None:
        sub = self._sub
        try:
            while True:
                # in batches: one wake-up every BATCH_S rather than one per AHRS sample (each costs a loop
                # turn, as much as writing the sample); the writer packs what it queued and the file is
                # flushed at least every flush_period_s
                await asyncio.sleep(BATCH_S)
                while (item := sub.get_nowait()) is not None:
                    self._write(*item)
                self._write_outgoing()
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
        self._write_outgoing()
        self.writer.close()
        self._sub.close()
        drops = {k: v for k, v in self.bus.drops().items() if k.startswith("recorder/")}
        if drops:
            log.warning("recorder: items dropped while it fell behind: %s", drops)

    # -- writing ----------------------------------------------------------------------------------
    def _write(self, topic: Topic, item: Any) -> None:
        w = self.writer
        if topic is Topic.GCS and item.direction == "out":
            # held until the copies for the other links have come (the face sends them one after the other,
            # with no other item between), then written once: _write_outgoing
            self._hold_outgoing(item)
            return
        self._write_outgoing()
        t = self.t_s
        if topic is Topic.RECORD:
            self._write_step(item)
        elif topic is Topic.GCS:
            assert isinstance(item, GcsTraffic)
            w.write_message(t, item.msg, link=self._link_number(item.link))
        elif topic is Topic.NOTICE:
            assert isinstance(item, Notice)
            w.write_text(t, int(item.severity), item.text)
            self._notice_texts.extend(_statustext_pieces(int(item.severity), item.text))
        elif topic is Topic.EVENT:
            assert isinstance(item, AppliedEvent)
            r = item.result
            w.write_text(t, 6, f"event {_event_text(item.event)} -> {r.outcome.name}: {r.text}")
        elif topic is Topic.MISSION:
            self._write_mission(item)

    # -- ground-station traffic -------------------------------------------------------------------
    def _link_number(self, uri: str) -> int:
        n = self._links.get(uri)
        if n is None:
            n = self._links[uri] = min(len(self._links) + 1, TLOG_LINK_MASK)
            self.writer.write_text(self.t_s, 6, f"ground station {n}: {uri}")
        return n

    def _hold_outgoing(self, item: GcsTraffic) -> None:
        self._link_number(item.link)
        key = frame_key(bytes(item.msg.get_msgbuf()))
        for o in reversed(self._outgoing):
            if o.key == key:
                if item.link not in o.links:  # the same message on another link: a copy
                    o.links.add(item.link)
                    return
                break  # sent again on a link it went to: a message of its own
        self._outgoing.append(_Outgoing(item.msg, key, {item.link}))

    def _write_outgoing(self) -> None:
        """The held messages, once each: on the link number of their link when they went to one, else 0."""
        for o in self._outgoing:
            if _is_statustext(o.msg):
                piece = (int(o.msg.severity), _text_bytes(o.msg.text))
                if piece in self._notice_texts:  # the face saying a notice the log holds (write_text) already
                    self._notice_texts.remove(piece)
                    continue
            link = self._links[next(iter(o.links))] if len(o.links) == 1 else 0
            self.writer.write_message(self.t_s, o.msg, link=link)
        self._outgoing.clear()

    # -- UTC stamping -------------------------------------------------------------------------------
    def _stamp_utc(self, t_s: float, utc_s: float, source: str) -> None:
        self.writer.set_utc(t_s, utc_s)
        if source != self.utc_source:
            when = datetime.fromtimestamp(utc_s, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
            self.writer.write_text(t_s, 6, f"tlog time: UTC from the {source}, {when} at t={t_s:.3f} s")
        self.utc_source = source

    def _utc_at_step(self, rec: Any) -> None:
        """A new stamping before this step's records when it gives one: the first sample's (navigation time
        starts where the AHRS's does), then each valid fix's."""
        assert self.utc_clock is not None
        # the stamping in force; without one (no clock set), the fixed epoch's day for the fixes' dates
        epoch = self.writer.utc_epoch_s or float(TLOG_EPOCH_S)
        if self.samples == 0 and self.utc_source == "system clock":
            now_t = self.nav_clock() if self.nav_clock is not None else rec.imu.t_s
            if not math.isfinite(now_t):
                now_t = rec.imu.t_s
            utc = self.utc_clock() - (now_t - self.t_s)  # the system clock at the stamp of what comes next
            if abs((utc - self.t_s) - epoch) > UTC_RESTAMP_S:
                self._stamp_utc(self.t_s, utc, "system clock")
                epoch = self.writer.utc_epoch_s
                assert epoch is not None
        for g in rec.gps:
            if not (g.valid and math.isfinite(g.utc_time_s) and math.isfinite(g.t_s)):
                continue
            # the fix gives the time of day; its day is the one nearest the stamping in force
            day = round((epoch + g.t_s - g.utc_time_s) / DAY_S)
            gps_epoch = day * DAY_S + g.utc_time_s - g.t_s
            if self.utc_source != "GPS" or abs(gps_epoch - epoch) > UTC_RESTAMP_S:
                self._stamp_utc(self.t_s, gps_epoch + self.t_s, "GPS")
                epoch = gps_epoch

    def _write_step(self, rec: Any) -> None:
        w = self.writer
        if self.utc_clock is not None:
            self._utc_at_step(rec)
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
                if rep.arc is not None:
                    w.write_text(t, 6, arc_text(rep.seq, rep.arc))
                if rep.loop is not None:
                    for f in rep.loop.arcs:
                        w.write_text(t, 6, arc_text(rep.seq, f, loop=True))
        if out.current_id is not None:
            c = out.current_id
            w.write_text(t, 5, f"current identified: {c.V_c_mps:.4f} m/s to {c.beta_c_deg:.2f} deg "
                         f"(se {c.V_c_se_mps:.4f} m/s, {c.beta_c_se_deg:.2f} deg)")


def _is_statustext(msg: Any) -> bool:
    return bool(getattr(msg, "get_type", None)) and msg.get_type() == "STATUSTEXT"


def _text_bytes(text: Any) -> bytes:
    raw = text.encode("ascii", errors="replace") if isinstance(text, str) else bytes(text)
    return raw.rstrip(b"\0")


def _statustext_pieces(severity: int, text: str) -> list[tuple[int, bytes]]:
    """The (severity, text) of each STATUSTEXT the ground-station face sends for a notice (the same pieces)."""
    return [(severity, _text_bytes(m.text)) for m in statustext_chunks(severity, text, 1)]


def _event_text(ev: Any) -> str:
    """One line for an event (a mission's items are logged by the ground-station traffic, not repeated here)."""
    if isinstance(ev, UploadMission):
        return f"UploadMission({len(ev.items)} items, source={ev.source!r})"
    return repr(ev)

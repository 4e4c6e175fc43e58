"""The app's in-process bus: the tick's records and outputs, its notices and events, and the links' traffic,
published once and read by every service that wants them, without any subscriber able to hold up the 100 Hz
path.

Each subscriber has its own bounded queue (``drivers.subscription.Subscription``); when a slow one's
queue is full the *oldest* item is dropped and counted against that subscriber (``Bus.drops()``), so a
stalled recorder, ground station or viewer loses its own backlog and nothing else. ``publish`` never
awaits: it is called from the tick's own task.

Topics (``Topic``), each with a subscriber: ``NOTICE`` (``app.vehicle.Notice``: things to tell the ground
station and the log), ``MISSION`` (``TickOutput`` of the samples that carry mission transitions, item reports
or an identified current: low rate, so a subscriber that must see every one of them never has them dropped),
``EVENT`` (``app.services.status.AppliedEvent``: every event applied to the tick, with its answer), ``LINK``
(device and link events), ``GCS`` (``app.services.status.GcsTraffic``: every MAVLink message to and from each
ground station, for the recorder), ``RECORD`` (``app.services.nav.TickRecord``: one per AHRS sample, the
tick's inputs in the order it took them and its output, for the recorder, the live view and the feed).
"""

from __future__ import annotations

from collections import Counter
from enum import StrEnum
from typing import Any

from drivers.subscription import Subscription


class Topic(StrEnum):
    NOTICE = "notice"
    MISSION = "mission"
    EVENT = "event"
    LINK = "link"
    GCS = "gcs"
    RECORD = "record"


class Bus:
    """Publish/subscribe by topic; bounded per-subscriber queues, drop-oldest, drops counted per subscriber."""

    def __init__(self) -> None:
        self._subs: dict[Topic, list[Subscription[Any]]] = {t: [] for t in Topic}
        self._merged: list[tuple[frozenset[Topic], Subscription[Any]]] = []
        self._names: dict[int, str] = {}
        self._drops: Counter[str] = Counter()
        self.published: Counter[Topic] = Counter()

    def subscribe(self, topic: Topic, name: str, maxsize: int = 256) -> Subscription[Any]:
        """A queue of ``topic``'s items from now on; ``name`` identifies the subscriber in the drop counts."""
        subs = self._subs[topic]

        def remove(s: Subscription[Any]) -> None:
            if s in subs:
                subs.remove(s)

        key = f"{name}/{topic.value}"

        def dropped() -> None:
            self._drops[key] += 1

        sub: Subscription[Any] = Subscription(None, maxsize, remove, dropped)
        subs.append(sub)
        return sub

    def subscribe_merged(self, topics: tuple[Topic, ...], name: str, maxsize: int = 1024) -> Subscription[Any]:
        """One queue of ``(topic, item)`` from several topics, in the order they were published (the recorder
        logs an event between the samples it came between)."""
        wanted = frozenset(topics)
        key = f"{name}/{'+'.join(t.value for t in topics)}"

        def remove(s: Subscription[Any]) -> None:
            self._merged[:] = [(w, x) for w, x in self._merged if x is not s]

        def dropped() -> None:
            self._drops[key] += 1

        sub: Subscription[Any] = Subscription(None, maxsize, remove, dropped)
        self._merged.append((wanted, sub))
        return sub

    def publish(self, topic: Topic, item: Any) -> None:
        self.published[topic] += 1
        for s in self._subs[topic]:
            s.offer(item)
        merged = self._merged
        if merged:
            pair = (topic, item)  # one tuple for every merged subscriber (it is immutable)
            for wanted, s in merged:
                if topic in wanted:
                    s.offer(pair)

    def drops(self) -> dict[str, int]:
        """Items dropped so far, per ``subscriber/topic``."""
        return dict(self._drops)

    def subscribers(self, topic: Topic) -> int:
        return len(self._subs[topic])

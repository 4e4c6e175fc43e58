"""The drop-oldest queue between a producer and each of its consumers: the MAVLink links' subscribers
(``drivers/mavlink_link.py``), the autopilot driver's read-back and the app's in-process bus
(``app/services/bus.py``) all hand items on through it.

A ``Subscription`` is bounded; when a slow consumer's queue is full the *oldest* item is dropped (and
``on_drop`` called, to count it), so ``offer`` never blocks and one consumer cannot stall the producer.
``async for item in sub`` runs until ``close()``; ``get`` after a close raises ``SubscriptionClosedError``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, TypeVar

T = TypeVar("T")
_CLOSED: Any = object()  # what a closed subscription's queue ends with


class SubscriptionClosedError(ConnectionError):
    """The subscription was closed (by its consumer, or by the link or bus it came from) and is drained."""


class Subscription(Generic[T]):
    """A bounded queue of items a producer offers; ``async for item in sub`` until closed."""

    def __init__(self, accept: Callable[[T], bool], maxsize: int, on_close: Callable[[Subscription[T]], None],
                 on_drop: Callable[[], None] | None = None) -> None:
        self._accept = accept
        self._queue: asyncio.Queue[T] = asyncio.Queue(maxsize=maxsize)
        self._on_close = on_close
        self._on_drop = on_drop
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def offer(self, item: T) -> None:
        if self._closed or not self._accept(item):
            return
        if self._queue.full():
            self._queue.get_nowait()
            if self._on_drop is not None:
                self._on_drop()
        self._queue.put_nowait(item)

    async def get(self, timeout_s: float | None = None) -> T:
        """The next item; TimeoutError after ``timeout_s``; SubscriptionClosedError once closed and drained."""
        q = self._queue
        if not q.empty():
            item = q.get_nowait()
            if item is _CLOSED:
                raise SubscriptionClosedError("subscription closed")
            return item
        if self._closed:
            raise SubscriptionClosedError("subscription closed")
        # one future, the queue's own (close() wakes it with a marker): a get costs one loop turn, which
        # matters to a consumer woken at every AHRS sample
        if timeout_s is None:
            item = await q.get()
        else:
            try:
                async with asyncio.timeout(timeout_s):
                    item = await q.get()
            except TimeoutError:
                raise TimeoutError(f"nothing received within {timeout_s} s") from None
        if item is _CLOSED:
            raise SubscriptionClosedError("subscription closed")
        return item

    def get_nowait(self) -> T | None:
        if self._queue.empty():
            return None
        item = self._queue.get_nowait()
        return None if item is _CLOSED else item

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            q = self._queue
            if q.full():  # room for the marker: the oldest item goes (the consumer is closing anyway)
                q.get_nowait()
            q.put_nowait(_CLOSED)  # type: ignore[arg-type]
            self._on_close(self)

    def __aiter__(self) -> Subscription[T]:
        return self

    async def __anext__(self) -> T:
        try:
            return await self.get()
        except SubscriptionClosedError:
            raise StopAsyncIteration from None

    def __enter__(self) -> Subscription[T]:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

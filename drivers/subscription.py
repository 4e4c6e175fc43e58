"""The drop-oldest queue between a producer and each of its consumers: the MAVLink links' subscribers
(``drivers/mavlink_link.py``), the autopilot driver's read-back and the app's in-process bus
(``app/services/bus.py``) all hand items on through it.

A ``Subscription`` is bounded; when a slow consumer's queue is full the *oldest* item is dropped (and
``on_drop`` called, to count it), so ``offer`` never blocks and one consumer cannot stall the producer.
``async for item in sub`` runs until ``close()``; ``get`` after a close raises ``SubscriptionClosedError``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, TypeVar

T = TypeVar("T")
_CLOSED: Any = object()  # what a closed subscription's queue ends with


class SubscriptionClosedError(ConnectionError):
    """The subscription was closed (by its consumer, or by the link or bus it came from) and is drained."""


class Subscription(Generic[T]):
    """A bounded queue of items a producer offers; ``async for item in sub`` until closed.

    A deque and the futures of the consumers waiting on it (what ``asyncio.Queue`` is, without its task
    accounting and the method calls of each put): an offer to a consumer that drains in batches, the recorder
    at every AHRS sample, costs an append. ``accept`` None takes every item without a call."""

    def __init__(self, accept: Callable[[T], bool] | None, maxsize: int,
                 on_close: Callable[[Subscription[T]], None], on_drop: Callable[[], None] | None = None) -> None:
        self._accept = accept
        self._items: deque[T] = deque()
        self._maxsize = maxsize if maxsize > 0 else 1 << 62  # 0 or less: unbounded, as asyncio.Queue
        self._waiters: deque[asyncio.Future[None]] = deque()
        self._on_close = on_close
        self._on_drop = on_drop
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def offer(self, item: T) -> None:
        if self._closed:
            return
        accept = self._accept
        if accept is not None and not accept(item):
            return
        items = self._items
        if len(items) >= self._maxsize:
            items.popleft()
            if self._on_drop is not None:
                self._on_drop()
        items.append(item)
        if self._waiters:
            self._wake_one()

    def _wake_one(self) -> None:
        waiters = self._waiters
        while waiters:
            w = waiters.popleft()
            if not w.done():
                w.set_result(None)
                return

    async def get(self, timeout_s: float | None = None) -> T:
        """The next item; TimeoutError after ``timeout_s``; SubscriptionClosedError once closed and drained."""
        items = self._items
        if not items:
            if self._closed:
                raise SubscriptionClosedError("subscription closed")
            # one future per wait, set by the offer (or the close's marker): a get costs one loop turn, which
            # matters to a consumer woken at every AHRS sample
            if timeout_s is None:
                await self._wait()
            else:
                try:
                    async with asyncio.timeout(timeout_s):
                        await self._wait()
                except TimeoutError:
                    raise TimeoutError(f"nothing received within {timeout_s} s") from None
        item = items.popleft()
        if item is _CLOSED:
            raise SubscriptionClosedError("subscription closed")
        return item

    async def _wait(self) -> None:
        """Until an item is queued (another consumer may take the one it was woken for: then again)."""
        items = self._items
        loop = asyncio.get_running_loop()
        while not items:
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters.append(fut)
            try:
                await fut
            except BaseException:
                fut.cancel()
                with contextlib.suppress(ValueError):
                    self._waiters.remove(fut)
                if items:  # woken for an item but cancelled before taking it: the next consumer's
                    self._wake_one()
                raise

    def get_nowait(self) -> T | None:
        items = self._items
        if not items:
            return None
        item = items.popleft()
        return None if item is _CLOSED else item

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            items = self._items
            if len(items) >= self._maxsize:  # room for the marker: the oldest item goes (the consumer is closing)
                items.popleft()
            items.append(_CLOSED)
            self._wake_one()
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

"""The drop-oldest queue the links and the bus hand items on through (drivers/subscription.py)."""

from __future__ import annotations

import asyncio

import pytest

from drivers.subscription import Subscription, SubscriptionClosedError


def test_a_full_queue_drops_its_oldest_item_and_counts_it() -> None:
    """GIVEN a queue of 2 WHEN 4 items are offered THEN the two newest are kept, two drops counted, and the
    filter keeps out what it refuses without counting it."""
    drops: list[int] = []
    closed: list[Subscription[int]] = []
    sub: Subscription[int] = Subscription(lambda x: x >= 0, 2, closed.append, lambda: drops.append(1))
    for x in (1, 2, -5, 3, 4):
        sub.offer(x)
    assert [sub.get_nowait(), sub.get_nowait(), sub.get_nowait()] == [3, 4, None]
    assert len(drops) == 2


def test_close_ends_the_iteration_and_a_later_get_raises() -> None:
    """GIVEN items queued WHEN the subscription is closed THEN ``async for`` yields them and stops, ``get``
    raises SubscriptionClosedError, a timeout raises TimeoutError, and the owner is told once."""
    async def scenario() -> None:
        closed: list[Subscription[int]] = []
        sub: Subscription[int] = Subscription(lambda _x: True, 8, closed.append)
        with pytest.raises(TimeoutError):
            await sub.get(0.01)
        sub.offer(1)
        sub.offer(2)
        sub.close()
        sub.close()
        sub.offer(3)  # after the close: ignored
        assert [x async for x in sub] == [1, 2]
        with pytest.raises(SubscriptionClosedError):
            await sub.get(0.01)
        assert closed == [sub] and sub.closed

    asyncio.run(scenario())


def test_each_offer_wakes_one_waiting_consumer_and_a_cancelled_one_hands_its_item_on() -> None:
    """GIVEN two consumers waiting WHEN one item is offered and the woken consumer is cancelled before it
    runs THEN the other gets the item: nothing is stranded in the queue."""
    async def scenario() -> None:
        sub: Subscription[int] = Subscription(None, 8, lambda _s: None)
        first = asyncio.create_task(sub.get())
        second = asyncio.create_task(sub.get())
        await asyncio.sleep(0)
        sub.offer(7)
        first.cancel()
        assert await asyncio.wait_for(second, 1.0) == 7
        with pytest.raises(asyncio.CancelledError):
            await first
        sub.offer(8)
        assert await sub.get(0.5) == 8 and sub.get_nowait() is None

    asyncio.run(scenario())

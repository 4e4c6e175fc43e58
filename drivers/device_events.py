"""What a serial device driver reports about its link: one event shape for the MTi and the GPS drivers.

The events speak of data, not of the port. A device is *up* when its data first flows (the GPS: a good fix;
the MTi: a sample), *lost* once when it stops (silent for the driver's stale timeout, or the port failed),
and *regained* once when its data flows again, with the outage's length. What the driver does in between
(reopening the port, configuring the device again, as often as it takes) is its own business: logged at
debug level and counted in its ``LinkCounters``, never reported as a return. So one outage is one ``lost``
and one ``regained``, however many times the port was reopened on the way."""

from __future__ import annotations

import math
from dataclasses import dataclass

# wall s a serial driver waits for bytes already waiting when a read's timer fell due, before it judges the
# device silent: when the app itself stalled (a loaded machine, a compile), the timer and the bytes that came
# meanwhile fall due in the same loop turn, and the timer must not win. A loop turn's worth, far below any
# timeout of the links (partial_frame_timeout_s, stale_timeout_s)
LATE_BYTES_WAIT_S = 0.01
# wall s past its deadline a stale timer may fire and still judge the device: later than that, the app itself
# did not run at the deadline (its loop blocked by a long step, the process stopped or starved), and the
# device's silence since then is not known; its stale clock restarts when the app runs again (counted in
# ``app_stalls``). A loop turn is ms even on a loaded machine; a blocked loop or a stopped process is far more
APP_STALL_S = 0.25


@dataclass(frozen=True, slots=True)
class DeviceEvent:
    """A change of a device's state. ``kind`` is a member of the driver's own StrEnum of kinds."""

    kind: str
    port: str
    detail: str
    wall_time_s: float  # for people reading the log, never for navigation
    # lost: how long the data had been missing when the loss was declared; regained: the outage's length, from
    # the last data before it to the first after; NaN for the other kinds
    silence_s: float = math.nan


@dataclass
class LinkCounters:
    """The counters every serial device driver keeps about its port; each driver adds its own."""

    connects: int = 0  # the port opened (the MTi: opened and configured)
    reconnects: int = 0  # of which after the first
    disconnects: int = 0  # the port failed or ended
    stale_timeouts: int = 0  # the port open but silent for the stale timeout
    app_stalls: int = 0  # the stale timer fired over APP_STALL_S late: the app's stall, the clock restarted
    open_failures: int = 0
    bytes_received: int = 0
    losses: int = 0  # "lost" events: outages declared
    regains: int = 0  # "regained" events: outages ended by data flowing again

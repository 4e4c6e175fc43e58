"""The navigation service keeps its longest step with what a person chasing it needs: the sample's time, the
mission's state, the part of it the command's send took (on a busy machine a send that wakes its receiver can
lose this process its core), its CPU time (a wait uses none, work does), and the count of steps over
``TICK_LONG_S``."""

from __future__ import annotations

import time
from typing import Any

from app.config import Config, replace
from app.services.bus import Bus
from app.services.nav import TICK_CPU_READ_S, TICK_LONG_S, NavService
from app.vehicle import VehicleTick
from drivers.vocab.messages import ImuSample

STALL_S = 0.3  # the slow send: fifteen times the bound, so no ordinary step of a loaded machine outlasts it


class _NoDepth:
    def get_nowait(self) -> None:
        return None


class _SlowLink:
    """An autopilot link whose ``stall_at``-th send blocks for ``STALL_S`` (as if the receiver were run first)."""

    def __init__(self, stall_at: int, busy: bool = False) -> None:
        self.stall_at, self.busy = stall_at, busy
        self.sent: list[Any] = []
        self.stalled_t_s = float("nan")

    def subscribe_depth(self, maxsize: int) -> _NoDepth:
        return _NoDepth()

    def send_command(self, cmd: Any) -> None:
        if len(self.sent) == self.stall_at:
            if self.busy:  # work: this thread's CPU clock advances by STALL_S, however long the wall takes
                c0 = time.thread_time()
                while time.thread_time() - c0 < STALL_S:
                    pass
            else:  # a wait: no CPU
                time.sleep(STALL_S)
            self.stalled_t_s = cmd.t_s
        self.sent.append(cmd)


def _imu(t: float) -> ImuSample:
    return ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))


def test_the_longest_step_is_kept_with_its_time_its_state_and_its_send() -> None:
    cfg = replace(Config(), {"mission": {"current_id_enable": False}})
    link = _SlowLink(stall_at=5)  # the sixth command period's send (20 Hz: 0.25 s in)
    nav = NavService(cfg, VehicleTick(cfg, strategies=()), Bus(), autopilot=link)
    for k in range(100):
        nav.step(_imu(0.01 * k))
    st = nav.stats
    assert len(link.sent) > 10 and 0.2 < link.stalled_t_s < 0.3
    assert st.tick_max_at_s == link.stalled_t_s and st.tick_max_state == "IDLE"
    assert st.tick_max_s >= st.tick_max_send_s >= STALL_S
    assert st.send_max_s == st.tick_max_send_s
    assert st.ticks_long >= 1 and TICK_LONG_S < STALL_S


def test_the_longest_steps_cpu_tells_a_wait_from_work() -> None:
    cfg = replace(Config(), {"mission": {"current_id_enable": False}})
    got = {}
    for busy in (False, True):
        link = _SlowLink(stall_at=5, busy=busy)
        nav = NavService(cfg, VehicleTick(cfg, strategies=()), Bus(), autopilot=link)
        for k in range(100):
            nav.step(_imu(0.01 * k))
        got[busy] = nav.stats
    wait, work = got[False], got[True]
    # the sleeping send: the step's CPU is the tick's own (microseconds), far under the stall
    assert wait.tick_max_s >= STALL_S and 0.0 <= wait.tick_max_cpu_s < STALL_S / 3
    assert wait.tick_cpu_max_s < STALL_S / 3
    # the spinning send: at least the stall's CPU, and never more than the step's wall time
    assert STALL_S <= work.tick_max_cpu_s <= work.tick_max_s and work.tick_cpu_max_s >= STALL_S
    assert TICK_CPU_READ_S < STALL_S

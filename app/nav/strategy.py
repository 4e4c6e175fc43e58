"""The navigation strategies by name: the factory, and INS-only (the protocol and start values: ``app/nav/base.py``).

Every strategy steps once per AHRS sample on the same inputs and returns a ``NavEstimate``::

    step(imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate

``cmd`` is the command in force from this sample on (the harness and the app produce it from this
sample); ``gps`` is the fix that arrived with this sample, if any. Strategies (``STRATEGIES``):

- ``mains``: the paper's MA-INS (``app/nav/mains.py``);
- ``baseline``: INS + 3-DOF NLDM error-state EKF, the paper's comparison (``app/nav/baseline.py``);
- ``ins``: the strapdown INS alone, open loop (no aiding; GPS ignored): what dead reckoning from the
  accelerometers gives;
- ``vdnm-open-loop``: the VDNM driven by ``n``, ``delta`` with no measurements (the paper's Fig. 13).
"""

from __future__ import annotations

import math

import numpy as np

from app.config import Config
from app.nav.base import EST_SMALL, N_INP, Est, NavStrategy, StrategyInit
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate

__all__ = ["STRATEGIES", "InsOnlyStrategy", "NavStrategy", "StrategyInit", "make_strategy"]


class InsOnlyStrategy:
    """The strapdown INS alone (open loop): position from integrated accelerometers and AHRS attitude."""

    has_covariance = False

    def __init__(self, cfg: Config, origin: Origin, init: StrategyInit, *, name: str = "ins") -> None:
        # a filter's module (its numba kernels) loads when the filter is built, not when this table is read
        # (``run --help`` lists STRATEGIES from here)
        from app.nav.ins import StrapdownIns, ins_online_row
        from app.nav.mains import input_row

        self._kernel, self._input_row = ins_online_row, input_row  # kept here: the steps import nothing
        self.name = name
        self.origin = origin
        vn, ve = init.ground_velocity_ned(cfg)
        self.ins = StrapdownIns(north_m=init.north_m, east_m=init.east_m, vel_n_mps=vn, vel_e_mps=ve,
                                max_gap_s=cfg.nav.max_gap_s)
        self.rejected = 0
        self._state, self._max_gap_s = self.ins.state, self.ins.max_gap_s
        self._own = np.empty((1, 1, EST_SMALL))  # step()'s own input and estimate rows
        self._row = np.empty(N_INP)

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate:
        self._input_row(imu, cmd, None, self._row)
        self.step_row(self._row, self._own, 0, 0)
        return self.estimate_from(self._own[0, 0])

    def step_row(self, row: np.ndarray, out: np.ndarray, slot: int, j: int) -> None:
        """One sample on the tick's input row (``Inp``; fixes ignored), the estimate into ``out[slot, j]``
        (``app.nav.base.RowStrategy``)."""
        self._kernel(self._state, row, self._max_gap_s, out, slot, j)

    def estimate_from(self, r: np.ndarray) -> NavEstimate:
        """The ``NavEstimate`` of an estimate row this strategy wrote (``app.nav.ins.InsRow``)."""
        t, north, east, psi, u, v, rate = r[Est.T:Est.A3 + 1].tolist()
        lat, lon = self.origin.to_geodetic(north, east)
        nan = float("nan")
        return NavEstimate(
            t_s=t, strategy=self.name, north_m=north, east_m=east, heading_rad=(psi + math.pi) % (2.0 * math.pi)
            - math.pi, u_mps=u, v_mps=v, r_radps=rate, current_speed_mps=nan, current_dir_rad=nan,
            std_north_m=nan, std_east_m=nan, lat_deg=lat, lon_deg=lon, health=int(r[Est.HEALTH]),
        )


STRATEGIES: tuple[str, ...] = ("mains", "baseline", "ins", "vdnm-open-loop")


def make_strategy(name: str, cfg: Config, origin: Origin, init: StrategyInit | None = None) -> NavStrategy:
    """Build one strategy by name (``STRATEGIES``) from the config, the mission origin and the start."""
    init = init or StrategyInit()
    if name == "mains":
        # each filter's module (numba kernels) loads when that filter is built, as in InsOnlyStrategy
        from app.nav.mains import MainsStrategy

        return MainsStrategy(cfg, origin, init, name=name)
    if name == "vdnm-open-loop":
        from app.nav.mains import MainsStrategy  # loaded when built (above)

        return MainsStrategy(cfg, origin, init, name=name, use_measurements=False)
    if name == "baseline":
        from app.nav.baseline import BaselineStrategy  # loaded when built (above)

        return BaselineStrategy(cfg, origin, init, name=name)
    if name == "ins":
        return InsOnlyStrategy(cfg, origin, init, name=name)
    raise ValueError(f"unknown navigation strategy {name!r}; known: {', '.join(STRATEGIES)}")

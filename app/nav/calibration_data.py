"""The MA-INS on a noise calibration: the calibrated Q and R as the filter takes them, and the filter on them.

A calibration (EM's ``Q`` and ``R``, from ``hrc-auv calibrate``: ``app.nav.offline``) names its
measurement rows in ``Row`` order: ``[u_ins, v_ins, r_gyro, x_ins, y_ins, psi_ahrs, x_gps, y_gps, dvn_ins,
dve_ins]``, the MA-INS's six (``vdnm.Meas`` order), the GPS fix in the mission's NED plane and the INS's NED
velocity increments; its states are the VDNM's (``STATE_NAMES``), possibly followed by copies of the
previous step's (EM's ``ins="increments"`` problem). ``data_sheet_r`` is the diagonal the filter starts from
in that order.

The calibration goes into the filter through ``filter_noise`` and ``calibrated_filter`` /
``calibrated_strategy``: ``Q`` (its VDNM block) replaces ``Q_d`` at every operating point
(``CalibratedVdnm``), the diagonal of ``R`` the filter's variances of the rows it names, the two GPS rows
(their mean) ``nav.gps_variance_m2``, the increment rows the fed-back INS's increment std; the rows a
calibration does not name keep the config's values. Everything here is pure (no
files, no clock) but ``load_filter_noise``, which reads the file through ``app/nav/calibration_io.py``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from app.config import Config, replace
from app.nav.base import StrategyInit
from app.nav.calibration_io import ErrorStates
from app.nav.mains import MainsFilter, MainsStrategy
from app.nav.vdnm import N_Z, DiscreteVdnm, Vdnm, pack_model
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NAV_STATE_DIM, NavState

N_X = NAV_STATE_DIM


class Row(IntEnum):
    """Rows of the EM measurement vector: the MA-INS's six (``vdnm.Meas`` order), GPS, INS increments."""

    U_INS = 0
    V_INS = 1
    R_GYRO = 2
    X_INS = 3
    Y_INS = 4
    PSI_AHRS = 5
    X_GPS = 6
    Y_GPS = 7
    DVN_INS = 8
    DVE_INS = 9


N_MEAS = len(Row)
MEASUREMENT_NAMES: tuple[str, ...] = tuple(r.name.lower() for r in Row)
STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in NavState)


def data_sheet_r(cfg: Config) -> np.ndarray:
    """The measurement noise the MA-INS starts from (``nav.noise.r_*``, ``nav.gps_variance_m2``), Row order."""
    nz = cfg.nav.noise
    dv2 = 0.5 * (nz.r_du_ins_mps**2 + nz.r_dv_ins_mps**2)  # the NED increment rows: the body ones rotated
    d = np.array([nz.r_u_ins_mps**2, nz.r_v_ins_mps**2, nz.r_gyro_radps**2, nz.r_pos_ins_m**2,
                  nz.r_pos_ins_m**2, nz.r_psi_ahrs_rad**2, cfg.nav.gps_variance_m2, cfg.nav.gps_variance_m2,
                  dv2, dv2])
    return np.diag(d)


# ----------------------------------------------------------------------------------------------
# the filter with calibrated Q and R


@dataclass(frozen=True)
class FilterNoise:
    """What the MA-INS takes from a calibration; NaN or None: keep the config's value."""

    qd: NDArray[np.float64]  # (9, 9) discrete process noise of the VDNM
    r_diag: NDArray[np.float64]  # (6,) variances of the six measurements (vdnm.Meas order), NaN: config's
    gps_variance_m2: float | None = None
    dv_ins_std_mps: float | None = None  # INS velocity increment std (with feedback)
    error_states: ErrorStates | None = None  # EM of the 13-state model: the error states' parameters

    def config(self, cfg: Config) -> Config:
        """``cfg`` with the calibrated GPS variance and INS increment std (the filter reads them there).

        A calibration of the 13-state model the vehicle flies (``error_states``) sets the error states'
        Gauss-Markov parameters too (the heading error's std into the key of the case the log was: with a learnt
        curve or without) and flies the error states; one of the paper's nine-state model (a version 1 file)
        flies that filter, whose white Q and R it is: the error states would model as correlated what its R
        takes for white."""
        es = self.error_states
        nav: dict[str, object] = {"bias_states": es is not None}
        if self.gps_variance_m2 is not None:
            nav["gps_variance_m2"] = self.gps_variance_m2
        if es is not None:
            key = "heading_bias_std_deg" if es.heading_curve else "heading_bias_uncalibrated_std_deg"
            nav |= {key: es.heading_bias_std_deg, "heading_bias_time_s": es.heading_bias_time_s,
                    "gps_correlated_fraction": es.gps_correlated_fraction,
                    "gps_correlation_time_s": es.gps_correlation_time_s, "gps_variance_m2": es.gps_variance_m2}
        if self.dv_ins_std_mps is not None:
            nav["noise"] = {"r_du_ins_mps": self.dv_ins_std_mps, "r_dv_ins_mps": self.dv_ins_std_mps}
        return replace(cfg, {"nav": nav})

    def r_diag_for(self, cfg: Config) -> np.ndarray:
        """The six variances the filter runs with: the calibrated ones, the config's where none."""
        return np.where(np.isfinite(self.r_diag), self.r_diag, np.diag(data_sheet_r(cfg))[:N_Z])


def filter_noise(Q: np.ndarray, R: np.ndarray, measurement_names: Sequence[str] | None = None, *,
                 use_increments: bool = True, error_states: ErrorStates | None = None) -> FilterNoise:
    """The filter's noise from a calibrated ``Q`` (9 x 9, or larger with the copies of the previous step after
    the VDNM's) and ``R`` over the rows ``measurement_names`` (default ``MEASUREMENT_NAMES``, or its first
    ``len(R)``).

    ``R``'s diagonal is used (the filter's updates are scalar). Rows not named keep the config's values.
    The INS increment rows set the increment std of the fed-back INS (mean of the two NED variances: the
    body ones are the same rotated) unless ``use_increments`` is False. ``error_states``: the 13-state model's
    Gauss-Markov parameters (``FilterNoise.config``); the GPS variance is then theirs (white part and error state).
    """
    Qa = np.asarray(Q, dtype=float)
    Ra = np.asarray(R, dtype=float)
    if Qa.ndim != 2 or Qa.shape[0] != Qa.shape[1] or Qa.shape[0] < N_X:
        raise ValueError(f"calibrated Q has shape {Qa.shape}; expected at least {N_X}x{N_X} "
                         f"({', '.join(STATE_NAMES)} first)")
    names = tuple(measurement_names) if measurement_names is not None else MEASUREMENT_NAMES[:Ra.shape[0]]
    if Ra.ndim != 2 or Ra.shape[0] != Ra.shape[1] or Ra.shape[0] != len(names):
        raise ValueError(f"calibrated R has shape {Ra.shape} for {len(names)} named rows")
    unknown = [nm for nm in names if nm not in MEASUREMENT_NAMES]
    if unknown:
        raise ValueError(f"calibrated R has rows the filter does not know: {', '.join(unknown)}; known: "
                         f"{', '.join(MEASUREMENT_NAMES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"calibrated R names a row twice: {list(names)}")
    qd = Qa[:N_X, :N_X]
    if not (np.all(np.isfinite(qd)) and np.all(np.isfinite(Ra))):
        raise ValueError("calibrated Q or R has non-finite values")
    qd = 0.5 * (qd + qd.T)
    if np.linalg.eigvalsh(qd)[0] < -1e-12 * max(float(np.max(np.abs(qd))), 1e-300):
        raise ValueError("calibrated Q is not positive semi-definite")
    d = dict(zip(names, np.diag(Ra).tolist(), strict=True))
    bad = {k: v for k, v in d.items() if not v > 0.0}
    if bad:
        raise ValueError(f"calibrated R has non-positive variances: {bad}")
    r6 = np.array([d.get(MEASUREMENT_NAMES[i], math.nan) for i in range(N_Z)])
    gps = [d[k] for k in ("x_gps", "y_gps") if k in d]
    dv = [d[k] for k in ("dvn_ins", "dve_ins") if k in d]
    return FilterNoise(qd=qd, r_diag=r6, gps_variance_m2=float(np.mean(gps)) if gps else None,
                       dv_ins_std_mps=math.sqrt(float(np.mean(dv))) if dv and use_increments else None,
                       error_states=error_states)


class CalibratedVdnm(Vdnm):
    """The VDNM with its discrete process noise replaced by a calibrated ``Q_d`` at every operating point.

    EM calibrates one ``Q_d`` over a run at the log's period; the config's ``Q_d`` differs between
    operating points only by ``O(dT^2)`` couplings, so one matrix everywhere is what was estimated.
    """

    def __init__(self, cfg: Config, beta_c_rad: float, qd: np.ndarray) -> None:
        super().__init__(cfg, beta_c_rad)
        q = np.array(qd, dtype=float)
        if q.shape != (N_X, N_X) or not np.all(np.isfinite(q)):
            raise ValueError(f"calibrated Q_d must be a finite {N_X}x{N_X} matrix, got shape {q.shape}")
        self.qd_calibrated = 0.5 * (q + q.T)

    def build(self, psi0_rad: float) -> DiscreteVdnm:
        m = super().build(psi0_rad)
        q = self.qd_calibrated
        # the compiled filter reads Q_d from the packed arrays: re-pack them with vdnm's own packer (its
        # outputs are the dataclass's fields after beta_c_rad, in order)
        packed = pack_model(m.phi, m.gamma, m.cd, q, m.H)
        packed = packed if isinstance(packed, tuple) else (packed,)
        return dataclasses.replace(m, qd=q, **dict(zip(_PACKED_FIELDS, packed, strict=True)))


_DV_FIELDS = tuple(f.name for f in dataclasses.fields(DiscreteVdnm))
_PACKED_FIELDS = _DV_FIELDS[_DV_FIELDS.index("beta_c_rad") + 1:]


def calibrated_filter(cfg: Config, init: StrategyInit, noise: FilterNoise, **kwargs: object) -> MainsFilter:
    """A ``MainsFilter`` on a calibration (``filter_noise``); ``kwargs`` as ``MainsFilter``'s."""
    cfg2 = noise.config(cfg)
    f = MainsFilter(cfg2, init, vdnm=CalibratedVdnm(cfg2, init.current_dir(cfg2), noise.qd), **kwargs)  # type: ignore[arg-type]
    f.set_rdiag(noise.r_diag_for(cfg2))
    return f


def calibrated_strategy(cfg: Config, origin: Origin, init: StrategyInit, noise: FilterNoise, *,
                        name: str = "mains", **kwargs: object) -> MainsStrategy:
    """The MA-INS strategy (``step(imu, cmd, gps) -> NavEstimate``) on a calibration (``filter_noise``)."""
    cfg2 = noise.config(cfg)
    st = MainsStrategy(cfg2, origin, init, name=name, vdnm=CalibratedVdnm(cfg2, init.current_dir(cfg2), noise.qd),
                       **kwargs)  # type: ignore[arg-type]
    st.filter.set_rdiag(noise.r_diag_for(cfg2))
    return st


def load_filter_noise(path: str | Path, *, use_increments: bool = True) -> FilterNoise:
    """A calibration file (``hrc-auv calibrate``) as what the MA-INS takes; ``CalibrationError`` (a ValueError)
    names the file and what is wrong with it."""
    # the file format (and the heading curve's parser it brings) only when a calibration file is given
    from app.nav.calibration_io import CalibrationError, read_calibration

    cal = read_calibration(path)
    names = cal.measurement_names if cal.measurement_names is not None else None
    if cal.state_names is not None and tuple(cal.state_names[:len(STATE_NAMES)]) != STATE_NAMES:
        raise CalibrationError(f"{path}: state_names {list(cal.state_names)} are not the VDNM's "
                               f"{list(STATE_NAMES)}")
    try:
        return filter_noise(cal.Q, cal.R, names, use_increments=use_increments, error_states=cal.error_states)
    except ValueError as e:
        raise CalibrationError(f"{path}: {e}") from None

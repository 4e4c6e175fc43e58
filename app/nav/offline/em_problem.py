"""The EM problem of a recorded run (EM on the VDNM and the MA-INS's measurements), and EM's result as a calibration.

From the samples of a run (``ImuSample``, ``ActuatorCommand``, ``GpsFix``, as ``drivers.tlog.read_tlog``
gives them) ``build_em_problem`` builds the linear Gaussian model that ``app.nav.offline.em.em`` calibrates::

    x_{t+1} = Phi_k x_t + b_t + w_t,   b_t = Gamma_k [n, delta]_t + c_k,   w_t ~ N(0, Q)
    z_t     = H_k x_t + v_t,           v_t ~ N(0, R)

With the error states (``error_states``, default ``nav.bias_states``: the filter the vehicle flies) the state
is the MA-INS's thirteen, ``Phi``, ``Q_d`` and the rows built by the filter's own ``mains.error_state_matrices``
(``dense_error_state_model``), not a copy: the AHRS row measures ``psi + xh2 + b_psi``, a fix ``x + b_n``,
``y + b_e`` with the fix's white variance as its ``R``, and the current across ``beta_c`` moves the position.
``EmProblem.gauss_markov`` names the error states whose Gauss-Markov parameters EM learns, with the bounds the
config declares for the parameters they become (``gauss_markov_groups``), and ``error_states_from_result``
turns EM's estimates into those parameters for the calibration file.

Measurements (``Row``; missing entries masked): ``[u_ins, v_ins, r_gyro, x_ins, y_ins, psi_ahrs, x_gps,
y_gps, dvn_ins, dve_ins]``.

- ``r_gyro``: the gyro's yaw rate; ``psi_ahrs``: the AHRS heading, unwrapped (EM knows no angles: the model
  is linear in ``psi - psi0``, and ``psi0`` is unwrapped alongside); ``x_gps``, ``y_gps``: the fix in the
  mission's NED plane on the first AHRS sample at or after its time (as ``mains.inputs_from_samples``
  places it), masked where none came (submerged, between fixes, ``nav.use_gps`` off).
- The INS (``app/nav/ins.py``, run open loop from the start's position and velocity over ground) is always
  run, its rows kept in ``z``; whether they enter the likelihood is ``ins=``:

  * ``"none"`` (default): they do not; EM fits the VDNM's ``Q`` and the noise of the gyro, the AHRS heading
    and the GPS, the sensors whose errors the filter's model describes.
  * ``"increments"``: the INS's NED velocity increment over each step, ``dv_t = v_t - v_{t-1}``, which is the
    accelerometers' alone (it does not drift with the INS's velocity). This is what the MA-INS with INS
    feedback (``nav.ins_feedback``, the default) takes from the INS: after each reset the INS's next output
    is the estimate plus its own increment. In the model ``dv_t = L_k (x_t - x_{t-1})``, ``L_k`` the VDNM's
    ground-velocity rows (``x_dot``, ``y_dot`` of the VDNM at ``psi0_k``), so the state carries a copy of the
    previous step's ``u, v, psi, V_c`` (``PREV_STATES``; no process noise, ``q_fixed``) and the problem
    starts at the second sample. The increments carry the accelerometer bias (3 mg turn-on: 3e-4 m/s a
    step, the same order as their white noise), which the filter has no state for; EM, fitting white
    noise, then gives them a variance that lets the bias through, and measured on held-out S2 seeds this
    calibration made the filter's position worse (``hrc-auv em-eval --ins increments``). Kept for that study.
  * ``"levels"``: ``u_ins, v_ins, x_ins, y_ins`` of the open-loop INS as the paper writes them (the filter
    without feedback). An unaided INS drifts (kilometres in ten minutes with a 3 mg bias): EM then explains
    the drift by process noise and discounts the GPS; this is for that study, not a calibration.
- The operating point ``k`` follows the MA-INS rule (``app/nav/mains.py``): start at the grid heading nearest the first
  heading; after a sample whose heading is more than ``nav.relinearise_deg`` from ``psi0``, move ``psi0``
  to the grid heading nearest it (``Vdnm.grid_index``: the filter's matrices). The filter tests its
  estimate; the AHRS heading stands in for it here, so the problem does not depend on the ``Q``, ``R``
  being calibrated. ``A_index[t]`` is the model of the transition into sample ``t+1`` (the filter rebuilds
  after a step, for the next one); ``H_index[t]`` the model in force at ``t``. ``H_k`` carries
  ``vdnm.measurement_matrix(psi0_k, beta_c)`` (its ``u_ins``/``v_ins`` rows change with ``psi0``), the GPS
  rows and ``L_k``.
- ``[n, delta]_t``: the command in force from sample ``t`` (thruster off is 0 rpm), through the vehicle
  file's actuator lags one step per sample when ``nav.actuator_lag`` (as the filter does).
- ``Q0``: the config's ``Q_d`` (``nav.noise.q_*`` through Van Loan at ``nav.dt_s``), averaged over the
  operating points weighted by their steps (they differ by ``O(dT^2)`` couplings); ``R0``: the data-sheet
  diagonal the filter starts from (``nav.noise.r_*``, ``nav.gps_variance_m2``; the increment rows take
  ``r_du_ins_mps``, ``r_dv_ins_mps``). ``x0``, ``P0``: the filter's start (``mains.initial_covariance``).

The samples must be regular: a run is cut at every interval that is not one AHRS period (within half a
period) and the longest regular stretch is used (``EmProblem.notes`` says so).

The result goes back into the filter through ``app.nav.calibration_data`` (``filter_noise``,
``calibrated_strategy``; the measurement rows ``Row`` and the data-sheet ``R`` are defined there, the
calibration's vocabulary) or into a calibration file through ``calibration_from_result`` and
``app.nav.calibration_io``. Everything here is pure (no files, no clock).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from app.config import Config, NavConfig, field_bounds
from app.nav.base import StrategyInit
from app.nav.calibration_data import MEASUREMENT_NAMES, N_MEAS, STATE_NAMES, Row, data_sheet_r
from app.nav.calibration_io import Calibration, ErrorStates
from app.nav.ins import INS_REJECTED, InsIdx, StrapdownIns
from app.nav.mains import BGE, BGN, BPSI, N_XA, VCX, dense_error_state_model, error_state_parameters, initial_covariance
from app.nav.model3dof import actuator_step, pack3
from app.nav.offline.em import EmResult, GaussMarkov, StateSpaceModel
from app.nav.vdnm import N_Z, Vdnm
from app.vehicle_model import steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NAV_STATE_DIM, ActuatorCommand, GpsFix, ImuSample, NavState

S = NavState
N_X = NAV_STATE_DIM
InsMode = Literal["none", "increments", "levels"]
INS_MODES: tuple[str, ...] = ("none", "increments", "levels")
PREV_STATES: tuple[int, ...] = (S.U, S.V, S.PSI, S.VC)  # what the INS velocity increment depends on
PREV_STATE_NAMES: tuple[str, ...] = tuple(f"{NavState(i).name.lower()}_prev" for i in PREV_STATES)
# the error states of the filter the vehicle flies (``app.nav.mains``: nav.bias_states), after the VDNM's nine
ERROR_STATE_NAMES: tuple[str, ...] = ("b_psi", "b_gps_n", "b_gps_e", "vc_cross")
GM_HEADING, GM_GPS = "heading", "gps"  # the Gauss-Markov groups EM learns (EmProblem.gauss_markov)
_LEVEL_ROWS = (Row.U_INS, Row.V_INS, Row.X_INS, Row.Y_INS)
_INCREMENT_ROWS = (Row.DVN_INS, Row.DVE_INS)
MIN_DURATION_S = 60.0  # shorter logs cannot separate process from measurement noise (a few wave periods)
GPS_START_WINDOW_S = 2.0  # a fix this close to the start gives the start position
_PERIOD_TOL = 0.5  # an interval within half a period of dT is one step


class CalibrationDataError(ValueError):
    """Samples from which no EM problem can be built; the message names what is missing or wrong."""


@dataclass(frozen=True)
class EmProblem:
    """A run as EM sees it: ``em.em(p.model, p.z, p.Q0, p.R0, mask=p.mask, q_fixed=p.q_fixed)``."""

    model: StateSpaceModel
    z: NDArray[np.float64]  # (T, N_MEAS), NaN where missing (Row order)
    mask: NDArray[np.bool_]  # (T, N_MEAS) True where the row enters the likelihood
    Q0: NDArray[np.float64]  # (n, n) data-sheet discrete process noise (zero for PREV_STATES)
    R0: NDArray[np.float64]  # (N_MEAS, N_MEAS) data-sheet measurement noise
    q_fixed: tuple[int, ...]  # states without process noise (the copies of the previous step)
    t_s: NDArray[np.float64]  # (T,) sample times
    op_index: NDArray[np.int64]  # (T,) operating point in force at each sample
    psi0_rad: NDArray[np.float64]  # (K,) unwrapped heading of each operating point
    inputs: NDArray[np.float64]  # (T-1, 2) [n_rpm, delta_rad] driving transition t -> t+1
    beta_c_rad: float
    init: StrategyInit  # the start the INS and x0 were built from
    dt_s: float
    ins: str
    state_names: tuple[str, ...]
    notes: tuple[str, ...] = field(default=())  # what was dropped or assumed, for the tool's report
    error_states: bool = False  # the 13-state model the vehicle flies (nav.bias_states), not the paper's nine
    heading_calibrated: bool = False  # the AHRS samples were corrected by a learnt curve (which b_psi std applies)
    gauss_markov: tuple[GaussMarkov, ...] = ()  # the error states' parameters EM learns (em(gauss_markov=))
    q_tied: tuple[tuple[int, ...], ...] = ()  # states sharing one process-noise variance (em(q_tied=))

    @property
    def n_steps(self) -> int:
        return int(self.z.shape[0])

    @property
    def n_states(self) -> int:
        return int(self.Q0.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size else 0.0

    @property
    def n_gps(self) -> int:
        return int(np.count_nonzero(self.mask[:, Row.X_GPS]))

    @property
    def n_operating_points(self) -> int:
        return int(self.psi0_rad.size)

    def observed_rows(self) -> tuple[str, ...]:
        return tuple(MEASUREMENT_NAMES[i] for i in range(N_MEAS) if np.any(self.mask[:, i]))


# ----------------------------------------------------------------------------------------------
# building the problem


def _regular_stretch(t: np.ndarray, dt: float) -> tuple[int, int, int]:
    """(start, stop, number of breaks) of the longest run of samples spaced one period apart."""
    ok = np.abs(np.diff(t) - dt) <= _PERIOD_TOL * dt
    breaks = np.flatnonzero(~ok)
    edges = np.concatenate(([0], breaks + 1, [t.size]))
    i = int(np.argmax(np.diff(edges)))
    return int(edges[i]), int(edges[i + 1]), int(breaks.size)


def _commands_at(imu_t: np.ndarray, commands: Sequence[ActuatorCommand]) -> tuple[np.ndarray, np.ndarray, int]:
    """(rpm, rudder) in force at each sample: the latest command at or before it (the logs write a
    sample's command right after it, at its time); the first command stands for the samples before it
    (their number is returned)."""
    ct = np.array([c.t_s for c in commands])
    order = np.argsort(ct, kind="stable")
    ct = ct[order]
    rpm = np.array([commands[i].thruster_rpm if commands[i].thruster_on else 0.0 for i in order])
    rud = np.array([commands[i].rudder_rad for i in order])
    k = np.searchsorted(ct, imu_t + 1e-9, side="right") - 1
    before = int(np.count_nonzero(k < 0))
    k = np.clip(k, 0, len(commands) - 1)
    return rpm[k], rud[k], before


def _gps_rows(imu_t: np.ndarray, gps: Sequence[GpsFix], origin: Origin, dt: float) -> tuple[np.ndarray, int]:
    """(T, 2) north/east of the fix placed on each sample (NaN where none), and the number placed."""
    out = np.full((imu_t.size, 2), np.nan)
    used = 0
    for g in gps:
        if not g.valid or g.t_s < imu_t[0] - dt or g.t_s > imu_t[-1] + 1e-9:
            continue
        k = int(np.searchsorted(imu_t, g.t_s - 1e-9))
        if np.isnan(out[k, 0]):
            used += 1
        out[k] = origin.to_ned(g.lat_deg, g.lon_deg)
    return out, used


def _start(imu_t: np.ndarray, heading_rad: float, rpm0: float, rud0: float, gps_ne: np.ndarray,
           beta_c_rad: float, current_speed_mps: float, vdnm: Vdnm) -> tuple[StrategyInit, str]:
    """The filter's start as the log gives it: the first GPS fix within GPS_START_WINDOW_S (else the
    origin), the AHRS heading, the steady surge speed of the first shaft speed, the given current."""
    near = np.flatnonzero(np.isfinite(gps_ne[:, 0]) & (imu_t - imu_t[0] <= GPS_START_WINDOW_S))
    if near.size:
        north, east = (float(v) for v in gps_ne[near[0]])
        where = f"first GPS fix ({north:.1f}, {east:.1f}) m"
    else:
        north, east = 0.0, 0.0
        where = f"no GPS fix in the first {GPS_START_WINDOW_S:g} s: position starts at the origin"
    u = steady_surge_speed_mps(vdnm.hydro, rpm0) if rpm0 > 0.0 else 0.0
    init = StrategyInit(t_s=float(imu_t[0]), north_m=north, east_m=east, heading_rad=heading_rad, u_mps=u,
                        rpm=rpm0, rudder_rad=rud0, current_speed_mps=current_speed_mps, current_dir_rad=beta_c_rad)
    return init, where


def _run_ins(imus: Sequence[ImuSample], init: StrategyInit, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop strapdown INS: (T, 6) [u_ins, v_ins, north, east, v_N, v_E] and which samples it refused."""
    vn, ve = init.ground_velocity_ned(cfg)
    ins = StrapdownIns(north_m=init.north_m, east_m=init.east_m, vel_n_mps=vn, vel_e_mps=ve,
                       max_gap_s=cfg.nav.max_gap_s)
    out = np.empty((len(imus), 6))
    refused = np.zeros(len(imus), dtype=bool)
    st = ins.state
    cols = (InsIdx.U, InsIdx.V, InsIdx.N, InsIdx.E, InsIdx.VN, InsIdx.VE)
    for k, s in enumerate(imus):
        refused[k] = ins.step(s) == INS_REJECTED
        out[k] = st[list(cols)]
    return out, refused


def operating_points(psi_unwrapped_rad: np.ndarray, vdnm: Vdnm, threshold_rad: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The MA-INS's operating-point rule on a heading track: (op index per sample, unwrapped psi0 per op).

    ``psi0`` starts at the grid heading nearest the first heading; after sample ``k``, when
    ``|psi_k - psi0| > threshold``, it moves to the grid heading nearest ``psi_k`` for sample ``k + 1``.
    Operating points that come back (same grid heading, same number of turns) share an index.
    """

    def snap(psi: float) -> float:
        gh = vdnm.grid_heading(vdnm.grid_index(psi))
        return gh + 2.0 * math.pi * round((psi - gh) / (2.0 * math.pi))

    T = psi_unwrapped_rad.size
    idx = np.empty(T, dtype=np.int64)
    keys: dict[int, int] = {}
    psi0s: list[float] = []

    def index_of(p: float) -> int:
        key = round(p / vdnm.quantum_rad)
        if key not in keys:
            keys[key] = len(psi0s)
            psi0s.append(p)
        return keys[key]

    psi0 = snap(float(psi_unwrapped_rad[0]))
    cur = index_of(psi0)
    for k in range(T):
        idx[k] = cur
        psi = float(psi_unwrapped_rad[k])
        if abs(psi - psi0) > threshold_rad:
            psi0 = snap(psi)
            cur = index_of(psi0)
    return idx, np.array(psi0s)


def _fill_nan(a: np.ndarray) -> np.ndarray:
    """Forward fill (back fill at the start) of the NaNs of a 1-D array; all-NaN stays NaN."""
    ok = np.isfinite(a)
    if ok.all() or not ok.any():
        return a.copy()
    idx = np.where(ok, np.arange(a.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[: np.argmax(ok)] = a[np.argmax(ok)]
    return out


def _declared(key: str, scale: float = 1.0) -> tuple[float, float]:
    """A nav parameter's declared bounds (``app.config``), times ``scale``; an open bound is moved inside by a
    relative 1e-9 (a lower bound of 0 to 1e-6 of the upper)."""
    lo, lo_open, hi, hi_open = field_bounds(NavConfig.model_fields[key])
    lo, hi = float(lo) * scale, float(hi) * scale
    if lo_open:
        lo = lo * (1.0 + 1e-9) if lo > 0.0 else 1e-6 * hi
    if hi_open:
        hi *= 1.0 - 1e-9
    return lo, hi


def gauss_markov_groups(cfg: Config, heading_calibrated: bool, learn_times: bool = True) -> tuple[GaussMarkov, ...]:
    """The error states' Gauss-Markov groups with the declared bounds of the parameters they become: ``b_psi``
    (``heading_bias_time_s``; ``heading_bias_std_deg`` or, without a learnt curve,
    ``heading_bias_uncalibrated_std_deg``) and the GPS error north and east, one group as the filter has one time
    and one share for both (``gps_correlation_time_s``; its std within ``gps_variance_m2``'s bound, so that the
    share ``gps_correlated_fraction`` stays in [0, 1)). ``learn_times`` False: the correlation times are held at
    the config's and only the stds are learnt."""
    dt = cfg.nav.dt_s
    std_key = "heading_bias_std_deg" if heading_calibrated else "heading_bias_uncalibrated_std_deg"
    gps_hi = math.sqrt(_declared("gps_variance_m2")[1])
    return (GaussMarkov(GM_HEADING, (BPSI,), dt, _declared("heading_bias_time_s"), _declared(std_key, math.pi / 180),
                        learn_time=learn_times),
            GaussMarkov(GM_GPS, (BGN, BGE), dt, _declared("gps_correlation_time_s"), (0.0, gps_hi),
                        learn_time=learn_times))


def build_em_problem(cfg: Config, imus: Sequence[ImuSample], commands: Sequence[ActuatorCommand],
                     gps: Sequence[GpsFix], origin: Origin, *, ins: InsMode = "none",
                     beta_c_rad: float | None = None, current_speed_mps: float | None = None,
                     use_gps: bool | None = None, min_duration_s: float = MIN_DURATION_S,
                     error_states: bool | None = None, heading_calibrated: bool = False,
                     learn_times: bool = True) -> EmProblem:
    """The EM problem of one run (module docstring). ``beta_c_rad``/``current_speed_mps`` default to the
    config's ``nav.current_direction_deg``/``nav.current_speed0_mps`` (what the filter would start with),
    ``use_gps`` to ``nav.use_gps``, ``error_states`` to ``nav.bias_states`` (the 13-state model the vehicle
    flies); ``heading_calibrated``: the AHRS samples given are corrected by a learnt curve; ``learn_times`` False:
    the error states' correlation times are held at the config's (only their stds learnt)."""
    if ins not in INS_MODES:
        raise CalibrationDataError(f"ins={ins!r}: expected one of {', '.join(INS_MODES)}")
    nav = cfg.nav
    dt = nav.dt_s
    if not imus:
        raise CalibrationDataError("no AHRS samples (ImuSample): the INS, the yaw rate and the heading come "
                                   "from them")
    if not commands:
        raise CalibrationDataError("no actuator commands (ActuatorCommand): the VDNM is driven by n and delta")
    notes: list[str] = []
    t_all = np.array([s.t_s for s in imus], dtype=float)
    if not np.all(np.isfinite(t_all)):
        raise CalibrationDataError(f"{int(np.count_nonzero(~np.isfinite(t_all)))} AHRS samples with non-finite "
                                   "times")
    i0, i1, breaks = _regular_stretch(t_all, dt)
    if breaks:
        notes.append(f"{breaks} intervals not one period ({dt:g} s) apart: used the longest regular stretch, "
                     f"samples {i0}..{i1 - 1} ({t_all[i0]:.2f}-{t_all[i1 - 1]:.2f} s) of {t_all.size}")
    imus = list(imus[i0:i1])
    t = t_all[i0:i1]
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    if duration < min_duration_s:
        where = " in the longest regular stretch" if breaks else ""
        raise CalibrationDataError(f"too short to calibrate: {duration:.1f} s of AHRS samples at {dt:g} s{where} "
                                   f"({t.size} samples); at least {min_duration_s:g} s needed")
    cmd_t = np.array([c.t_s for c in commands])
    if cmd_t.min() > t[-1] or cmd_t.max() < t[0] - 1.0:
        raise CalibrationDataError(f"the actuator commands ({cmd_t.min():.2f}-{cmd_t.max():.2f} s) do not "
                                   f"overlap the AHRS samples ({t[0]:.2f}-{t[-1]:.2f} s)")
    rpm_cmd, rud_cmd, before = _commands_at(t, commands)
    if before:
        notes.append(f"{before} samples before the first command: it is taken as in force from the start")

    beta_c = math.radians(nav.current_direction_deg) if beta_c_rad is None else float(beta_c_rad)
    beta_c = (beta_c + math.pi) % (2.0 * math.pi) - math.pi
    vc0 = nav.current_speed0_mps if current_speed_mps is None else float(current_speed_mps)
    vdnm = Vdnm(cfg, beta_c)

    gps_ne, n_fix = _gps_rows(t, gps, origin, dt)
    if not (nav.use_gps if use_gps is None else use_gps):
        if n_fix:
            notes.append(f"{n_fix} GPS fixes not used (GPS off)")
        gps_ne[:] = np.nan
    heading = np.array([s.heading_rad for s in imus], dtype=float)
    psi_track = np.unwrap(_fill_nan(heading))
    if not np.all(np.isfinite(psi_track)):
        raise CalibrationDataError("no finite AHRS heading in the samples")
    init, where = _start(t, float(psi_track[0]), float(rpm_cmd[0]), float(rud_cmd[0]), gps_ne, beta_c, vc0, vdnm)
    notes.append(f"start: {where}, heading {math.degrees(init.heading_rad):.1f} deg, u {init.u_mps:.2f} m/s "
                 f"(steady speed at {init.rpm:.0f} rpm), V_c {vc0:.3f} m/s to {math.degrees(beta_c):.1f} deg")

    ins_out, refused = _run_ins(imus, init, cfg)
    T = t.size
    z = np.full((T, N_MEAS), np.nan)
    z[:, Row.U_INS] = ins_out[:, 0]
    z[:, Row.V_INS] = ins_out[:, 1]
    z[:, Row.R_GYRO] = [s.gyro_frd_radps[2] for s in imus]
    z[:, Row.X_INS] = ins_out[:, 2]
    z[:, Row.Y_INS] = ins_out[:, 3]
    z[:, Row.PSI_AHRS] = np.where(np.isfinite(heading), psi_track, np.nan)
    z[:, Row.X_GPS:Row.Y_GPS + 1] = gps_ne
    z[1:, Row.DVN_INS:Row.DVE_INS + 1] = np.diff(ins_out[:, 4:6], axis=0)
    both = ~(refused[1:] | refused[:-1])
    z[1:, Row.DVN_INS:Row.DVE_INS + 1][~both] = np.nan
    z[refused, :Row.PSI_AHRS + 1] = np.nan
    if refused.any():
        notes.append(f"{int(refused.sum())} AHRS samples with non-finite values: their rows are masked")

    op_index, psi0s = operating_points(psi_track, vdnm, math.radians(nav.relinearise_deg))
    models = [vdnm.build(float(p)) for p in psi0s]
    ground_rows = [vdnm.continuous(float(p)).A[[S.X, S.Y]] for p in psi0s]

    # inputs of the transitions t -> t+1: the command of sample t through the actuator lags (one step)
    u = np.empty((T - 1, 2))
    if nav.actuator_lag:
        p3 = pack3(vdnm.hydro)
        act = np.array([init.rudder_rad, init.rpm], dtype=float)
        for k in range(T - 1):
            actuator_step(act, float(rud_cmd[k]), float(rpm_cmd[k]), p3, dt)
            u[k, 0] = act[1]
            u[k, 1] = act[0]
    else:
        u[:, 0] = rpm_cmd[:-1]
        u[:, 1] = rud_cmd[:-1]

    first = 1 if ins == "increments" else 0  # the first increment is over the step before the first sample
    if first:
        if duration - dt < min_duration_s:
            raise CalibrationDataError(f"too short to calibrate: {duration - dt:.1f} s of INS increments; at least "
                                       f"{min_duration_s:g} s needed")
        z, t, op_index, u, psi_track = z[1:], t[1:], op_index[1:], u[1:], psi_track[1:]
        init = dataclasses.replace(init, t_s=float(t[0]), heading_rad=float(psi_track[0]))
    mask = np.isfinite(z)
    if ins != "levels":
        mask[:, list(_LEVEL_ROWS)] = False
    if ins != "increments":
        mask[:, list(_INCREMENT_ROWS)] = False

    aug = ins == "increments"
    es = cfg.nav.bias_states if error_states is None else bool(error_states)
    nb = N_XA if es else N_X  # the filter's own states; the copies of the previous step follow
    prev = PREV_STATES + ((VCX,) if es else ())  # the ground velocity also moves with the current across beta_c
    n = nb + (len(prev) if aug else 0)
    K = len(models)
    A_stack = np.zeros((K, n, n))
    H_stack = np.zeros((K, N_MEAS, n))
    qds = np.zeros((K, nb, nb))
    if es:
        bias_var, bias_a, gps_white_m2 = error_state_parameters(cfg, heading_calibrated)
    cb, sb = math.cos(beta_c), math.sin(beta_c)
    for k, (m, L9) in enumerate(zip(models, ground_rows, strict=True)):
        L = np.zeros((2, nb))
        L[:, :N_X] = L9
        if es:
            # the vehicle's 13-state model, from the filter's own builder (app.nav.mains), not a copy of it
            phi, qd13, H6, Hg = dense_error_state_model(m, bias_var, bias_a, dt)
            A_stack[k, :nb, :nb] = phi
            qds[k] = qd13
            H_stack[k, :N_Z, :nb] = H6
            H_stack[k, Row.X_GPS:Row.Y_GPS + 1, :nb] = Hg
            L[:, VCX] = (-sb, cb)
        else:
            A_stack[k, :N_X, :N_X] = m.phi
            qds[k] = m.qd
            H_stack[k, :N_Z, :N_X] = m.H
            H_stack[k, Row.X_GPS, S.X] = 1.0
            H_stack[k, Row.Y_GPS, S.Y] = 1.0
        if aug:
            for j, s in enumerate(prev):
                A_stack[k, nb + j, s] = 1.0
            H_stack[k, Row.DVN_INS:Row.DVE_INS + 1, :nb] = L
            H_stack[k, Row.DVN_INS:Row.DVE_INS + 1, nb:] = -L[:, list(prev)]
    A_index = op_index[1:].copy()
    gam = np.stack([m.gamma for m in models])
    cd = np.stack([m.cd for m in models])
    b = np.zeros((t.size - 1, n))
    b[:, :N_X] = np.einsum("tij,tj->ti", gam[A_index], u) + cd[A_index]
    counts = np.bincount(A_index, minlength=K).astype(float)
    qd = np.einsum("k,kij->ij", counts / counts.sum(), qds)
    Q0 = np.zeros((n, n))
    Q0[:nb, :nb] = 0.5 * (qd + qd.T)

    x0 = np.zeros(n)
    x0[S.U], x0[S.X], x0[S.Y], x0[S.PSI], x0[S.VC] = init.u_mps, init.north_m, init.east_m, psi_track[0], vc0
    P0 = np.zeros((n, n))
    P0[:N_X, :N_X] = initial_covariance(cfg, vdnm)
    R0 = data_sheet_r(cfg)
    if es:
        # as the filter starts (MainsFilter): the error states at their stationary variance, the current across
        # beta_c as uncertain as along it; the fix's variance is its white part
        for i, k in enumerate((BPSI, BGN, BGE)):
            P0[k, k] = bias_var[i]
        P0[VCX, VCX] = P0[S.VC, S.VC]
        R0[Row.X_GPS, Row.X_GPS] = R0[Row.Y_GPS, Row.Y_GPS] = gps_white_m2
    if aug:
        # the copies at the first sample are never measured (no increment before it): any prior will do
        sel = list(prev)
        x0[nb:] = x0[sel]
        P0[nb:, nb:] = P0[np.ix_(sel, sel)]
    model = StateSpaceModel(A=A_stack, H=H_stack, x0=x0, P0=P0, b=b, A_index=A_index, H_index=op_index.copy())
    q_fixed = tuple(range(nb, n))
    names = (STATE_NAMES + (ERROR_STATE_NAMES if es else ())
             + ((PREV_STATE_NAMES + (("vc_cross_prev",) if es else ())) if aug else ()))
    return EmProblem(model=model, z=z, mask=mask, Q0=Q0, R0=R0, q_fixed=q_fixed, t_s=t,
                     op_index=op_index, psi0_rad=psi0s, inputs=u, beta_c_rad=beta_c, init=init, dt_s=dt, ins=ins,
                     state_names=names, notes=tuple(notes), error_states=es, heading_calibrated=heading_calibrated,
                     gauss_markov=gauss_markov_groups(cfg, heading_calibrated, learn_times) if es else (),
                     q_tied=((S.VC, VCX),) if es else ())


# ----------------------------------------------------------------------------------------------
# the result as a calibration


def calibration_from_result(result: EmResult, *, source_log: str, date: str, mode: str = "",
                            q_diagonal: bool | None = None, r_diagonal: bool | None = None,
                            state_names: tuple[str, ...] | None = None,
                            measurement_names: tuple[str, ...] | None = None,
                            error_states: ErrorStates | None = None) -> Calibration:
    """Wrap an ``EmResult``; diagonal flags default to 'the matrix has no off-diagonal entries';
    ``error_states``: ``error_states_from_result``'s."""

    def is_diag(a: np.ndarray) -> bool:
        return bool(np.all(a == np.diag(np.diag(a))))

    return Calibration(Q=np.array(result.Q, dtype=np.float64), R=np.array(result.R, dtype=np.float64),
                       q_diagonal=is_diag(result.Q) if q_diagonal is None else q_diagonal,
                       r_diagonal=is_diag(result.R) if r_diagonal is None else r_diagonal,
                       source_log=source_log, date=date, iterations=result.iterations,
                       converged=result.converged, final_loglik=result.final_loglik, mode=mode,
                       state_names=state_names, measurement_names=measurement_names, error_states=error_states)


def error_states_from_result(result: EmResult, pb: EmProblem) -> ErrorStates | None:
    """EM's Gauss-Markov estimates as the nav parameters they set (``calibration_io.ErrorStates``), or None for
    the nine-state model. The GPS error's variance and the fix's white variance (the mean of EM's two GPS rows)
    give ``gps_variance_m2`` and its share ``gps_correlated_fraction``; the bounds that bound EM's result are
    named, and those two are held to their own declared bounds too (named when they bind)."""
    if not pb.error_states:
        return None
    gm = {g.name: g for g in result.gauss_markov}
    h, g = gm[GM_HEADING], gm[GM_GPS]
    notes = [f"{e.name}: {e.bound}" for e in (h, g) if e.bound]
    white = 0.5 * float(result.R[Row.X_GPS, Row.X_GPS] + result.R[Row.Y_GPS, Row.Y_GPS])
    s2 = g.std**2
    total = white + s2
    lo, hi = _declared("gps_variance_m2")
    if not lo <= total <= hi:
        notes.append(f"gps_variance_m2 {total:.6g} m^2 held to its bounds [{lo:g}, {hi:g}]")
        s2 *= min(max(total, lo), hi) / total
        white *= min(max(total, lo), hi) / total
        total = white + s2
    frac = s2 / total
    flo, fhi = _declared("gps_correlated_fraction")
    if not flo <= frac <= fhi:
        notes.append(f"gps_correlated_fraction {frac:.6g} held to its bounds [{flo:g}, {fhi:g}]")
        frac = min(max(frac, flo), fhi)
    return ErrorStates(heading_curve=pb.heading_calibrated, heading_bias_std_deg=math.degrees(h.std),
                       heading_bias_time_s=h.time_s, gps_correlated_fraction=frac, gps_correlation_time_s=g.time_s,
                       gps_variance_m2=total, bounds=tuple(notes))

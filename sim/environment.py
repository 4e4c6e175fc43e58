"""Sea current (Gauss-Markov speed, constant or drifting direction) and wave-induced motion per sea state (the paper).

Current speed, a first-order Gauss-Markov process about its mean, clipped to ``[0, V_max]``::

    V_c_dot = -mu (V_c - V_mean) + w,   E[w(t) w(s)] = 2 mu sigma^2 delta(t - s)

so ``sigma`` is the stationary standard deviation. Exact discretisation over ``dT``:
``V_{k+1} - V_mean = a (V_k - V_mean) + sigma sqrt(1 - a^2) n_k``, ``a = exp(-mu dT)``, ``n_k ~ N(0, 1)``.
The direction ``beta_c`` (where the water flows to, clockwise from north) is constant, or drifts at a
constant rate when the config asks for it.

Waves, per disturbed channel (heading, sway, heave), the linear "wave velocity" model (Fossen, Handbook
section 8.2.1, the paper's eq. for xh1, xh2)::

    xh1_dot = xh2
    xh2_dot = -omega0^2 xh1 - 2 lambda omega0 xh2 + K_w w,   w unit white noise,   output xh2

The stationary covariance of ``x = [xh1, xh2]`` solves ``A P + P A^T + B B^T = 0`` with
``A = [[0, 1], [-omega0^2, -2 lambda omega0]]``, ``B = [0, K_w]^T``; in closed form
``P = diag(K_w^2 / (4 lambda omega0^3), K_w^2 / (4 lambda omega0))`` (the cross term is zero). So the
output's stationary std is ``sigma = K_w / (2 sqrt(lambda omega0))`` and the gain for a target std is
``K_w = 2 sigma sqrt(lambda omega0)`` (``wave_gain``). Exact discretisation: ``Phi = expm(A dT)`` and
``Q_d = int_0^dT expm(A s) B B^T expm(A s)^T ds`` by Van Loan's method; the states start drawn from
``P``, so every statistic is stationary from ``t = 0``.

The sway and heave outputs are the wave's orbital water velocity at the surface, attenuated with depth
by ``exp(-k z)``, ``k = omega0^2 / g`` (deep-water dispersion). The heading output is the wave-induced
heading the AHRS sees (``xh2`` of the MA-INS state): it is left unattenuated because the
navigation model carries it as a depth-independent disturbance; the vehicle of the paper runs at or near
the surface, where the GPS fixes come from.

Noise is drawn from the run's generator in blocks and the recursions run compiled over each block:
``step()`` costs a lookup and two small arrays, not a random draw and a matrix product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np
from scipy.linalg import expm

from app.config import EnvironmentConfig

GRAVITY_MPS2 = 9.81
BLOCK_STEPS = 4096  # steps of noise drawn at once; row-major draws make the stream block-size independent


def spawn_rng(rng: np.random.Generator) -> np.random.Generator:
    """An independent child stream of the run's generator, so one model's draws never shift another's."""
    try:
        return rng.spawn(1)[0]
    except TypeError:  # a generator built without a SeedSequence: seed the child from the parent's bits
        return np.random.default_rng(rng.integers(0, 2**63 - 1, size=4))


def gauss_markov_coeffs(inverse_time_constant_per_s: float, std: float, dt_s: float) -> tuple[float, float]:
    """Exact discretisation ``x_{k+1} = a x_k + b n_k`` of a first-order Gauss-Markov process of stationary std."""
    a = math.exp(-inverse_time_constant_per_s * dt_s)
    return a, std * math.sqrt(max(0.0, 1.0 - a * a))


def wave_gain(std: float, omega0_radps: float, damping_lambda: float) -> float:
    """``K_w`` that gives the wave model's output ``xh2`` the stationary std ``std`` (closed form above)."""
    return 2.0 * std * math.sqrt(damping_lambda * omega0_radps)


def wave_matrices(omega0_radps: float, damping_lambda: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``A`` and ``B`` (for ``K_w = 1``) of one wave channel."""
    a = np.array([[0.0, 1.0], [-omega0_radps**2, -2.0 * damping_lambda * omega0_radps]])
    b = np.array([[0.0], [1.0]])
    return a, b


def wave_stationary_cov(omega0_radps: float, damping_lambda: float, k_w: float) -> np.ndarray:
    """Closed-form stationary covariance of ``[xh1, xh2]``."""
    return np.diag([k_w**2 / (4.0 * damping_lambda * omega0_radps**3),
                    k_w**2 / (4.0 * damping_lambda * omega0_radps)])


def van_loan(a: np.ndarray, bq: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``(Phi, Q_d)`` of ``x_dot = A x + w``, ``E[w w^T] = bq delta`` over ``dt_s`` (Van Loan, 1978)."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = bq
    m[n:, n:] = a.T
    e = expm(m * dt_s)
    phi = e[n:, n:].T
    qd = phi @ e[:n, n:]
    return phi, 0.5 * (qd + qd.T)


@numba.njit(cache=True)
def _env_block(state: np.ndarray, v_mean: float, a_c: float, b_c: float, v_max: float,
               phi: np.ndarray, l_chan: np.ndarray, noise: np.ndarray,
               out_vc: np.ndarray, out_wave: np.ndarray) -> None:
    """Run the current and the three wave channels over one block.

    ``state = [V_c, xh1_0, xh2_0, xh1_1, xh2_1, xh1_2, xh2_2]`` in and out; row ``i`` of the outputs is
    the state at the block's step ``i`` (before that step's advance). ``noise`` columns: current, then
    two per wave channel; ``l_chan[c]`` is the lower Cholesky factor of channel ``c``'s ``Q_d``.
    """
    for i in range(noise.shape[0]):
        out_vc[i] = state[0]
        for c in range(3):
            out_wave[i, c] = state[2 + 2 * c]
        v = v_mean + a_c * (state[0] - v_mean) + b_c * noise[i, 0]
        state[0] = min(max(v, 0.0), v_max)
        for c in range(3):
            x1 = state[1 + 2 * c]
            x2 = state[2 + 2 * c]
            n1 = noise[i, 1 + 2 * c]
            n2 = noise[i, 2 + 2 * c]
            state[1 + 2 * c] = phi[0, 0] * x1 + phi[0, 1] * x2 + l_chan[c, 0, 0] * n1
            state[2 + 2 * c] = phi[1, 0] * x1 + phi[1, 1] * x2 + l_chan[c, 1, 0] * n1 + l_chan[c, 1, 1] * n2


class EnvOut(IntEnum):
    """Slots of one step's environment as ``env_at`` writes them (from an offset in its ``out``)."""

    CUR_N = 0  # current, NED, m/s
    CUR_E = 1
    CUR_D = 2
    SPEED = 3  # current speed, m/s
    DIR = 4  # current direction (flowing to), rad
    WAVE_X = 5  # wave orbital velocity, body axes, attenuated, m/s
    WAVE_Y = 6
    WAVE_Z = 7
    WAVE_HEADING = 8  # wave-induced heading, rad


class EnvBlk(IntEnum):
    """Columns of the pre-computed block: the current speed and the three wave outputs at the surface."""

    SPEED = 0
    HEADING = 1
    SWAY = 2
    HEAVE = 3


class EnvConst(IntEnum):
    """The environment's constants handed to ``env_at`` (``Environment.consts``)."""

    BETA0 = 0
    DRIFT = 1
    WAVE_NUMBER = 2


@numba.njit(cache=True)
def env_at(blk: np.ndarray, i: int, t_s: float, depth_m: float, c: np.ndarray, out: np.ndarray, o: int) -> None:
    """Row ``i`` of the block as the environment at ``t_s`` and the hull's depth (``EnvOut`` slots from ``out[o]``)."""
    vc = blk[i, EnvBlk.SPEED]
    beta = c[EnvConst.BETA0] + c[EnvConst.DRIFT] * t_s
    beta = (beta + math.pi) % (2.0 * math.pi) - math.pi
    # above the surface (negative depth) the hull sees the surface value
    att = math.exp(-c[EnvConst.WAVE_NUMBER] * depth_m) if depth_m > 0.0 else 1.0
    out[o + EnvOut.CUR_N] = vc * math.cos(beta)
    out[o + EnvOut.CUR_E] = vc * math.sin(beta)
    out[o + EnvOut.CUR_D] = 0.0
    out[o + EnvOut.SPEED] = vc
    out[o + EnvOut.DIR] = beta
    out[o + EnvOut.WAVE_X] = 0.0
    out[o + EnvOut.WAVE_Y] = blk[i, EnvBlk.SWAY] * att
    out[o + EnvOut.WAVE_Z] = blk[i, EnvBlk.HEAVE] * att
    out[o + EnvOut.WAVE_HEADING] = blk[i, EnvBlk.HEADING]


@dataclass(frozen=True, slots=True)
class EnvSample:
    t_s: float
    current_ned_mps: np.ndarray  # shape (3,): where the water flows, NED (down component 0)
    current_speed_mps: float
    current_dir_rad: float  # beta_c: where the water flows to, clockwise from north, in [-pi, pi)
    wave_body_mps: np.ndarray  # shape (3,): wave orbital water velocity, body axes [0, v_w, w_w], attenuated
    wave_heading_rad: float  # xh2 of the heading channel: the wave-induced heading the AHRS sees


class Environment:
    """Current and waves of one run, advanced one plant step per ``step()`` call."""

    def __init__(self, cfg: EnvironmentConfig, rng: np.random.Generator, dt_s: float, *,
                 current_speed_mps: float | None = None, current_dir_deg: float | None = None,
                 gravity_mps2: float = GRAVITY_MPS2) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"environment step dt_s must be positive, got {dt_s!r}")
        cur, wav = cfg.current, cfg.waves
        v_mean = cur.speed_mps if current_speed_mps is None else float(current_speed_mps)
        if not 0.0 <= v_mean <= cur.max_speed_mps:
            raise ValueError(f"mean current speed {v_mean} m/s is outside [0, {cur.max_speed_mps}] m/s "
                             "(environment.current.max_speed_mps)")
        self.dt_s = float(dt_s)
        self.v_mean_mps = v_mean
        self.v_max_mps = cur.max_speed_mps
        self.beta0_rad = math.radians(cur.direction_deg if current_dir_deg is None else float(current_dir_deg))
        self.drift_radps = math.radians(cur.direction_drift_degps)
        self._a_c, self._b_c = gauss_markov_coeffs(cur.gauss_markov_mu_per_s, cur.gauss_markov_sigma_mps, dt_s)

        self.omega0_radps = wav.omega0_radps
        self.damping_lambda = wav.damping_lambda
        self.wave_number_per_m = wav.omega0_radps**2 / gravity_mps2
        ss = wav.sea_state
        # heading (rad), sway (m/s), heave (m/s): the target stationary std of each channel's xh2
        self.wave_std = np.array([wav.heading_std_by_sea_state_rad[ss], wav.sway_std_by_sea_state_mps[ss],
                                  wav.heave_std_by_sea_state_mps[ss]])
        self.wave_gain = np.array([wave_gain(s, wav.omega0_radps, wav.damping_lambda) for s in self.wave_std])
        a, b = wave_matrices(wav.omega0_radps, wav.damping_lambda)
        self.wave_phi, qd_unit = van_loan(a, b @ b.T, dt_s)
        l_unit = np.linalg.cholesky(qd_unit)
        self._l_chan = np.ascontiguousarray(self.wave_gain[:, None, None] * l_unit[None, :, :])

        self._rng = spawn_rng(rng)
        # start in the stationary distribution: speed at the stated mean (the scenario's figure), waves drawn
        self._state = np.empty(7)
        self._state[0] = v_mean
        for c in range(3):
            p = wave_stationary_cov(wav.omega0_radps, wav.damping_lambda, self.wave_gain[c])
            self._state[1 + 2 * c: 3 + 2 * c] = np.sqrt(np.diag(p)) * self._rng.standard_normal(2)
        self.consts = np.array((self.beta0_rad, self.drift_radps, self.wave_number_per_m))  # EnvConst slots
        self._blk = np.empty((0, len(EnvBlk)))
        self._i = 0
        self._n = 0

    def _refill(self, n: int = BLOCK_STEPS) -> None:
        out_vc, out_wave = self.draw(n)
        self._blk = np.ascontiguousarray(np.column_stack((out_vc, out_wave)))
        self._i = 0
        self._n = n

    def take(self) -> tuple[np.ndarray, int]:
        """This step's row of the block: the block and the row index (``env_at``'s inputs); advances."""
        if self._i >= self._n:
            self._refill()
        i = self._i
        self._i = i + 1
        return self._blk, i

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` steps' current speed (n,) and wave outputs (n, 3) at the surface, as arrays.

        The very stream ``step()`` consumes (it reads this in blocks), vectorised for statistics over long
        runs; on a fresh instance ``draw(n)`` equals ``n`` calls of ``step()`` at the surface.
        """
        noise = self._rng.standard_normal((n, 7))
        out_vc = np.empty(n)
        out_wave = np.empty((n, 3))
        _env_block(self._state, self.v_mean_mps, self._a_c, self._b_c, self.v_max_mps, self.wave_phi,
                   self._l_chan, noise, out_vc, out_wave)
        return out_vc, out_wave

    def step(self, t_s: float, depth_m: float) -> EnvSample:
        """The environment at ``t_s`` (for the plant step starting there); then advance by ``dt_s``."""
        blk, i = self.take()
        out = np.empty(len(EnvOut))
        env_at(blk, i, t_s, depth_m, self.consts, out, 0)
        return env_sample(t_s, out, 0)


def env_sample(t_s: float, out: np.ndarray, o: int) -> EnvSample:
    """The ``EnvSample`` of ``env_at``'s slots ``out[o:]`` (its arrays are views of ``out``)."""
    return EnvSample(t_s=t_s, current_ned_mps=out[o + EnvOut.CUR_N:o + EnvOut.CUR_D + 1],
                     current_speed_mps=float(out[o + EnvOut.SPEED]), current_dir_rad=float(out[o + EnvOut.DIR]),
                     wave_body_mps=out[o + EnvOut.WAVE_X:o + EnvOut.WAVE_Z + 1],
                     wave_heading_rad=float(out[o + EnvOut.WAVE_HEADING]))

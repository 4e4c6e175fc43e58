"""Sensor error models: the MTi-class AHRS, the GPS (fix only near the surface), the depth sensor
(docs/mathematics.md, 'Environment and sensors').

They turn the plant's ``TruthSample`` into the very messages the drivers produce (``ImuSample``,
``GpsFix``, ``DepthSample``), so nothing downstream can tell simulated from real.

AHRS (every plant step, 100 Hz):

- specific force ``f_b = R(Theta)^T (a_n - g_n)``, ``g_n = [0, 0, +g]``: a level vehicle at rest reads
  ``[0, 0, -g]`` in FRD; plus white noise, a Gauss-Markov in-run bias and a per-run turn-on bias;
- gyro: the true body rates plus white noise and a Gauss-Markov in-run bias;
- roll and pitch: truth plus a Gauss-Markov error each (0.2 deg RMS);
- heading: truth + the wave-induced heading ``xh2`` + a deviation curve
  ``A + B sin psi + C cos psi + D sin 2psi + E cos 2psi`` (coefficients drawn per run and scaled so the
  RMS over headings, ``sqrt(A^2 + (B^2 + C^2 + D^2 + E^2) / 2)``, is the configured figure) + a
  Gauss-Markov term + white noise. The estimators are not told the curve: it bounds dead reckoning;
- quaternion (body FRD to NED, ``[w, x, y, z]``), free acceleration and the normalised magnetic field
  all follow from the AHRS's own (erroneous) attitude, as the device computes them.

Noise densities follow the Allan convention: a white rate noise of density ``N`` (units/sqrt(Hz)) sampled
every ``dT`` has per-sample std ``N / sqrt(dT)`` and Allan deviation ``N`` at ``tau = 1 s``; its one-sided
PSD is ``2 N^2``. Every Gauss-Markov process is discretised exactly, ``x_{k+1} = a x_k + s sqrt(1-a^2) n_k``,
``a = exp(-dT / T)``, and starts in its stationary distribution.

GPS (1 Hz): per-axis horizontal error of variance ``sigma^2`` split into a Gauss-Markov part (60 s) and a
white part; a fix only while the depth is below ``max_fix_depth_m``; the error process runs on whether or
not a fix is given, so a surfacing vehicle sees the error it would have had.

Noise comes from one child stream per sensor of the run's generator, pre-drawn in blocks (row-major, so
the stream does not depend on the block size); a sample is then a table lookup and scalar arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from app.config import AhrsConfig, DepthSensorConfig, GpsConfig, SensorsConfig
from drivers.vocab.geo import Origin
from drivers.vocab.messages import DepthSample, GpsFix, ImuSample
from sim.environment import GRAVITY_MPS2, gauss_markov_coeffs, spawn_rng
from sim.truth import TruthSample

DEG = math.pi / 180.0
AHRS_BLOCK = 4096
GPS_BLOCK = 256
DEPTH_BLOCK = 1024
STATUS_SELFTEST_OK = 0x01  # Xsens StatusWord bit 0
STATUS_ORIENTATION_VALID = 0x02  # bit 1: filter (orientation) valid
SAMPLE_TIME_FINE_HZ = 10_000.0

# columns of the AHRS's standard-normal draw per step
_G_WHITE, _G_GM, _A_WHITE, _A_GM, _RP_GM, _H_GM, _H_WHITE = (slice(0, 3), slice(3, 6), slice(6, 9),
                                                            slice(9, 12), slice(12, 14), 14, 15)
_AHRS_NORMALS = 16
_GM_COLUMNS = np.array([3, 4, 5, 9, 10, 11, 12, 13, 14])  # gyro bias, accel bias, roll, pitch, heading
# relative sizes of the deviation-curve terms drawn per run: in a steel hull the semicircular (hard-iron)
# terms B, C dominate, the constant (misalignment) A and the quadrantal (soft-iron) D, E are smaller
_DEVIATION_WEIGHTS = np.array([0.5, 1.0, 1.0, 0.5, 0.5])


@numba.njit(cache=True)
def _ar1_block(a: np.ndarray, b: np.ndarray, state: np.ndarray, drive: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = x_i``, ``x_{i+1} = a x_i + b drive[i]``, per column; ``state`` carries over blocks."""
    for i in range(drive.shape[0]):
        for j in range(drive.shape[1]):
            out[i, j] = state[j]
            state[j] = a[j] * state[j] + b[j] * drive[i, j]


def deviation_rms(coeffs: np.ndarray) -> float:
    """RMS over all headings of ``A + B sin psi + C cos psi + D sin 2psi + E cos 2psi``."""
    c = np.asarray(coeffs, dtype=float)
    return float(math.sqrt(c[0] ** 2 + 0.5 * float(np.sum(c[1:] ** 2))))


@dataclass(frozen=True, slots=True)
class AhrsErrors:
    """The AHRS's additive errors over ``n`` steps (rows), as ``Ahrs.sample`` adds them."""

    gyro_radps: np.ndarray  # (n, 3) white + in-run bias
    gyro_bias_radps: np.ndarray  # (n, 3) in-run bias alone
    accel_mps2: np.ndarray  # (n, 3) white + in-run bias + turn-on bias
    accel_bias_mps2: np.ndarray  # (n, 3) in-run bias alone
    attitude_rad: np.ndarray  # (n, 2) roll, pitch errors
    heading_rad: np.ndarray  # (n,) Gauss-Markov + white (the deviation curve and the waves come on top)
    heading_gm_rad: np.ndarray  # (n,) Gauss-Markov part alone


class Ahrs:
    """MTi-class AHRS: one ``ImuSample`` per plant step."""

    def __init__(self, cfg: AhrsConfig, rng: np.random.Generator, dt_s: float, *,
                 gravity_mps2: float = GRAVITY_MPS2, sample_time_fine_start: int = 0) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"AHRS step dt_s must be positive, got {dt_s!r}")
        if abs(cfg.rate_hz * dt_s - 1.0) > 1e-6:
            raise ValueError(f"sensors.ahrs.rate_hz = {cfg.rate_hz} Hz does not match the plant step "
                             f"dt_s = {dt_s} s: the simulated AHRS samples once per plant step")
        self.cfg = cfg
        self.dt_s = float(dt_s)
        self.gravity_mps2 = float(gravity_mps2)
        self._rng = spawn_rng(rng)
        g, root_fs = self.gravity_mps2, 1.0 / math.sqrt(dt_s)
        self.gyro_white_std_radps = cfg.gyro_noise_degps_rthz * DEG * root_fs
        self.gyro_bias_std_radps = cfg.gyro_bias_instability_degph * DEG / 3600.0
        self.accel_white_std_mps2 = cfg.accel_noise_ug_rthz * 1e-6 * g * root_fs
        self.accel_bias_std_mps2 = cfg.accel_bias_instability_ug * 1e-6 * g
        self.heading_white_std_rad = cfg.heading_white_deg * DEG

        # per-run draws: deviation curve, turn-on bias, the Gauss-Markov processes' initial states
        c = _DEVIATION_WEIGHTS * self._rng.standard_normal(5)  # drawn always: the run's other draws stay put
        if cfg.deviation_seed >= 0:  # one vehicle across runs: its curve from its own seed, not the run's
            c = _DEVIATION_WEIGHTS * np.random.default_rng(cfg.deviation_seed).standard_normal(5)
        rms = deviation_rms(c)
        target = cfg.heading_deviation_rms_deg * DEG
        self.deviation_coeffs_rad = c * (target / rms) if rms > 0.0 else np.zeros(5)
        self.accel_turn_on_bias_mps2 = cfg.accel_turn_on_bias_mg * 1e-3 * g * self._rng.standard_normal(3)
        gm = [(cfg.gyro_bias_time_s, self.gyro_bias_std_radps)] * 3 \
            + [(cfg.accel_bias_time_s, self.accel_bias_std_mps2)] * 3 \
            + [(cfg.roll_pitch_error_time_s, cfg.roll_pitch_error_deg * DEG)] * 2 \
            + [(cfg.heading_gm_time_s, cfg.heading_gm_rms_deg * DEG)]
        coeffs = [gauss_markov_coeffs(1.0 / t, s, dt_s) for t, s in gm]
        self._gm_a = np.array([a for a, _ in coeffs])
        self._gm_b = np.array([b for _, b in coeffs])
        self._gm_std = np.array([s for _, s in gm])
        self._gm_state = self._gm_std * self._rng.standard_normal(len(gm))

        inc, dec = cfg.mag_inclination_deg * DEG, cfg.mag_declination_deg * DEG
        self.mag_ned = (math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc))
        self._dev = tuple(float(v) for v in self.deviation_coeffs_rad)
        self.consts = np.array((self.gravity_mps2, *self._dev, *self.mag_ned))  # AhrsConst slots
        self._blk = np.empty((0, len(AhrsErr)))
        self._i = 0
        self._n = 0
        self._count = 0
        self._fine0 = int(sample_time_fine_start)

    def heading_deviation_rad(self, heading_rad: float | np.ndarray) -> float | np.ndarray:
        """This run's deviation curve at a true heading (what the compass adds; unknown to the estimators)."""
        a, b, c, d, e = self._dev
        return a + b * np.sin(heading_rad) + c * np.cos(heading_rad) + d * np.sin(2 * heading_rad) \
            + e * np.cos(2 * heading_rad)

    def draw_errors(self, n: int) -> AhrsErrors:
        """The next ``n`` steps of additive errors: the stream ``sample()`` consumes, vectorised.

        On a fresh instance, ``draw_errors(n)`` gives exactly what ``n`` calls of ``sample()`` add.
        """
        z = self._rng.standard_normal((n, _AHRS_NORMALS))
        gm = np.empty((n, len(_GM_COLUMNS)))
        _ar1_block(self._gm_a, self._gm_b, self._gm_state, np.ascontiguousarray(z[:, _GM_COLUMNS]), gm)
        gyro_bias, accel_bias = gm[:, 0:3], gm[:, 3:6]
        return AhrsErrors(
            gyro_radps=self.gyro_white_std_radps * z[:, _G_WHITE] + gyro_bias,
            gyro_bias_radps=gyro_bias,
            accel_mps2=self.accel_white_std_mps2 * z[:, _A_WHITE] + accel_bias + self.accel_turn_on_bias_mps2,
            accel_bias_mps2=accel_bias,
            attitude_rad=gm[:, 6:8],
            heading_rad=gm[:, 8] + self.heading_white_std_rad * z[:, _H_WHITE],
            heading_gm_rad=gm[:, 8],
        )

    def _refill(self) -> None:
        e = self.draw_errors(AHRS_BLOCK)
        self._blk = np.ascontiguousarray(np.column_stack((e.gyro_radps, e.accel_mps2, e.attitude_rad, e.heading_rad)))
        self._i = 0
        self._n = AHRS_BLOCK

    def take(self) -> tuple[np.ndarray, int]:
        """This sample's row of pre-drawn errors: the block and the row index (``ahrs_outputs``' inputs)."""
        if self._i >= self._n:
            self._refill()
        i = self._i
        self._i = i + 1
        return self._blk, i

    def sample(self, truth: TruthSample) -> ImuSample:
        """The AHRS output for the plant's state at ``truth.t_s``."""
        blk, i = self.take()
        out = np.empty(len(AhrsOut))
        an, ae, ad = truth.accel_ned_mps2.tolist()
        p, q, r = truth.gyro_frd_radps.tolist()
        ahrs_outputs(truth.roll_rad, truth.pitch_rad, truth.heading_rad, an, ae, ad, p, q, r,
                      truth.wave_heading_rad, blk, i, self.consts, out, 0)
        return self.imu_sample(truth.t_s, out.tolist(), 0)

    def imu_sample(self, t_s: float, v: list[float], o: int) -> ImuSample:
        """The ``ImuSample`` of ``ahrs_outputs``' values ``v[o:o + len(AhrsOut)]``, counted (packet counter)."""
        count = self._count
        self._count = count + 1
        # unpacked in AhrsOut's order (one slice, not nineteen lookups: this runs at every plant step)
        qw, qx, qy, qz, roll, pitch, heading, gx, gy, gz, fx, fy, fz, vn, ve, vd, mx, my, mz = v[o:o + _AHRS_OUTS]
        return ImuSample(
            t_s=t_s,
            quat_wxyz=(qw, qx, qy, qz),
            roll_rad=roll,
            pitch_rad=pitch,
            heading_rad=heading,
            gyro_frd_radps=(gx, gy, gz),
            accel_frd_mps2=(fx, fy, fz),
            free_accel_ned_mps2=(vn, ve, vd),
            mag_frd=(mx, my, mz),
            status_word=STATUS_SELFTEST_OK | STATUS_ORIENTATION_VALID,
            packet_counter=count & 0xFFFF,
            sample_time_fine=(self._fine0 + round(t_s * SAMPLE_TIME_FINE_HZ)) & 0xFFFFFFFF,
        )


class AhrsOut(IntEnum):
    """Slots of the AHRS outputs ``ahrs_outputs`` writes (from an offset in its ``out``)."""

    QW = 0
    QX = 1
    QY = 2
    QZ = 3
    ROLL = 4
    PITCH = 5
    HEADING = 6
    GX = 7
    GY = 8
    GZ = 9
    FX = 10
    FY = 11
    FZ = 12
    FREE_N = 13
    FREE_E = 14
    FREE_D = 15
    MAG_X = 16
    MAG_Y = 17
    MAG_Z = 18


_AHRS_OUTS = len(AhrsOut)


class AhrsErr(IntEnum):
    """Columns of the AHRS's pre-drawn error block (``Ahrs._refill``)."""

    GX = 0
    GY = 1
    GZ = 2
    AX = 3
    AY = 4
    AZ = 5
    ROLL = 6
    PITCH = 7
    HEADING = 8


class AhrsConst(IntEnum):
    """The AHRS's per-run constants handed to ``ahrs_outputs`` (``Ahrs.consts``)."""

    G = 0
    DEV_A = 1
    DEV_B = 2
    DEV_C = 3
    DEV_D = 4
    DEV_E = 5
    MAG_N = 6
    MAG_E = 7
    MAG_D = 8


@numba.njit(cache=True)
def ahrs_outputs(phi: float, theta: float, psi: float, an: float, ae: float, ad: float, p: float, q: float,
                  r: float, wave_heading: float, err: np.ndarray, i: int, c: np.ndarray, out: np.ndarray,
                  o: int) -> None:
    """The AHRS's outputs (``AhrsOut`` slots from ``out[o]``) for the true attitude, kinematic acceleration (NED) and
    body rates, with row ``i`` of the error block ``err`` (compiled: every plant step of every simulation)."""
    g = c[AhrsConst.G]
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    ad -= g
    # specific force in the true body frame: R^T (a_n - g_n)
    fx = cps * cth * an + sps * cth * ae - sth * ad
    fy = (cps * sth * sph - sps * cph) * an + (sps * sth * sph + cps * cph) * ae + cth * sph * ad
    fz = (cps * sth * cph + sps * sph) * an + (sps * sth * cph - cps * sph) * ae + cth * cph * ad
    fx += err[i, AhrsErr.AX]
    fy += err[i, AhrsErr.AY]
    fz += err[i, AhrsErr.AZ]

    dev = c[AhrsConst.DEV_A] + c[AhrsConst.DEV_B] * sps + c[AhrsConst.DEV_C] * cps \
        + c[AhrsConst.DEV_D] * (2.0 * sps * cps) + c[AhrsConst.DEV_E] * (cps * cps - sps * sps)
    roll = phi + err[i, AhrsErr.ROLL]
    pitch = theta + err[i, AhrsErr.PITCH]
    heading = (psi + wave_heading + dev + err[i, AhrsErr.HEADING] + math.pi) % (2.0 * math.pi) - math.pi

    # quaternion body FRD -> NED from the AHRS's own Euler angles (zyx)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * heading), math.sin(0.5 * heading)
    qw = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    mn, me, md = c[AhrsConst.MAG_N], c[AhrsConst.MAG_E], c[AhrsConst.MAG_D]
    out[o + AhrsOut.QW] = qw
    out[o + AhrsOut.QX] = qx
    out[o + AhrsOut.QY] = qy
    out[o + AhrsOut.QZ] = qz
    out[o + AhrsOut.ROLL] = roll
    out[o + AhrsOut.PITCH] = pitch
    out[o + AhrsOut.HEADING] = heading
    out[o + AhrsOut.GX] = p + err[i, AhrsErr.GX]
    out[o + AhrsOut.GY] = q + err[i, AhrsErr.GY]
    out[o + AhrsOut.GZ] = r + err[i, AhrsErr.GZ]
    out[o + AhrsOut.FX] = fx
    out[o + AhrsOut.FY] = fy
    out[o + AhrsOut.FZ] = fz
    out[o + AhrsOut.FREE_N] = r00 * fx + r01 * fy + r02 * fz
    out[o + AhrsOut.FREE_E] = r10 * fx + r11 * fy + r12 * fz
    out[o + AhrsOut.FREE_D] = r20 * fx + r21 * fy + r22 * fz + g
    out[o + AhrsOut.MAG_X] = r00 * mn + r10 * me + r20 * md
    out[o + AhrsOut.MAG_Y] = r01 * mn + r11 * me + r21 * md
    out[o + AhrsOut.MAG_Z] = r02 * mn + r12 * me + r22 * md


class _Schedule:
    """Sample epochs ``k / rate_hz`` on the plant's timeline; ``due(t)`` gives the epoch reached, or -1."""

    __slots__ = ("next_epoch", "rate_hz")

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.next_epoch = 0

    def due(self, t_s: float) -> int:
        # the tolerance absorbs t = k * dT rounding (100 * 0.01 is 0.9999999999999 for some k)
        epoch = math.floor(t_s * self.rate_hz + 1e-6)
        if epoch < self.next_epoch:
            return -1
        self.next_epoch = epoch + 1
        return epoch


class Gps:
    """Garmin-class GPS: a fix at ``rate_hz`` while the antenna is above ``max_fix_depth_m``."""

    def __init__(self, cfg: GpsConfig, rng: np.random.Generator, origin: Origin) -> None:
        self.cfg = cfg
        self.origin = origin
        self._rng = spawn_rng(rng)
        self.gm_std_m = math.sqrt(cfg.horizontal_variance_m2 * cfg.correlated_fraction)
        self.white_std_m = math.sqrt(cfg.horizontal_variance_m2 * (1.0 - cfg.correlated_fraction))
        self._gm_n, self._gm_e = (self.gm_std_m * self._rng.standard_normal(2)).tolist()
        self._schedule = _Schedule(cfg.rate_hz)
        self._last_epoch: int | None = None
        self._rows: list[list[float]] = []
        self._i = 0

    def _next_normals(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((GPS_BLOCK, 6)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row

    def sample(self, truth: TruthSample) -> GpsFix | None:
        """A fix if an epoch is due at ``truth.t_s`` and the antenna is out of the water, else None."""
        epoch = self._schedule.due(truth.t_s)
        if epoch < 0:
            return None
        return self.fix(epoch, truth)

    def due(self, t_s: float) -> int:
        """The epoch due at ``t_s`` (then ``fix(epoch, truth)`` must follow), or -1: ``sample`` in two halves, so
        a caller builds the truth only at an epoch."""
        return self._schedule.due(t_s)

    def fix(self, epoch: int, truth: TruthSample) -> GpsFix | None:
        """The fix of a due ``epoch`` (the error process advanced to it), None with the antenna under water."""
        z_gn, z_ge, z_wn, z_we, z_vn, z_ve = self._next_normals()
        if self._last_epoch is not None:
            # exact Gauss-Markov step over however many epochs have passed since the last one
            a, b = gauss_markov_coeffs(1.0 / self.cfg.correlation_time_s, self.gm_std_m,
                                       (epoch - self._last_epoch) / self.cfg.rate_hz)
            self._gm_n = a * self._gm_n + b * z_gn
            self._gm_e = a * self._gm_e + b * z_ge
        self._last_epoch = epoch
        if truth.down_m >= self.cfg.max_fix_depth_m:
            return None
        north = truth.north_m + self._gm_n + self.white_std_m * z_wn
        east = truth.east_m + self._gm_e + self.white_std_m * z_we
        lat, lon = self.origin.to_geodetic(north, east)
        vn, ve, _ = truth.vel_ned_mps.tolist()
        vn += self.cfg.velocity_noise_mps * z_vn
        ve += self.cfg.velocity_noise_mps * z_ve
        return GpsFix(
            t_s=truth.t_s, lat_deg=lat, lon_deg=lon, alt_m=self.origin.alt_m - truth.down_m, fix_quality=1,
            num_sats=self.cfg.num_sats, hdop=self.cfg.hdop, speed_mps=math.hypot(vn, ve),
            course_deg=math.degrees(math.atan2(ve, vn)) % 360.0,
            utc_time_s=(self.cfg.utc_start_s + truth.t_s) % 86400.0,
        )


class DepthSensor:
    """The autopilot's pressure sensor as a depth: white noise at its rate."""

    def __init__(self, cfg: DepthSensorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._rng = spawn_rng(rng)
        self._schedule = _Schedule(cfg.rate_hz)
        self._noise: list[float] = []
        self._i = 0

    def sample(self, truth: TruthSample) -> DepthSample | None:
        return self.reading(truth.t_s, truth.down_m)

    def reading(self, t_s: float, down_m: float) -> DepthSample | None:
        """A reading of the true depth ``down_m`` if one is due at ``t_s``, else None."""
        if self._schedule.due(t_s) < 0:
            return None
        if self._i >= len(self._noise):
            self._noise = (self.cfg.noise_m * self._rng.standard_normal(DEPTH_BLOCK)).tolist()
            self._i = 0
        z = self._noise[self._i]
        self._i += 1
        return DepthSample(t_s=t_s, depth_m=down_m + z)


class SensorSuite:
    """The vehicle's sensors of one run, each on its own child stream of the run's generator."""

    def __init__(self, cfg: SensorsConfig, rng: np.random.Generator, dt_s: float, origin: Origin, *,
                 gravity_mps2: float = GRAVITY_MPS2) -> None:
        self.ahrs = Ahrs(cfg.ahrs, rng, dt_s, gravity_mps2=gravity_mps2)
        self.gps = Gps(cfg.gps, rng, origin)
        self.depth = DepthSensor(cfg.depth, rng)

    def sample(self, truth: TruthSample) -> tuple[ImuSample, GpsFix | None, DepthSample | None]:
        return self.ahrs.sample(truth), self.gps.sample(truth), self.depth.sample(truth)

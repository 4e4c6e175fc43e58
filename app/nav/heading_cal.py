"""The AHRS's heading deviation curve, learnt from the manoeuvres the vehicle already flies.

A magnetometer-referenced AHRS in a steel hull reads ``psi_m = psi + d(psi) + noise`` with the deviation
curve ``d(psi) = A + B sin psi + C cos psi + D sin 2psi + E cos 2psi`` (the sensor model: about 1 deg RMS
over headings). The estimators turn ``d`` into position error at ``u0 d`` m/s: the floor of dead reckoning. The
crew of a real vehicle swings the compass; this vehicle swings itself: it flies a circle at the surface
before every mission (the paper's current-identification circle).

What each manoeuvre can identify, and how well (the sensor model's errors; the figures in the docstrings of
the fits and measured over the S3 sweep by ``tests/unit/test_heading_cal.py`` and ``hrc-auv
calibrate-heading``):

- **The circle, gyro against compass** (``fit_turn``). The gyro measures the true turn; the compass
  heading minus the gyro-integrated heading is ``d(psi)`` plus a constant plus slow terms (the heading's
  Gauss-Markov error, 0.3 deg over 300 s, and the integrated gyro bias, 18 deg/h over 300 s). In a circle
  the heading sweeps every angle once a turn (about 95 s at 0.45 rad rudder), so B, C, D and E are
  harmonics at one and two cycles a turn, well above the slow terms: a low-order spline in time takes
  those, and the harmonics come out with about 0.02-0.05 deg standard error from a 10-minute circle. A, a
  constant, is not observable this way (the gyro has no absolute heading).
- **The circle, GPS against the model** (the first approach, kept as a check: ``semicircular_from
  _drift``). Over a turn, B and C shift the dead-reckoned track like a current of ``u0 [-B/2, C/2]``
  (north, east); the GPS circle centres give the true current. But the current from the centres is good
  to about 5 mm/s over 30 min (the paper's Table 3: 10 %), which is B or C to ``2 * 0.005 / 1.9`` rad, 0.3
  deg: ten times worse than the gyro, and it needs the full 30-minute circle. So the gyro is the method;
  the drift comparison says the two agree.
- **Straight legs on several headings at the surface** (``fit_legs``, a "compass box"). The GPS
  velocity (VTG/RMC, 0.05 m/s per axis) minus the current is the water-relative velocity; its direction
  against the (B..E-corrected) heading is A, with the speed scale and the current fitted alongside. A
  leg of 300 s gives A to about 0.1 deg from the velocity noise; legs on opposite headings cancel an
  error in the current. D and E are fitted here too when the turn did not give them (four legs, 90 deg
  apart, observe them only as ``E``; eight headings are needed for both: ``fit_legs`` says which it could).

Why the tick corrects the heading rather than the MA-INS carrying A..E as states: B..E are harmonics of the
heading; a GPS-aided filter sees them only through the slow position drift of a turn (the 0.3 deg above) and not at
all when submerged, where they matter; the gyro fit gets them to 0.02-0.05 deg before the mission. A is observable
to a filter only on straight legs with GPS, which the compass box does better as a batch fit with its own standard
error. A state would add five nearly unobservable states to a 9-state filter for the same information. So: the
curve is a calibration, applied to the AHRS sample before navigation and control, and persisted per vehicle.

Pure: arrays and dataclasses in, numbers out, no I/O, no clock (``app.nav.calibration_io`` reads and
writes the file).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

from drivers.vocab.messages import ImuSample

TERMS = ("A", "B", "C", "D", "E")
FORMAT_NAME = "hrc-auv-heading-calibration"
FORMAT_VERSION = 1
TWO_PI = 2.0 * math.pi


class HeadingCalError(ValueError):
    """Data that cannot give a calibration, or a calibration file that cannot be used (says why)."""


def basis(heading_rad: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """The curve's regressors ``[1, sin psi, cos psi, sin 2psi, cos 2psi]`` (rows per heading)."""
    p = np.atleast_1d(np.asarray(heading_rad, dtype=np.float64))
    return np.column_stack((np.ones_like(p), np.sin(p), np.cos(p), np.sin(2 * p), np.cos(2 * p)))


@dataclass(frozen=True)
class DeviationCurve:
    """``d(psi) = A + B sin psi + C cos psi + D sin 2psi + E cos 2psi`` (rad), ``psi`` the true heading.

    ``identified[i]`` says whether term ``i`` was learnt (a term not learnt is 0 with an infinite standard
    error). ``sources`` names the manoeuvre each term came from.
    """

    coeffs_rad: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    se_rad: tuple[float, float, float, float, float] = (math.inf,) * 5
    identified: tuple[bool, bool, bool, bool, bool] = (False,) * 5
    sources: tuple[str, str, str, str, str] = ("",) * 5
    residual_rms_rad: float = math.nan  # RMS of the fit's residual (after the slow terms)
    n_samples: int = 0
    source_log: str = ""
    date: str = ""
    notes: tuple[str, ...] = ()

    def deviation_rad(self, true_heading_rad: NDArray[np.float64] | float) -> NDArray[np.float64] | float:
        """The curve at a true heading."""
        d = basis(true_heading_rad) @ np.asarray(self.coeffs_rad)
        return float(d[0]) if np.ndim(true_heading_rad) == 0 else d

    def true_heading_rad(self, measured_rad: float) -> float:
        """The heading the compass read ``measured_rad`` at: solves ``psi + d(psi) = psi_m`` by Newton's
        method from ``psi_m - d(psi_m)`` (``1 + d'`` stays near 1 for a curve of degrees: two steps reach
        1e-12 rad)."""
        a, b, c, d2, e2 = self.coeffs_rad
        psi = measured_rad
        for _ in range(3):
            s, co = math.sin(psi), math.cos(psi)
            s2, c2 = 2.0 * s * co, co * co - s * s
            f = psi + a + b * s + c * co + d2 * s2 + e2 * c2 - measured_rad
            df = 1.0 + b * co - c * s + 2.0 * d2 * c2 - 2.0 * e2 * s2
            psi -= f / df
        return psi

    @property
    def any(self) -> bool:
        return any(self.identified)

    @property
    def corrects_turns(self) -> bool:
        """B..E all learnt: what is left of the compass's error no longer changes with the heading (A may be
        missing: a constant offset). The MA-INS's heading error state is sized by it (``StrategyInit``)."""
        return all(self.identified[1:])

    @property
    def rms_rad(self) -> float:
        """RMS over headings of the curve as learnt."""
        c = self.coeffs_rad
        return math.sqrt(c[0] ** 2 + 0.5 * (c[1] ** 2 + c[2] ** 2 + c[3] ** 2 + c[4] ** 2))

    def merged(self, other: DeviationCurve) -> DeviationCurve:
        """This curve with ``other``'s identified terms laid over it (a newer manoeuvre wins per term)."""
        co, se, idf, src = list(self.coeffs_rad), list(self.se_rad), list(self.identified), list(self.sources)
        for i in range(5):
            if other.identified[i]:
                co[i], se[i], idf[i], src[i] = other.coeffs_rad[i], other.se_rad[i], True, other.sources[i]
        return replace(self, coeffs_rad=tuple(co), se_rad=tuple(se), identified=tuple(idf), sources=tuple(src),
                       residual_rms_rad=other.residual_rms_rad, n_samples=other.n_samples,
                       source_log=other.source_log or self.source_log, date=other.date or self.date,
                       notes=self.notes + other.notes)

    def table_rows(self) -> list[list[str]]:
        rows = [["term", "value (deg)", "std err (deg)", "from"]]
        for i, name in enumerate(TERMS):
            if self.identified[i]:
                rows.append([name, f"{math.degrees(self.coeffs_rad[i]):+.3f}", f"{math.degrees(self.se_rad[i]):.3f}",
                             self.sources[i]])
            else:
                rows.append([name, "-", "-", "not identified"])
        return rows


def correct_imu(imu: ImuSample, curve: DeviationCurve) -> ImuSample:
    """The sample with its heading (and its quaternion, rotated about NED down) corrected by the curve."""
    psi_m = imu.heading_rad
    psi = curve.true_heading_rad(psi_m)
    dpsi = psi - psi_m
    # q' = q_z(dpsi) * q: a yaw about the navigation frame's down axis, roll and pitch kept
    ch, sh = math.cos(0.5 * dpsi), math.sin(0.5 * dpsi)
    w, x, y, z = imu.quat_wxyz
    q = (ch * w - sh * z, ch * x - sh * y, ch * y + sh * x, ch * z + sh * w)
    heading = (psi + math.pi) % TWO_PI - math.pi
    # every field by position, the two corrected in their places: dataclasses.replace costs twice this at every
    # sample (it reads the fields and passes keywords); test_heading_cal checks that every other field is kept
    return ImuSample(imu.t_s, q, imu.roll_rad, imu.pitch_rad, heading, imu.gyro_frd_radps, imu.accel_frd_mps2,
                     imu.free_accel_ned_mps2, imu.mag_frd, imu.status_word, imu.packet_counter, imu.sample_time_fine)


# --------------------------------------------------------------------------------------------------
# The turn: compass against gyro
# --------------------------------------------------------------------------------------------------


def turn_start_s(circle_start_s: float, settle_s: float, bin_s: float = 1.0) -> float:
    """Where a circle's binning begins: after the turn settles, on a whole bin of the timeline. The start time
    is taken to the hundredth of a second the log writes it with, so the replay of a run, which enters the
    circle at the logged time, bins exactly the samples the vehicle did (one sample more or less moved the
    curve by a few micro-radians and the replayed estimate by millimetres)."""
    t = round(circle_start_s, 2) + settle_s
    return math.ceil(t / bin_s - 1e-9) * bin_s


@dataclass
class TurnAccumulator:
    """Bins a stream of AHRS samples into ``bin_s`` means of (compass heading unwrapped, gyro-integrated
    heading), online and in constant memory per bin: what ``fit_turn`` needs, kept while the circle flies
    (a 30-minute circle is 1800 bins, not 180 000 samples)."""

    bin_s: float = 1.0
    t_begin_s: float = -math.inf  # samples before this are not taken
    t0_s: float = math.nan
    _last_t: float = math.nan
    _last_rate: float = math.nan
    _psi_gyro: float = 0.0
    _psi_m_unwrapped: float = math.nan
    _last_psi_m: float = math.nan
    _bin: int = -1
    _acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])  # n, sum t, sum psi_m, sum psi_g
    t_s: list[float] = field(default_factory=list)
    psi_m_rad: list[float] = field(default_factory=list)
    psi_gyro_rad: list[float] = field(default_factory=list)
    gaps: int = 0

    def add(self, imu: ImuSample) -> None:
        t = imu.t_s
        if t < self.t_begin_s:
            return
        _p, q, r = imu.gyro_frd_radps
        ph, th = imu.roll_rad, imu.pitch_rad
        # Euler heading rate from the body rates (zyx): the gyro's measure of the true turn
        rate = (q * math.sin(ph) + r * math.cos(ph)) / max(math.cos(th), 0.1)
        if math.isnan(self.t0_s):
            self.t0_s = t
            self._psi_m_unwrapped = imu.heading_rad
        else:
            dt = t - self._last_t
            if not (0.0 < dt <= 0.5):  # a gap: the integral cannot bridge it; start a new segment offset
                self.gaps += 1
                dt = 0.0
            self._psi_gyro += 0.5 * (rate + self._last_rate) * dt
            self._psi_m_unwrapped += (imu.heading_rad - self._last_psi_m + math.pi) % TWO_PI - math.pi
        self._last_t, self._last_rate, self._last_psi_m = t, rate, imu.heading_rad
        k = int((t - self.t0_s) // self.bin_s)
        if k != self._bin:
            self._flush()
            self._bin = k
        a = self._acc
        a[0] += 1.0
        a[1] += t
        a[2] += self._psi_m_unwrapped
        a[3] += self._psi_gyro

    def _flush(self) -> None:
        a = self._acc
        if a[0] > 0:
            self.t_s.append(a[1] / a[0])
            self.psi_m_rad.append(a[2] / a[0])
            self.psi_gyro_rad.append(a[3] / a[0])
        self._acc = [0.0, 0.0, 0.0, 0.0]

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(t, compass heading unwrapped, gyro heading) per bin, the open bin included."""
        t, pm, pg = list(self.t_s), list(self.psi_m_rad), list(self.psi_gyro_rad)
        a = self._acc
        if a[0] > 0:
            t.append(a[1] / a[0])
            pm.append(a[2] / a[0])
            pg.append(a[3] / a[0])
        return np.array(t), np.array(pm), np.array(pg)



def _spline_basis(t: NDArray[np.float64], knot_s: float) -> NDArray[np.float64]:
    """Cubic B-splines over ``t`` with interior knots every ``knot_s``: the slow terms' model."""
    t0, t1 = float(t[0]), float(t[-1])
    n_int = max(0, math.floor((t1 - t0) / knot_s) - 1)
    inner = np.linspace(t0, t1, n_int + 2)
    knots = np.concatenate(([t0] * 3, inner, [t1] * 3))
    return BSpline.design_matrix(np.clip(t, t0, t1), knots, 3).toarray()


def _hac_cov(X: NDArray[np.float64], e: NDArray[np.float64], lag: int,
             blocks: tuple[slice, ...] | None = None) -> NDArray[np.float64]:
    """Newey-West covariance of an OLS fit: the residual is coloured (the heading's Gauss-Markov error and
    the gyro bias, what the spline did not take; the current's wander along the legs), so the plain OLS
    standard errors would be too small. ``blocks``: rows stacked from separate series (north, east), each in
    time order, lagged within itself only."""
    XtX_inv = np.linalg.pinv(X.T @ X)
    S = np.zeros((X.shape[1], X.shape[1]))
    for block in blocks or (slice(0, len(e)),):
        Xe = X[block] * e[block, None]
        S += Xe.T @ Xe
        for j in range(1, min(lag, Xe.shape[0] - 1) + 1):
            w = 1.0 - j / (lag + 1.0)
            G = Xe[j:].T @ Xe[:-j]
            S += w * (G + G.T)
    return XtX_inv @ S @ XtX_inv


@dataclass(frozen=True)
class TurnFit:
    curve: DeviationCurve
    t_s: NDArray[np.float64]
    heading_rad: NDArray[np.float64]  # true heading estimate per bin
    residual_before_rad: NDArray[np.float64]  # compass - gyro, slow terms removed, before the curve
    residual_after_rad: NDArray[np.float64]  # after the curve
    turns: float


def fit_turn(t_s: Any, psi_m_unwrapped_rad: Any, psi_gyro_rad: Any, *, slow_knot_s: float = 120.0,
             hac_lag_bins: int = 30, min_turns: float = 1.5, source: str = "circle (gyro)") -> TurnFit:
    """B, C, D and E from a turn (or any heading history that covers the circle): regress the compass
    heading minus the gyro-integrated heading on the curve's harmonics plus a cubic spline in time (knots
    every ``slow_knot_s``: the constant A, the heading's Gauss-Markov error and the integrated gyro bias,
    which the gyro cannot tell apart from A). Standard errors by Newey-West over ``hac_lag_bins`` bins.

    The harmonics must be faster than the spline: a turn of 95 s against knots every 120 s. A heading
    history that turns too slowly (or too little: ``min_turns``) is refused, saying so."""
    t = np.asarray(t_s, dtype=np.float64)
    pm = np.asarray(psi_m_unwrapped_rad, dtype=np.float64)
    pg = np.asarray(psi_gyro_rad, dtype=np.float64)
    if not (t.shape == pm.shape == pg.shape and t.ndim == 1):
        raise HeadingCalError("t_s, psi_m and psi_gyro must be 1-D arrays of one length")
    ok = np.isfinite(t) & np.isfinite(pm) & np.isfinite(pg)
    t, pm, pg = t[ok], pm[ok], pg[ok]
    turns = float(abs(pg[-1] - pg[0]) / TWO_PI) if t.size else 0.0
    if t.size < 60 or turns < min_turns:
        raise HeadingCalError(f"the turn covers {turns:.2f} turns in {t.size} bins: at least {min_turns:g} turns "
                              "are needed to separate the deviation's harmonics from the compass's slow errors")
    y = pm - pg
    S = _spline_basis(t, slow_knot_s)
    psi = pm.copy()
    for _ in range(2):  # the curve is a function of the true heading: refine psi = psi_m - d(psi)
        H = basis(psi)[:, 1:]
        beta, *_ = np.linalg.lstsq(np.hstack((H, S)), y, rcond=None)
        psi = pm - H @ beta[:4]  # A (inside the spline, with the slow terms) shifts the phase by < 1 deg
    H = basis(psi)[:, 1:]
    X = np.hstack((H, S))
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    coef = beta[:4]
    e = y - X @ beta
    cov = _hac_cov(X, e, hac_lag_bins)
    se = np.sqrt(np.clip(np.diag(cov)[:4], 0.0, None))
    # the slow-only fit's residual: what the compass error looks like before the curve is removed
    bs, *_ = np.linalg.lstsq(S, y, rcond=None)
    before = y - S @ bs
    curve = DeviationCurve(coeffs_rad=(0.0, *map(float, coef)), se_rad=(math.inf, *map(float, se)),
                           identified=(False, True, True, True, True), sources=("", source, source, source, source),
                           residual_rms_rad=float(np.sqrt(np.mean(e ** 2))), n_samples=int(t.size))
    return TurnFit(curve=curve, t_s=t, heading_rad=psi, residual_before_rad=before, residual_after_rad=e, turns=turns)


# --------------------------------------------------------------------------------------------------
# The file (text in, text out: ``app.nav.calibration_io`` does the reading and writing)
# --------------------------------------------------------------------------------------------------


def format_heading_cal(curve: DeviationCurve) -> str:
    """The TOML text of a deviation curve: per term the value and standard error in degrees (what a crew
    reads and compares between swings), whether identified, and from which manoeuvre."""

    def q(v: str) -> str:
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["# HRC-AUV AHRS heading deviation curve: d(psi) = A + B sin psi + C cos psi + D sin 2psi "
             "+ E cos 2psi,", "# psi the true heading; the vehicle tick corrects the AHRS heading by it",
             f"format = {q(FORMAT_NAME)}", f"version = {FORMAT_VERSION}", "", "[meta]",
             f"source_log = {q(curve.source_log)}", f"date = {q(curve.date)}",
             f"residual_rms_deg = {math.degrees(curve.residual_rms_rad)!r}" if math.isfinite(curve.residual_rms_rad)
             else "residual_rms_deg = nan", f"n_samples = {int(curve.n_samples)}",
             "notes = [" + ", ".join(q(n) for n in curve.notes) + "]"]
    for i, name in enumerate(TERMS):
        lines += ["", f"[terms.{name}]", f"identified = {'true' if curve.identified[i] else 'false'}"]
        if curve.identified[i]:
            lines += [f"value_deg = {math.degrees(curve.coeffs_rad[i])!r}",
                      f"std_err_deg = {math.degrees(curve.se_rad[i])!r}", f"source = {q(curve.sources[i])}"]
    return "\n".join(lines) + "\n"


def parse_heading_cal(text: str, source: str = "<heading calibration>") -> DeviationCurve:
    """Parse and check a deviation curve's TOML (errors name ``source`` and the key)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise HeadingCalError(f"{source}: not valid TOML ({e})") from None
    if doc.get("format") != FORMAT_NAME:
        raise HeadingCalError(f"{source}: format = {doc.get('format')!r}, expected {FORMAT_NAME!r}")
    if doc.get("version") != FORMAT_VERSION:
        raise HeadingCalError(f"{source}: version = {doc.get('version')!r}, this software reads {FORMAT_VERSION}")
    meta = doc.get("meta", {})
    terms = doc.get("terms")
    if not isinstance(terms, dict):
        raise HeadingCalError(f"{source}: missing table [terms]")
    co, se, idf, src = [0.0] * 5, [math.inf] * 5, [False] * 5, [""] * 5
    limit_deg = 20.0  # sensors.ahrs.heading_deviation_rms_deg's bound: a larger term is a broken file
    for i, name in enumerate(TERMS):
        t = terms.get(name, {"identified": False})
        if not isinstance(t, dict) or not isinstance(t.get("identified"), bool):
            raise HeadingCalError(f"{source}: [terms.{name}] needs identified = true or false")
        if not t["identified"]:
            continue
        for key in ("value_deg", "std_err_deg"):
            v = t.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise HeadingCalError(f"{source}: terms.{name}.{key} = {v!r}, expected a finite number")
        if not abs(t["value_deg"]) <= limit_deg:
            raise HeadingCalError(f"{source}: terms.{name}.value_deg = {t['value_deg']!r}, allowed "
                                  f"[-{limit_deg:g}, {limit_deg:g}] deg")
        if not t["std_err_deg"] >= 0.0:
            raise HeadingCalError(f"{source}: terms.{name}.std_err_deg = {t['std_err_deg']!r}, must be >= 0")
        co[i], se[i], idf[i] = math.radians(t["value_deg"]), math.radians(t["std_err_deg"]), True
        src[i] = str(t.get("source", ""))
    rr = meta.get("residual_rms_deg", math.nan)
    return DeviationCurve(coeffs_rad=tuple(co), se_rad=tuple(se), identified=tuple(idf), sources=tuple(src),
                          residual_rms_rad=math.radians(rr) if isinstance(rr, int | float) else math.nan,
                          n_samples=int(meta.get("n_samples", 0)) if isinstance(meta.get("n_samples", 0), int) else 0,
                          source_log=str(meta.get("source_log", "")), date=str(meta.get("date", "")),
                          notes=tuple(str(n) for n in meta.get("notes", []) if isinstance(n, str)))


# --------------------------------------------------------------------------------------------------
# Straight legs: the GPS velocity against the heading (A)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LegFit:
    curve: DeviationCurve  # A alone identified
    current_north_mps: float
    current_east_mps: float
    speed_scale: float  # the water speed the model gave, times (1 + this), is what the GPS saw
    headings_deg: tuple[float, ...]  # the legs' mean headings
    residual_rms_mps: float
    n_fixes: int


def straight_legs(t_s: NDArray[np.float64], rate_radps: NDArray[np.float64], *,
                  max_rate_radps: float, min_leg_s: float, smooth_s: float = 10.0) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of the runs where the turn rate, averaged over ``smooth_s`` (the heading hold
    wanders with the waves), stays below ``max_rate_radps`` for at least ``min_leg_s`` (the first
    ``min_leg_s / 3`` of each dropped: the heading settling after the turn)."""
    r = np.asarray(rate_radps, dtype=np.float64)
    if smooth_s > 0.0 and r.size > 1:
        dt = float(np.median(np.diff(t_s))) if r.size > 1 else 1.0
        k = max(1, round(smooth_s / dt)) if dt > 0 else 1
        r = np.convolve(np.nan_to_num(r, nan=np.inf), np.ones(k) / k, mode="same")
    ok = np.abs(r) <= max_rate_radps
    legs: list[tuple[int, int]] = []
    i, n = 0, len(t_s)
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and ok[j + 1] and t_s[j + 1] - t_s[j] < 5.0:
            j += 1
        if t_s[j] - t_s[i] >= min_leg_s:
            start = int(np.searchsorted(t_s, t_s[i] + min_leg_s / 3.0))
            legs.append((start, j + 1))
        i = j + 1
    return legs


def fit_legs(t_s: Any, heading_rad: Any, u_mps: Any, v_mps: Any, gps_vn_mps: Any, gps_ve_mps: Any,
             legs: list[tuple[int, int]], *, hac_lag: int = 300, min_heading_spread_deg: float = 60.0,
             source: str = "straight legs (GPS velocity)", current_ne_mps: tuple[float, float] | None = None,
             current_cov_m2ps2: Any = None) -> LegFit:
    """A from straight legs: per GPS fix, ``v_gps = R(psi - A) [u, v] + v_c + s R(psi) [u, v]`` linearised in
    A, with ``psi`` the heading corrected for B..E, ``[u, v]`` the estimator's speed through the water, the
    current ``v_c`` (constant over the legs) and a speed scale ``s`` fitted alongside. Legs on headings less
    than ``min_heading_spread_deg`` apart cannot tell A from the current across them: refused, saying so.
    Standard error by Newey-West over ``hac_lag`` fixes: the current wanders (Gauss-Markov, 600 s) and
    along one leg its change across the track reads as A; over two S2 runs A came out 0.13 and 0.19 deg
    from the truth, about twice a 60-fix lag's standard error, so the lag is half the current's time.

    ``current_ne_mps``: the current known from elsewhere (the circle manoeuvre's identification, north and east),
    so one heading is enough (a transit leg before a dive): only A and the speed scale are fitted, against the
    GPS velocity less that current. The current's error across the legs then reads as A, ``dA = dc_across / u``
    (at 1.9 m/s, 0.30 deg per 0.01 m/s); along them it goes into the speed scale. ``current_cov_m2ps2`` (2 x 2,
    north-east) is that error's covariance, carried into A's standard error through the fit's sensitivity to the
    current (``dbeta/dc = -(X'X)^-1 X' J``)."""
    arrays = [np.asarray(a, dtype=np.float64) for a in (t_s, heading_rad, u_mps, v_mps, gps_vn_mps, gps_ve_mps)]
    idx = np.concatenate([np.arange(a, b) for a, b in legs]) if legs else np.zeros(0, dtype=np.int64)
    t, psi, u, v, vn, ve = (a[idx] for a in arrays)
    ok = np.isfinite(t) & np.isfinite(psi) & np.isfinite(u) & np.isfinite(v) & np.isfinite(vn) & np.isfinite(ve)
    t, psi, u, v, vn, ve = (a[ok] for a in (t, psi, u, v, vn, ve))
    if t.size < 30:
        raise HeadingCalError(f"{t.size} GPS fixes on straight legs: at least 30 are needed")
    leg_headings = []
    for a, b in legs:
        p = arrays[1][a:b]
        p = p[np.isfinite(p)]
        if p.size:
            leg_headings.append(math.degrees(math.atan2(float(np.mean(np.sin(p))), float(np.mean(np.cos(p))))))
    spread = 0.0
    for i, a in enumerate(leg_headings):
        for b in leg_headings[i + 1:]:
            d = abs((a - b + 180.0) % 360.0 - 180.0)
            spread = max(spread, min(d, 180.0 - d) if d > 90.0 else d)
    if current_ne_mps is None and spread < min_heading_spread_deg:
        raise HeadingCalError(f"the straight legs' headings ({', '.join(f'{h:.0f}' for h in leg_headings)} deg) "
                              f"are within {spread:.0f} deg of parallel: legs at least {min_heading_spread_deg:g} "
                              "deg apart are needed to tell A from the current")
    c, s_ = np.cos(psi), np.sin(psi)
    wn, we = c * u - s_ * v, s_ * u + c * v  # R(psi) [u, v]
    # -A J R(psi)[u, v] = -A [-we, wn] = A [we, -wn]
    n = t.size
    y = np.concatenate((vn - wn, ve - we))
    if current_ne_mps is None:
        X = np.zeros((2 * n, 4))
        X[:n, 0], X[n:, 0] = we, -wn  # A
        X[:n, 1] = 1.0  # current north
        X[n:, 2] = 1.0  # current east
        X[:n, 3], X[n:, 3] = wn, we  # speed scale
    else:  # the current given: A and the speed scale alone
        y[:n] -= current_ne_mps[0]
        y[n:] -= current_ne_mps[1]
        X = np.zeros((2 * n, 2))
        X[:n, 0], X[n:, 0] = we, -wn  # A
        X[:n, 1], X[n:, 1] = wn, we  # speed scale
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ beta
    cov = _hac_cov(X, e, hac_lag, blocks=(slice(0, n), slice(n, 2 * n)))
    if current_ne_mps is not None and current_cov_m2ps2 is not None:
        # y = y0 - J c with J the current's columns: beta moves by -(X'X)^-1 X' J per unit of current error
        J = np.zeros((2 * n, 2))
        J[:n, 0], J[n:, 1] = 1.0, 1.0
        G = -np.linalg.solve(X.T @ X, X.T @ J)
        cov = cov + G @ np.asarray(current_cov_m2ps2, dtype=np.float64) @ G.T
    se_a = float(math.sqrt(max(cov[0, 0], 0.0)))
    if current_ne_mps is None:
        cn, ce, scale = float(beta[1]), float(beta[2]), float(beta[3])
    else:
        cn, ce, scale = float(current_ne_mps[0]), float(current_ne_mps[1]), float(beta[1])
    curve = DeviationCurve(coeffs_rad=(float(beta[0]), 0.0, 0.0, 0.0, 0.0), se_rad=(se_a,) + (math.inf,) * 4,
                           identified=(True, False, False, False, False), sources=(source, "", "", "", ""),
                           residual_rms_rad=math.nan, n_samples=int(n))
    return LegFit(curve=curve, current_north_mps=cn, current_east_mps=ce,
                  speed_scale=scale, headings_deg=tuple(leg_headings),
                  residual_rms_mps=float(np.sqrt(np.mean(e ** 2))), n_fixes=int(n))


def fit_leg_rows(rows: Any, columns: int, *, max_rate_radps: float, min_leg_s: float,
                 current_ne_mps: tuple[float, float] | None = None,
                 current_cov_m2ps2: Any = None) -> tuple[LegFit, int]:
    """``fit_legs`` on the rows the vehicle kept per fix while the mission ran (flat, ``columns`` a row: t,
    heading, u, v, GPS vN, vE, the filtered turn rate), its straight legs found first; the fit and the number of
    legs. One call, so the vehicle can hand it to a worker and keep its sample path short. ``current_ne_mps``,
    ``current_cov_m2ps2``: a known current (``fit_legs``; one heading is then enough)."""
    t, psi, u, v, vn, ve, r = np.asarray(rows, dtype=np.float64).reshape(-1, columns).T
    legs = straight_legs(t, r, max_rate_radps=max_rate_radps, min_leg_s=min_leg_s)
    return fit_legs(t, psi, u, v, vn, ve, legs, current_ne_mps=current_ne_mps,
                    current_cov_m2ps2=current_cov_m2ps2), len(legs)

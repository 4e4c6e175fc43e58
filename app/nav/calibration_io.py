"""The noise calibration file (``calibration.toml``): Q and R from EM, with where and how they were found.

This module is the one place in ``app/nav`` allowed to touch files: ``write_calibration`` and
``read_calibration`` are thin wrappers around the pure ``format_calibration`` and
``parse_calibration`` (text in, text out), so the EM core stays free of I/O and the filter can load a
calibration from any source. Nothing here reads the clock: the date is the caller's. EM's result
becomes a ``Calibration`` offline (``app.nav.offline.em_problem.calibration_from_result``).

Layout (a diagonal is written as ``diagonal``, a full matrix as ``matrix``; a reader accepts either)::

    format = "hrc-auv-noise-calibration"
    version = 2                            # 1: no [error_states] (still read)
    [meta]
    source_log = "runs/s2_seed3.tlog"
    date = "2025-06-01T12:00:00Z"
    iterations = 20
    converged = false
    final_loglik = 123456.789
    mode = "staged"
    state_names = ["u", "v", ...]          # optional; the filter checks them against its state order
    measurement_names = ["u_ins", ...]    # optional
    [Q]
    diagonal = [1e-4, ...]
    [R]
    matrix = [[...], ...]
    [error_states]                        # optional (version 2): EM's Gauss-Markov parameters of the filter's
    heading_curve = false                 # error states; heading_curve: the log's AHRS was corrected by a learnt
    heading_bias_std_deg = 1.1            # curve, so the std is nav.heading_bias_std_deg's (else
    heading_bias_time_s = 300.0           # nav.heading_bias_uncalibrated_std_deg's)
    gps_correlated_fraction = 0.8
    gps_correlation_time_s = 60.0
    gps_variance_m2 = 5.26
    bounds = ["heading: time at its upper bound 1e+06 s"]   # the declared bounds that bind, if any

The names in ``[error_states]`` are the ``nav`` parameters they replace (``app/config.py``); a reader checks them
against those parameters' bounds when the filter is configured with them.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.nav.heading_cal import DeviationCurve, HeadingCalError, format_heading_cal, parse_heading_cal

FORMAT_NAME = "hrc-auv-noise-calibration"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)  # version 1 files (Q and R only) load as before
ERROR_STATE_KEYS: tuple[str, ...] = ("heading_bias_std_deg", "heading_bias_time_s", "gps_correlated_fraction",
                                     "gps_correlation_time_s", "gps_variance_m2")


class CalibrationError(ValueError):
    """A calibration file that cannot be used: names the file, the key and what is wrong."""


@dataclass(frozen=True)
class ErrorStates:
    """EM's parameters of the filter's error states (``nav.bias_states``), named as the nav parameters they set.

    ``heading_curve``: the log's AHRS heading was corrected by a learnt curve; ``heading_bias_std_deg`` is then the
    std of ``nav.heading_bias_std_deg``, else of ``nav.heading_bias_uncalibrated_std_deg`` (the filter sizes
    ``b_psi`` by whichever case it flies). ``gps_variance_m2`` is the fix's whole variance (white part plus the
    error state's), as ``nav.gps_variance_m2``."""

    heading_curve: bool
    heading_bias_std_deg: float
    heading_bias_time_s: float
    gps_correlated_fraction: float
    gps_correlation_time_s: float
    gps_variance_m2: float
    bounds: tuple[str, ...] = ()  # the declared bounds EM's result was clamped to


@dataclass(frozen=True)
class Calibration:
    """Process and measurement noise covariances with their provenance."""

    Q: NDArray[np.float64]  # (n, n), always a full matrix here (a diagonal file is expanded)
    R: NDArray[np.float64]  # (m, m)
    q_diagonal: bool  # written (and read) as a diagonal
    r_diagonal: bool
    source_log: str
    date: str  # ISO 8601, given by the caller
    iterations: int
    converged: bool
    final_loglik: float
    mode: str = ""
    state_names: tuple[str, ...] | None = None
    measurement_names: tuple[str, ...] | None = None
    error_states: ErrorStates | None = None  # version 2: the error states' Gauss-Markov parameters


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_float(x: float) -> str:
    if not math.isfinite(x):
        raise CalibrationError(f"cannot write a non-finite number ({x})")
    return repr(float(x))  # shortest repr round-trips exactly and is valid TOML


def _check_matrix(name: str, a: np.ndarray, source: str) -> None:
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise CalibrationError(f"{source}: [{name}] has shape {a.shape}, expected a square matrix")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{source}: [{name}] contains non-finite values")
    if not np.allclose(a, a.T, rtol=1e-12, atol=0.0):
        raise CalibrationError(f"{source}: [{name}] is not symmetric")
    w = np.linalg.eigvalsh(a)
    if w[0] < -1e-12 * max(float(np.max(np.abs(w))), 1e-300):
        raise CalibrationError(f"{source}: [{name}] is not positive semi-definite (eigenvalue {w[0]:.3g})")


def format_calibration(cal: Calibration) -> str:
    """The TOML text of a calibration (pure)."""
    _check_matrix("Q", cal.Q, "calibration")
    _check_matrix("R", cal.R, "calibration")
    lines = [
        "# HRC-AUV noise calibration (EM): loaded by the MA-INS filter",
        f"format = {_toml_str(FORMAT_NAME)}",
        f"version = {FORMAT_VERSION}",
        "",
        "[meta]",
        f"source_log = {_toml_str(cal.source_log)}",
        f"date = {_toml_str(cal.date)}",
        f"iterations = {int(cal.iterations)}",
        f"converged = {'true' if cal.converged else 'false'}",
        f"final_loglik = {_toml_float(cal.final_loglik)}",
        f"mode = {_toml_str(cal.mode)}",
    ]
    if cal.state_names is not None:
        if len(cal.state_names) != cal.Q.shape[0]:
            raise CalibrationError(f"state_names: {len(cal.state_names)} names for a {cal.Q.shape[0]}-state Q")
        lines.append("state_names = [" + ", ".join(_toml_str(s) for s in cal.state_names) + "]")
    if cal.measurement_names is not None:
        if len(cal.measurement_names) != cal.R.shape[0]:
            raise CalibrationError(
                f"measurement_names: {len(cal.measurement_names)} names for a {cal.R.shape[0]}-row R")
        lines.append("measurement_names = [" + ", ".join(_toml_str(s) for s in cal.measurement_names) + "]")
    for name, mat, diag in (("Q", cal.Q, cal.q_diagonal), ("R", cal.R, cal.r_diagonal)):
        lines += ["", f"[{name}]"]
        if diag:
            if np.any(mat != np.diag(np.diag(mat))):
                raise CalibrationError(f"[{name}] is flagged diagonal but has off-diagonal entries")
            lines.append("diagonal = [" + ", ".join(_toml_float(v) for v in np.diag(mat)) + "]")
        else:
            lines.append("matrix = [")
            for row in mat:
                lines.append("  [" + ", ".join(_toml_float(v) for v in row) + "],")
            lines.append("]")
    es = cal.error_states
    if es is not None:
        lines += ["", "[error_states]", f"heading_curve = {'true' if es.heading_curve else 'false'}"]
        lines += [f"{k} = {_toml_float(getattr(es, k))}" for k in ERROR_STATE_KEYS]
        lines.append("bounds = [" + ", ".join(_toml_str(b) for b in es.bounds) + "]")
    return "\n".join(lines) + "\n"


def _read_error_states(doc: dict[str, Any], source: str) -> ErrorStates | None:
    tbl = doc.get("error_states")
    if tbl is None:
        return None
    if not isinstance(tbl, dict):
        raise CalibrationError(f"{source}: [error_states] must be a table")
    vals = {}
    for k in ERROR_STATE_KEYS:
        v = float(_get(tbl, k, (float, int), source, "error_states."))
        if not (math.isfinite(v) and v >= 0.0):
            raise CalibrationError(f"{source}: error_states.{k} = {v!r}, expected a finite value >= 0")
        vals[k] = v
    bounds = tbl.get("bounds", [])
    if not (isinstance(bounds, list) and all(isinstance(b, str) for b in bounds)):
        raise CalibrationError(f"{source}: error_states.bounds must be a list of strings")
    return ErrorStates(heading_curve=_get(tbl, "heading_curve", bool, source, "error_states."), bounds=tuple(bounds),
                       **vals)


def _get(table: dict[str, Any], key: str, kind: type | tuple[type, ...], source: str, where: str) -> Any:
    if key not in table:
        raise CalibrationError(f"{source}: missing key {where}{key}")
    v = table[key]
    # bool is an int subclass: keep them apart
    if isinstance(v, bool) and kind is not bool:
        raise CalibrationError(f"{source}: {where}{key} = {v!r}, expected {kind}")
    if not isinstance(v, kind):
        raise CalibrationError(f"{source}: {where}{key} = {v!r}, expected {kind}")
    return v


def _read_matrix(doc: dict[str, Any], name: str, source: str) -> tuple[np.ndarray, bool]:
    tbl = doc.get(name)
    if not isinstance(tbl, dict):
        raise CalibrationError(f"{source}: missing table [{name}]")
    has_d, has_m = "diagonal" in tbl, "matrix" in tbl
    if has_d == has_m:
        raise CalibrationError(f"{source}: [{name}] needs exactly one of 'diagonal' or 'matrix'")
    try:
        if has_d:
            d = np.array(tbl["diagonal"], dtype=np.float64)
            if d.ndim != 1 or d.size == 0:
                raise CalibrationError(f"{source}: [{name}] diagonal must be a non-empty list of numbers")
            a, diag = np.diag(d), True
        else:
            a, diag = np.array(tbl["matrix"], dtype=np.float64), False
    except (TypeError, ValueError) as e:
        if isinstance(e, CalibrationError):
            raise
        raise CalibrationError(f"{source}: [{name}] is not a list of numbers ({e})") from None
    _check_matrix(name, a, source)
    return a, diag


def parse_calibration(text: str, source: str = "<calibration>") -> Calibration:
    """Parse and validate calibration TOML text (pure); errors name ``source`` and the key."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{source}: not valid TOML ({e})") from None
    fmt = doc.get("format")
    if fmt != FORMAT_NAME:
        raise CalibrationError(f"{source}: format = {fmt!r}, expected {FORMAT_NAME!r}")
    ver = doc.get("version")
    if isinstance(ver, bool) or ver not in READ_VERSIONS:
        raise CalibrationError(f"{source}: version = {ver!r}, this reader knows versions "
                               f"{', '.join(map(str, READ_VERSIONS))}")
    meta = doc.get("meta")
    if not isinstance(meta, dict):
        raise CalibrationError(f"{source}: missing table [meta]")
    Q, qd = _read_matrix(doc, "Q", source)
    R, rd = _read_matrix(doc, "R", source)

    def names(key: str, size: int) -> tuple[str, ...] | None:
        if key not in meta:
            return None
        v = meta[key]
        if not (isinstance(v, list) and all(isinstance(s, str) for s in v)):
            raise CalibrationError(f"{source}: meta.{key} must be a list of strings")
        if len(v) != size:
            raise CalibrationError(f"{source}: meta.{key} has {len(v)} names, the matrix has {size} rows")
        return tuple(v)

    final_ll = _get(meta, "final_loglik", (float, int), source, "meta.")
    return Calibration(Q=Q, R=R, q_diagonal=qd, r_diagonal=rd,
                       source_log=_get(meta, "source_log", str, source, "meta."),
                       date=_get(meta, "date", str, source, "meta."),
                       iterations=_get(meta, "iterations", int, source, "meta."),
                       converged=_get(meta, "converged", bool, source, "meta."),
                       final_loglik=float(final_ll), mode=str(meta.get("mode", "")),
                       state_names=names("state_names", Q.shape[0]),
                       measurement_names=names("measurement_names", R.shape[0]),
                       error_states=_read_error_states(doc, source) if ver >= 2 else None)


def _write_whole(path: str | Path, text: str) -> None:
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)  # never leave a half-written calibration behind


def _read(path: str | Path, error: type[ValueError], what: str) -> tuple[str, str]:
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8"), str(p)
    except OSError as e:
        raise error(f"{p}: cannot read {what} ({e.strerror or e})") from None


def write_calibration(path: str | Path, cal: Calibration) -> None:
    """Write ``cal`` to ``path`` (file I/O: the thin wrapper of ``format_calibration``)."""
    _write_whole(path, format_calibration(cal))


def read_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file; a missing or bad file raises ``CalibrationError``."""
    text, source = _read(path, CalibrationError, "calibration")
    return parse_calibration(text, source=source)


# --------------------------------------------------------------------------------------------------
# The AHRS heading deviation curve (``app.nav.heading_cal``): its own file, one per vehicle
# --------------------------------------------------------------------------------------------------


def write_heading_calibration(path: str | Path, curve: DeviationCurve) -> None:
    """Write ``curve`` to ``path``, whole and renamed into place (a vehicle's calibration outlives runs)."""
    _write_whole(path, format_heading_cal(curve))


def read_heading_calibration(path: str | Path) -> DeviationCurve:
    """Read and check a heading calibration; a missing or bad file raises ``HeadingCalError``."""
    text, source = _read(path, HeadingCalError, "the heading calibration")
    return parse_heading_cal(text, source=source)

"""NMEA decoding throughput (sentences/s) of drivers.nmea, against pynmeagps parsing the same bytes.

The input is the eight real gpsd captures of ``tests/data/nmea`` concatenated (1 973 sentences of 29
kinds from eight receivers, one of them cut), repeated ``--copies`` times. Both decoders get the same
bytes in the same run, timed best-of ``--repeat`` alternately, so the ratio holds on a shared machine
even when the absolute rates do not. Ours: ``NmeaStreamDecoder.feed`` (framing, checksum, GGA/RMC/VTG
fields, the rest kept as raw fields) and, separately, the full path to ``GpsFix`` with the epoch
combiner. pynmeagps: ``NMEAReader`` over a BytesIO with checksum validation, which parses every
sentence type it knows into fields (and skips two Garmin proprietary sentences we keep as raw
fields); so the ratio is also given on the GGA, RMC and VTG lines alone, which both decode in full.
The driver's CPU share at 1 Hz follows from the per-epoch time.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pynmeagps import ERR_IGNORE, NMEAReader

from drivers.nmea import GpsFixCombiner, NmeaStreamDecoder
from tools.bench import BenchError, Say, option

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "nmea"


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench nmea``'s options, by the same names)."""

    copies: int = option(20, 'times the captures are repeated (default: 20)')
    repeat: int = option(5, 'timed runs of each decoder, best kept (default: 5)')


def _ours(data: bytes) -> int:
    return len(NmeaStreamDecoder().feed(data))


def _ours_fixes(data: bytes) -> int:
    dec = NmeaStreamDecoder()
    comb = GpsFixCombiner()
    n = 0
    for s in dec.feed(data):
        n += len(comb.push(s, 0.0))
    return n + len(comb.flush())


def _theirs(data: bytes) -> int:
    return sum(1 for _ in NMEAReader(io.BytesIO(data), quitonerror=ERR_IGNORE))


def _timed(fn: Callable[[bytes], int], data: bytes) -> tuple[float, int]:
    t0 = time.perf_counter()
    n = fn(data)
    return time.perf_counter() - t0, n


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.copies < 1 or opts.repeat < 1:
        raise BenchError(f"copies {opts.copies}, repeat {opts.repeat}: each must be at least 1")
    logs = sorted(DATA.glob("*.log"))
    if not logs:
        raise BenchError(f"no captures in {DATA}")
    one = b"".join(p.read_bytes() for p in logs)
    data = one * opts.copies
    best = {"ours": float("inf"), "fixes": float("inf"), "pynmeagps": float("inf")}
    counts: dict[str, int] = {}
    fns = {"ours": _ours, "fixes": _ours_fixes, "pynmeagps": _theirs}
    for _ in range(opts.repeat):
        for name, fn in fns.items():
            dt, n = _timed(fn, data)
            best[name] = min(best[name], dt)
            counts[name] = n
    # equal work: only the three sentences both decode fully
    subset = b"".join(ln for ln in one.splitlines(keepends=True) if ln[3:6] in (b"GGA", b"RMC", b"VTG"))
    subset *= opts.copies
    best_sub = {"ours": float("inf"), "pynmeagps": float("inf")}
    for _ in range(opts.repeat):
        for name in best_sub:
            dt, n = _timed(fns[name], subset)
            best_sub[name] = min(best_sub[name], dt)
            counts["sub_" + name] = n
    n_ours, n_theirs = counts["ours"], counts["pynmeagps"]
    rate_ours = n_ours / best["ours"]
    rate_fix = n_ours / best["fixes"]
    rate_theirs = n_theirs / best["pynmeagps"]
    # one 1 Hz epoch of the emulator / a u-blox: GGA + RMC + VTG
    epoch_us = 3.0 / rate_fix * 1e6
    say(f"input: {len(logs)} captures x {opts.copies} = {len(data)} bytes; best of {opts.repeat}")
    say(f"drivers.nmea NmeaStreamDecoder : {n_ours:8d} sentences  {rate_ours:10.0f} sentences/s")
    say(f"drivers.nmea decode + GpsFix   : {counts['fixes']:8d} fixes      {rate_fix:10.0f} sentences/s")
    say(f"pynmeagps NMEAReader           : {n_theirs:8d} sentences  {rate_theirs:10.0f} sentences/s")
    say(f"ratio ours / pynmeagps         : {rate_ours / rate_theirs:.2f}x (with the combiner "
          f"{rate_fix / rate_theirs:.2f}x)")
    sub_ours = counts["sub_ours"] / best_sub["ours"]
    sub_theirs = counts["sub_pynmeagps"] / best_sub["pynmeagps"]
    say(f"GGA/RMC/VTG only ({counts['sub_ours']} sentences): ours {sub_ours:.0f}/s, pynmeagps "
          f"{sub_theirs:.0f}/s, ratio {sub_ours / sub_theirs:.2f}x")
    say(f"GPS driver at 1 Hz (3 sentences/epoch): {epoch_us:.0f} us of decoding per epoch = "
          f"{epoch_us / 1e6 * 100:.4f} % of one core")
    return 0

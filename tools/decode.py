"""``hrc-auv decode xbus|nmea FILE [--json]``: decode a raw capture from a misbehaving cable into samples
and say what was wrong with the rest.

Input formats, detected from the content:

- **hex dump**: every line that is not blank or a ``#`` comment is hex bytes (spaces optional), one
  frame or sentence per line, e.g. ``FA FF 30 00 D1``. Each line is judged on its own: a line holding
  a cut frame counts as truncated, never merged with the next line;
- **NMEA text** (``nmea`` only): sentences as a receiver sends them; ``#`` comment lines (as in gpsd's
  captures) are skipped and counted;
- **binary**: the raw byte stream, as ``cat /dev/ttyUSB0 > capture.bin`` records it.

Output with ``--json``: one JSON object per line, in stream order: the decoded samples (``fix`` for
NMEA, built from each epoch's GGA/RMC/VTG; ``frame`` for Xbus, MTData2 decoded to MT Manager's names,
with ``--ned`` also the ``ImuSample`` the driver would make), each rejected sentence or frame
(``reject``: reason and raw bytes), and last ``counts``: frames, good, bad checksums, truncated,
(NMEA: malformed), garbage bytes. NaN values are written as ``null``. Without ``--json``: the same as a
table.

Exit status: 0 when at least one frame or sentence decoded; 1 when none did (the counts are still
written: the capture was read, and what it holds is the finding); 2 for a missing, unreadable or empty
file.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from drivers.nmea import (
    GgaSentence,
    GpsFixCombiner,
    NmeaCounters,
    NmeaStreamDecoder,
    RmcSentence,
    Sentence,
    VtgSentence,
)
from drivers.vocab.messages import GpsFix
from drivers.xbus import (
    MID,
    SampleTimeUnwrapper,
    XbusCounters,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_error,
    decode_mtdata2,
    imu_sample_from_mtdata2,
    mtdata2_as_dict,
)
from tools.cli import EXIT_FINDING, EXIT_OK, ToolError

_HEX_LINE = re.compile(rb"^\s*(?:[0-9A-Fa-f]{2}\s*)+$")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("decode", help="decode a raw Xbus or NMEA capture (binary, text or hex dump)",
                       description=__doc__.splitlines()[0])
    dsub = p.add_subparsers(dest="protocol", required=True, metavar="PROTOCOL")
    for proto, helptext in (("xbus", "Xsens MTi Xbus frames"), ("nmea", "NMEA 0183 GPS sentences")):
        dp = dsub.add_parser(proto, help=helptext)
        dp.add_argument("file", type=Path, help="capture: binary, text, or a hex dump with one frame per line")
        dp.add_argument("--json", action="store_true", help="JSON lines instead of a table")
        if proto == "xbus":
            dp.add_argument("--ned", action="store_true",
                            help="also give each MTData2 as the NED/FRD ImuSample the driver makes")
        else:
            dp.add_argument("--sentences", action="store_true", help="also list every decoded sentence")
        dp.set_defaults(func=run)


# --------------------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------------------


def read_capture(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ToolError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ToolError(f"{path}: is a directory, not a capture file") from None
    except OSError as e:
        raise ToolError(f"{path}: cannot read ({e.strerror or e})") from None
    if not data:
        raise ToolError(f"{path}: empty file, nothing to decode")
    return data


def _content_lines(data: bytes) -> list[tuple[int, bytes]]:
    """(1-based line number, line) of the lines that are neither blank nor ``#`` comments."""
    return [(i, ln) for i, ln in enumerate(data.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith(b"#")]


def detect_format(data: bytes, protocol: str) -> str:
    """``hex``, ``text`` (NMEA only) or ``binary``."""
    lines = _content_lines(data)
    if lines and all(_HEX_LINE.match(ln) for _, ln in lines):
        return "hex"
    if protocol == "nmea" and b"$" in data:
        return "text"
    return "binary"


def _chunks(data: bytes, fmt: str) -> Iterator[tuple[int, bytes]]:
    """(line number or 0, bytes) in stream order. Text and binary go through line by line (so rejects
    and samples come out interleaved in stream order); a hex dump, one decoded line at a time."""
    if fmt == "hex":
        for n, ln in _content_lines(data):
            yield n, bytes.fromhex(ln.decode("ascii"))
    else:
        for n, ln in enumerate(data.splitlines(keepends=True), 1):
            yield n, ln


def _clean(v: Any) -> Any:
    """JSON-safe: NaN and inf to null, tuples to lists, bytes to hex, dates to ISO."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (bytes, bytearray)):
        return v.hex()
    if hasattr(v, "isoformat"):
        return v.isoformat()
    return v


def _emit(out: TextIO, obj: dict[str, Any]) -> None:
    out.write(json.dumps(_clean(obj), allow_nan=False) + "\n")


# --------------------------------------------------------------------------------------------------
# NMEA
# --------------------------------------------------------------------------------------------------


def _raw_text(raw: bytes) -> str:
    return raw.decode("ascii", errors="backslashreplace")


def _fmt(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else "-"


def _utc_text(utc_s: float) -> str:
    if not math.isfinite(utc_s):
        return "--:--:--"
    h, rem = divmod(utc_s, 3600.0)
    m, s = divmod(rem, 60.0)
    return f"{int(h):02d}:{int(m):02d}:{s:05.2f}"


def _sentence_dict(s: Sentence) -> dict[str, Any]:
    if isinstance(s, (GgaSentence, RmcSentence, VtgSentence)):
        return {"type": "sentence", "sentence": type(s).__name__.removesuffix("Sentence").upper(), **s._asdict()}
    return {"type": "sentence", "sentence": s.address, "fields": list(s.fields)}


def _fix_row(fix: GpsFix) -> str:
    return (f"{_utc_text(fix.utc_time_s):>11} {_fmt(fix.lat_deg, '13.8f')} {_fmt(fix.lon_deg, '14.8f')} "
            f"{_fmt(fix.alt_m, '8.2f')} {fix.fix_quality:>2d} {fix.num_sats:>4d} {_fmt(fix.hdop, '5.2f')} "
            f"{_fmt(fix.speed_mps, '9.3f')} {_fmt(fix.course_deg, '10.2f')}")


def decode_nmea(data: bytes, fmt: str, out: TextIO, *, as_json: bool, sentences: bool) -> dict[str, int]:
    total = NmeaCounters()
    comb = GpsFixCombiner()
    stream = NmeaStreamDecoder(keep_rejects=True)
    n = {"fixes": 0, "valid_fixes": 0, "comment_lines": 0}
    if not as_json:
        out.write(f"{'utc':>11} {'lat_deg':>13} {'lon_deg':>14} {'alt_m':>8} {'q':>2} {'sats':>4} "
                  f"{'hdop':>5} {'speed_mps':>9} {'course_deg':>10}\n")

    def fixes_out(fixes: list[GpsFix]) -> None:
        for fix in fixes:
            n["fixes"] += 1
            n["valid_fixes"] += fix.valid
            if as_json:
                _emit(out, {"type": "fix", **asdict(fix), "valid": fix.valid})
            else:
                out.write(_fix_row(fix) + "\n")

    def report(line_no: int, dec: NmeaStreamDecoder, got: list[Sentence]) -> None:
        for reason, raw in dec.rejects:
            if as_json:
                _emit(out, {"type": "reject", "line": line_no, "reason": reason, "raw": _raw_text(raw)})
            else:
                out.write(f"  line {line_no}: rejected, {reason}: {_raw_text(raw)[:90]}\n")
        dec.rejects.clear()
        for s in got:
            if sentences:
                if as_json:
                    _emit(out, {"line": line_no, **_sentence_dict(s)})
                else:
                    out.write(f"  line {line_no}: {_sentence_dict(s)}\n")
            # a capture has no navigation timeline: t_s is the receiver's UTC time of day
            t = s.utc_time_s if isinstance(s, (GgaSentence, RmcSentence)) and s.utc_time_s is not None else math.nan
            fixes_out(comb.push(s, t))

    for line_no, chunk in _chunks(data, fmt):
        if fmt == "text" and chunk.lstrip().startswith(b"#"):
            n["comment_lines"] += 1
            continue
        if fmt == "hex":
            dec = NmeaStreamDecoder(keep_rejects=True)  # each line judged alone
            got = dec.feed(chunk)
            got += dec.finish()
            report(line_no, dec, got)
            _add(total, dec.counters)
        else:
            report(line_no, stream, stream.feed(chunk))
    if fmt != "hex":
        report(0, stream, stream.finish())
        _add(total, stream.counters)
    fixes_out(comb.flush())
    counts = {"frames": total.sentences, "good": total.good, "bad_checksum": total.bad_checksum,
              "truncated": total.truncated, "malformed": total.malformed, "garbage_bytes": total.garbage_bytes,
              "fixes": n["fixes"], "valid_fixes": n["valid_fixes"]}
    if fmt == "text":
        counts["comment_lines"] = n["comment_lines"]
    return counts


def _add(total: Any, c: Any) -> None:
    for k in c.__dataclass_fields__:
        setattr(total, k, getattr(total, k) + getattr(c, k))


# --------------------------------------------------------------------------------------------------
# Xbus
# --------------------------------------------------------------------------------------------------


def _frame_dict(frame: XbusFrame, unwrapper: SampleTimeUnwrapper | None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "frame", "offset": frame.offset, "mid": f"0x{frame.mid:02X}", "name": frame.name}
    if frame.mid == MID.MT_DATA2:
        try:
            packets = decode_mtdata2(frame.data)
        except XbusError as e:
            d["error"] = str(e)
            d["data"] = frame.data.hex()
            return d
        d["packets"] = mtdata2_as_dict(packets)
        if unwrapper is not None:
            try:
                d["imu"] = asdict(imu_sample_from_mtdata2(packets, unwrapper))
            except XbusError as e:
                d["imu_error"] = str(e)
    elif frame.mid == MID.ERROR and frame.data:
        try:
            code, text = decode_error(frame.data)
            d["error_code"], d["error"] = code, text
        except XbusError as e:
            d["error"] = str(e)
    elif frame.data:
        d["data"] = frame.data.hex()
    return d


def _frame_line(d: dict[str, Any]) -> str:
    where = f"line {d['line']}" if "line" in d else str(d["offset"])
    head = f"{where:>10} {d['name']:<24}"
    if "packets" in d:
        parts = []
        for k, v in d["packets"].items():
            if isinstance(v, (tuple, list)):
                v = "(" + ", ".join(f"{x:.6g}" for x in v) + ")"
            elif isinstance(v, float):
                v = f"{v:.6g}"
            parts.append(f"{k}={v}")
        return head + " " + " ".join(parts)
    if "error" in d:
        return head + f" ERROR {d['error']}"
    return head + (f" data={d['data']}" if "data" in d else "")


def decode_xbus(data: bytes, fmt: str, out: TextIO, *, as_json: bool, ned: bool) -> dict[str, int]:
    total = XbusCounters()
    unwrapper = SampleTimeUnwrapper() if ned else None
    mtdata2 = malformed = 0
    if not as_json:
        out.write(f"{'offset':>10} {'message':<24} contents\n")

    def report(line_no: int | None, dec: XbusStreamDecoder, frames: list[XbusFrame]) -> None:
        nonlocal mtdata2, malformed
        for reason, offset, raw in dec.rejects:
            if as_json:
                at = {"line": line_no} if line_no is not None else {}
                _emit(out, {"type": "reject", **at, "offset": offset, "reason": reason, "raw": raw.hex()})
            else:
                where = f"line {line_no}" if line_no is not None else f"offset {offset}"
                out.write(f"  {where}: rejected, {reason}: {raw[:40].hex(' ')}\n")
        dec.rejects.clear()
        for f in frames:
            d = _frame_dict(f, unwrapper)
            if line_no is not None:
                d["line"] = line_no
            if f.mid == MID.MT_DATA2:
                mtdata2 += 1
                malformed += "error" in d
            if as_json:
                _emit(out, d)
            else:
                out.write(_frame_line(d) + "\n")

    if fmt == "hex":
        for line_no, chunk in _chunks(data, fmt):
            dec = XbusStreamDecoder(keep_rejects=True)
            frames = dec.feed(chunk)
            frames += dec.finish()
            report(line_no, dec, frames)
            _add(total, dec.counters)
    else:
        dec = XbusStreamDecoder(keep_rejects=True)
        step = 4096
        for i in range(0, len(data), step):
            report(None, dec, dec.feed(data[i : i + step]))
        report(None, dec, dec.finish())
        _add(total, dec.counters)
    return {**total.as_dict(), "mtdata2": mtdata2, "malformed_mtdata2": malformed}


# --------------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    data = read_capture(args.file)
    fmt = detect_format(data, args.protocol)
    out = sys.stdout
    if args.protocol == "nmea":
        counts = decode_nmea(data, fmt, out, as_json=args.json, sentences=args.sentences)
    else:
        counts = decode_xbus(data, fmt, out, as_json=args.json, ned=args.ned)
    summary = {"type": "counts", "protocol": args.protocol, "format": fmt, "file": str(args.file), **counts}
    if args.json:
        _emit(out, summary)
    else:
        out.write(f"{args.file} ({args.protocol}, {fmt}): "
                  + ", ".join(f"{k} {v}" for k, v in counts.items()) + "\n")
    if counts["good"] == 0:
        hint = ""
        if args.protocol == "xbus" and b"$" in data and b"\xfa" not in data:
            hint = " (the file looks like NMEA text: try `hrc-auv decode nmea`)"
        elif args.protocol == "nmea" and b"\xfa\xff" in data:
            hint = " (the file holds Xbus preambles: try `hrc-auv decode xbus`)"
        print(f"hrc-auv decode: no valid {args.protocol} frame in {args.file}{hint}", file=sys.stderr)
        return EXIT_FINDING
    return EXIT_OK

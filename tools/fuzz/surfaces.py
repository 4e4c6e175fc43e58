"""The input surfaces ``make fuzz`` drives (``tools/fuzz/engine.py``) and ``tests/unit/test_fuzz_corpus.py`` replays.

Each surface is a *target* (bytes in, an ``Outcome`` out) and a *generator* of inputs for it. A target returns
what its surface's documented contract allows: the input taken (``ok``), refused with the documented error
(``refused``: ``MissionError``, ``ConfigError``, ``ParamError``, ``TlogError``, ``ReplayError``, a parser's
own error class), or bad bytes counted and skipped (``counted``: the stream decoders' and the links' counters).
Anything else escapes the target, and that is a finding: an exception the contract does not name, a
documented invariant broken (``ContractError``: the counters do not add up, a service counted a handler that
raised), or an input that takes too long (the runner's timer).

Every input is bytes, so the corpus (``tests/data/fuzz/<surface>/``) is plain files: the stream surfaces read
them as the wire bytes, the MAVLink surfaces as frames after one byte of setup flags, the file surfaces as the
file. Generators are seeded (``random.Random``): a run is reproducible from its seed. They start from the real
inputs (the MTi-300 golden packets, the gpsd NMEA captures, the shipped config, profiles and missions, the
golden tlog), mutate bytes (flips, interesting values, splices, cuts) and, where a checksum would stop a
mutation at the first gate, put the checksum right again so the mutated fields reach the parsers behind it.
"""

from __future__ import annotations

import atexit
import copy
import itertools
import json
import logging
import lzma
import math
import os
import random
import re
import shutil
import struct
import tempfile
from collections.abc import Callable, Sequence
from contextlib import nullcontext, suppress
from dataclasses import dataclass
from datetime import date
from functools import cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple

import drivers  # noqa: F401  (MAVLink 2 before pymavlink is imported)
from app.config import CONFIG_DIR, Config, ConfigError, config_from_dict, deep_merge, load_config
from app.mission import MissionError, validate_mission
from app.mission_files import format_wpl, parse_mission, read_mission, waypoint
from app.params import SPECS, ParamTable, config_with_params, parse_param_args, read_param_file, write_param_file
from app.replay import ReplayError, load_run
from app.services.bus import Bus
from app.services.gcs import GcsService
from app.services.nav import NavService
from app.vehicle import Arm, UploadMission, VehicleTick
from drivers.autopilot import _RX_TYPES, Autopilot
from drivers.gps import GpsDevice
from drivers.mavframe import _mcrf4xx
from drivers.mavlink_link import MavlinkLink
from drivers.mti import MtiDevice
from drivers.nmea import NmeaFieldError, NmeaStreamDecoder, format_gga, format_rmc, format_vtg, parse_sentence
from drivers.tlog import TlogError, read_tlog
from drivers.tlogscan import scan_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GpsFix, ImuSample
from drivers.xbus import (
    FLOAT_COMPONENTS,
    IMU_XDIS,
    INTEGER_FORMATS,
    MID,
    PRECISION_BYTES,
    DataId,
    Precision,
    XbusError,
    XbusStreamDecoder,
    decode_device_id,
    decode_error,
    decode_firmware_rev,
    decode_output_configuration,
    decode_product_code,
    encode_frame,
    encode_imu_sample,
    encode_output_configuration,
    quat_from_euler_zyx,
)
from tools.trials.mt_manager import read_mti
from tools.trials.readers import TrialInputError, read_autopilot_log, read_mti_capture, read_nmea_log

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
CORPUS = DATA / "fuzz"
XBUS_GOLDEN = DATA / "xsens_mti300_golden_packets.json"
NMEA_DIR = DATA / "nmea"
GOLDEN_TLOG = DATA / "golden" / "run.tlog.xz"


class Outcome(NamedTuple):
    """What the surface did with one input, as its contract allows: ``kind`` ok / refused / counted; ``detail``
    the refusal's type (and rule) or the counters that moved, stable enough for the corpus test to compare;
    ``reason`` the refusal's text with its numbers blanked (tells the corpus' inputs apart, not compared)."""

    kind: str
    detail: str
    reason: str = ""


class ContractError(AssertionError):
    """A documented invariant of a surface broken by an input (not an exception type the contract names)."""


def _norm(text: str, n: int = 70) -> str:
    return re.sub(r"\d+", "#", text.splitlines()[0] if text else "")[:n]


def _refused(e: BaseException, rule: str = "") -> Outcome:
    name = type(e).__name__
    text = str(e).replace(str(_scratch_dir()) + os.sep, "")  # the scratch folder differs from run to run
    return Outcome("refused", f"{name}:{rule}" if rule else name, _norm(text))


def _moved(before: dict[str, int], after: dict[str, int], names: Sequence[str]) -> list[str]:
    return [k for k in names if after.get(k, 0) != before.get(k, 0)]


# --------------------------------------------------------------------------------------------------
# Mutation
# --------------------------------------------------------------------------------------------------

_BYTES = (0x00, 0x01, 0x7F, 0x80, 0xFF, 0xFE, 0xFA, 0xFD, 0x24, 0x2A, 0x2C, 0x0D, 0x0A, 0x20, 0x2E, 0x2D)
_INTS = (0, 1, 0x7F, 0x80, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF,
         0x7F800000, 0x7FC00000, 0xFF800000)  # the last three: float32 inf, NaN, -inf
TOKENS = ("", "0", "-0", "1", "-1", "2", "nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e-400",
          "9" * 40, "-" + "9" * 400, "0x1F", "1_000", "+", "-", ".", "1.2.3", "\x00", "\xff", "\u00e9", "true",
          "false", "null", "[]", "{}", '"', "'", "[[[[", "]]", "=", ",", "*", "$", "\t", "\r\n", "2147483648",
          "-2147483649", "4294967296", "18446744073709551616", "3.4028236e38", "1e308", "5e-324", "65535",
          "-32768", "255", "256", "90.0000001", "-180.5", "60", "2359", "235960", "000000", "A", "V", "N", "S",
          "E", "W", "M", "T", "K", "\\", "#", "[a]", "a.b", "1979-05-27", "{a=1}", "[1,[2,[3]]]")
_TOKEN_CHARS = frozenset(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_.+-")


def mutate(rng: random.Random, data: bytes, pool: Sequence[bytes], rounds: int = 0) -> bytes:
    """AFL-style byte mutations (``rounds`` of them, else 1-4 at random) with splices from ``pool``."""
    b = bytearray(data)
    for _ in range(rounds or 1 + min(3, int(rng.expovariate(1.0)))):
        n = len(b)
        if n == 0:
            b += rng.randbytes(rng.randint(1, 16))
            continue
        i = rng.randrange(n)
        op = rng.randrange(11)
        if op == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            b[i] = rng.choice(_BYTES)
        elif op == 2:
            b[i] = rng.randrange(256)
        elif op == 3:
            b[i] = (b[i] + rng.randint(-35, 35)) & 0xFF
        elif op == 4:
            w = rng.choice((1, 2, 4))
            b[i:i + w] = (rng.choice(_INTS) & ((1 << (8 * w)) - 1)).to_bytes(w, rng.choice(("big", "little")))
        elif op == 5:
            del b[i:i + rng.randint(1, 32)]
        elif op == 6:
            b[i:i] = rng.randbytes(rng.randint(1, 16))
        elif op == 7:
            j = rng.randrange(n)
            b[i:i] = b[j:j + rng.randint(1, 64)]  # a stretch repeated: frames or records twice
        elif op == 8:
            other = rng.choice(pool)
            j = rng.randrange(len(other) + 1)
            b = b[:i] + bytearray(other[j:j + rng.randint(1, 512)])  # a splice of two inputs
        elif op == 9:
            b = mutate_token(rng, bytes(b), i)
        else:
            del b[i:]  # cut short
    return bytes(b)


def mutate_token(rng: random.Random, data: bytes, at: int | None = None) -> bytearray:
    """The token (a run of letters, digits, ``_.+-``) at or after ``at`` replaced by one of ``TOKENS``."""
    b = bytearray(data)
    n = len(b)
    i = rng.randrange(n + 1) if at is None else at
    while i < n and b[i] not in _TOKEN_CHARS:
        i += 1
    j = i
    while j < n and b[j] in _TOKEN_CHARS:
        j += 1
    b[i:j] = rng.choice(TOKENS).encode("utf-8")
    return b


# --------------------------------------------------------------------------------------------------
# Nasty field values (MAVLink, MTData2)
# --------------------------------------------------------------------------------------------------

F32_MAX = 3.4028234663852886e38
_FLOATS = (0.0, -0.0, 1.0, -1.0, 0.5, 0.4999, 2.0, 3.0, 4.0, 129.0, math.nan, math.inf, -math.inf, F32_MAX,
           -F32_MAX, 1e-45, 1.1754943508222875e-38, 16777216.0, 2147483648.0, -2147483904.0, 4294967296.0,
           1e7, 65535.0, 400.0, 300.0, 176.0, 185.0, 31010.0, 512.0, 511.0, 510.0, 148.0, 242.0, 33.0, 1e6, -1e6,
           1e10, -1e10, 1e-7, 90.0, -90.0, 180.0, 23.15, -82.36, -5.0, 0.01)


def nasty_float(rng: random.Random, width: int = 32) -> float:
    r = rng.random()
    if r < 0.55:
        return rng.choice(_FLOATS)
    if r < 0.75:
        return rng.uniform(-1000.0, 1000.0)
    if r < 0.85 and width == 64:
        return rng.choice((1e308, -1e308, 5e-324, 1.7976931348623157e308))
    return struct.unpack("<f", rng.randbytes(4))[0] if width == 32 else struct.unpack("<d", rng.randbytes(8))[0]


_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}


def nasty_int(rng: random.Random, ftype: str) -> int:
    lo, hi = _INT_RANGES[ftype]
    r = rng.random()
    if r < 0.3:
        return rng.choice((lo, hi, 0, 1, min(hi, 2), max(lo, -1)))
    if r < 0.7:
        return rng.randint(max(lo, -5), min(hi, 40))
    return rng.randint(lo, hi)


_PARAM_IDS = tuple(s.id for s in SPECS)


def nasty_chars(rng: random.Random, n: int) -> bytes:
    r = rng.random()
    if r < 0.5:
        return rng.choice(_PARAM_IDS).encode()[:n]
    if r < 0.6:
        return b"X" * n
    if r < 0.7:
        return b""
    if r < 0.8:
        return rng.randbytes(rng.randint(1, n))
    s = rng.choice(_PARAM_IDS)
    return (s[:-1] + rng.choice("xZ_\x00\xe9")).encode("utf-8")[:n]


def _field_lengths(cls: Any) -> dict[str, int]:
    return dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))


def build_message(rng: random.Random, cls: Any, fixed: dict[str, Any] | None = None) -> Any:
    """A message of ``cls`` with every field not in ``fixed`` drawn from the nasty values of its type."""
    lengths = _field_lengths(cls)
    args = []
    fixed = fixed or {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if name in fixed:
            args.append(fixed[name])
            continue
        n = lengths[name]
        if ftype == "char":
            args.append(nasty_chars(rng, n))
        elif ftype in ("float", "double"):
            w = 32 if ftype == "float" else 64
            args.append([nasty_float(rng, w) for _ in range(n)] if n else nasty_float(rng, w))
        else:
            args.append([nasty_int(rng, ftype) for _ in range(n)] if n else nasty_int(rng, ftype))
    return cls(*args)


def pack_messages(msgs: Sequence[tuple[Any, int, int]]) -> bytes:
    """MAVLink 2 frames of ``(message, sysid, compid)``, each sender with its own sequence."""
    out = bytearray()
    senders: dict[tuple[int, int], Any] = {}
    for msg, sysid, compid in msgs:
        mav = senders.get((sysid, compid))
        if mav is None:
            mav = senders[(sysid, compid)] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        out += msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return bytes(out)


def fix_mavlink_crcs(data: bytes) -> bytes:
    """Every MAVLink 1/2 frame header found gets the CRC its bytes and message id call for (a mutated field
    then reaches the handler instead of dying as a bad CRC)."""
    b = bytearray(data)
    n = len(b)
    i = 0
    while i < n:
        stx = b[i]
        if stx == 0xFD and i + 10 <= n:
            length = b[i + 1]
            msgid = b[i + 7] | (b[i + 8] << 8) | (b[i + 9] << 16)
            end = i + 10 + length
        elif stx == 0xFE and i + 6 <= n:
            length = b[i + 1]
            msgid = b[i + 5]
            end = i + 6 + length
        else:
            i += 1
            continue
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None or end + 2 > n:
            i += 1
            continue
        crc = _mcrf4xx(bytes(b[i + 1:end]) + bytes((cls.crc_extra,)), 0xFFFF)
        b[end], b[end + 1] = crc & 0xFF, crc >> 8
        i = end + 2 + (13 if stx == 0xFD and b[i + 2] & 1 else 0)
    return bytes(b)


# --------------------------------------------------------------------------------------------------
# Xbus and the MTi driver's frame path
# --------------------------------------------------------------------------------------------------

XBUS_COUNTERS = ("good", "bad_checksum", "truncated", "garbage_bytes", "bad_payloads", "samples",
                 "config_refused")


_CHUNKS = (3, 17, 64, 255, 1 << 30, 1 << 30, 1 << 30, 1 << 30)  # half the inputs in one read


def _feed_chunks(feed: Callable[[bytes], list[Any]], data: bytes) -> list[Any]:
    """The bytes in chunks whose size comes from the input itself (a frame split across reads), so one input
    always reads the same way."""
    step = _CHUNKS[data[-1] % len(_CHUNKS)] if data else 1
    out: list[Any] = []
    for i in range(0, len(data), step):
        out += feed(data[i:i + step])
    return out


def run_xbus(data: bytes) -> Outcome:
    """Xbus bytes through ``XbusStreamDecoder`` (never raises; ``frames == good + bad_checksum + truncated``;
    the same frames whatever the reads' sizes), then each frame the MTi driver's way: MTData2 through
    ``MtiDevice._sample`` (a bad payload counted), the configuration answers through their decoders
    (``XbusError``, which the driver turns into a configuration failure)."""
    _quiet_logs()
    dec = XbusStreamDecoder()
    frames = _feed_chunks(dec.feed, data) + dec.finish()
    c = dec.counters
    if c.frames != c.good + c.bad_checksum + c.truncated:
        raise ContractError(f"Xbus counters do not add up: {c}")
    whole = XbusStreamDecoder()
    again = whole.feed(data) + whole.finish()
    if again != frames or whole.counters != c:
        raise ContractError(f"Xbus frames depend on how the bytes were read: {whole.counters} != {c}")
    mti = MtiDevice("serial:/dev/null:115200")
    _CAPTURE.mti.clear()
    refused = 0
    for f in frames:
        if f.mid == MID.MT_DATA2:
            mti._sample(f)
            continue
        decode = {MID.DEVICE_ID: decode_device_id, MID.PRODUCT_CODE: decode_product_code,
                  MID.FIRMWARE_REV: decode_firmware_rev, MID.ERROR: decode_error,
                  MID.SET_OUTPUT_CONFIGURATION_ACK: decode_output_configuration}.get(f.mid)
        if decode is not None:
            try:
                decode(f.data)
            except XbusError:
                refused += 1
    got = {**c.as_dict(), "bad_payloads": mti.stats.bad_payloads, "samples": mti.stats.samples,
           "config_refused": refused}
    moved = [k for k in XBUS_COUNTERS if got[k]]
    bad = any(got[k] for k in ("bad_checksum", "truncated", "garbage_bytes", "bad_payloads", "config_refused"))
    why = sorted({_norm(m, 40) for m in _CAPTURE.mti})
    return Outcome("counted" if bad else "ok", " ".join(moved), "; ".join(why))


@cache
def xbus_seeds() -> list[bytes]:
    """The six real MTi-300 packets, the configuration answers of a session, a wake-up and an error."""
    pk = json.loads(XBUS_GOLDEN.read_text())["packets"]
    frames = [bytes.fromhex(p["frame_hex"]) for p in pk]
    frames += [encode_frame(MID.DEVICE_ID, struct.pack(">I", 0x03881234)),
               encode_frame(MID.PRODUCT_CODE, b"MTi-300-2A5G4       "),
               encode_frame(MID.FIRMWARE_REV, bytes((1, 8, 2)) + struct.pack(">I", 37)),
               encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK, bytes.fromhex("10200064106000642010006440200064")),
               encode_frame(MID.GO_TO_CONFIG_ACK), encode_frame(MID.WAKE_UP), encode_frame(MID.ERROR, b"\x04")]
    return frames


def fix_xbus_checksums(data: bytes) -> bytes:
    b = bytearray(data)
    i = b.find(0xFA)
    while i >= 0 and i + 4 <= len(b):
        length, hdr = b[i + 3], 4
        if length == 0xFF and i + 6 <= len(b):
            length, hdr = (b[i + 4] << 8) | b[i + 5], 6
        end = i + hdr + length
        if end < len(b) and length <= 2048:
            b[end] = (-sum(b[i + 1:end])) & 0xFF
            i = b.find(0xFA, end + 1)
        else:
            i = b.find(0xFA, i + 1)
    return bytes(b)


def gen_xbus(rng: random.Random) -> bytes:
    seeds = xbus_seeds()
    parts = []
    for _ in range(rng.randint(1, 6)):
        if rng.random() < 0.2:
            parts.append(rng.randbytes(rng.randint(0, 24)))
        parts.append(rng.choice(seeds))
    data = mutate(rng, b"".join(parts), seeds)
    return fix_xbus_checksums(data) if rng.random() < 0.6 else data


_XDI_TYPES = (0x0810, 0x1020, 0x1060, 0x2010, 0x2030, 0x3010, 0x4010, 0x4020, 0x4030, 0x8020, 0x8030, 0xC020,
              0xE020)


def _packet(rng: random.Random) -> bytes:
    t = rng.choice(_XDI_TYPES) if rng.random() < 0.93 else rng.randrange(0x10000) & 0xFFF0
    x = t | (rng.randrange(16) if rng.random() < 0.5 else rng.choice((0, 4, 8)))
    try:
        d: DataId | None = DataId(t)
    except ValueError:
        d = None
    if d is None:
        data = rng.randbytes(rng.randint(0, 20))
    elif d in INTEGER_FORMATS:
        fmt = INTEGER_FORMATS[d]
        data = struct.pack(fmt, rng.randrange(1 << (8 * struct.calcsize(fmt))))
    else:
        p = Precision(x & 3)
        n = FLOAT_COMPONENTS[d]
        if p is Precision.FLOAT32:
            data = struct.pack(f">{n}f", *(nasty_float(rng) for _ in range(n)))
        elif p is Precision.FLOAT64:
            data = struct.pack(f">{n}d", *(nasty_float(rng, 64) for _ in range(n)))
        else:
            data = rng.randbytes(n * PRECISION_BYTES[p])
    if rng.random() < 0.05:
        data = data[:rng.randrange(len(data) + 1)] + rng.randbytes(rng.randint(0, 3))  # a wrong size
    return struct.pack(">HB", x, len(data) & 0xFF) + data


def gen_mti(rng: random.Random) -> bytes:
    """Well-formed MTData2 frames (checksum right) with random packets: every type, precision and frame,
    NaN/inf/huge values, wrong sizes, unknown XDIs; time and orientation usually present."""
    frames = []
    for _ in range(rng.randint(1, 4)):
        pk = [_packet(rng) for _ in range(rng.randint(0, 6))]
        if rng.random() < 0.8:
            pk.insert(0, struct.pack(">HBI", 0x1060, 4, rng.randrange(1 << 32)))
        if rng.random() < 0.5:
            orient = rng.choice((0x2010, 0x2030)) | rng.choice((0, 1, 2, 3, 4, 8, 0xC))
            n = 4 if orient & 0xFFF0 == 0x2010 else 3
            prec = orient & 3
            if prec == 3:
                vals = struct.pack(f">{n}d", *(nasty_float(rng, 64) for _ in range(n)))
            elif prec == 0:
                vals = struct.pack(f">{n}f", *(nasty_float(rng) for _ in range(n)))
            else:
                vals = rng.randbytes(n * (6 if prec == 2 else 4))
            pk.append(struct.pack(">HB", orient, len(vals)) + vals)
        rng.shuffle(pk)
        frames.append(encode_frame(MID.MT_DATA2, b"".join(pk)[:2048]))
    return b"".join(frames)


# --------------------------------------------------------------------------------------------------
# NMEA and the GPS driver's sentence path
# --------------------------------------------------------------------------------------------------

NMEA_COUNTERS = ("good", "bad_checksum", "truncated", "malformed", "garbage_bytes", "fixes", "unplaced_fixes")


@cache
def _gps_device() -> Any:
    return GpsDevice


def run_nmea(data: bytes) -> Outcome:
    """NMEA bytes through ``NmeaStreamDecoder`` (never raises; ``sentences == good + bad_checksum + truncated +
    malformed``; the same sentences whatever the reads' sizes), each line through ``parse_sentence``
    (``NmeaFieldError``), and the GPS driver's sentence path (``GpsDevice.on_data``: decoder, epoch combiner,
    the timeline placement) on a clock that steps per chunk."""
    _quiet_logs()
    dec = NmeaStreamDecoder()
    got = _feed_chunks(dec.feed, data) + dec.finish()
    c = dec.counters
    if c.sentences != c.good + c.bad_checksum + c.truncated + c.malformed:
        raise ContractError(f"NMEA counters do not add up: {c}")
    whole = NmeaStreamDecoder()
    again = whole.feed(data) + whole.finish()
    if again != got or whole.counters != c:
        raise ContractError(f"NMEA sentences depend on how the bytes were read: {whole.counters} != {c}")
    for line in data.split(b"\n")[:16]:
        with suppress(NmeaFieldError):
            parse_sentence(line)
    t = [100.0]

    def clock() -> float:
        t[0] += 0.37
        return t[0]

    gps = _gps_device()("serial:/dev/null:4800", clock)
    step = _CHUNKS[data[0] % len(_CHUNKS)] if data else 1
    for i in range(0, len(data), step):
        for f in gps.on_data(data[i:i + step], clock()):
            if not math.isfinite(f.t_s):
                raise ContractError(f"a fix placed at t_s {f.t_s}")
    gps.on_loss()
    vals = {**c.as_dict(), "fixes": gps.stats.fixes, "unplaced_fixes": gps.stats.unplaced_fixes}
    moved = [k for k in NMEA_COUNTERS if vals[k]]
    bad = any(vals[k] for k in ("bad_checksum", "truncated", "malformed", "garbage_bytes"))
    return Outcome("counted" if bad else "ok", " ".join(moved))


@cache
def nmea_seeds() -> list[bytes]:
    """Stretches of the eight gpsd captures (about 12 lines, an epoch or two, each), real receivers' bytes."""
    out = []
    for p in sorted(NMEA_DIR.glob("*.log")):
        lines = p.read_bytes().splitlines(keepends=True)
        for k in range(0, min(len(lines), 240), 12):
            out.append(b"".join(lines[k:k + 12]))
    return out


def fix_nmea_checksums(data: bytes) -> bytes:
    """Each ``$...*hh`` gets the checksum its body calls for."""
    def fix(m: re.Match[bytes]) -> bytes:
        c = 0
        for ch in m.group(1):
            c ^= ch
        return b"$" + m.group(1) + b"*%02X" % c

    return re.sub(rb"\$([^$*\r\n]*)\*[0-9A-Fa-f]{0,2}", fix, data)


def mutate_nmea_fields(rng: random.Random, data: bytes) -> bytes:
    """Fields (between commas) of a few sentences replaced by nasty tokens."""
    lines = data.split(b"\n")
    for _ in range(rng.randint(1, 3)):
        k = rng.randrange(len(lines))
        f = lines[k].split(b",")
        i = rng.randrange(len(f))
        tok = rng.choice(TOKENS).encode("utf-8") if rng.random() < 0.7 else str(rng.uniform(-1e5, 1e5)).encode()
        f[i] = tok if i else f[i][:3] + tok  # the address keeps its '$'
        lines[k] = b",".join(f)
    return b"\n".join(lines)


def gen_nmea(rng: random.Random) -> bytes:
    seeds = nmea_seeds()
    data = rng.choice(seeds)
    if rng.random() < 0.6:
        data = mutate_nmea_fields(rng, data)
    if rng.random() < 0.6:
        data = mutate(rng, data, seeds)
    return fix_nmea_checksums(data) if rng.random() < 0.8 else data


def gen_gps(rng: random.Random) -> bytes:
    """Epochs of GGA/RMC/VTG from the project's own encoders with extreme fixes (poles, the antimeridian,
    midnight, NaN fields, any quality), then fields made nasty; checksums right."""
    out = []
    utc = rng.choice((0.0, 86399.99, 43200.0, rng.uniform(0, 86400)))
    for _ in range(rng.randint(1, 5)):
        fix = GpsFix(t_s=0.0, lat_deg=rng.choice((90.0, -90.0, 0.0, 89.9999999, rng.uniform(-90, 90), math.nan)),
                     lon_deg=rng.choice((180.0, -180.0, 0.0, 179.99999, rng.uniform(-180, 180), math.nan)),
                     alt_m=rng.choice((0.0, -1e4, 1e5, math.nan)), fix_quality=rng.randrange(10),
                     num_sats=rng.randrange(100), hdop=rng.choice((0.0, 99.99, 1.0, math.nan)),
                     speed_mps=rng.choice((0.0, 1e3, 1.9, math.nan)), course_deg=rng.choice((0.0, 359.99, math.nan)),
                     utc_time_s=utc)
        talker = rng.choice(("GP", "GN", "GL", "BD", "P", "GPX"))
        s = [format_gga(fix, talker=talker), format_rmc(fix, date(2024, 2, 29), talker=talker),
             format_vtg(fix, talker=talker)]
        out += [x for x in s if rng.random() < 0.85]
        utc = (utc + rng.choice((1.0, 0.0, -1.0, 0.5, 43201.0))) % 86400.0
    data = b"".join(out)
    if rng.random() < 0.7:
        data = mutate_nmea_fields(rng, data)
    if rng.random() < 0.2:
        data = mutate(rng, data, nmea_seeds())
    return fix_nmea_checksums(data)


# --------------------------------------------------------------------------------------------------
# MAVLink from a ground station: drivers/mavlink_link.py's feed path into app/services/gcs.py
# --------------------------------------------------------------------------------------------------

GCS_SYSID = 255
GCS_COMPID = 190
# the stats of GcsService (and of its link) the corpus test compares; bad_messages and build_errors are
# findings (a handler or a telemetry builder raised), never an outcome
GCS_STATS = ("link.bad_frames", "received", "ignored_sysids", "ignored_commands", "not_for_us", "pings",
             "ftp_naks", "commands.ACCEPTED", "commands.DENIED", "commands.TEMPORARILY_REJECTED",
             "commands.UNSUPPORTED", "commands.FAILED", "params.set", "params.refused", "params.reads_unknown",
             "params.lists", "mission.uploads", "mission.uploads_refused", "mission.uploads_cancelled",
             "mission.downloads", "mission.items_served", "mission.items_ignored", "mission.unsupported_type",
             "gcs_link_losses", "gcs_link_regains")
GCS_REFUSALS = ("link.bad_frames", "ignored_sysids", "not_for_us", "commands.DENIED", "commands.UNSUPPORTED",
                "commands.TEMPORARILY_REJECTED", "commands.FAILED", "params.refused", "params.reads_unknown",
                "mission.uploads_refused", "mission.items_ignored", "mission.unsupported_type")
# flags, the first byte of a GCS or autopilot input: how the vehicle stands before the messages
FLAG_NAV = 1  # navigation initialised (one AHRS sample with a fix)
FLAG_MISSION = 2  # a two-waypoint mission loaded
FLAG_ARMED = 4
FLAG_PARAM_FILE = 8  # accepted parameters persisted to a file
FLAG_STEP = 16  # the vehicle steps one AHRS sample after every message (mission transitions, reports)


class _Capture(logging.Handler):
    """Keeps the exceptions a service logged while counting them (``bad_messages``, ``build_errors``)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.errors: list[BaseException] = []
        self.mti: list[str] = []  # why the MTi driver skipped a payload (it says so only in its log)

    def emit(self, record: logging.LogRecord) -> None:
        if record.exc_info and record.exc_info[1] is not None:
            self.errors.append(record.exc_info[1])
        elif record.name == "drivers.mti" and record.args and len(self.mti) < 16:
            self.mti.append(str(record.args[-1]))  # type: ignore[index]


_CAPTURE = _Capture()


@cache
def _quiet_logs() -> None:
    """The services log every refusal at WARNING: a million inputs would print them all. Their exceptions are
    still caught (``_Capture``)."""
    for name in ("app", "drivers"):
        lg = logging.getLogger(name)
        lg.setLevel(logging.WARNING)
        lg.propagate = False
        lg.addHandler(_CAPTURE)


@cache
def _cfg() -> Config:
    return load_config()


def _stub_link(uri: str, sysid: int, compid: int) -> Any:
    """A ``MavlinkLink`` without a socket: its own ``_feed`` parses (robust parsing, bad frames counted) and
    its ``send`` packs; the transport is a stub that drops what is written."""
    link = MavlinkLink(uri, source_system=sysid, source_component=compid, name="fuzz")
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    link._conn = SimpleNamespace(mav=mav, clients={("fuzz", 0)}, write=lambda _b: None,
                                 post_message=lambda _m: None)
    if hasattr(link, "_rx"):  # the parser of what arrives, beside the sender's MAVLink object (signing)
        link._rx = mav
    link.transport_up = True
    return link


def _feed_link(link: Any, data: bytes) -> None:
    """The bytes as a stream read in chunks (a frame split across reads, as on serial and TCP), then what is
    left of a cut frame discarded as at the end of a datagram (``MavlinkLink._on_readable``)."""
    step = _CHUNKS[data[-1] % len(_CHUNKS)] if data else 1
    for i in range(0, len(data), step):
        link._feed(data[i:i + step])
    link._discard_partial()


def _imu(t_s: float) -> ImuSample:
    return ImuSample(t_s=t_s, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.3,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))


class GcsStack:
    """The app's ground-station face as ``hrc-auv run`` builds it (``NavService`` over a ``VehicleTick``, the
    parameter table, ``GcsService`` on a ``MavlinkLink``), without sockets and on a clock that steps."""

    def __init__(self, flags: int, tmp: Path | None = None) -> None:
        _quiet_logs()
        cfg = _cfg()
        self.t = 1000.0
        self.flags = flags
        self.tick = VehicleTick(cfg)
        self.bus = Bus()
        self.nav = NavService(cfg, self.tick, self.bus, clock=self.clock)
        g = cfg.links.gcs
        self.link = _stub_link("udpout:127.0.0.1:14550", g.sysid, g.compid)
        self.sub = self.link.subscribe(maxsize=100_000)
        pf = (tmp / "params.toml") if (flags & FLAG_PARAM_FILE and tmp is not None) else None
        self.service = GcsService(self.nav, [self.link], self.bus, cfg, ParamTable.from_config(cfg), pf,
                                  clock=self.clock)
        self.k = 0
        if flags & FLAG_NAV:
            o = self.tick.origin
            lat, lon = o.to_geodetic(100.0, 100.0)
            self.tick.step(_imu(0.0), (GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, fix_quality=1, num_sats=9,
                                              hdop=0.9),))
            self.k = 1
        if flags & FLAG_MISSION:
            lat0, lon0 = cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg
            self.nav.apply(UploadMission((waypoint(0, lat0 + 0.003, lon0, 2.0), waypoint(1, lat0 + 0.006, lon0, 2.0)),
                                         source="fuzz"))
        if flags & FLAG_ARMED:
            self.nav.apply(Arm(source="fuzz"))
        self.service._turn(self.clock())

    def clock(self) -> float:
        return self.t

    def stats(self) -> dict[str, int]:
        s = self.service.stats
        out = {"link.bad_frames": self.link.stats.bad_frames}
        for k, v in vars(s).items():
            if isinstance(v, int):
                out[k] = v
            elif isinstance(v, dict):
                out.update({f"{k}.{n}": c for n, c in v.items()})
            else:
                out.update({f"{k}.{n}": c for n, c in vars(v).items() if isinstance(c, int)})
        out["ignored_sysids"] = sum(s.ignored_sysids.values())
        return out

    def feed(self, data: bytes) -> None:
        """The messages through the link, each handled, the clock stepped (0.02 s: mission item timeouts and
        the link-loss failsafe come due), the vehicle stepped when flagged, then one telemetry turn."""
        _feed_link(self.link, data)
        ls = self.service._links[0]
        svc: GcsService = self.service
        n = 0
        while (msg := self.sub.get_nowait()) is not None:
            svc.stats.received += 1
            svc._handle(ls, msg)
            self.t += 0.02
            if self.flags & FLAG_STEP:
                out = self.tick.step(_imu(0.01 * self.k))
                self.k += 1
                svc.on_tick_output(out)
            n += 1
            if n % 4 == 0:  # a telemetry turn every few messages: the cost of a turn is most of an input's
                svc._turn(self.clock())
        for dt in (30.0, 1.0, 1.0):  # silence: the ground-station failsafe and the upload's retries run out
            self.t += dt
            svc._turn(self.clock())


def run_gcs(data: bytes) -> Outcome:
    """MAVLink from a ground station (byte 0: the setup ``FLAG_*``; then the wire bytes): every message through
    ``MavlinkLink._feed`` into ``GcsService._handle``. The service counts a handler that raised
    (``bad_messages``) and a telemetry message it could not build (``build_errors``) instead of dying: both are
    findings here, raised with the exception the service logged."""
    flags = data[0] if data else 0
    with tempfile.TemporaryDirectory(dir=_tmp_root()) if flags & FLAG_PARAM_FILE else nullcontext() as tmp:
        stack = GcsStack(flags, Path(tmp) if tmp else None)
        before = stack.stats()
        n_err = len(_CAPTURE.errors)
        stack.feed(data[1:])
        after = stack.stats()
    if after["bad_messages"] != before["bad_messages"] or after["build_errors"] != before["build_errors"]:
        errs = _CAPTURE.errors[n_err:]
        del _CAPTURE.errors[n_err:]
        what = "a handler raised" if after["bad_messages"] != before["bad_messages"] else "telemetry not built"
        raise ContractError(f"GcsService: {what}: {errs[0]!r}" if errs else what) from (errs[0] if errs else None)
    moved = _moved(before, after, GCS_STATS)
    bad = any(k in moved for k in GCS_REFUSALS)
    return Outcome("counted" if bad else "ok", " ".join(moved))


@cache
def _tmp_root() -> str:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else tempfile.gettempdir()


_M = mavlink
_CMDS = (_M.MAV_CMD_COMPONENT_ARM_DISARM, _M.MAV_CMD_MISSION_START, _M.MAV_CMD_DO_SET_MODE,
         _M.MAV_CMD_DO_FLIGHTTERMINATION, _M.MAV_CMD_USER_1, _M.MAV_CMD_REQUEST_MESSAGE,
         _M.MAV_CMD_SET_MESSAGE_INTERVAL, _M.MAV_CMD_GET_MESSAGE_INTERVAL, _M.MAV_CMD_GET_HOME_POSITION,
         _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, _M.MAV_CMD_NAV_WAYPOINT, 0, 65535)
_GCS_TYPES = (_M.MAVLink_heartbeat_message, _M.MAVLink_command_long_message, _M.MAVLink_command_int_message,
              _M.MAVLink_param_request_list_message, _M.MAVLink_param_request_read_message,
              _M.MAVLink_param_set_message, _M.MAVLink_mission_count_message, _M.MAVLink_mission_item_int_message,
              _M.MAVLink_mission_item_message, _M.MAVLink_mission_request_list_message,
              _M.MAVLink_mission_request_int_message, _M.MAVLink_mission_request_message,
              _M.MAVLink_mission_clear_all_message, _M.MAVLink_mission_ack_message,
              _M.MAVLink_mission_set_current_message, _M.MAVLink_ping_message,
              _M.MAVLink_file_transfer_protocol_message, _M.MAVLink_request_data_stream_message,
              _M.MAVLink_statustext_message, _M.MAVLink_manual_control_message)
_STREAM_IDS = (0, 1, 24, 30, 32, 33, 42, 74, 148, 231, 242, 49, 245, 251, 511, 65535)


def _target(rng: random.Random) -> dict[str, int]:
    r = rng.random()
    return {"target_system": 1 if r < 0.85 else rng.choice((0, 2, 255)),
            "target_component": 1 if r < 0.9 else rng.choice((0, 2, 190))}


def _gcs_script(rng: random.Random) -> list[Any]:
    """One conversation a ground station (or an attacker) might have: protocol-shaped, values nasty."""
    kind = rng.randrange(6)
    msgs: list[Any] = []
    if rng.random() < 0.5:
        msgs.append(_M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    if kind == 0:  # a mission upload, items from plausible to absurd
        n = rng.choice((1, 2, 3, 5, 0, 1000, 1001, 65535))
        t = _target(rng)
        msgs.append(_M.MAVLink_mission_count_message(t["target_system"], t["target_component"], n,
                                                     rng.choice((0, 0, 0, 1, 2, 255))))
        for seq in range(min(n, rng.randint(1, 6))):
            legacy = rng.random() < 0.25
            cls = _M.MAVLink_mission_item_message if legacy else _M.MAVLink_mission_item_int_message
            fixed = dict(_target(rng), seq=seq if rng.random() < 0.9 else rng.randrange(8),
                         command=rng.choice((16, 19, 20, 178, 16, 16, 21, 0)), autocontinue=1 if rng.random() < 0.9
                         else 0, mission_type=0 if rng.random() < 0.9 else 1)
            if rng.random() < 0.6:
                fixed["frame"] = rng.choice((3, 0, 5, 6, 2, 10))
                if rng.random() < 0.6:
                    lat, lon = 23.15 + rng.uniform(-0.02, 0.02), -82.36 + rng.uniform(-0.02, 0.02)
                    fixed["x"], fixed["y"] = (lat, lon) if legacy else (round(lat * 1e7), round(lon * 1e7))
                    fixed["z"] = rng.choice((-2.0, 0.0, -5.0, 0.5, -1e6, math.nan))
            msgs.append(build_message(rng, cls, fixed))
        if rng.random() < 0.3:
            msgs.append(_M.MAVLink_mission_request_list_message(1, 1, 0))
            msgs += [_M.MAVLink_mission_request_int_message(1, 1, s, 0) for s in range(rng.randint(0, 4))]
    elif kind == 1:  # parameters
        for _ in range(rng.randint(1, 4)):
            pid = rng.choice(_PARAM_IDS).encode() if rng.random() < 0.8 else nasty_chars(rng, 16)
            msgs.append(_M.MAVLink_param_set_message(1, 1, pid, nasty_float(rng), rng.choice((9, 6, 0, 255))))
        msgs.append(build_message(rng, _M.MAVLink_param_request_read_message, _target(rng)))
    elif kind == 2:  # commands
        for _ in range(rng.randint(1, 5)):
            cmd = rng.choice(_CMDS) if rng.random() < 0.9 else rng.randrange(65536)
            cls = _M.MAVLink_command_long_message if rng.random() < 0.7 else _M.MAVLink_command_int_message
            fixed = dict(_target(rng), command=cmd)
            if cmd in (_M.MAV_CMD_REQUEST_MESSAGE, _M.MAV_CMD_SET_MESSAGE_INTERVAL,
                       _M.MAV_CMD_GET_MESSAGE_INTERVAL) and rng.random() < 0.7:
                fixed["param1"] = float(rng.choice(_STREAM_IDS))
            msgs.append(build_message(rng, cls, fixed))
    else:  # anything the service handles (and some it does not), every field nasty
        for _ in range(rng.randint(1, 8)):
            msgs.append(build_message(rng, rng.choice(_GCS_TYPES), _target(rng) if rng.random() < 0.7 else None))
    return msgs


def _senders(rng: random.Random, msgs: list[Any]) -> list[tuple[Any, int, int]]:
    """Mostly the allowed ground station; sometimes MAVSDK's id, a stranger, or the vehicle's own id."""
    out = []
    for m in msgs:
        r = rng.random()
        sysid = GCS_SYSID if r < 0.85 else rng.choice((245, 1, 0, 7, 254))
        out.append((m, sysid, GCS_COMPID if rng.random() < 0.9 else rng.randrange(256)))
    return out


def gen_gcs(rng: random.Random) -> bytes:
    # navigation initialised in a third of the inputs: it builds the filters (most of an input's cost)
    flags = rng.randrange(32) & ~(FLAG_PARAM_FILE | FLAG_NAV)
    flags |= (FLAG_NAV if rng.random() < 0.33 else 0) | (FLAG_PARAM_FILE if rng.random() < 0.03 else 0)
    msgs = []
    for _ in range(rng.randint(1, 3)):
        msgs += _gcs_script(rng)
    return bytes((flags,)) + pack_messages(_senders(rng, msgs))


@cache
def gcs_byte_seeds() -> list[bytes]:
    rng = random.Random(12)
    return [pack_messages(_senders(rng, _gcs_script(rng))) for _ in range(64)]


def gen_gcs_bytes(rng: random.Random) -> bytes:
    """Wire garbage: the frames of conversations mutated (CRC put right half the time: a field changed; else a
    bad frame to count), spliced, cut, interleaved with noise and MAVLink 1 frames."""
    seeds = gcs_byte_seeds()
    data = b"".join(rng.choice(seeds) for _ in range(rng.randint(1, 3)))
    if rng.random() < 0.1:
        data = rng.randbytes(rng.randint(0, 300))
    data = mutate(rng, data, seeds, rounds=rng.randint(1, 8))
    if rng.random() < 0.5:
        data = fix_mavlink_crcs(data)
    return bytes((rng.randrange(32) & ~(FLAG_PARAM_FILE | FLAG_NAV) | (FLAG_NAV if rng.random() < 0.2 else 0),)) + data


# --------------------------------------------------------------------------------------------------
# MAVLink from the autopilot: drivers/autopilot.py
# --------------------------------------------------------------------------------------------------

AP_STATS = ("link.bad_frames", "link.received", "heartbeats", "feedback", "depth", "battery")


def run_autopilot(data: bytes) -> Outcome:
    """MAVLink from the autopilot (byte 0: unused flags; then the wire bytes) through ``MavlinkLink._feed`` and
    the driver's subscription (its types, its system) into ``Autopilot.on_message``: the read-back (armed,
    battery, servo outputs, depth from SCALED_PRESSURE). Nothing there may raise: the driver's receive loop
    has no handler to count a fault."""
    _quiet_logs()
    cfg = _cfg().links.autopilot
    link = _stub_link(_cfg().links.autopilot_uri, cfg.gcs_sysid, cfg.gcs_compid)
    t = [0.0]
    ap = Autopilot(link, cfg, nav_clock=lambda: t[0], clock=lambda: t[0])
    sub = link.subscribe(_RX_TYPES, sysid=cfg.target_sysid, maxsize=100_000)
    depth = ap.subscribe_depth(maxsize=100_000)
    _feed_link(link, data[1:])
    n = {"heartbeats": 0, "feedback": 0}
    while (msg := sub.get_nowait()) is not None:
        ap.on_message(msg)
        t[0] += 0.1
        kind = msg.get_type()
        if kind in ("HEARTBEAT", "SERVO_OUTPUT_RAW"):
            n["heartbeats" if kind == "HEARTBEAT" else "feedback"] += 1
    vals = {"link.bad_frames": link.stats.bad_frames, "link.received": link.stats.received,
            "depth": int(depth.get_nowait() is not None), "battery": int(math.isfinite(ap.battery_v)), **n}
    moved = [k for k in AP_STATS if vals[k]]
    return Outcome("counted" if vals["link.bad_frames"] else "ok", " ".join(moved))


_AP_TYPES = (_M.MAVLink_heartbeat_message, _M.MAVLink_servo_output_raw_message, _M.MAVLink_sys_status_message,
             _M.MAVLink_scaled_pressure_message, _M.MAVLink_command_ack_message, _M.MAVLink_statustext_message)


def gen_autopilot(rng: random.Random) -> bytes:
    """The autopilot's read-back with every field nasty (press_abs NaN, inf, negative; voltages at the
    "unknown" mark), from its own system mostly, mutated bytes sometimes."""
    ap = _cfg().links.autopilot
    msgs = []
    for _ in range(rng.randint(1, 10)):
        cls = rng.choice(_AP_TYPES)
        msgs.append((build_message(rng, cls), ap.target_sysid if rng.random() < 0.9 else rng.randrange(256),
                     ap.target_compid if rng.random() < 0.8 else rng.randrange(256)))
    data = pack_messages(msgs)
    if rng.random() < 0.3:
        data = mutate(rng, data, gcs_byte_seeds())
        if rng.random() < 0.5:
            data = fix_mavlink_crcs(data)
    return b"\x00" + data


# --------------------------------------------------------------------------------------------------
# Mission files: app/mission_files.py (QGC .plan JSON and QGC WPL 110 text) and the vehicle's checks
# --------------------------------------------------------------------------------------------------


def run_mission(data: bytes) -> Outcome:
    """A mission file through ``read_mission`` (either format, by content) and ``validate_mission`` (the checks
    an upload gets): ``MissionError`` naming the item and the rule, or the projected items."""
    _quiet_logs()
    cfg = _cfg()
    origin = Origin(cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg)
    path = _scratch("mission.plan")
    path.write_bytes(data)
    try:
        plan = read_mission(path)
        validate_mission(plan.items, cfg.guidance, origin)
    except MissionError as e:
        return _refused(e, e.rule)
    return Outcome("ok", f"items={min(len(plan.items), 3)}{'+' if len(plan.items) > 3 else ''}")


@cache
def _scratch_dir() -> Path:
    """Where the file surfaces write their input (tmpfs when there is one: a million small files); removed at
    exit."""
    d = Path(tempfile.mkdtemp(prefix="hrc-fuzz-", dir=_tmp_root()))
    atexit.register(shutil.rmtree, d, True)
    return d


def _scratch(name: str) -> Path:
    d = _scratch_dir()
    d.mkdir(exist_ok=True)  # a tmp cleaner may have taken it during a half-hour run
    return d / name


@cache
def mission_seeds() -> list[bytes]:
    out = [p.read_bytes() for p in sorted((CONFIG_DIR / "missions").glob("*"))]
    out += [p.read_bytes() for p in sorted(DATA.glob("*.plan"))]
    out += [format_wpl(parse_mission(out[0].decode())).encode()]
    return out


_PLAN_VALUES: tuple[Any, ...] = (None, 0, 1, -1, 0.5, 16, 19, 20, 178, 21, 3, 2, 5, 6, 10, math.nan, math.inf,
                                 -math.inf, 1e308, -1e308, 10**20, -(10**400), 10**400, 23.15, -82.36, 90.0001,
                                 -180.1, -5.0, 5.0, "16", "", [], {}, True, False, [1, 2], {"a": 1})


def _plan_value(rng: random.Random) -> Any:
    # a copy: the lists and dicts of the table must not be mutated (nor end up inside themselves) later
    return copy.deepcopy(rng.choice(_PLAN_VALUES)) if rng.random() < 0.6 else rng.uniform(-100, 100)


def gen_mission(rng: random.Random) -> bytes:
    """The shipped plans and a WPL file mutated as text (tokens, bytes), or as JSON (a value anywhere in the
    document replaced: NaN, inf, 10**400, wrong types, deep nesting)."""
    seeds = mission_seeds()
    data = rng.choice(seeds)
    r = rng.random()
    if r < 0.4 and data.lstrip().startswith(b"{"):
        doc = json.loads(data)
        mission = doc["mission"]
        items = mission["items"]
        for _ in range(rng.randint(1, 4)):
            where = rng.randrange(5)
            if where <= 1 and items:
                it = rng.choice(items)
                if not isinstance(it, dict):
                    continue
                k = rng.choice(("command", "frame", "type", "autoContinue", "params", "params", "params"))
                if k == "params" and isinstance(it.get("params"), list) and it["params"]:
                    it["params"][rng.randrange(len(it["params"]))] = _plan_value(rng)
                else:
                    it[k] = _plan_value(rng)
            elif where == 2:
                mission["plannedHomePosition"] = [_plan_value(rng) for _ in range(rng.randint(0, 4))]
            elif where == 3 and items:
                src = rng.choice(items)
                items.insert(rng.randrange(len(items) + 1), dict(src) if isinstance(src, dict) and rng.random() < 0.7
                             else _plan_value(rng))
            elif rng.random() < 0.3:  # the document's frame itself (last: nothing to reach inside it after)
                doc[rng.choice(("fileType", "mission", "version"))] = _plan_value(rng)
                break
        data = json.dumps(doc).encode()
        if rng.random() < 0.02:
            data = b"[" * rng.choice((100, 2000, 100_000)) + data
    elif r < 0.7:
        for _ in range(rng.randint(1, 3)):
            data = bytes(mutate_token(rng, data))
    else:
        data = mutate(rng, data, seeds)
    return data


# --------------------------------------------------------------------------------------------------
# Config TOML (app/config.py) and parameter values (app/params.py)
# --------------------------------------------------------------------------------------------------


def run_config(data: bytes) -> Outcome:
    """Config text through ``load_config``: as the vehicle file, or (``# profile`` first line) as a profile
    layered over the shipped one; a ``{`` first byte is JSON overrides through ``config_from_dict``
    (``--config``'s dict form, ``replay``'s config.json). ``ConfigError`` names the key, the value, the range."""
    _quiet_logs()
    try:
        if data[:1] == b"{":
            try:
                over = json.loads(data)
            except (ValueError, RecursionError):
                return Outcome("refused", "not JSON")
            if not isinstance(over, dict):
                return Outcome("refused", "not JSON")
            config_from_dict(deep_merge(_cfg().model_dump(), over))
        elif data.startswith(b"# profile"):
            path = _scratch("profile.toml")
            path.write_bytes(data)
            load_config(profiles=[str(path)])
        else:
            path = _scratch("vehicle.toml")
            path.write_bytes(data)
            load_config(path)
    except ConfigError as e:
        return _refused(e)
    return Outcome("ok", "")


@cache
def config_seeds() -> list[bytes]:
    out = [(CONFIG_DIR / "hrc_auv.toml").read_bytes()]
    out += [b"# profile " + p.name.encode() + b"\n" + p.read_bytes() for p in sorted((CONFIG_DIR / "profiles").glob(
        "*.toml"))]
    return out


@cache
def _config_keys() -> list[tuple[str, ...]]:
    """Every leaf key of the schema, as a path."""
    keys: list[tuple[str, ...]] = []

    def walk(d: dict[str, Any], path: tuple[str, ...]) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                walk(v, (*path, k))
            else:
                keys.append((*path, k))

    walk(_cfg().model_dump(), ())
    return keys


_CFG_VALUES: tuple[Any, ...] = (math.nan, math.inf, -math.inf, 0, -1, 1, 10**20, -(10**20), 10**400, 1e308, 0.0,
                                "", "x", "serial:/dev/null:0", "udpin:[::1]:1", True, False, None, [], [1, 2],
                                [255, 255, 255], {}, {"a": 1}, 1e-320, 2**63, -(2**63) - 1, "1e3", [math.nan])


def gen_config(rng: random.Random) -> bytes:
    """The shipped vehicle file and profiles mutated as text (a token, a byte, a line dropped or repeated), or
    JSON overrides of real keys (and unknown ones) with values of every wrong type and size."""
    seeds = config_seeds()
    r = rng.random()
    if r < 0.35:
        over: dict[str, Any] = {}
        for _ in range(rng.randint(1, 4)):
            path = list(rng.choice(_config_keys()))
            if rng.random() < 0.1:
                path[-1] += "_typo"
            if rng.random() < 0.05:
                path = path[:-1]
            d = over
            for p in path[:-1]:
                d = d.setdefault(p, {})
                if not isinstance(d, dict):
                    break
            else:
                d[path[-1]] = copy.deepcopy(rng.choice(_CFG_VALUES)) if rng.random() < 0.7 else rng.uniform(-1e4, 1e4)
        return json.dumps(over).encode()
    data = rng.choice(seeds)
    if r < 0.75:
        for _ in range(rng.randint(1, 3)):
            data = bytes(mutate_token(rng, data))
    else:
        lines = data.split(b"\n")
        if rng.random() < 0.5 and len(lines) > 2:
            k = rng.randrange(1, len(lines))
            lines.insert(k, lines[rng.randrange(1, len(lines))]) if rng.random() < 0.5 else lines.pop(k)
            data = b"\n".join(lines)
        data = mutate(rng, data, seeds)
    if rng.random() < 0.01:
        data += b"\nx = " + b"[" * rng.choice((100, 5000)) + b"\n"
    return data


def run_params(data: bytes) -> Outcome:
    """Parameter values: a TOML parameter file through ``read_param_file`` and, accepted, over the config
    (``config_with_params``: a restart); ``--param NAME=VALUE`` items (``p:`` first) through
    ``parse_param_args`` and the same; ``ParamError`` (a ``ConfigError``) names the id, the value, the range."""
    _quiet_logs()
    try:
        if data.startswith(b"p:"):
            items = data[2:].decode("utf-8", "replace").split("\n")
            values = parse_param_args(items)
        else:
            path = _scratch("params.toml")
            path.write_bytes(data)
            values = read_param_file(path)
        table = ParamTable.from_config(_cfg())
        for pid, v in values.items():
            if pid in table:
                table.check(pid, v)
        config_with_params(_cfg(), values)
    except ConfigError as e:  # ParamError is one
        return _refused(e)
    return Outcome("ok", f"values={min(len(values), 2)}")


@cache
def param_seeds() -> list[bytes]:
    path = _scratch("seed_params.toml")
    write_param_file(path, ParamTable.from_config(_cfg()).values())
    full = path.read_bytes()
    return [full, b"HDG_KP = 0.7\nCID_ENABLE = 0\n", b"p:CID_DURATION_S=120\nhdg_kp=0.6",
            b"p:FS_GCS_ACTION=2\nDEP_PMAX_DEG=20"]


def gen_params(rng: random.Random) -> bytes:
    """Ids from the table with values on, beside and far off their bounds (the spec's own ``lo``/``hi`` and
    the float32 neighbours a ground station sends), in a parameter file or as ``--param`` items."""
    lines = []
    for _ in range(rng.randint(1, 4)):
        s = rng.choice(SPECS)
        pid = s.id if rng.random() < 0.9 else rng.choice((s.id.lower(), s.id + "X", "", "VEHICLE_MASS", "a.b"))
        cands: list[Any] = [math.nan, math.inf, -math.inf, 0, -1, 1, 0.5, 10**20, 10**400, 1e308, "1", True,
                            [1], 3.4e38]
        for b in (s.param_lo, s.param_hi):
            if b is not None:
                cands += [b, b * (1 + 2**-23), b * (1 - 2**-23), b + 1, b - 1, b + 1e-9]
        v = rng.choice(cands) if rng.random() < 0.8 else rng.uniform(-1e3, 1e3)
        if isinstance(v, float) and not math.isfinite(v):
            text = {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan")
        elif isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, list):
            text = "[1]"
        elif isinstance(v, str):
            text = '"1"'
        else:
            text = repr(v)
        lines.append(f"{pid} = {text}" if rng.random() < 0.6 else f"{pid}={text}")
    if rng.random() < 0.5:
        data = ("p:" + "\n".join(x.replace(" ", "") for x in lines)).encode()
    else:
        data = "\n".join(lines).encode()
    if rng.random() < 0.25:
        data = mutate(rng, data, param_seeds())
    return data


# --------------------------------------------------------------------------------------------------
# Tlogs: drivers/tlog.py read_tlog, app/replay.py load_run
# --------------------------------------------------------------------------------------------------


def run_tlog(data: bytes) -> Outcome:
    """A tlog through ``read_tlog(steps=True)``: the samples before the damage, a damaged stretch counted
    (``bad_records``) and a cut said (``truncated``), or ``TlogError`` naming the file and the place."""
    _quiet_logs()
    path = _scratch("run.tlog")
    path.write_bytes(data)
    try:
        c = read_tlog(path, steps=True)
    except TlogError as e:
        return _refused(e)
    moved = [k for k in ("bad_records", "truncated", "imu", "gps", "depth", "commands", "nav", "texts", "steps")
             if getattr(c, k)]
    return Outcome("counted" if c.bad_records or c.truncated else "ok", " ".join(moved))


def run_replay(data: bytes) -> Outcome:
    """A run's (damaged) log through ``load_run``, what ``hrc-auv replay`` does before replaying: ``ReplayError``
    says what is missing or unreadable; else the steps, the transitions and the parameter changes it found."""
    _quiet_logs()
    d = _scratch_dir() / "replay"
    d.mkdir(exist_ok=True)
    path = d / "run.tlog"
    path.write_bytes(data)
    try:
        inp = load_run(path)
    except ReplayError as e:
        return _refused(e)
    c = inp.contents
    moved = [k for k, v in (("bad_records", c.bad_records), ("truncated", c.truncated),
                            ("transitions", inp.transitions), ("param_changes", inp.param_changes)) if v]
    return Outcome("counted" if c.bad_records or c.truncated else "ok", " ".join(["steps", *moved]))


@cache
def golden_records() -> list[bytes]:
    """The golden log's records (a SITL flight, the app's recorder): the first 3000 (about two seconds of
    samples, estimates and commands), then every STATUSTEXT of the flight (transitions, events, notices)."""
    data = lzma.decompress(GOLDEN_TLOG.read_bytes())
    head: list[bytes] = []
    texts: list[bytes] = []
    start = 0
    scan = scan_tlog(data)
    for msgid, end in zip(scan.msgid.tolist(), scan.end.tolist(), strict=True):
        rec, start = data[start:end], end
        if msgid == mavlink.MAVLINK_MSG_ID_STATUSTEXT:
            texts.append(rec)
        elif len(head) < 3000:
            head.append(rec)
    return head + texts


@cache
def tlog_seeds() -> list[bytes]:
    recs = golden_records()
    body = recs[:3000]
    texts = recs[3000:]
    # short logs (a reader's cost is per record): a quarter of a second of samples, estimates and commands
    # with texts (transitions, parameter changes, notices) among them
    out = []
    for k in range(0, 3000, 150):
        out.append(b"".join(body[k:k + 150]) + b"".join(texts[(k // 150) * 5:(k // 150) * 5 + 5]))
    out.append(b"".join(body[:60]) + b"".join(texts))
    return out


def split_tlog(data: bytes) -> list[bytes]:
    out, start = [], 0
    for end in scan_tlog(data).end.tolist():
        out.append(data[start:end])
        start = end
    return out


def gen_tlog(rng: random.Random) -> bytes:
    """Short logs from the golden flight, damaged: bytes flipped (CRC put right half the time, so the reader
    meets impossible values, not just bad frames), records dropped, repeated, reordered, cut; timestamps
    broken."""
    seeds = tlog_seeds()
    data = rng.choice(seeds)
    recs = golden_records()
    r = rng.random()
    b = bytearray(data)
    if r < 0.3:  # whole records moved about
        for _ in range(rng.randint(1, 5)):
            i = rng.randrange(len(b))
            rec = rng.choice(recs)
            b[i:i] = rec if rng.random() < 0.8 else rec[:rng.randrange(len(rec))]
    elif r < 0.4:  # a timestamp broken
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(max(1, len(b) - 8))
            b[i:i + 8] = rng.choice((0, 2**64 - 1, 2**63, 1_704_067_200_000_000 - 1)).to_bytes(8, "big")
    else:
        for _ in range(rng.randint(1, 12)):
            i = rng.randrange(len(b))
            b[i] = rng.randrange(256) if rng.random() < 0.5 else b[i] ^ (1 << rng.randrange(8))
    data = bytes(b)
    if rng.random() < 0.2:
        data = mutate(rng, data, seeds)
    if rng.random() < 0.5:
        data = fix_mavlink_crcs(data)
    return data


def gen_replay(rng: random.Random) -> bytes:
    return gen_tlog(rng)


# --------------------------------------------------------------------------------------------------
# Sea-trial readers (tools.trials): a file in, its records or TrialInputError naming the file and where
# --------------------------------------------------------------------------------------------------


def _trial_outcome(read: Callable[[Path], Any], data: bytes, name: str) -> Outcome:
    path = _scratch(name)
    path.write_bytes(data)
    try:
        got = read(path)
    except TrialInputError as e:
        if not str(e).startswith(str(path)):
            raise ContractError(f"a refusal that does not name the file first: {e}") from None
        return _refused(e)
    skipped = sorted(k.split(":")[0] + ":" + re.sub(r"\d+", "#", k.split(":", 1)[1]) for k in got.skipped)
    return Outcome("counted" if skipped else "ok", " ".join(skipped))


def run_trial_mti(data: bytes) -> Outcome:
    """A raw Xbus capture through ``read_mti_capture`` (samples, counted rejects, or TrialInputError)."""
    return _trial_outcome(lambda p: read_mti_capture(p, rate_hz=100.0), data, "trial-mti.bin")


def run_trial_mti_text(data: bytes) -> Outcome:
    """An MTi recording through ``read_mti``: MT Manager's ASCII export (or, when the mutations left it no longer
    one, the Xbus reader's refusal of text), its lines counted or the file refused naming the line."""
    return _trial_outcome(lambda p: read_mti(p, rate_hz=100.0), data, "trial-mti.txt")


def run_trial_nmea(data: bytes) -> Outcome:
    """An NMEA log (a receive-time column or not) through ``read_nmea_log``."""
    return _trial_outcome(read_nmea_log, data, "trial-gps.nmea")


def run_trial_autopilot(data: bytes) -> Outcome:
    """An autopilot log through ``read_autopilot_log``: told apart by its content (a DataFlash .bin through
    DFReader, a CSV of commands, a tlog), each refused or counted in its own terms."""
    return _trial_outcome(lambda p: read_autopilot_log(p, load_config().links.autopilot), data, "trial-ap.log")


@cache
def trial_mti_seeds() -> list[bytes]:
    """The real MTi-300 packets as one capture, and an emulator's stretch with UtcTime and its configuration."""
    head = encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK, encode_output_configuration([(x, 100) for x in IMU_XDIS]))
    utc = struct.pack(">HBIHBBBBBB", 0x1010, 12, 500_000_000, 2024, 6, 1, 10, 0, 0, 0x07)
    frames = []
    for k in range(12):
        yaw = 0.05 * k
        s = ImuSample(t_s=k / 100.0, quat_wxyz=quat_from_euler_zyx(0.0, 0.0, yaw), roll_rad=0.0, pitch_rad=0.0,
                      heading_rad=yaw, gyro_frd_radps=(0.0, 0.0, 0.05), accel_frd_mps2=(0.0, 0.0, -9.81),
                      packet_counter=k)
        frames.append(encode_frame(MID.MT_DATA2, encode_imu_sample(s)[4:-1] + utc))
    return [b"".join(xbus_seeds()[:6]), head + b"".join(frames)]


@cache
def trial_mti_text_seeds() -> list[bytes]:
    """MT Manager exports: tab separated with the quaternion and UtcTime, comma separated with Euler angles and
    an NED free acceleration, and one with the coordinate system in its header and an ignored column."""
    head = "// Start Time: Unknown\n// Update Rate: 100.0Hz\n// Filter Profile: general (39.1)\n"
    tab = head + "\t".join(("PacketCounter", "SampleTimeFine", "UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day",
                            "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid", "Quat_q0", "Quat_q1", "Quat_q2",
                            "Quat_q3", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z", "StatusWord")) + "\n"
    for k in range(8):
        tab += "\t".join((f"{k:05d}", str(10_000_000 + 100 * k), str(10_000_000 * k), "2024", "6", "1", "10", "0",
                          "0", "7", "0.707107", "0.000000", "0.000000", f"{0.707107 - 0.01 * k:.6f}", "0.010000",
                          "-0.020000", "9.810000", "0.001000", "0.000000", f"{0.05 * k:.6f}", "3")) + "\n"
    csv = "PacketCounter,SampleTimeFine,Roll,Pitch,Yaw,FreeAcc_N,FreeAcc_E,FreeAcc_D,Mag_X,Mag_Y,Mag_Z\n"
    csv += "".join(f"{k},{65_535 * k},{0.5 * k:.4f},-1.2500,{170.0 + 3 * k:.4f},0.0100,0.0000,-0.0200,"
                   f"0.9,0.1,-0.3\n" for k in range(8))
    ned = ("// Coordinate system: NED\nPacketCounter;SampleTimeFine;Euler_X;Euler_Y;Euler_Z;Temperature\n"
           + "".join(f"{k};{4_294_967_000 + 100 * k};1.0;2.0;{-179.5 + k};21.5\n" for k in range(8)))
    return [tab.encode(), csv.encode(), ned.encode()]


@cache
def trial_nmea_seeds() -> list[bytes]:
    """gpsd capture stretches, plain and with a receive-time column (Unix seconds, ISO 8601)."""
    base = nmea_seeds()[:4]
    stamped = [b"".join(b"1717236000.125 " + ln for ln in base[0].splitlines(keepends=True)),
               b"".join(b"2024-06-01T10:00:00.5Z," + ln for ln in base[1].splitlines(keepends=True))]
    return [*base, *stamped]


@cache
def trial_autopilot_seeds() -> list[bytes]:
    """A CSV of commands, a DataFlash log (FMT, GPS time, RCOU, ATT) and a tlog of SERVO_OUTPUT_RAW."""
    csv_text = (b"# commands\nutc,rpm,rudder_deg,stern_plane_rad,thruster_on\n"
                b"2024-06-01T10:00:00Z,600,5,0,1\n2024-06-01T10:00:01.5Z,300,-5,0.02,1\n"
                b"2024-06-01T10:00:03Z,0,0,0,0\n")

    def fmt(type_id: int, name: str, form: str, cols: str, length: int) -> bytes:
        return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", type_id, length, name.encode(), form.encode(),
                                              cols.encode())

    df = bytearray(fmt(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", 89))
    df += fmt(130, "GPS", "QBIH", "TimeUS,Status,GMS,GWk", 18)
    df += fmt(131, "RCOU", "Q" + "H" * 14, "TimeUS," + ",".join(f"C{k}" for k in range(1, 15)), 39)
    df += fmt(132, "ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw", 35)
    for k in range(6):
        us = 5_000_000 + 100_000 * k
        df += b"\xa3\x95" + struct.pack("<BQBIH", 130, us, 3, 468_018_000 + 100 * k, 2316)
        df += b"\xa3\x95" + struct.pack("<BQ14H", 131, us, 1600, 1500, 1550, *([1500] * 11))
        df += b"\xa3\x95" + struct.pack("<BQ6f", 132, us, 0, 0, 0, 0, 0, 10.0 * k)
    ap = load_config().links.autopilot
    mav = mavlink.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    tlog = b"".join(struct.pack(">Q", 1_717_236_000_000_000 + 100_000 * k)
                    + mavlink.MAVLink_servo_output_raw_message(k, 0, *([1500 + 10 * k] * 8)).pack(mav)
                    for k in range(6))
    return [csv_text, bytes(df), tlog]


def gen_trial_mti(rng: random.Random) -> bytes:
    """A seed capture mutated; checksums put right half the time so the payloads reach the decoder."""
    data = mutate(rng, rng.choice(trial_mti_seeds()), trial_mti_seeds())
    return fix_xbus_checksums(data) if rng.random() < 0.5 else data


def gen_trial_mti_text(rng: random.Random) -> bytes:
    """A seed export with tokens (numbers, column names) replaced, or bytes mutated, lines cut or spliced."""
    data = rng.choice(trial_mti_text_seeds())
    if rng.random() < 0.6:
        for _ in range(1 + int(rng.expovariate(1.0))):
            data = bytes(mutate_token(rng, data))
        return data
    return mutate(rng, data, trial_mti_text_seeds())


def gen_trial_nmea(rng: random.Random) -> bytes:
    """A seed log with fields or bytes mutated (checksums put right half the time), lines cut or repeated."""
    data = rng.choice(trial_nmea_seeds())
    data = mutate_nmea_fields(rng, data) if rng.random() < 0.5 else mutate(rng, data, trial_nmea_seeds())
    return fix_nmea_checksums(data) if rng.random() < 0.5 else data


def gen_trial_autopilot(rng: random.Random) -> bytes:
    """A seed (CSV, DataFlash, tlog) with tokens or bytes mutated, records spliced or cut."""
    data = rng.choice(trial_autopilot_seeds())
    if data[:1] not in (b"\xa3", b"\x00") and rng.random() < 0.6:
        return bytes(mutate_token(rng, data, rng.randrange(len(data))))
    return mutate(rng, data, trial_autopilot_seeds())


def run_trial_tlog_scan(data: bytes) -> Outcome:
    """A ground station's tlog through ``read_autopilot_tlog``; when the compiled scan takes it (a clean file),
    its commands, yaw, counts, source and record offsets must be those of pymavlink's reader on it."""
    from tools.trials import readers  # the module, for its two tlog paths

    path = _scratch("trial-scan.tlog")
    path.write_bytes(data)
    pwm = load_config().links.autopilot
    fast = readers._tlog_clean_scan(path, data, pwm) if len(data) else None
    out = _trial_outcome(lambda p: readers.read_autopilot_tlog(p, pwm), data, "trial-scan.tlog")
    if fast is not None and fast.commands:
        slow_read = readers._tlog_clean_scan
        readers._tlog_clean_scan = lambda *_a: None  # type: ignore[assignment]
        try:
            slow = readers.read_autopilot_tlog(path, pwm)
        finally:
            readers._tlog_clean_scan = slow_read  # type: ignore[assignment]
        for f in ("commands", "yaw_t_s", "yaw_rad", "skipped", "source", "at", "yaw_at"):
            if repr(getattr(fast, f)) != repr(getattr(slow, f)):
                raise ContractError(f"the tlog scan's {f} differ from pymavlink's on a file the scan took as clean")
    return out


def _rising(values: Sequence[float], what: str) -> None:
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise ContractError(f"{what} placed out of order after the clock was followed")


def run_trial_gps_clock(data: bytes) -> Outcome:
    """An NMEA log whose epochs' times jump (forward, back, across midnight, a reset) through ``read_nmea_log``:
    refused naming the file and line, or fixes placed in order, every one of the log's timed fixes either
    placed or counted, every listed step at a line of the file."""
    got: list[Any] = []

    def read(p: Path) -> Any:
        got.append(read_nmea_log(p))
        return got[-1]

    out = _trial_outcome(read, data, "trial-clock.nmea")
    if got:
        log = got[0]
        _rising([f.t_s for f in log.fixes], "fixes")
        n_lines = len(data.splitlines())
        for where, _ in [*log.clock_steps, *[(w, 0) for _, w in log.rejects]]:
            m = re.fullmatch(r"line (\d+)", where)
            if m is not None and not 1 <= int(m[1]) <= n_lines:
                raise ContractError(f"a clock step named at {where} of a {n_lines}-line log")
    return out


def run_trial_ap_clock(data: bytes) -> Outcome:
    """A tlog whose records' times jump through ``read_autopilot_log``: refused naming the file and byte, or
    commands in order, each at a byte where a record starts (its 8-byte time, then a MAVLink start byte)."""
    got: list[Any] = []

    def read(p: Path) -> Any:
        got.append(read_autopilot_log(p, load_config().links.autopilot))
        return got[-1]

    out = _trial_outcome(read, data, "trial-clock.tlog")
    if got:
        log = got[0]
        _rising([c.t_s for c in log.commands], "commands")
        for at in [*log.at, *[w for w, _ in log.clock_steps]]:
            if not (at >= 0 and at + 8 < len(data)
                    and data[at + 8] in (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)):
                raise ContractError(f"a command or clock step said at byte {at}, where no record starts")
    return out


@cache
def trial_tlog_scan_seeds() -> list[bytes]:
    """A ground station's tlog: SERVO_OUTPUT_RAW (one without a mapped channel), ATTITUDE, ACTUATOR_OUTPUT_STATUS,
    another system's outputs and a HEARTBEAT, MAVLink 2 and 1; and one of ACTUATOR_OUTPUT_STATUS alone."""
    ap = load_config().links.autopilot
    mine = mavlink.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    other = mavlink.MAVLink(None, srcSystem=ap.target_sysid + 1, srcComponent=1)
    v1 = mavlink.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    full, status = bytearray(), bytearray()
    for k in range(8):
        us = 1_717_236_000_000_000 + 100_000 * k
        pwm = [1500 + 10 * k] * 16
        if k == 3:
            pwm[ap.rudder.channel - 1] = 0
        head = struct.pack(">Q", us)
        full += head + mavlink.MAVLink_servo_output_raw_message(k, 0, *pwm).pack(v1 if k == 5 else mine)
        full += head + mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 0.1 * k, 0.0, 0.0, 0.05).pack(mine)
        full += head + mavlink.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3).pack(other)
        act = [float(x) for x in pwm] + [0.0] * 16
        full += head + mavlink.MAVLink_actuator_output_status_message(us, 0xFF, act).pack(mine)
        status += head + mavlink.MAVLink_actuator_output_status_message(us, 0xFF, act).pack(mine)
    return [bytes(full), bytes(status)]


@cache
def trial_gps_clock_seeds() -> list[bytes]:
    """NMEA logs at 1 Hz: across midnight; a receiver's own clock before its fixes; a glitch an hour back."""
    def epochs(utc0: float, n: int, valid: bool = True) -> bytes:
        out = b""
        for k in range(n):
            fix = GpsFix(t_s=0.0, lat_deg=43.1 + 1e-5 * k, lon_deg=5.9, fix_quality=1 if valid else 0, num_sats=9,
                         hdop=0.9, speed_mps=1.5, course_deg=45.0, utc_time_s=(utc0 + k) % 86400.0)
            out += format_gga(fix) + format_rmc(fix, date(2024, 6, 1))
        return out

    return [epochs(86395.0, 10), epochs(54965.0, 3, valid=False) + epochs(36000.0, 6),
            epochs(36000.0, 4) + epochs(32400.0, 1) + epochs(36004.0, 4)]


@cache
def trial_ap_clock_seeds() -> list[bytes]:
    """Tlogs of SERVO_OUTPUT_RAW at 10 Hz: steady; with a 20 s gap; with one record an hour ahead."""
    ap = load_config().links.autopilot
    mav = mavlink.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)

    def tlog(times_s: list[float]) -> bytes:
        return b"".join(struct.pack(">Q", round((1_717_236_000.0 + t) * 1e6))
                        + mavlink.MAVLink_servo_output_raw_message(k, 0, *([1500 + k] * 8)).pack(mav)
                        for k, t in enumerate(times_s))

    steady = [0.1 * k for k in range(12)]
    return [tlog(steady), tlog([t + (20.0 if k >= 6 else 0.0) for k, t in enumerate(steady)]),
            tlog([t + (3600.0 if k == 4 else 0.0) for k, t in enumerate(steady)])]


def _shift_nmea_times(rng: random.Random, data: bytes) -> bytes:
    """Epochs' UTC times moved: from an epoch on by a jump (seconds to hours, either way), one epoch alone, or
    set to a receiver's reset (00:00:00 on); checksums put right."""
    lines = data.splitlines(keepends=True)
    at = rng.randrange(len(lines))
    jump = rng.choice((rng.uniform(-20.0, 20.0), rng.uniform(-43200.0, 43200.0), 86400.0 - 2.0, -1.0))
    alone = rng.random() < 0.4
    reset = rng.random() < 0.15
    out = []
    for k, ln in enumerate(lines):
        m = re.match(rb"(\$[A-Z]{2}(?:GGA|RMC),)(\d\d)(\d\d)(\d\d(?:\.\d+)?)(,.*)", ln, re.S)
        if m and k >= at and (not alone or k == at):
            u = int(m[2]) * 3600 + int(m[3]) * 60 + float(m[4])
            u = (float(k - at) if reset else u + jump) % 86400.0
            h, rem = divmod(u, 3600.0)
            mi, sec = divmod(rem, 60.0)
            ln = m[1] + b"%02d%02d%05.2f" % (int(h), int(mi), sec) + m[5]
        out.append(ln)
    return fix_nmea_checksums(b"".join(out))


def gen_trial_tlog_scan(rng: random.Random) -> bytes:
    """A seed tlog with bytes mutated, records spliced, cut or repeated; CRCs not put right (the scan and
    pymavlink must agree on which records check)."""
    return mutate(rng, rng.choice(trial_tlog_scan_seeds()), trial_tlog_scan_seeds())


def gen_trial_gps_clock(rng: random.Random) -> bytes:
    """A seed log with its times jumped (once or twice), sometimes mutated besides."""
    data = _shift_nmea_times(rng, rng.choice(trial_gps_clock_seeds()))
    if rng.random() < 0.5:
        data = _shift_nmea_times(rng, data)
    return mutate(rng, data, trial_gps_clock_seeds()) if rng.random() < 0.2 else data


def gen_trial_ap_clock(rng: random.Random) -> bytes:
    """A seed tlog whose records' 8-byte times are moved: from a record on or one alone, by milliseconds to
    days either way."""
    data = bytearray(rng.choice(trial_ap_clock_seeds()))
    stx = re.escape(bytes((mavlink.PROTOCOL_MARKER_V2,)))
    starts = [m.start() for m in re.finditer(rb"\x00\x06.{6}" + stx, bytes(data), re.S)]  # 2024's stamps, then STX
    if not starts:
        return bytes(data)
    at = rng.randrange(len(starts))
    jump = rng.choice((rng.uniform(-2.0, 2.0), rng.uniform(-3600.0, 3600.0), rng.uniform(-4e5, 4e5)))
    alone = rng.random() < 0.4
    for k, o in enumerate(starts):
        if k >= at and (not alone or k == at):
            us = struct.unpack(">Q", data[o:o + 8])[0] + round(jump * 1e6)
            data[o:o + 8] = struct.pack(">Q", max(us, 0))
    return bytes(data)


# --------------------------------------------------------------------------------------------------
# The table of surfaces
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Surface:
    name: str
    run: Callable[[bytes], Outcome]
    generate: Callable[[random.Random], bytes]
    seeds: Callable[[], list[bytes]]
    weight: float  # its share of the budget
    ext: str  # corpus file extension


def _gcs_seeds() -> list[bytes]:
    return [bytes((f,)) + s for f, s in zip((0, 3, 7, 23, 19), gcs_byte_seeds()[:5], strict=True)]


SURFACES: tuple[Surface, ...] = (
    Surface("xbus", run_xbus, gen_xbus, xbus_seeds, 246_000, "bin"),
    Surface("mti", run_xbus, gen_mti, xbus_seeds, 110_000, "bin"),
    Surface("nmea", run_nmea, gen_nmea, nmea_seeds, 170_000, "nmea"),
    Surface("gps", run_nmea, gen_gps, nmea_seeds, 60_000, "nmea"),
    Surface("gcs", run_gcs, gen_gcs, _gcs_seeds, 30_000, "mav"),
    Surface("gcs-bytes", run_gcs, gen_gcs_bytes, _gcs_seeds, 24_000, "mav"),
    Surface("autopilot", run_autopilot, gen_autopilot, lambda: [b"\x00" + s for s in gcs_byte_seeds()[:3]],
            80_000, "mav"),
    Surface("mission", run_mission, gen_mission, mission_seeds, 140_000, "plan"),
    Surface("config", run_config, gen_config, config_seeds, 14_000, "toml"),
    Surface("params", run_params, gen_params, param_seeds, 110_000, "toml"),
    Surface("tlog", run_tlog, gen_tlog, tlog_seeds, 12_000, "tlog"),
    Surface("replay", run_replay, gen_replay, tlog_seeds, 4_000, "tlog"),
    Surface("trial-mti", run_trial_mti, gen_trial_mti, trial_mti_seeds, 6_000, "bin"),
    Surface("trial-mti-text", run_trial_mti_text, gen_trial_mti_text, trial_mti_text_seeds, 6_000, "txt"),
    Surface("trial-nmea", run_trial_nmea, gen_trial_nmea, trial_nmea_seeds, 8_000, "nmea"),
    Surface("trial-autopilot", run_trial_autopilot, gen_trial_autopilot, trial_autopilot_seeds, 6_000, "log"),
    Surface("trial-tlog-scan", run_trial_tlog_scan, gen_trial_tlog_scan, trial_tlog_scan_seeds, 4_000, "tlog"),
    Surface("trial-gps-clock", run_trial_gps_clock, gen_trial_gps_clock, trial_gps_clock_seeds, 6_000, "nmea"),
    Surface("trial-ap-clock", run_trial_ap_clock, gen_trial_ap_clock, trial_ap_clock_seeds, 4_000, "tlog"),
)
BY_NAME = {s.name: s for s in SURFACES}

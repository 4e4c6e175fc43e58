"""NMEA 0183 codec for the GPS: checksum, GGA/RMC/VTG parsing, an incremental stream decoder, the
epoch combiner that builds one ``GpsFix`` per receiver epoch, and byte-exact encoders.

Why our own parser rather than pynmeagps 1.1.8 (installed, maintained): (1) the stream decoder must
never raise and must *count* what it rejects (bad checksum, truncated, malformed) for the decode tool
and the driver's health report; ``NMEAReader.parse`` raises ``NMEAParseError`` on a bad checksum and
its reader loop merges rejects into one error path; (2) the simulator must emit strings whose
formatting we choose (``hhmmss.ss``, zero-padded sats, fixed minute decimals) and pynmeagps' generator
formats fields its own way and fills unset fields with the wall-clock time, so
we need our own encoders anyway, and a parser written with them round-trips exactly; (3) only three
sentences are needed and a direct parser is several times faster (``hrc-auv bench nmea`` prints the
ratio). pynmeagps stays the independent reference in the tests and the bench.

Sentence layout (NMEA 0183 4.x; any talker: GP, GN, GL, GA, GB, BD, ...):

- ``$ttGGA,hhmmss.ss,ddmm.mmmm,N,dddmm.mmmm,E,q,ss,hdop,alt,M,sep,M,age,stn*CS``
- ``$ttRMC,hhmmss.ss,A,ddmm.mmmm,N,dddmm.mmmm,E,sog_kn,cog_deg,ddmmyy,magvar,E,mode[,navstatus]*CS``
- ``$ttVTG,cog_true,T,cog_mag,M,sog_kn,N,sog_kmh,K[,mode]*CS`` (and the pre-2.0 form without the
  unit letters, ``$ttVTG,cog_true,cog_mag,sog_kn,sog_kmh``)

The checksum is the XOR of every byte between ``$`` and ``*``, two upper-case hex digits, CR LF.

Stream accounting (``NmeaStreamDecoder``): a *sentence* is anything that starts with ``$``. It is
``good`` when its checksum matches and its fields parse; ``bad_checksum`` when the ``*hh`` does not
match; ``truncated`` when it is cut short: no complete ``*hh`` before whatever ends it (CR/LF, the
next ``$``, or the end of the stream); ``malformed`` when the checksum matches but a field of
GGA/RMC/VTG does not parse, the ``*`` is not followed by two hex digits, or the line is longer than
any receiver sends. Bytes outside sentences
are counted in ``garbage_bytes``. So ``sentences == good + bad_checksum + truncated + malformed``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from datetime import date
from typing import NamedTuple

from drivers.vocab.messages import GpsFix

KNOT_MPS = 1852.0 / 3600.0  # international knot
KMH_MPS = 1.0 / 3.6
# NMEA 0183 allows 82 characters; some multi-GNSS receivers exceed it (u-blox GSV with signal id), so be
# generous before declaring a line malformed.
MAX_SENTENCE_BYTES = 160

# GGA quality <-> RMC/VTG mode indicator (NMEA 2.3+). Mode M (manual input) has no GGA quality; it
# maps to 7, the GGA code for "manual input mode".
_QUALITY_TO_MODE = {0: "N", 1: "A", 2: "D", 3: "P", 4: "R", 5: "F", 6: "E", 7: "M", 8: "S"}
_MODE_TO_QUALITY = {v: k for k, v in _QUALITY_TO_MODE.items()}


# --------------------------------------------------------------------------------------------------
# Typed sentences. None marks an empty field (the receiver sent nothing there).
# NamedTuple rather than a frozen dataclass: immutable, typed, and about 3x cheaper to build, which is
# the dominant cost of decoding.
# --------------------------------------------------------------------------------------------------


class GgaSentence(NamedTuple):
    talker: str
    utc_time_s: float | None  # seconds since midnight UTC
    lat_deg: float | None
    lon_deg: float | None
    quality: int  # 0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, 6 dead reckoning, 8 simulation
    num_sats: int | None
    hdop: float | None
    alt_msl_m: float | None  # antenna altitude above mean sea level
    geoid_sep_m: float | None  # geoid height above the WGS84 ellipsoid
    dgps_age_s: float | None
    dgps_station: str | None


class RmcSentence(NamedTuple):
    talker: str
    utc_time_s: float | None
    status_valid: bool  # A = valid, V = warning
    lat_deg: float | None
    lon_deg: float | None
    speed_kn: float | None  # speed over ground
    course_deg: float | None  # track made good, true
    date: date | None
    magvar_deg: float | None  # magnetic variation, east positive
    mode: str | None  # NMEA 2.3 mode indicator: A, D, E, F, M, N, P, R, S
    nav_status: str | None  # NMEA 4.1


class VtgSentence(NamedTuple):
    talker: str
    course_true_deg: float | None
    course_mag_deg: float | None
    speed_kn: float | None
    speed_kmh: float | None
    mode: str | None


class OtherSentence(NamedTuple):
    """A sentence with a valid checksum that this codec does not decode (GSA, GSV, proprietary...)."""

    address: str  # e.g. "GPGSV", "PGRME"
    fields: tuple[str, ...]


Sentence = GgaSentence | RmcSentence | VtgSentence | OtherSentence


class NmeaFieldError(ValueError):
    """A field of a GGA/RMC/VTG sentence that does not parse; the message names the field."""


# --------------------------------------------------------------------------------------------------
# Checksum and field parsing
# --------------------------------------------------------------------------------------------------


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*`` (a plain loop measured faster than functools.reduce or
    folding the bytes as one big integer, for 70-byte sentences)."""
    c = 0
    for ch in body:
        c ^= ch
    return c


def _f(s: str, name: str) -> float | None:
    if not s:
        return None
    try:
        v = float(s)
    except ValueError:
        raise NmeaFieldError(f"{name}: {s!r} is not a number") from None
    if not math.isfinite(v):
        raise NmeaFieldError(f"{name}: {s!r} is not finite")
    return v


def _i(s: str, name: str) -> int | None:
    if not s:
        return None
    try:
        return int(s)
    except ValueError:
        raise NmeaFieldError(f"{name}: {s!r} is not an integer") from None


def _time(s: str) -> float | None:
    """``hhmmss[.sss]`` to seconds since midnight."""
    if not s:
        return None
    if len(s) < 6 or not s[:6].isdigit():
        raise NmeaFieldError(f"time: {s!r} is not hhmmss.ss")
    hh, mm = int(s[0:2]), int(s[2:4])
    try:
        ss = float(s[4:])
    except ValueError:
        raise NmeaFieldError(f"time: {s!r} is not hhmmss.ss") from None
    if hh > 23 or mm > 59 or not 0.0 <= ss < 61.0:  # 60.x: leap second
        raise NmeaFieldError(f"time: {s!r} out of range")
    return hh * 3600.0 + mm * 60.0 + ss


def _angle(value: str, hemi: str, deg_digits: int, name: str) -> float | None:
    """``ddmm.mmmm`` (lat) or ``dddmm.mmmm`` (lon) plus hemisphere to signed degrees."""
    if not value:
        return None
    dot = value.find(".")
    if dot < 0:
        dot = len(value)
    if dot < 3 or dot > deg_digits + 2 or not value[: dot - 2].isdigit():
        raise NmeaFieldError(f"{name}: {value!r} is not {'d' * deg_digits}mm.mmmm")
    deg = int(value[: dot - 2])
    try:
        minutes = float(value[dot - 2 :])
    except ValueError:
        raise NmeaFieldError(f"{name}: {value!r} is not {'d' * deg_digits}mm.mmmm") from None
    if not 0.0 <= minutes < 60.0:
        raise NmeaFieldError(f"{name}: minutes {minutes} out of range")
    v = deg + minutes / 60.0
    if hemi in ("S", "W"):
        v = -v
    elif hemi not in ("N", "E"):
        raise NmeaFieldError(f"{name}: hemisphere {hemi!r} is not N/S/E/W")
    if v > 90.0 * (deg_digits - 1) or v < -90.0 * (deg_digits - 1):  # 90 for lat, 180 for lon
        raise NmeaFieldError(f"{name}: {v} deg out of range")
    return v


def _date(s: str) -> date | None:
    if not s:
        return None
    if len(s) != 6 or not s.isdigit():
        raise NmeaFieldError(f"date: {s!r} is not ddmmyy")
    yy = int(s[4:6])
    # NMEA has two-digit years; GPS receivers exist since 1980, so 80-99 are 19xx.
    year = 1900 + yy if yy >= 80 else 2000 + yy
    try:
        return date(year, int(s[2:4]), int(s[0:2]))
    except ValueError:
        raise NmeaFieldError(f"date: {s!r} is not a calendar date") from None


def _pad(fields: list[str], n: int) -> list[str]:
    return fields + [""] * (n - len(fields)) if len(fields) < n else fields


def parse_gga(talker: str, f: list[str]) -> GgaSentence:
    """Fields after the address (``f[0]`` is the time)."""
    if len(f) < 9:
        raise NmeaFieldError(f"GGA: {len(f)} fields, at least 9 expected")
    f = _pad(f, 14)
    quality = _i(f[5], "quality")
    return GgaSentence(
        talker,
        _time(f[0]),
        _angle(f[1], f[2], 2, "latitude"),
        _angle(f[3], f[4], 3, "longitude"),
        0 if quality is None else quality,
        _i(f[6], "satellites"),
        _f(f[7], "hdop"),
        _f(f[8], "altitude"),
        _f(f[10], "geoid separation"),
        _f(f[12], "dgps age"),
        f[13] or None,
    )


def parse_rmc(talker: str, f: list[str]) -> RmcSentence:
    if len(f) < 9:
        raise NmeaFieldError(f"RMC: {len(f)} fields, at least 9 expected")
    f = _pad(f, 13)
    if f[1] not in ("A", "V", ""):
        raise NmeaFieldError(f"RMC status: {f[1]!r} is not A/V")
    magvar = _f(f[9], "magnetic variation")
    if magvar is not None and f[10] == "W":
        magvar = -magvar
    return RmcSentence(
        talker,
        _time(f[0]),
        f[1] == "A",
        _angle(f[2], f[3], 2, "latitude"),
        _angle(f[4], f[5], 3, "longitude"),
        _f(f[6], "speed"),
        _f(f[7], "course"),
        _date(f[8]),
        magvar,
        f[11] or None,
        f[12] or None,
    )


def parse_vtg(talker: str, f: list[str]) -> VtgSentence:
    # Without a fix some receivers (the BT-451 in the gpsd corpus) leave the unit letters empty too:
    # ``$GPVTG,,,,,,,,,N``. The field count and the mode still tell the NMEA 2.3 form.
    if len(f) >= 8 and f[1] in ("T", "") and f[3] in ("M", "") and f[5] in ("N", "") and f[7] in ("K", ""):
        f = _pad(f, 9)
        return VtgSentence(talker, _f(f[0], "course true"), _f(f[2], "course magnetic"),
                           _f(f[4], "speed knots"), _f(f[6], "speed km/h"), f[8] or None)
    if len(f) == 4:  # NMEA 1.x form without the unit letters
        return VtgSentence(talker, _f(f[0], "course true"), _f(f[1], "course magnetic"),
                           _f(f[2], "speed knots"), _f(f[3], "speed km/h"), None)
    raise NmeaFieldError(f"VTG: {len(f)} fields, neither the 8/9-field nor the 4-field form")


_PARSERS = {"GGA": parse_gga, "RMC": parse_rmc, "VTG": parse_vtg}


def parse_body(body: bytes) -> Sentence:
    """Parse the text between ``$`` and ``*`` (checksum already verified). Raises NmeaFieldError."""
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise NmeaFieldError("non-ASCII byte in the sentence") from None
    fields = text.split(",")
    address = fields[0]
    if len(address) == 5 and address[0] != "P":
        parser = _PARSERS.get(address[2:])
        if parser is not None:
            return parser(address[:2], fields[1:])
    if address[:1] == "P" and len(address) > 1 and not address.isalnum():
        # A proprietary sentence is the manufacturer's to lay out, and some put free text straight after
        # the address (SiRF: ``$PSRFTXTVersion GSW3.2.2...``): the address is the leading letters and
        # digits, the rest its fields.
        n = 1
        while n < len(address) and address[n].isascii() and address[n].isalnum():
            n += 1
        return OtherSentence(address[:n], tuple(text[n:].split(",")))
    if not address or not address.isalnum():
        raise NmeaFieldError(f"address {address!r} is not alphanumeric")
    return OtherSentence(address, tuple(fields[1:]))


def parse_sentence(line: bytes | str) -> Sentence:
    """Parse one complete sentence ``$...*hh`` (trailing CR LF optional). Raises NmeaFieldError on a bad
    checksum or field; use ``NmeaStreamDecoder`` for streams, which never raises."""
    try:
        raw = line.encode("ascii") if isinstance(line, str) else line
    except UnicodeEncodeError:
        raise NmeaFieldError("non-ASCII character in the sentence") from None
    raw = raw.strip()
    if not raw.startswith(b"$"):
        raise NmeaFieldError("sentence does not start with '$'")
    star = raw.rfind(b"*")
    if star < 0 or len(raw) - star != 3:
        raise NmeaFieldError("no '*hh' checksum at the end")
    body = raw[1:star]
    try:
        want = int(raw[star + 1 :], 16)
    except ValueError:
        raise NmeaFieldError(f"checksum {raw[star + 1:]!r} is not hex") from None
    got = nmea_checksum(body)
    if got != want:
        raise NmeaFieldError(f"bad checksum: sent {want:02X}, computed {got:02X}")
    return parse_body(body)


# --------------------------------------------------------------------------------------------------
# Stream decoder
# --------------------------------------------------------------------------------------------------

_HEX = frozenset(b"0123456789ABCDEFabcdef")


@dataclass
class NmeaCounters:
    sentences: int = 0
    good: int = 0
    bad_checksum: int = 0
    truncated: int = 0
    malformed: int = 0
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class NmeaStreamDecoder:
    """Incremental NMEA decoder: ``feed(bytes) -> list[Sentence]``; never raises on any input.

    Partial sentences are kept between calls; ``finish()`` ends the stream (a pending sentence that
    already has its ``*hh`` is accepted, anything else is counted as truncated). With
    ``keep_rejects=True`` each rejected sentence is appended to ``rejects`` as ``(reason, raw bytes)``
    (reason: ``bad_checksum``, ``truncated``, ``malformed: <why>``), for the decode tool."""

    def __init__(self, *, keep_rejects: bool = False) -> None:
        self.counters = NmeaCounters()
        self.keep_rejects = keep_rejects
        self.rejects: list[tuple[str, bytes]] = []
        self._buf = b""

    def _reject(self, reason: str, raw: bytes) -> None:
        if self.keep_rejects:
            self.rejects.append((reason, raw))

    def _line(self, raw: bytes, out: list[Sentence]) -> None:
        """One candidate ``$...`` without its terminator (ended by CR/LF, by the next ``$`` or by the end
        of the stream). Without a complete ``*hh`` it was cut short; with one, the checksum decides."""
        c = self.counters
        c.sentences += 1
        star = raw.rfind(b"*")
        # tolerate trailing spaces some receivers put before CR LF
        tail = raw[star + 1 :].rstrip(b" \t") if star >= 0 else b""
        if star < 0 or len(tail) < 2:
            c.truncated += 1
            self._reject("truncated", raw)
            return
        if len(tail) != 2 or tail[0] not in _HEX or tail[1] not in _HEX:
            c.malformed += 1
            self._reject("malformed: checksum field is not two hex digits", raw)
            return
        body = raw[1:star]
        if nmea_checksum(body) != int(tail, 16):
            c.bad_checksum += 1
            self._reject("bad_checksum", raw)
            return
        try:
            s = parse_body(body)
        except NmeaFieldError as e:
            c.malformed += 1
            self._reject(f"malformed: {e}", raw)
            return
        c.good += 1
        out.append(s)

    def feed(self, data: bytes) -> list[Sentence]:
        out: list[Sentence] = []
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        n = len(buf)
        pos = 0
        c = self.counters
        while pos < n:
            start = buf.find(b"$", pos)
            if start < 0:
                c.garbage_bytes += _garbage(buf, pos, n)
                pos = n
                break
            c.garbage_bytes += _garbage(buf, pos, start)
            # The sentence ends at the first CR/LF; a '$' before it means the sentence was cut. Every search
            # is bounded by the longest sentence, so a stream without line ends stays linear in time.
            lim = min(n, start + MAX_SENTENCE_BYTES + 2)
            lf = buf.find(b"\n", start, lim)
            cr = buf.find(b"\r", start, lf if lf >= 0 else lim)
            end = cr if cr >= 0 else lf
            nxt = buf.find(b"$", start + 1, end if end >= 0 else lim)
            if nxt >= 0:
                self._line(buf[start:nxt], out)
                pos = nxt
                continue
            if end < 0:
                if lim - start >= MAX_SENTENCE_BYTES + 2:
                    c.sentences += 1
                    c.malformed += 1
                    self._reject("malformed: no line end within the longest sentence", buf[start:lim])
                    pos = lim
                    continue
                pos = start  # keep the partial sentence for the next feed
                break
            if end - start > MAX_SENTENCE_BYTES:
                c.sentences += 1
                c.malformed += 1
                self._reject("malformed: longer than any receiver sends", buf[start:end])
            else:
                self._line(buf[start:end], out)
            pos = end + 1
        self._buf = buf[pos:] if pos < n else b""
        return out

    def finish(self) -> list[Sentence]:
        """End of stream: decode or count whatever partial sentence is pending."""
        out: list[Sentence] = []
        if self._buf:
            raw = self._buf.rstrip(b"\r\n")
            self._buf = b""
            if raw.startswith(b"$"):
                self._line(raw, out)
        return out


def _garbage(buf: bytes, a: int, b: int) -> int:
    """Bytes between sentences, line terminators (CR, LF) excepted: those are expected there."""
    if a >= b:
        return 0
    chunk = buf[a:b]
    return len(chunk) - chunk.count(b"\r") - chunk.count(b"\n")


# --------------------------------------------------------------------------------------------------
# Epoch combiner: GGA + RMC + VTG of one receiver epoch -> one GpsFix
# --------------------------------------------------------------------------------------------------


@dataclass
class _Epoch:
    utc_s: float | None = None
    t_s: float = math.nan  # navigation-timeline time of the epoch's first sentence
    gga: GgaSentence | None = None
    rmc: RmcSentence | None = None
    vtg: VtgSentence | None = None
    emitted: bool = False

    def types(self) -> frozenset[str]:
        return frozenset(n for n, s in (("GGA", self.gga), ("RMC", self.rmc), ("VTG", self.vtg)) if s)

    def has_position_sentence(self) -> bool:
        return self.gga is not None or self.rmc is not None

    def empty(self) -> bool:
        return self.gga is None and self.rmc is None and self.vtg is None


class GpsFixCombiner:
    """Merges the GGA, RMC and VTG a receiver sends for one epoch into one ``GpsFix``.

    Epochs are told apart by the UTC time in GGA/RMC (VTG has none and joins the open epoch). The
    combiner learns which of the three sentence types the receiver sends per epoch (the union over the
    last ``history`` closed epochs) and emits a fix as soon as the open epoch has all of them, so the
    fix is not held until the next epoch starts; an epoch that lacks one of them is emitted when the
    next epoch begins or at ``flush()``. Within an epoch the first sentence of each type wins (a
    multi-GNSS receiver may send GPGGA then GLGGA for the same epoch; ``duplicates`` counts the rest).

    Field sources: position from GGA (else RMC); altitude (MSL), quality, satellites, HDOP from GGA
    (without GGA: altitude and HDOP NaN, 0 satellites); speed and course from RMC (else VTG, knots
    before km/h). Without GGA, the quality comes from the RMC mode indicator; an RMC with status V
    (receiver warning) makes the fix quality 0 whatever GGA says, as gpsd does (a Garmin in simulator
    mode sends GGA quality 8 with RMC V). The fix's ``t_s`` is the ``t_s`` given with the epoch's first
    sentence: the caller's navigation-timeline reception time (see ``drivers.gps``).
    """

    def __init__(self, history: int = 8) -> None:
        self._open = _Epoch()
        self._closed_types: deque[frozenset[str]] = deque(maxlen=history)
        self.duplicates = 0
        self.fixes = 0

    def expected_types(self) -> frozenset[str]:
        out: frozenset[str] = frozenset()
        for t in self._closed_types:
            out |= t
        return out

    def push(self, sentence: Sentence, t_s: float) -> list[GpsFix]:
        """Add one decoded sentence received at navigation time ``t_s``; returns the fixes it completes
        (usually none or one; two when it both closes an incomplete epoch and completes the next)."""
        out: list[GpsFix] = []
        ep = self._open
        if isinstance(sentence, (GgaSentence, RmcSentence)):
            kind = "GGA" if isinstance(sentence, GgaSentence) else "RMC"
            utc = sentence.utc_time_s
            if ep.has_position_sentence():
                same = (utc is not None and ep.utc_s is not None and abs(utc - ep.utc_s) < 1e-3) or (
                    utc is None and ep.utc_s is None and kind not in ep.types())
                if not same:
                    self._close(out)
                    ep = self._open
            if ep.empty():
                ep.t_s = t_s
            if ep.utc_s is None:
                ep.utc_s = utc
            if kind == "GGA":
                if ep.gga is None:
                    ep.gga = sentence  # type: ignore[assignment]
                else:
                    self.duplicates += 1
            elif ep.rmc is None:
                ep.rmc = sentence  # type: ignore[assignment]
            else:
                self.duplicates += 1
        elif isinstance(sentence, VtgSentence):
            if ep.vtg is not None or ep.emitted:
                # a second VTG, or one after the epoch was complete: it opens the next epoch
                self._close(out)
                ep = self._open
            if ep.empty():
                ep.t_s = t_s
            ep.vtg = sentence
        else:
            return out
        if not ep.emitted and ep.has_position_sentence():
            expected = self.expected_types()
            if expected and expected <= ep.types():
                ep.emitted = True
                out.append(self._fix(ep))
        return out

    def flush(self) -> list[GpsFix]:
        """End of stream (or reconnect): emit the open epoch if it was not emitted yet."""
        out: list[GpsFix] = []
        self._close(out)
        return out

    def _close(self, out: list[GpsFix]) -> None:
        ep = self._open
        if not ep.empty():
            self._closed_types.append(ep.types())
            if not ep.emitted and ep.has_position_sentence():
                out.append(self._fix(ep))
        self._open = _Epoch()

    def _fix(self, ep: _Epoch) -> GpsFix:
        self.fixes += 1
        gga, rmc, vtg = ep.gga, ep.rmc, ep.vtg
        lat = lon = None
        if gga is not None and gga.lat_deg is not None and gga.lon_deg is not None:
            lat, lon = gga.lat_deg, gga.lon_deg
        elif rmc is not None and rmc.lat_deg is not None and rmc.lon_deg is not None:
            lat, lon = rmc.lat_deg, rmc.lon_deg
        if rmc is not None and not rmc.status_valid:
            quality = 0  # the receiver's own warning overrides a GGA quality (e.g. 6 dead reckoning, 8 sim)
        elif gga is not None:
            quality = gga.quality
        elif rmc is not None:
            quality = _MODE_TO_QUALITY.get(rmc.mode or "A", 1)
        else:
            quality = 0
        speed_mps = course = None
        if rmc is not None and rmc.speed_kn is not None:
            speed_mps = rmc.speed_kn * KNOT_MPS
        elif vtg is not None and vtg.speed_kn is not None:
            speed_mps = vtg.speed_kn * KNOT_MPS
        elif vtg is not None and vtg.speed_kmh is not None:
            speed_mps = vtg.speed_kmh * KMH_MPS
        if rmc is not None and rmc.course_deg is not None:
            course = rmc.course_deg
        elif vtg is not None:
            course = vtg.course_true_deg
        nan = math.nan
        return GpsFix(
            t_s=ep.t_s,
            lat_deg=nan if lat is None else lat,
            lon_deg=nan if lon is None else lon,
            alt_m=gga.alt_msl_m if gga is not None and gga.alt_msl_m is not None else nan,
            fix_quality=quality,
            num_sats=gga.num_sats if gga is not None and gga.num_sats is not None else 0,
            hdop=gga.hdop if gga is not None and gga.hdop is not None else nan,
            speed_mps=nan if speed_mps is None else speed_mps,
            course_deg=nan if course is None else course,
            utc_time_s=nan if ep.utc_s is None else ep.utc_s,
        )


def decode_fixes(data: bytes, t_s: float = math.nan) -> tuple[list[GpsFix], NmeaStreamDecoder]:
    """Decode a whole capture into fixes (``t_s`` = UTC seconds of day when ``t_s`` is NaN, since a
    capture has no navigation timeline). Returns the fixes and the decoder (for its counters)."""
    dec = NmeaStreamDecoder()
    comb = GpsFixCombiner()
    fixes: list[GpsFix] = []
    for s in [*dec.feed(data), *dec.finish()]:
        t = t_s
        if math.isnan(t) and isinstance(s, (GgaSentence, RmcSentence)) and s.utc_time_s is not None:
            t = s.utc_time_s
        fixes.extend(comb.push(s, t))
    fixes.extend(comb.flush())
    return fixes, dec


# --------------------------------------------------------------------------------------------------
# Encoders (for the simulator): exact integer rounding, so a value formatted with N decimals parses back
# to the nearest multiple of 10^-N.
# --------------------------------------------------------------------------------------------------


def wrap_sentence(body: str) -> bytes:
    """``$`` + body + ``*hh`` + CR LF."""
    b = body.encode("ascii")
    return b"$" + b + b"*%02X\r\n" % nmea_checksum(b)


def format_time(utc_time_s: float, decimals: int = 2) -> str:
    if not math.isfinite(utc_time_s):
        return ""
    scale = 10**decimals
    q = round(utc_time_s * scale) % (86400 * scale)
    secs, frac = divmod(q, scale)
    hh, rem = divmod(secs, 3600)
    mm, ss = divmod(rem, 60)
    return f"{hh:02d}{mm:02d}{ss:02d}" + (f".{frac:0{decimals}d}" if decimals else "")


def format_angle(value_deg: float, deg_digits: int, minute_decimals: int) -> tuple[str, str]:
    """Signed degrees to (``[d]ddmm.mmmmm``, hemisphere); NaN gives two empty fields."""
    if not math.isfinite(value_deg):
        return "", ""
    hemi = ("N", "S") if deg_digits == 2 else ("E", "W")
    scale = 10**minute_decimals
    q = round(abs(value_deg) * 60.0 * scale)  # in units of 10^-N minutes; carries 59.99999 -> 1 deg
    deg, rem = divmod(q, 60 * scale)
    mins, frac = divmod(rem, scale)
    text = f"{deg:0{deg_digits}d}{mins:02d}" + (f".{frac:0{minute_decimals}d}" if minute_decimals else "")
    return text, hemi[1] if value_deg < 0 and q > 0 else hemi[0]


def _num(v: float, decimals: int) -> str:
    return f"{v:.{decimals}f}" if math.isfinite(v) else ""


def format_gga(fix: GpsFix, *, talker: str = "GP", time_decimals: int = 2, minute_decimals: int = 5,
               alt_decimals: int = 2, geoid_sep_m: float = 0.0) -> bytes:
    """GGA from a fix: time, position, quality, satellites (2 digits), HDOP, MSL altitude, geoid sep."""
    lat, ns = format_angle(fix.lat_deg, 2, minute_decimals)
    lon, ew = format_angle(fix.lon_deg, 3, minute_decimals)
    quality = fix.fix_quality if lat and lon else 0
    return wrap_sentence(
        f"{talker}GGA,{format_time(fix.utc_time_s, time_decimals)},{lat},{ns},{lon},{ew},{quality},"
        f"{fix.num_sats:02d},{_num(fix.hdop, 2)},{_num(fix.alt_m, alt_decimals)},M,"
        f"{_num(geoid_sep_m, 2)},M,,")


def format_rmc(fix: GpsFix, day: date, *, talker: str = "GP", time_decimals: int = 2,
               minute_decimals: int = 5, speed_decimals: int = 3, course_decimals: int = 2) -> bytes:
    """RMC (NMEA 2.3, with the mode indicator) from a fix and the UTC date of the fix."""
    lat, ns = format_angle(fix.lat_deg, 2, minute_decimals)
    lon, ew = format_angle(fix.lon_deg, 3, minute_decimals)
    valid = fix.valid and bool(lat and lon)
    mode = _QUALITY_TO_MODE.get(fix.fix_quality, "A") if valid else "N"
    return wrap_sentence(
        f"{talker}RMC,{format_time(fix.utc_time_s, time_decimals)},{'A' if valid else 'V'},"
        f"{lat},{ns},{lon},{ew},{_num(fix.speed_mps / KNOT_MPS, speed_decimals)},"
        f"{_num(fix.course_deg, course_decimals)},{day:%d%m%y},,,{mode}")


def format_vtg(fix: GpsFix, *, talker: str = "GP", speed_decimals: int = 3, course_decimals: int = 2) -> bytes:
    """VTG (NMEA 2.3): true course, no magnetic course (no variation model), knots and km/h, mode."""
    mode = _QUALITY_TO_MODE.get(fix.fix_quality, "A") if fix.valid else "N"
    return wrap_sentence(
        f"{talker}VTG,{_num(fix.course_deg, course_decimals)},T,,M,"
        f"{_num(fix.speed_mps / KNOT_MPS, speed_decimals)},N,{_num(fix.speed_mps * 3.6, speed_decimals)},K,"
        f"{mode}")

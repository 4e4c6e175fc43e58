"""gpsd's NMEA regression corpus, fix by fix: 89 captures of real receivers (gpsd release 3.20,
``test/daemon``), each run through the driver's own decoding path and compared with the fixes gpsd
reports for it (``expected.json``, derived from gpsd's ``.log.chk`` by ``tests/support/gpsd_nmea_corpus.py``).

A fix is compared by its UTC time of day: ours are the valid fixes the driver emits (quality > 0 and a
position), gpsd's the epochs whose final TPV report has mode 2 or 3. Positions must agree within half a
unit of the last minute digit the receiver printed (the coarsest of the epoch's GGA/RMC), altitude
within half a unit of GGA's last digit where gpsd has a 3D fix.

Every disagreement is listed in ``DIFFERENCES`` under a named cause, epoch by epoch, and each cause has
a check that the epoch really is what the cause says (``_CHECKS``); the test fails when a difference
appears, disappears or changes cause. Why each cause is kept rather than fixed is in ``Cause``."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import pytest

from drivers.gps import GpsDevice
from drivers.nmea import NmeaCounters, NmeaFieldError, parse_sentence
from drivers.vocab.messages import GpsFix
from tests.support.gpsd_nmea_corpus import expected_fixes, sentence_time

CORPUS = Path(__file__).resolve().parent.parent / "data" / "nmea-gpsd-corpus"
EXPECTED = json.loads((CORPUS / "expected.json").read_text(encoding="utf-8"))
NAMES = sorted(EXPECTED["captures"])


class Cause(Enum):
    """Why gpsd and we disagree on an epoch; each is a deliberate choice of this driver."""

    CUT_AT_END = (
        "the capture ends before the sentence gpsd waits for to close the receiver's cycle, so gpsd never "
        "reports the last epoch; the driver emits the open epoch when the stream ends (the port going away)")
    GLL_ONLY = (
        "gpsd takes a fix from GLL; the driver decodes GGA and RMC only: GLL has no fix quality, satellite "
        "count or altitude, so an epoch carried by GLL alone gives no fix here")
    RECEIVER_SAYS_NO_FIX = (
        "the receiver marks the epoch invalid (GGA quality 0 or empty, no RMC with status A) and gpsd still "
        "reports the GGA's position as a 2D or 3D fix; the driver believes the receiver's own flag")
    SIMULATED = (
        "GGA quality 8 (simulator mode) with RMC status V: gpsd too says no fix for these epochs, except the "
        "first, whose last report (after GGA, GSA and Garmin's $PGRMZ, before it learned that GLL ends the "
        "cycle) has mode 3; the driver never takes a simulated position for a measurement")
    ZERO_SATELLITES = (
        "GGA quality 1 with 0 satellites used: gpsd drops the fix; the driver reports what the receiver "
        "says (the fix then carries 0 satellites, for the navigation filter's own gate)")
    NO_CHECKSUM = (
        "the receiver sends no '*hh' checksum (allowed before NMEA 2.0): gpsd accepts the sentences; the "
        "driver counts them as truncated, since without a checksum a cut or corrupted line cannot be told "
        "from a good one")
    FIELD_DOES_NOT_PARSE = (
        "a field of the sentence does not parse (an RMC date '2208-1' from a firmware's week-rollover bug): "
        "gpsd uses the rest, the driver rejects the sentence and counts it as malformed")
    UNREPORTED_EPOCH = (
        "gpsd sent no report stamped with the epoch's time, though it reported the epochs around it: it "
        "reports a cycle when the sentence it has learned to end the cycle arrives, so a cycle is lost "
        "while it learns or relearns that sentence, and a receiver that stamps one cycle with two times "
        "(GGA a second before RMC, a time jump mid-cycle) is reported under one of them; the driver tells "
        "epochs apart by their UTC time and emits each")
    POSITION_SOURCE = (
        "the GGA, GLL and RMC of one UTC second carry different positions (a chart plotter relaying two "
        "sources, its RMC a second behind); gpsd reports the last position sentence of its cycle, the "
        "driver the GGA's")
    TIME_STEPS_BACK = (
        "the receiver's clock steps back and repeats times with new positions; gpsd's last word on a "
        "repeated time is the second pass (a GLL, after which it reports mode 0), the driver's fix is the "
        "first pass's GGA")

    @property
    def reason(self) -> str:
        return self.value


# capture -> cause -> the epochs (UTC seconds of day; None: gpsd reported before any sentence with a time)
DIFFERENCES: dict[str, dict[Cause, tuple[float | None, ...]]] = {
    "ait250.log": {
        Cause.CUT_AT_END: (71380.0,),
    },
    "april6_2019.log": {
        Cause.FIELD_DOES_NOT_PARSE: (151.099,),
    },
    "bt451.log": {
        Cause.GLL_ONLY: (55504.5,),
        Cause.UNREPORTED_EPOCH: (55508.5,),
        Cause.CUT_AT_END: (52388.5,),
    },
    "bundg_zeus_9.log": {
        Cause.GLL_ONLY: (35404.0,),
        Cause.POSITION_SOURCE: (
            35256.0, 35257.0, 35258.0, 35259.0, 35262.0, 35263.0, 35283.0, 35296.0, 35297.0, 35301.0, 35302.0,
            35303.0, 35305.0, 35306.0, 35307.0, 35308.0, 35313.0, 35314.0, 35315.0, 35316.0, 35317.0,
            35318.0, 35319.0, 35323.0, 35324.0, 35325.0, 35326.0, 35327.0, 35330.0, 35331.0, 35332.0,
            35333.0, 35335.0, 35336.0, 35337.0, 35338.0, 35339.0, 35340.0, 35341.0, 35342.0, 35343.0,
            35344.0, 35345.0, 35346.0, 35347.0, 35349.0, 35350.0, 35351.0, 35352.0, 35353.0, 35354.0,
            35355.0, 35356.0, 35357.0, 35358.0, 35359.0, 35360.0, 35361.0, 35362.0, 35363.0, 35364.0,
            35365.0, 35366.0, 35367.0, 35368.0, 35370.0, 35371.0, 35372.0, 35373.0, 35374.0, 35375.0,
            35378.0, 35379.0, 35384.0, 35386.0, 35388.0, 35389.0, 35390.0, 35391.0, 35392.0, 35393.0,
            35394.0, 35395.0, 35396.0, 35398.0),
    },
    "ch-4701.log": {
        Cause.CUT_AT_END: (45300.0,),
    },
    "eXplorist210.log": {
        Cause.GLL_ONLY: (72379.295,),
    },
    "foretrex-201.log": {
        Cause.CUT_AT_END: (72016.0,),
    },
    "garmin-geko201.log": {
        Cause.SIMULATED: (78230.0,),
    },
    "garmin25lp.log": {
        Cause.ZERO_SATELLITES: (43406.0,),
    },
    "garmin38.log": {
        Cause.GLL_ONLY: (51734.0,),
    },
    "garmin48.log": {
        Cause.GLL_ONLY: (82391.0, 82393.0, 82395.0, 82397.0, 82413.0, 82415.0),
    },
    "gp-320fw-2019-03-28.log": {
        Cause.GLL_ONLY: (60316.99,),
        Cause.UNREPORTED_EPOCH: (60319.99,),
    },
    "gp-320fw-2019-04-06-overflow.log": {
        Cause.GLL_ONLY: (86243.02,),
        Cause.UNREPORTED_EPOCH: (86246.02,),
    },
    "gps-360.log": {
        Cause.CUT_AT_END: (8185.949,),
    },
    "gr601-w.log": {
        Cause.GLL_ONLY: (52371.0,),
    },
    "haicom-305N.log": {
        Cause.ZERO_SATELLITES: (35584.802,),
    },
    "hemi.log": {
        Cause.ZERO_SATELLITES: (
            70850.0, 70850.5, 70851.0, 70851.5, 70852.0, 70852.5, 70853.0, 70853.5, 70854.0, 70854.5, 70855.0,
            70855.5, 70856.0, 70856.5, 70857.0),
    },
    "hp58534a.log": {
        Cause.NO_CHECKSUM: (80689.0, 80690.0),
    },
    "humminbird-M37.log": {
        Cause.UNREPORTED_EPOCH: (70864.0,),
        Cause.TIME_STEPS_BACK: (70872.0, 70876.0),
    },
    "isync.log": {
        Cause.CUT_AT_END: (47730.0,),
    },
    "magellan315.log": {
        Cause.GLL_ONLY: (43704.758,),
    },
    "mtk-3301.log": {
        Cause.RECEIVER_SAYS_NO_FIX: (29674.59,),
    },
    "myguide-3100.log": {
        Cause.RECEIVER_SAYS_NO_FIX: (39027.8, 39028.8),
    },
    "neo-m8n.log": {
        Cause.GLL_ONLY: (62365.0,),
        Cause.CUT_AT_END: (62388.0,),
    },
    "pharos-360.log": {
        Cause.CUT_AT_END: (8193.948,),
    },
    "rst39.log": {
        Cause.UNREPORTED_EPOCH: (74492.1,),
    },
    "tn204.log": {
        Cause.UNREPORTED_EPOCH: (82909.0,),
    },
    "tr737A+.log": {
        Cause.RECEIVER_SAYS_NO_FIX: (26254.929,),
    },
    "ublox-lea-5h.log": {
        Cause.UNREPORTED_EPOCH: (31056.0,),
    },
    "venus634lp.log": {
        Cause.CUT_AT_END: (31838.0,),
    },
}


# --------------------------------------------------------------------------------------------------
# The capture, decoded by the driver's path
# --------------------------------------------------------------------------------------------------


@dataclass
class Sentences:
    """The capture's GGA/RMC/GLL lines by the time of day they print (raw text, parsed or not)."""

    by_time: dict[float, list[str]] = field(default_factory=lambda: defaultdict(list))
    sequence: list[float] = field(default_factory=list)  # times of GGA/RMC/GLL lines in capture order


@dataclass
class Run:
    name: str
    fixes: dict[float | None, GpsFix]  # our valid fixes by UTC time (ms)
    last_fix: float | None
    counters: NmeaCounters
    sentences: Sentences
    gpsd: dict[float | None, list]  # gpsd's fixes: t -> [t, lat, lon, alt, mode]
    gpsd_nofix: set[float | None]


def decode_like_the_driver(raw: bytes) -> tuple[list[GpsFix], NmeaCounters]:
    """Line by line through ``GpsDevice.on_data`` (the driver's path without the port), then ``on_loss``
    as when the port goes away; the line number stands in for the reception time."""
    dev = GpsDevice("serial:/dev/gps-corpus:4800", clock=lambda: math.nan)
    out: list[GpsFix] = []
    for i, line in enumerate(raw.splitlines(keepends=True)):
        out.extend(dev.on_data(line, float(i)))
    out.extend(dev.on_loss())
    assert dev.stats.unplaced_fixes == 0
    return out, dev.decoder.counters


def _key(utc_s: float) -> float | None:
    return None if math.isnan(utc_s) else round(utc_s, 3)


def _sentences(raw: bytes) -> Sentences:
    s = Sentences()
    for line in raw.decode("latin-1").splitlines():
        if not line.startswith("$") or line[3:6] not in ("GGA", "RMC", "GLL"):
            continue
        t = sentence_time(line)
        if t is None:
            continue
        s.by_time[t].append(line)
        s.sequence.append(t)
    return s


_RUNS: dict[str, Run] = {}


def run(name: str) -> Run:
    if name not in _RUNS:
        raw = (CORPUS / name).read_bytes()
        fixes, counters = decode_like_the_driver(raw)
        valid = {_key(f.utc_time_s): f for f in fixes if f.valid}
        exp = EXPECTED["captures"][name]
        _RUNS[name] = Run(name, valid, _key(fixes[-1].utc_time_s) if fixes else None, counters,
                          _sentences(raw), {f[0]: f for f in exp["fixes"]}, set(exp["nofix"]))
    return _RUNS[name]


def _fields(line: str) -> list[str]:
    return line.split("*", 1)[0].split(",")


def _minute_decimals(value: str) -> int:
    return len(value) - value.index(".") - 1 if "." in value else 0


def _tolerance_deg(lines: list[str]) -> float:
    """Half a unit of the coarsest last minute digit printed for the epoch, in degrees (+ gpsd's 1e-9)."""
    dec = []
    for ln in lines:
        f = _fields(ln)
        i = {"GGA": 2, "RMC": 3, "GLL": 1}[ln[3:6]]
        if len(f) > i and f[i]:
            dec.append(_minute_decimals(f[i]))
    return 0.5 * 10.0 ** -min(dec, default=0) / 60.0 + 1e-9


def compare(r: Run) -> dict[str, set[float | None]]:
    """The epochs where we and gpsd disagree: gpsd's fixes we lack, ours gpsd lacks, and common fixes
    whose position or altitude differ beyond what the receiver printed."""
    mismatched: set[float | None] = set()
    for t in set(r.fixes) & set(r.gpsd):
        ours, (_, lat, lon, alt, mode) = r.fixes[t], r.gpsd[t]
        lines = r.sentences.by_time.get(t, []) if t is not None else []
        tol = _tolerance_deg([ln for ln in lines if ln[3:6] != "GLL"])
        if abs(ours.lat_deg - lat) > tol or abs(ours.lon_deg - lon) > tol:
            mismatched.add(t)
        elif mode == 3 and alt is not None and math.isfinite(ours.alt_m):
            gga = [_fields(ln) for ln in lines if ln[3:6] == "GGA"]
            alt_dec = min((_minute_decimals(f[9]) for f in gga if len(f) > 9 and f[9]), default=0)
            if abs(ours.alt_m - alt) > 0.5 * 10.0**-alt_dec + 1e-4:
                mismatched.add(t)
    return {"missing": set(r.gpsd) - set(r.fixes), "extra": set(r.fixes) - set(r.gpsd), "mismatched": mismatched}


# --------------------------------------------------------------------------------------------------
# What each cause means, checked on the epoch
# --------------------------------------------------------------------------------------------------


def _lines(r: Run, t: float | None, *kinds: str) -> list[str]:
    return [ln for ln in r.sentences.by_time.get(t, []) if ln[3:6] in kinds] if t is not None else []


def _gga_quality(line: str) -> str:
    f = _fields(line)
    return f[6] if len(f) > 6 else ""


def _rmc_valid(line: str) -> bool:
    f = _fields(line)
    return len(f) > 2 and f[2] == "A"


def _check_cut_at_end(r: Run, t: float | None) -> bool:
    return t == r.last_fix and t not in r.gpsd and t not in r.gpsd_nofix


def _check_gll_only(r: Run, t: float | None) -> bool:
    return bool(_lines(r, t, "GLL")) and not _lines(r, t, "GGA", "RMC")


def _check_receiver_says_no_fix(r: Run, t: float | None) -> bool:
    gga = _lines(r, t, "GGA")
    return bool(gga) and all(_gga_quality(g) in ("", "0") for g in gga) and not any(
        _rmc_valid(m) for m in _lines(r, t, "RMC"))


def _check_simulated(r: Run, t: float | None) -> bool:
    gga, rmc = _lines(r, t, "GGA"), _lines(r, t, "RMC")
    return bool(gga) and all(_gga_quality(g) == "8" for g in gga) and bool(rmc) and not any(map(_rmc_valid, rmc))


def _check_zero_satellites(r: Run, t: float | None) -> bool:
    return t in r.gpsd_nofix and r.fixes[t].num_sats == 0


def _check_no_checksum(r: Run, t: float | None) -> bool:
    lines = _lines(r, t, "GGA", "RMC")
    return bool(lines) and all("*" not in ln for ln in lines)


def _check_field_does_not_parse(r: Run, t: float | None) -> bool:
    lines = _lines(r, t, "GGA", "RMC")
    if not lines:
        return False
    for ln in lines:
        try:
            parse_sentence(ln.encode("latin-1"))
        except NmeaFieldError as e:
            if "checksum" in str(e):
                return False
        else:
            return False
    return True


def _check_unreported_epoch(r: Run, t: float | None) -> bool:
    if t is None or t == r.last_fix or t in r.gpsd or t in r.gpsd_nofix or not _lines(r, t, "GGA", "RMC"):
        return False
    # reported epochs before and after it in the capture (a capture may jump in time, so not by time)
    seq = r.sentences.sequence
    at = seq.index(t)
    reported = set(r.gpsd) | r.gpsd_nofix
    return any(x in reported for x in seq[:at]) and any(x in reported for x in seq[at + 1:])


def _check_position_source(r: Run, t: float | None) -> bool:
    """Our position is the epoch's GGA's (its RMC's when it has no GGA); gpsd's is that of a GLL or RMC
    stamped t or t + 1 s."""
    assert t is not None
    tol = _tolerance_deg(r.sentences.by_time[t])
    ours = [parse_sentence(g.encode("latin-1")) for g in _lines(r, t, "GGA") or _lines(r, t, "RMC")]
    others = []
    for ln in _lines(r, t, "GLL", "RMC") + _lines(r, round(t + 1.0, 3), "GLL", "RMC"):
        f = _fields(ln)
        i = 1 if ln[3:6] == "GLL" else 3
        others.append((_deg(f[i], f[i + 1]), _deg(f[i + 2], f[i + 3])))
    gpsd_lat, gpsd_lon = r.gpsd[t][1], r.gpsd[t][2]
    return any(abs(g.lat_deg - r.fixes[t].lat_deg) < 1e-12 for g in ours) and any(  # type: ignore[union-attr]
        abs(a - gpsd_lat) <= tol and abs(b - gpsd_lon) <= tol for a, b in others)


def _deg(value: str, hemi: str) -> float:
    dot = value.index(".")
    v = int(value[: dot - 2]) + float(value[dot - 2 :]) / 60.0
    return -v if hemi in ("S", "W") else v


def _check_time_steps_back(r: Run, t: float | None) -> bool:
    if t not in r.gpsd_nofix or t is None:
        return False
    seen = [i for i, x in enumerate(r.sentences.sequence) if x == t]
    return len(seen) > 1 and seen[-1] - seen[0] > 3 and _lines(r, t, "GLL") != []


_CHECKS: dict[Cause, tuple[str, Callable[[Run, float | None], bool]]] = {
    Cause.CUT_AT_END: ("extra", _check_cut_at_end),
    Cause.GLL_ONLY: ("missing", _check_gll_only),
    Cause.RECEIVER_SAYS_NO_FIX: ("missing", _check_receiver_says_no_fix),
    Cause.SIMULATED: ("missing", _check_simulated),
    Cause.ZERO_SATELLITES: ("extra", _check_zero_satellites),
    Cause.NO_CHECKSUM: ("missing", _check_no_checksum),
    Cause.FIELD_DOES_NOT_PARSE: ("missing", _check_field_does_not_parse),
    Cause.UNREPORTED_EPOCH: ("extra", _check_unreported_epoch),
    Cause.POSITION_SOURCE: ("mismatched", _check_position_source),
    Cause.TIME_STEPS_BACK: ("extra", _check_time_steps_back),
}


# --------------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------------


def test_the_corpus_is_gpsd_release_3_20_with_89_captures() -> None:
    assert EXPECTED["source"]["commit"] == "7b3550d027102a3c0b48db5391b20a55cff84e28"
    assert len(NAMES) == 89
    assert sorted(p.name for p in CORPUS.glob("*.log")) == NAMES
    assert sum(len(c["fixes"]) for c in EXPECTED["captures"].values()) > 1500


@pytest.mark.parametrize("name", NAMES)
def test_capture_fixes_agree_with_gpsd_or_differ_as_listed(name: str) -> None:
    r = run(name)
    c = r.counters
    assert c.sentences == c.good + c.bad_checksum + c.truncated + c.malformed
    found = compare(r)
    listed: dict[str, set[float | None]] = {"missing": set(), "extra": set(), "mismatched": set()}
    for cause, times in DIFFERENCES.get(name, {}).items():
        side, check = _CHECKS[cause]
        for t in times:
            assert check(r, t), f"{name} {t}: not a case of {cause.name}"
            listed[side].add(t)
    assert found == listed, f"{name}: found {found}, listed {listed}"


def test_every_cause_is_used_and_59_captures_agree_exactly() -> None:
    used = {cause for causes in DIFFERENCES.values() for cause in causes}
    assert used == set(Cause)
    assert (len(NAMES) - len(DIFFERENCES), len(DIFFERENCES)) == (59, 30)


def test_corpus_totals() -> None:
    """1522 fixes from gpsd, 1534 from the driver, 1414 the same epoch at the same position (1400 of them to
    gpsd's 1e-9 deg, the rest within the receiver's printed digits: gpsd took a coarser RMC)."""
    gpsd = ours = same = 0
    for name in NAMES:
        r = run(name)
        gpsd, ours = gpsd + len(r.gpsd), ours + len(r.fixes)
        same += len((set(r.gpsd) & set(r.fixes)) - compare(r)["mismatched"])
    assert (gpsd, ours, same) == (1522, 1534, 1414)


def test_differences_are_real_epochs_of_the_capture() -> None:
    """A listed epoch is one of ours or one of gpsd's: no cause can hide behind a time that is in neither."""
    for name, causes in DIFFERENCES.items():
        r = run(name)
        for times in causes.values():
            for t in times:
                assert t in r.fixes or t in r.gpsd, (name, t)


def test_gpsd_final_word_per_epoch_as_the_generator_derives_it() -> None:
    """GIVEN lines of gpsd 3.20 ``.chk`` files (eXplorist 210: a TPV without ``time`` after a GLL; Garmin 48:
    GGA, then ``$PGRMZ`` whose altitude in feet gpsd puts in the next TPV), WHEN reduced to fixes, THEN the
    untimed TPV belongs to the GLL's epoch, an epoch's last TPV decides, its altitude is not PGRMZ's, and a
    final mode 1 lands in ``nofix``."""
    chk = "\n".join([
        "$GPGLL,5313.2228,N,00634.4228,E,200619.295,A*35",
        '{"class":"TPV","mode":2,"lat":53.220380000,"lon":6.573713333,"magvar":2.0}',
        "$GPGGA,225308,4527.458,S,16709.165,E,1,05,2.1,14.7,M,1.1,M,,*53",
        '{"class":"TPV","mode":2,"time":"2021-01-20T22:53:08.000Z","lat":-45.4576,"lon":167.1527}',
        '{"class":"TPV","mode":3,"time":"2021-01-20T22:53:08.000Z","lat":-45.457633333,"lon":167.152750000,'
        '"altHAE":15.800,"altMSL":14.700,"alt":14.700}',
        "$PGRMZ,48,f,3*27",
        '{"class":"TPV","mode":3,"time":"2021-01-20T22:53:08.000Z","lat":-45.457633333,"lon":167.152750000,'
        '"altHAE":15.457,"altMSL":14.630,"alt":14.630}',
        '{"class":"SKY","satellites":[]}',
        "$GPRMC,225310,V,4527.458,S,16709.165,E,000.0,094.5,060601,024.1,E*73",
        '{"class":"TPV","mode":1,"time":"2021-01-20T22:53:10.000Z"}',
    ])
    got = expected_fixes(chk)
    assert got == {"fixes": [[72379.295, 53.22038, 6.573713333, None, 2],
                             [82388.0, -45.457633333, 167.15275, 14.7, 3]],
                   "nofix": [82390.0]}

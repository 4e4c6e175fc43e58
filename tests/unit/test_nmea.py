"""NMEA codec: the eight real gpsd captures decode to what gpsd reports; corrupt lines are skipped and
counted; the encoders round-trip; random bytes never break the stream decoder.

How gpsd's ``.log.chk`` pairs TPV reports with sentences (worked out from the files): the ``.chk`` is
the sentences gpsd accepted, in capture order, each followed by the JSON reports it triggered. gpsd
accumulates one fix per receiver cycle; while it is still learning a receiver's cycle it reports after
almost every sentence, later only after the sentence it learned ends the cycle (u-blox: GBS, SiRF: RMC,
Garmin: GLL), so one epoch's final state is usually reported *after* sentences we do not decode. A
report carries the epoch's UTC ``time`` once gpsd has a date (never, for a receiver whose RMC says V).
So the reference for our fix of epoch T is: among the TPV lines between the first GGA/RMC stamped T and
the first GGA/RMC stamped otherwise, those with no ``time`` or ``time`` = T; the last of them is gpsd's
final word on the epoch (its ``mode`` >= 2 with a ``lat`` means a fix). Dates are not compared: gpsd's
regression dates are skewed by its GPS-week-rollover handling (``2030-03-03`` for a 2010 capture).

Tolerances follow what gpsd prints: lat/lon with 9 decimals (1e-9 deg), altitude 3 decimals, speed
3 decimals in m/s, track 4 decimals. One field is taken from elsewhere: gpsd replaces GGA's altitude by
Garmin's proprietary ``$PGRMZ`` (feet) when it follows, so the altitude reference is the last TPV of
the epoch not triggered by ``$PGRMZ``.

One documented divergence: gpsd reports no fix for a GGA with quality 1 but 0 satellites used (the
Garmin 25LP's first epoch after acquisition); we report what the receiver says (quality 1, 0 sats)."""

from __future__ import annotations

import io
import json
import math
from datetime import date
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pynmeagps import NMEAReader

from drivers.nmea import (
    KNOT_MPS,
    GgaSentence,
    GpsFixCombiner,
    NmeaFieldError,
    NmeaStreamDecoder,
    OtherSentence,
    RmcSentence,
    VtgSentence,
    decode_fixes,
    format_angle,
    format_gga,
    format_rmc,
    format_time,
    format_vtg,
    nmea_checksum,
    parse_sentence,
    wrap_sentence,
)
from drivers.vocab.messages import GpsFix

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

DATA = Path(__file__).resolve().parent.parent / "data" / "nmea"
LOGS = sorted(p.name for p in DATA.glob("*.log"))


def test_the_eight_captures_are_present() -> None:
    assert len(LOGS) == 8, f"tests/data/nmea holds {LOGS}"


def _tod(iso: str) -> float:
    """``2019-04-12T00:39:56.000Z`` -> seconds of the day."""
    hh, mm, ss = iso[11:-1].split(":")
    return int(hh) * 3600 + int(mm) * 60 + float(ss)


def _gpsd_epochs(chk: Path) -> dict[float | None, list[tuple[dict, str]]]:
    """Epoch UTC (None: sentences without time) -> [(TPV, address of the sentence that triggered it)]."""
    epochs: dict[float | None, list[tuple[dict, str]]] = {}
    current: float | str | None = "before any epoch"
    trigger = ""
    for line in chk.read_text(encoding="latin-1").splitlines():
        if line.startswith("$"):
            trigger = line[1:6]
            try:
                s = parse_sentence(line)
            except NmeaFieldError:
                continue
            if isinstance(s, (GgaSentence, RmcSentence)) and s.utc_time_s != current:
                current = s.utc_time_s
                epochs.setdefault(current, [])
        elif line.startswith("{") and not isinstance(current, str):
            report = json.loads(line)
            if report["class"] != "TPV":
                continue
            t = report.get("time")
            if t is None or (current is not None and abs(_tod(t) - current) < 1e-3):
                epochs[current].append((report, trigger))
    return epochs


def _gpsd_has_fix(tpv: dict) -> bool:
    return tpv.get("mode", 0) >= 2 and "lat" in tpv


@pytest.mark.parametrize("name", LOGS)
def test_capture_decodes_to_gpsd_reports(name: str) -> None:
    fixes, _ = decode_fixes((DATA / name).read_bytes())
    epochs = _gpsd_epochs(DATA / (name + ".chk"))
    assert fixes, f"{name}: no fix decoded"
    compared = divergences = 0
    for i, fix in enumerate(fixes):
        key = None if math.isnan(fix.utc_time_s) else fix.utc_time_s
        refs = epochs.get(key, [])
        if not refs:
            # gpsd said nothing about this epoch: only the capture's last (cut before gpsd's cycle end)
            # or an invalid one may be like that
            assert i == len(fixes) - 1 or not fix.valid, f"{name} {key}: valid fix, no gpsd report"
            continue
        final = refs[-1][0]
        if _gpsd_has_fix(final) != fix.valid:
            assert not _gpsd_has_fix(final) and fix.num_sats == 0, (
                f"{name} {key}: ours valid={fix.valid} q={fix.fix_quality}, gpsd {final}")
            divergences += 1
            continue
        if not fix.valid:
            continue
        compared += 1
        alt_ref = [r for r, trig in refs if trig != "PGRMZ"][-1]
        if "time" in final:
            assert fix.utc_time_s == pytest.approx(_tod(final["time"]), abs=1e-3)
        assert fix.lat_deg == pytest.approx(final["lat"], abs=1e-9), f"{name} {key} lat"
        assert fix.lon_deg == pytest.approx(final["lon"], abs=1e-9), f"{name} {key} lon"
        if "alt" in alt_ref:
            assert fix.alt_m == pytest.approx(alt_ref["alt"], abs=5e-4), f"{name} {key} alt"
        # speed and track: present exactly when gpsd has them, and equal at its printed resolution
        assert math.isfinite(fix.speed_mps) == ("speed" in final), f"{name} {key} speed presence"
        if "speed" in final:
            assert fix.speed_mps == pytest.approx(final["speed"], abs=5e-4 + 1e-9), f"{name} {key} speed"
        assert math.isfinite(fix.course_deg) == ("track" in final), f"{name} {key} track presence"
        if "track" in final:
            assert fix.course_deg == pytest.approx(final["track"], abs=5e-5 + 1e-9), f"{name} {key} track"
    # both ways: every epoch gpsd calls a fix is one of ours (none missed, none invented)
    gpsd_fix_epochs = {k for k, refs in epochs.items() if refs and _gpsd_has_fix(refs[-1][0])}
    ours = {f.utc_time_s for f in fixes if f.valid}
    assert gpsd_fix_epochs <= ours, f"{name}: gpsd fixes we missed: {sorted(gpsd_fix_epochs - ours)}"
    assert compared == len(gpsd_fix_epochs)
    assert divergences <= 1


@pytest.mark.parametrize("name", LOGS)
def test_capture_accepts_exactly_the_sentences_gpsd_accepted(name: str) -> None:
    """The .chk echoes the sentences gpsd accepted; the garmin48 capture has one cut GSV line."""
    raw = (DATA / name).read_bytes()
    dec = NmeaStreamDecoder(keep_rejects=True)
    dec.feed(raw)
    dec.finish()
    chk = [ln for ln in (DATA / (name + ".chk")).read_text(encoding="latin-1").splitlines() if ln.startswith("$")]
    log = [ln for ln in raw.decode("latin-1").splitlines() if ln.startswith("$")]
    c = dec.counters
    assert c.good == len(chk)
    assert c.sentences == len(log)
    assert c.sentences == c.good + c.bad_checksum + c.truncated + c.malformed
    assert sorted(r.decode("latin-1") for _, r in dec.rejects) == sorted(set(log) - set(chk))
    if name == "garmin48.log":
        assert (c.truncated, c.bad_checksum) == (1, 0)


def test_pynmeagps_agrees_on_every_real_gga_and_rmc() -> None:
    """An independent parser on the same sentences: same position, speed and time."""
    n = 0
    for name in LOGS:
        for line in (DATA / name).read_bytes().splitlines():
            if not line.startswith(b"$") or line[3:6] not in (b"GGA", b"RMC"):
                continue
            try:
                ours = parse_sentence(line)
            except NmeaFieldError:
                continue
            theirs = NMEAReader.parse(line + b"\r\n")
            assert isinstance(ours, (GgaSentence, RmcSentence))
            if ours.lat_deg is not None:
                assert float(theirs.lat) == pytest.approx(ours.lat_deg, abs=1e-8), line
                assert float(theirs.lon) == pytest.approx(ours.lon_deg, abs=1e-8), line
            if isinstance(ours, RmcSentence) and ours.speed_kn is not None:
                assert float(theirs.spd) == pytest.approx(ours.speed_kn, abs=1e-9), line
            n += 1
    assert n > 300


def test_corrupted_lines_are_skipped_and_counted() -> None:
    """GIVEN the SiRF capture (59 epochs of GPGGA, GLGGA, GNRMC) with two RMC lines hit by a bit error,
    one GPGGA cut mid-line and line noise between sentences, WHEN decoded, THEN each defect is counted in
    its own counter, the damaged epochs keep what survived, and every other fix is unchanged."""
    raw = (DATA / "sirfstarv-nmea.log").read_bytes()
    clean, _ = decode_fixes(raw)
    lines = raw.split(b"\n")
    rmc = [i for i, ln in enumerate(lines) if ln.startswith(b"$GNRMC")]
    gga = [i for i, ln in enumerate(lines) if ln.startswith(b"$GPGGA")]
    for i in (rmc[10], rmc[20]):
        ln = bytearray(lines[i])
        ln[10] = ord("9") if ln[10] != ord("9") else ord("8")  # one digit of the time field
        lines[i] = bytes(ln)
    cut = gga[30]
    lines[cut] = lines[cut][: len(lines[cut]) // 2]  # the line ends without its '*hh'

    corrupted = b"\n".join(lines)
    noisy = corrupted.replace(b"$GLGGA", b"\x00\xff noise \x07$GLGGA", 5)
    fixes, dec = decode_fixes(noisy)
    c = dec.counters
    assert (c.bad_checksum, c.truncated, c.malformed) == (2, 1, 0)
    assert c.good == 367 - 3
    assert c.garbage_bytes >= 5 * len(b"\x00\xff noise \x07")
    assert len(fixes) == len(clean) == 59
    damaged = {clean[10].utc_time_s, clean[20].utc_time_s, clean[30].utc_time_s}
    for a, b in zip(fixes, clean, strict=True):
        assert a.utc_time_s == b.utc_time_s
        assert a.lat_deg == pytest.approx(b.lat_deg, abs=1e-12)  # GLGGA / GPGGA carry the position
        if a.utc_time_s in damaged:
            continue
        assert a == b
    no_rmc = [f for f in fixes if f.utc_time_s in (clean[10].utc_time_s, clean[20].utc_time_s)]
    assert all(math.isnan(f.speed_mps) for f in no_rmc)


# ----------------------------------------------------------------------------------------------------
# Sentences and checksum
# ----------------------------------------------------------------------------------------------------


def test_checksum_and_parse_of_the_textbook_gga() -> None:
    line = b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
    assert nmea_checksum(line[1:-3]) == 0x47
    s = parse_sentence(line)
    assert isinstance(s, GgaSentence)
    assert s.talker == "GP"
    assert s.utc_time_s == 12 * 3600 + 35 * 60 + 19
    assert s.lat_deg == pytest.approx(48 + 7.038 / 60, abs=1e-12)
    assert s.lon_deg == pytest.approx(11 + 31.0 / 60, abs=1e-12)
    assert (s.quality, s.num_sats, s.hdop, s.alt_msl_m, s.geoid_sep_m) == (1, 8, 0.9, 545.4, 46.9)
    assert (s.dgps_age_s, s.dgps_station) == (None, None)
    with pytest.raises(NmeaFieldError, match="bad checksum"):
        parse_sentence(line[:-2] + b"48")


def test_any_talker_and_both_vtg_forms() -> None:
    gn = parse_sentence(wrap_sentence("GNRMC,003956.00,A,4552.65403,S,17030.00668,E,0.025,,120419,,,A,V"))
    assert isinstance(gn, RmcSentence)
    assert gn.talker == "GN" and gn.lat_deg < 0 and gn.course_deg is None and gn.nav_status == "V"
    assert gn.date == date(2019, 4, 12)
    gl = parse_sentence(wrap_sentence("GLGGA,020935.000,4404.1351,N,12118.8556,W,1,02,0.9,1123.9,M,-19.6,M,,0000"))
    assert isinstance(gl, GgaSentence) and gl.talker == "GL" and gl.lon_deg < 0
    new = parse_sentence(wrap_sentence("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A"))
    old = parse_sentence(wrap_sentence("GPVTG,054.7,034.4,005.5,010.2"))
    assert isinstance(new, VtgSentence) and isinstance(old, VtgSentence)
    assert new[1:5] == old[1:5] == (54.7, 34.4, 5.5, 10.2)
    assert new.mode == "A" and old.mode is None
    other = parse_sentence(b"$PGRMZ,-30,f,2*04")
    assert other == OtherSentence("PGRMZ", ("-30", "f", "2"))


def test_vtg_without_a_fix_and_empty_unit_letters_is_a_vtg() -> None:
    """GIVEN the BT-451's VTG before its first fix (u-blox 4/5 receivers in the gpsd corpus send it too),
    every field empty but the mode, WHEN parsed, THEN it is a VTG with nothing in it, not a malformed
    line: gpsd accepts it, and counting it as malformed would report a sound receiver as faulty."""
    line = b"$GPVTG,,,,,,,,,N*30"  # tests/data/nmea-gpsd-corpus/bt451.log
    s = parse_sentence(line)
    assert s == VtgSentence("GP", None, None, None, None, "N")
    dec = NmeaStreamDecoder()
    assert dec.feed(line + b"\r\n") == [s]
    assert (dec.counters.good, dec.counters.malformed) == (1, 0)
    # a unit letter that is present must still be the right one
    with pytest.raises(NmeaFieldError, match="VTG"):
        parse_sentence(wrap_sentence("GPVTG,054.7,X,034.4,M,005.5,N,010.2,K,A"))


def test_proprietary_free_text_after_the_address_is_kept_not_malformed() -> None:
    """GIVEN SiRF's version banner, free text straight after ``$PSRFTXT`` with a valid checksum, WHEN
    parsed, THEN it is an OtherSentence (address = the leading letters and digits), as gpsd takes it; a
    standard sentence with a broken address is still malformed."""
    line = b"$PSRFTXTVersion GSW3.2.2_3.1.00.12-SDK003P1.01a *78"  # blumax-gps009.log
    s = parse_sentence(line)
    assert s == OtherSentence("PSRFTXTVersion", (" GSW3.2.2_3.1.00.12-SDK003P1.01a ",))
    with pytest.raises(NmeaFieldError, match="not alphanumeric"):
        parse_sentence(wrap_sentence("GP GSA,A,3"))


def test_a_non_ascii_text_line_is_a_field_error_not_a_crash() -> None:
    with pytest.raises(NmeaFieldError, match="non-ASCII"):
        parse_sentence("$GPTXT,01,01,02,Empf\u00e4nger*00")


@pytest.mark.parametrize("body, why", [
    ("GPGGA,1235x9,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", "time"),
    ("GPGGA,123519,4807.038,Q,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", "hemisphere"),
    ("GPGGA,123519,4867.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", "minutes"),
    ("GPGGA,123519,4807.038,N,01131.000,E,1,eight,0.9,545.4,M,46.9,M,,", "satellites"),
    ("GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,311324,020.3,E", "date"),
    ("GPRMC,225446,X,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E", "status"),
    ("GPVTG,054.7,T,034.4", "VTG"),
])
def test_malformed_fields_are_named_and_counted(body: str, why: str) -> None:
    with pytest.raises(NmeaFieldError, match=why):
        parse_sentence(wrap_sentence(body))
    dec = NmeaStreamDecoder(keep_rejects=True)
    assert dec.feed(wrap_sentence(body)) == []
    assert dec.counters.malformed == 1 and dec.counters.good == 0
    assert why in dec.rejects[0][0]


def test_stream_decoder_keeps_partials_across_feeds_and_counts_the_cut_tail() -> None:
    data = wrap_sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") * 3
    dec = NmeaStreamDecoder()
    out = []
    for i in range(len(data)):  # one byte at a time
        out += dec.feed(data[i : i + 1])
    assert len(out) == 3 and dec.counters.good == 3
    assert dec.feed(data[:20]) == []
    assert dec.finish() == []
    assert dec.counters.truncated == 1
    # a sentence complete with its checksum but no CR LF before the end is still accepted
    one = data[: len(data) // 3]
    assert dec.feed(one[:-2]) == []
    assert len(dec.finish()) == 1


def test_a_line_longer_than_any_receiver_is_malformed_and_does_not_hide_the_next() -> None:
    good = wrap_sentence("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K,A")
    dec = NmeaStreamDecoder()
    out = dec.feed(b"$GPTXT," + b"A" * 500 + b"\r\n" + good + b"$" + b"B" * 400 + good)
    assert len(out) == 2
    assert dec.counters.malformed == 2


# ----------------------------------------------------------------------------------------------------
# Combiner
# ----------------------------------------------------------------------------------------------------


def _epoch(k: int, *, rmc_valid: bool = True) -> list[bytes]:
    t = f"0000{k:02d}.00"
    return [
        wrap_sentence(f"GPGGA,{t},4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
        wrap_sentence(f"GPRMC,{t},{'A' if rmc_valid else 'V'},4807.038,N,01131.000,E,022.4,084.4,230394,,,A"),
        wrap_sentence("GPVTG,084.4,T,,M,022.4,N,041.5,K,A"),
    ]


def _push_all(comb: GpsFixCombiner, lines: list[bytes], t_s: float) -> list[list[GpsFix]]:
    return [comb.push(parse_sentence(ln), t_s) for ln in lines]


def test_combiner_learns_the_epoch_and_then_emits_at_its_last_sentence() -> None:
    comb = GpsFixCombiner()
    first = _push_all(comb, _epoch(1), 10.0)
    assert first == [[], [], []]  # the receiver's sentence set is not known yet
    second = _push_all(comb, _epoch(2), 11.0)
    assert [len(x) for x in second] == [1, 0, 1]  # epoch 1 when epoch 2 starts, epoch 2 at its VTG
    f1, f2 = second[0][0], second[2][0]
    assert (f1.t_s, f1.utc_time_s, f2.t_s, f2.utc_time_s) == (10.0, 1.0, 11.0, 2.0)
    assert f2.speed_mps == pytest.approx(22.4 * KNOT_MPS) and f2.course_deg == 84.4
    assert (f2.alt_m, f2.num_sats, f2.hdop, f2.fix_quality) == (545.4, 8, 0.9, 1)
    assert comb.flush() == []  # already emitted


def test_combiner_rmc_warning_overrides_gga_and_duplicates_are_counted() -> None:
    comb = GpsFixCombiner()
    lines = _epoch(1, rmc_valid=False)
    lines.insert(1, wrap_sentence("GLGGA,000001.00,4807.038,N,01131.000,E,1,02,0.9,545.4,M,46.9,M,,"))
    _push_all(comb, lines, 0.0)
    (fix,) = comb.flush()
    assert fix.fix_quality == 0 and not fix.valid
    assert fix.num_sats == 8  # the first GGA of the epoch wins
    assert comb.duplicates == 1


def test_combiner_rmc_only_receiver_takes_quality_from_the_mode() -> None:
    comb = GpsFixCombiner()
    fixes: list[GpsFix] = []
    for k in range(3):
        fixes += comb.push(parse_sentence(wrap_sentence(
            f"GNRMC,0000{k:02d}.00,A,4552.65403,S,17030.00668,E,0.025,,120419,,,D,V")), float(k))
    fixes += comb.flush()
    assert [f.utc_time_s for f in fixes] == [0.0, 1.0, 2.0]
    assert all(f.fix_quality == 2 and f.valid for f in fixes)
    assert fixes[-1].lat_deg == pytest.approx(-(45 + 52.65403 / 60), abs=1e-12)


# ----------------------------------------------------------------------------------------------------
# Encoders
# ----------------------------------------------------------------------------------------------------

FIX = GpsFix(t_s=0.0, lat_deg=23.1536, lon_deg=-82.3589, alt_m=0.25, fix_quality=1, num_sats=8, hdop=1.2,
             speed_mps=1.5, course_deg=45.0, utc_time_s=36000.5)


def test_encoders_are_byte_exact() -> None:
    assert format_gga(FIX) == b"$GPGGA,100000.50,2309.21600,N,08221.53400,W,1,08,1.20,0.25,M,0.00,M,,*70\r\n"
    assert format_rmc(FIX, date(2024, 1, 1)) == (
        b"$GPRMC,100000.50,A,2309.21600,N,08221.53400,W,2.916,45.00,010124,,,A*45\r\n")
    assert format_vtg(FIX) == b"$GPVTG,45.00,T,,M,2.916,N,5.400,K,A*01\r\n"
    for s in (format_gga(FIX), format_rmc(FIX, date(2024, 1, 1)), format_vtg(FIX)):
        assert nmea_checksum(s[1:-5]) == int(s[-4:-2], 16)
        NMEAReader.parse(s)  # an independent parser accepts them (it raises on a bad checksum)


def test_encoders_round_trip_through_the_parser_and_the_combiner() -> None:
    comb = GpsFixCombiner()
    data = format_gga(FIX) + format_rmc(FIX, date(2024, 1, 1)) + format_vtg(FIX)
    dec = NmeaStreamDecoder()
    for s in dec.feed(data):
        comb.push(s, 7.0)
    (back,) = comb.flush()
    assert back.t_s == 7.0
    assert back.lat_deg == pytest.approx(FIX.lat_deg, abs=1e-5 / 60 / 2)
    assert back.lon_deg == pytest.approx(FIX.lon_deg, abs=1e-5 / 60 / 2)
    assert back.speed_mps == pytest.approx(FIX.speed_mps, abs=0.0005 * KNOT_MPS)
    assert (back.alt_m, back.num_sats, back.hdop, back.course_deg, back.utc_time_s) == (0.25, 8, 1.2, 45.0, 36000.5)
    assert back.fix_quality == 1


@given(lat=st.floats(-90, 90), lon=st.floats(-180, 180), utc=st.floats(0, 86399.99),
       speed=st.floats(0, 50), course=st.floats(0, 359.99), decimals=st.integers(0, 7))
@settings(max_examples=300, deadline=None)
def test_encoded_values_parse_back_to_the_formatted_resolution(lat: float, lon: float, utc: float,
                                                                 speed: float, course: float,
                                                                 decimals: int) -> None:
    fix = GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, utc_time_s=utc, speed_mps=speed, course_deg=course,
                 num_sats=9, hdop=0.8)
    gga = parse_sentence(format_gga(fix, minute_decimals=decimals, time_decimals=min(decimals, 3)))
    rmc = parse_sentence(format_rmc(fix, date(2024, 2, 29), minute_decimals=decimals))
    assert isinstance(gga, GgaSentence) and isinstance(rmc, RmcSentence)
    step_deg = 10.0 ** -decimals / 60.0
    for s in (gga, rmc):
        assert s.lat_deg == pytest.approx(lat, abs=step_deg / 2 + 1e-12)
        assert s.lon_deg == pytest.approx(lon, abs=step_deg / 2 + 1e-12)
    tstep = 10.0 ** -min(decimals, 3)
    assert abs((gga.utc_time_s - utc + 43200) % 86400 - 43200) <= tstep / 2 + 1e-9
    assert rmc.speed_kn * KNOT_MPS == pytest.approx(speed, abs=0.0005 * KNOT_MPS + 1e-12)
    assert rmc.course_deg == pytest.approx(course, abs=0.005 + 1e-12)


def test_angle_and_time_rounding_carry() -> None:
    assert format_angle(10.9999999999, 2, 5) == ("1100.00000", "N")  # 59.999999 min carries into the degree
    assert format_angle(-1e-12, 3, 5) == ("00000.00000", "E")  # rounds to zero: no negative zero
    assert format_angle(math.nan, 2, 5) == ("", "")
    assert format_time(86399.999, 2) == "000000.00"
    assert format_time(45296.125, 3) == "123456.125"


def test_missing_values_become_empty_fields() -> None:
    nofix = GpsFix(t_s=0.0, lat_deg=math.nan, lon_deg=math.nan, fix_quality=0)
    gga = parse_sentence(format_gga(nofix))
    rmc = parse_sentence(format_rmc(nofix, date(2024, 1, 1)))
    vtg = parse_sentence(format_vtg(nofix))
    assert isinstance(gga, GgaSentence) and gga.lat_deg is None and gga.utc_time_s is None and gga.quality == 0
    assert isinstance(rmc, RmcSentence) and not rmc.status_valid and rmc.mode == "N"
    assert isinstance(vtg, VtgSentence) and vtg.speed_kn is None and vtg.mode == "N"


# ----------------------------------------------------------------------------------------------------
# Property: random bytes with valid sentences spliced in
# ----------------------------------------------------------------------------------------------------

_REAL_SENTENCES = [
    ln + b"\r\n"
    for name in ("ublox-zed-f9p-nmea.log", "garmin17n.log", "foretrex-201.log")
    for ln in (DATA / name).read_bytes().splitlines()[:60]
    if ln.startswith(b"$")
]


# line noise: arbitrary bytes, bytes rich in the characters the framing looks at, and cut sentences
_JUNK = st.one_of(
    st.binary(max_size=120),
    st.text(alphabet="$*\r\n,.0123456789ABCDEFGNP", max_size=120).map(str.encode),
    st.sampled_from(_REAL_SENTENCES).flatmap(lambda s: st.integers(0, len(s) - 1).map(lambda k: s[:k])),
)


@given(
    parts=st.lists(st.tuples(_JUNK, st.sampled_from(_REAL_SENTENCES)), max_size=12),
    tail=st.binary(max_size=200),
    cuts=st.lists(st.integers(0, 4000), max_size=8),
)
@settings(max_examples=300, deadline=None)
def test_random_bytes_never_raise_and_every_spliced_sentence_is_recovered(
        parts: list[tuple[bytes, bytes]], tail: bytes, cuts: list[int]) -> None:
    stream = b"".join(junk + s for junk, s in parts) + tail
    dec = NmeaStreamDecoder()
    out = []
    last = 0
    for cut in [*sorted(c for c in cuts if c <= len(stream)), len(stream)]:
        out += dec.feed(stream[last:cut])
        last = cut
    out += dec.finish()
    want = [parse_sentence(s) for _, s in parts]
    it = iter(out)
    assert all(any(w == got for got in it) for w in want), "a spliced sentence was lost"
    c = dec.counters
    assert c.sentences == c.good + c.bad_checksum + c.truncated + c.malformed
    assert c.good == len(out)


def test_pynmeagps_reader_sees_the_same_stream_we_do() -> None:
    """Its reader skips what it cannot parse; on a clean capture both count the same sentences."""
    raw = (DATA / "ublox-zed-f9p-nmea.log").read_bytes()
    n_theirs = sum(1 for _ in NMEAReader(io.BytesIO(raw), quitonerror=0))
    dec = NmeaStreamDecoder()
    assert len(dec.feed(raw)) == n_theirs == 1015

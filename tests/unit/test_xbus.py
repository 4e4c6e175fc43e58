"""Xbus codec: byte-exact configuration frames, every MTData2 type in every precision and coordinate
system round-trips, the six real MTi-300 packets decode to MT Manager's values (and their orientation
agrees with their own accelerometer once converted to NED/FRD), and the stream decoder survives any
bytes while recovering every valid frame."""

from __future__ import annotations

import itertools
import json
import math
import random
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.vocab.messages import ImuSample
from drivers.xbus import (
    FLOAT_COMPONENTS,
    IMU_XDIS,
    INTEGER_FORMATS,
    MID,
    CoordSys,
    DataId,
    MtData2Packet,
    Precision,
    SampleTimeUnwrapper,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_mtdata2,
    decode_output_configuration,
    encode_frame,
    encode_imu_sample,
    encode_mtdata2,
    encode_mtdata2_packet,
    encode_output_configuration,
    imu_sample_from_mtdata2,
    imu_sample_to_mtdata2,
    mtdata2_as_dict,
    quat_local_s_to_ned_frd,
    vec_local_to_ned,
    xdi,
)

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

GOLDEN = Path(__file__).resolve().parent.parent / "data" / "xsens_mti300_golden_packets.json"


def _hex(s: str) -> bytes:
    return bytes.fromhex(s)


# --------------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("mid", "wire"), [
    (MID.WAKE_UP, "FA FF 3E 00 C3"),
    (MID.GO_TO_CONFIG, "FA FF 30 00 D1"),
    (MID.GO_TO_CONFIG_ACK, "FA FF 31 00 D0"),
    (MID.GO_TO_MEASUREMENT, "FA FF 10 00 F1"),
    (MID.REQ_DID, "FA FF 00 00 01"),
])
def test_configuration_frames_are_byte_exact(mid: MID, wire: str) -> None:
    assert encode_frame(mid) == _hex(wire)
    frames = XbusStreamDecoder().feed(_hex(wire))
    assert frames == [XbusFrame(mid, b"", 0xFF, 0)]


def test_extended_length_is_used_above_254_bytes() -> None:
    short = encode_frame(MID.MT_DATA2, bytes(254))
    assert short[:4] == _hex("FA FF 36 FE") and len(short) == 4 + 254 + 1
    long = encode_frame(MID.MT_DATA2, bytes(range(256)) + bytes(44))
    assert long[:6] == _hex("FA FF 36 FF 01 2C") and len(long) == 6 + 300 + 1
    for wire, n in ((short, 254), (long, 300)):
        assert sum(wire[1:]) % 256 == 0
        (f,) = XbusStreamDecoder().feed(wire)
        assert f.mid == MID.MT_DATA2 and len(f.data) == n and f.encode() == wire
    # an extended header announcing a short frame is still a valid frame (decoders must accept it)
    body = bytes((0xFF, 0x36, 0xFF, 0x00, 0x02, 7, 8))
    odd = b"\xfa" + body + bytes(((-sum(body)) & 0xFF,))
    assert XbusStreamDecoder().feed(odd) == [XbusFrame(0x36, b"\x07\x08", 0xFF, 0)]


def test_encode_frame_refuses_oversize_data() -> None:
    with pytest.raises(XbusError, match="exceed"):
        encode_frame(MID.MT_DATA2, bytes(70000))


def test_output_configuration_helpers() -> None:
    items = [(xdi(DataId.QUATERNION), 100), (xdi(DataId.RATE_OF_TURN, Precision.FP1632), 0xFFFF)]
    data = encode_output_configuration(items)
    assert data == _hex("20 10 00 64 80 22 FF FF")
    assert decode_output_configuration(data) == items
    with pytest.raises(XbusError, match="4-byte"):
        decode_output_configuration(data[:-1])


# --------------------------------------------------------------------------------------------------
# MTData2 packets: every type x precision x coordinate system
# --------------------------------------------------------------------------------------------------

_FLOAT_TYPES = sorted(FLOAT_COMPONENTS)


def _representable(values: list[float], p: Precision) -> tuple[float, ...]:
    """Values exactly carried by precision ``p`` (so the round trip must be exact)."""
    if p is Precision.FLOAT32:
        return tuple(struct.unpack(f"<{len(values)}f", struct.pack(f"<{len(values)}f", *values)))
    if p is Precision.FP1220:
        return tuple(round(v * 2**20) / 2**20 for v in values)
    if p is Precision.FP1632:
        return tuple(round(v * 2**32) / 2**32 for v in values)
    return tuple(values)


@pytest.mark.parametrize("coord", list(CoordSys))
@pytest.mark.parametrize("precision", list(Precision))
@pytest.mark.parametrize("data_id", _FLOAT_TYPES)
def test_float_types_round_trip_in_every_precision_and_frame(data_id: DataId, precision: Precision,
                                                            coord: CoordSys) -> None:
    rng = np.random.default_rng(int(data_id) + 16 * int(precision) + int(coord))
    n = FLOAT_COMPONENTS[data_id]
    x = xdi(data_id, precision, coord)
    assert x == int(data_id) | int(coord) | int(precision)
    for scale in (1e-6, 1.0, 1000.0):  # fp12.20 spans +-2048
        vals = _representable((rng.uniform(-2, 2, n) * scale).tolist(), precision)
        value = vals[0] if n == 1 else vals
        packet = encode_mtdata2_packet(x, value)
        assert packet[:2] == struct.pack(">H", x)
        assert packet[2] == n * {0: 4, 1: 4, 2: 6, 3: 8}[precision] == len(packet) - 3
        # through a whole frame and the stream decoder
        (frame,) = XbusStreamDecoder().feed(encode_frame(MID.MT_DATA2, packet))
        (p,) = decode_mtdata2(frame.data)
        assert p == MtData2Packet(x, value)
        assert (p.data_id, p.precision, p.coord) == (data_id, precision, coord)


@pytest.mark.parametrize("precision", [Precision.FP1220, Precision.FP1632])
def test_fixed_point_quantisation_is_half_an_lsb(precision: Precision) -> None:
    lsb = 2.0**-20 if precision is Precision.FP1220 else 2.0**-32
    x = xdi(DataId.ACCELERATION, precision)
    rng = np.random.default_rng(7)
    for _ in range(200):
        v = tuple(rng.uniform(-100, 100, 3).tolist())
        (p,) = decode_mtdata2(encode_mtdata2_packet(x, v))
        assert max(abs(a - b) for a, b in zip(p.value, v, strict=True)) <= 0.5 * lsb * (1 + 1e-9)


def test_fixed_point_wire_layout() -> None:
    # fp12.20: round(v * 2^20) as int32; fp16.32: 32-bit fraction first, then the 16-bit integer part
    acc1220 = xdi(DataId.ACCELERATION, Precision.FP1220)
    assert encode_mtdata2_packet(acc1220, (1.0, -0.5, 2047.0))[3:] == _hex("00100000 FFF80000 7FF00000")
    acc1632 = xdi(DataId.ACCELERATION, Precision.FP1632)
    assert encode_mtdata2_packet(acc1632, (1.0, -1.5, 0.25))[3:] == _hex(
        "00000000 0001  80000000 FFFE  40000000 0000")
    with pytest.raises(XbusError):
        encode_mtdata2_packet(acc1220, (4096.0, 0.0, 0.0))  # outside fp12.20
    with pytest.raises(XbusError):
        encode_mtdata2_packet(acc1632, (40000.0, 0.0, 0.0))  # outside fp16.32


@pytest.mark.parametrize("data_id", sorted(INTEGER_FORMATS))
def test_integer_types_round_trip(data_id: DataId) -> None:
    top = 0xFFFF if INTEGER_FORMATS[data_id] == ">H" else 0xFFFFFFFF
    for v in (0, 1, 0x1234 & top, top):
        (p,) = decode_mtdata2(encode_mtdata2_packet(int(data_id), v))
        assert p == MtData2Packet(int(data_id), v) and isinstance(p.value, int)
    with pytest.raises(XbusError, match="does not fit"):
        encode_mtdata2_packet(int(data_id), top + 1)


def test_payload_errors_are_named() -> None:
    with pytest.raises(XbusError, match="claims 16 bytes"):
        decode_mtdata2(_hex("20 10 10 3F 80 00 00"))
    with pytest.raises(XbusError, match=r"Quaternion\|Float32\|ENU .* has 12 bytes, expected 16"):
        decode_mtdata2(_hex("20 10 0C") + bytes(12))
    with pytest.raises(XbusError, match="stray"):
        decode_mtdata2(_hex("10 20"))
    # an XDI this codec does not know (UTC time) keeps its raw bytes
    (p,) = decode_mtdata2(_hex("10 10 03 01 02 03"))
    assert p == MtData2Packet(0x1010, b"\x01\x02\x03") and p.name == "0x1010"
    assert encode_mtdata2([p]) == _hex("10 10 03 01 02 03")


# --------------------------------------------------------------------------------------------------
# Real MTi-300 packets (MT Manager's decodes)
# --------------------------------------------------------------------------------------------------


def _golden() -> list[dict]:
    return json.loads(GOLDEN.read_text())["packets"]


@pytest.mark.parametrize("pkt", _golden(), ids=lambda p: p["name"])
def test_real_mti300_packets_decode_to_mt_manager_values(pkt: dict) -> None:
    wire = _hex(pkt["frame_hex"])
    payload = _hex(pkt["mtdata2_payload_hex"])
    dec = XbusStreamDecoder()
    (frame,) = dec.feed(wire)
    assert dec.counters.as_dict() == {"frames": 1, "good": 1, "bad_checksum": 0, "truncated": 0,
                                      "garbage_bytes": 0}
    assert frame.mid == MID.MT_DATA2 and frame.data == payload
    packets = decode_mtdata2(frame.data)
    got = mtdata2_as_dict(packets)
    ref = pkt["reference"]
    assert set(got) == set(ref)
    for name, want in ref.items():
        if isinstance(want, list):
            # MT Manager prints 8 decimals
            assert got[name] == pytest.approx(want, abs=5.1e-9), name
        elif name in ("PacketCounter", "SampleTimeFine", "StatusWord", "BaroPressure"):
            assert got[name] == want, name
        else:
            assert got[name] == pytest.approx(want, abs=5.1e-9), name
    # MT Manager lists the quaternion as Float|ENU: the device's default frame
    q = next(p for p in packets if p.data_id is DataId.QUATERNION)
    assert (q.precision, q.coord) == (Precision.FLOAT32, CoordSys.ENU)
    # re-encoding the decoded packets gives the captured bytes back
    assert encode_mtdata2(packets) == payload
    assert encode_frame(MID.MT_DATA2, payload) == wire


@pytest.mark.parametrize("pkt", [p for p in _golden() if "Acceleration" in p["reference"]
                                 and p["name"] != "ex5_high_intensity_shake"], ids=lambda p: p["name"])
def test_real_packets_orientation_agrees_with_their_accelerometer_in_ned_frd(pkt: dict) -> None:
    """Independent check of the ENU->NED and sensor->FRD conversions on real data: at rest the
    specific force in FRD is (g sin(theta), -g sin(phi) cos(theta), -g cos(phi) cos(theta)), so roll
    and pitch read from the converted accelerometer must match those of the converted quaternion."""
    packets = decode_mtdata2(_hex(pkt["mtdata2_payload_hex"]))
    s = imu_sample_from_mtdata2(packets, SampleTimeUnwrapper())
    fx, fy, fz = s.accel_frd_mps2
    roll_acc = math.atan2(-fy, -fz)
    pitch_acc = math.atan2(fx, math.hypot(fy, fz))
    assert math.degrees(abs(s.roll_rad - roll_acc)) < 0.5
    assert math.degrees(abs(s.pitch_rad - pitch_acc)) < 0.5
    assert s.t_s == pkt["reference"]["SampleTimeFine"] / 10_000
    assert s.packet_counter == pkt["reference"]["PacketCounter"]
    assert s.status_word == pkt["reference"]["StatusWord"]


def test_golden_file_is_the_shared_capture() -> None:
    shared = Path(__file__).resolve().parents[3] / "shared" / "data" / "xsens-mti300" / "golden_packets.json"
    if not shared.exists():
        pytest.skip(f"shared capture not found at {shared}; the copy in tests/data is used alone")
    assert json.loads(shared.read_text()) == json.loads(GOLDEN.read_text())


# --------------------------------------------------------------------------------------------------
# Frames and axes
# --------------------------------------------------------------------------------------------------


def _rot(q: tuple[float, ...]) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# rows: NED axes expressed in the local frame's axes (v_ned = A v_local)
_A_NED_FROM = {
    CoordSys.ENU: np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], float),
    CoordSys.NED: np.eye(3),
    CoordSys.NWU: np.diag([1.0, -1.0, -1.0]),
}
_S_TO_FRD = np.diag([1.0, -1.0, -1.0])  # sensor x forward, y left, z up


@pytest.mark.parametrize("coord", list(CoordSys))
def test_quaternion_conversion_matches_the_rotation_matrices(coord: CoordSys) -> None:
    """R(q_ned_frd) must equal A_ned_L R(q_LS) S_to_frd, computed with plain matrices."""
    rng = np.random.default_rng(int(coord))
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        want = _A_NED_FROM[coord] @ _rot(tuple(q)) @ _S_TO_FRD
        got = _rot(quat_local_s_to_ned_frd(tuple(q), coord))
        np.testing.assert_allclose(got, want, atol=1e-12)
        v = rng.normal(size=3)
        np.testing.assert_allclose(vec_local_to_ned(tuple(v), coord), _A_NED_FROM[coord] @ v, atol=0)


def _stf_packets(q: tuple[float, ...], coord: CoordSys) -> list[MtData2Packet]:
    return [MtData2Packet(xdi(DataId.SAMPLE_TIME_FINE), 0), MtData2Packet(xdi(DataId.QUATERNION,
                                                                              coord=coord), q)]


def test_known_orientations() -> None:
    # ENU identity: sensor x points east, z up -> heading 90 deg, level
    s = imu_sample_from_mtdata2(_stf_packets((1.0, 0.0, 0.0, 0.0), CoordSys.ENU), SampleTimeUnwrapper())
    assert (s.roll_rad, s.pitch_rad) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert s.heading_rad == pytest.approx(math.pi / 2, abs=1e-12)
    # NWU identity: x north, z up -> heading 0, level
    s = imu_sample_from_mtdata2(_stf_packets((1.0, 0.0, 0.0, 0.0), CoordSys.NWU), SampleTimeUnwrapper())
    assert (s.roll_rad, s.pitch_rad, s.heading_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # ENU, sensor yawed +30 deg (counter-clockwise from east) -> heading 60 deg
    h = math.radians(30) / 2
    s = imu_sample_from_mtdata2(_stf_packets((math.cos(h), 0, 0, math.sin(h)), CoordSys.ENU),
                                SampleTimeUnwrapper())
    assert math.degrees(s.heading_rad) == pytest.approx(60.0, abs=1e-9)
    # ENU, nose up 10 deg: rotation about sensor y (left) by -10 deg -> pitch +10 deg in FRD
    h = math.radians(-10) / 2
    s = imu_sample_from_mtdata2(_stf_packets((math.cos(h), 0, math.sin(h), 0), CoordSys.ENU),
                                SampleTimeUnwrapper())
    assert math.degrees(s.pitch_rad) == pytest.approx(10.0, abs=1e-9)


def _random_sample(rng: np.random.Generator, k: int) -> ImuSample:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return ImuSample(t_s=k / 100, quat_wxyz=tuple(q.tolist()), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                     gyro_frd_radps=tuple(rng.normal(0, 0.5, 3).tolist()),
                     accel_frd_mps2=tuple(rng.normal(0, 5, 3).tolist()),
                     free_accel_ned_mps2=tuple(rng.normal(0, 1, 3).tolist()),
                     mag_frd=tuple(rng.normal(0, 0.5, 3).tolist()), status_word=int(rng.integers(0, 2**32)),
                     packet_counter=k)


def _f32(v: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(v)}f", *v)


@pytest.mark.parametrize("coord", list(CoordSys))
def test_imu_sample_float32_wire_round_trip(coord: CoordSys) -> None:
    """Vectors cross a float32 wire bit for bit; the quaternion within float32 rounding (the ENU map mixes
    components by 1/sqrt2); and a sample already as the wire carries it is a fixed point: that is what
    makes the pty test bit-exact."""
    xdis = tuple(x | int(coord) if (x & 0xFFF0) in (DataId.QUATERNION, DataId.FREE_ACCELERATION) else x
                 for x in IMU_XDIS)
    rng = np.random.default_rng(3 + int(coord))
    for k in range(300):
        s = _random_sample(rng, k)
        wire = encode_imu_sample(s, xdis)
        (frame,) = XbusStreamDecoder().feed(wire)
        got = imu_sample_from_mtdata2(decode_mtdata2(frame.data), SampleTimeUnwrapper())
        for name in ("gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2", "mag_frd"):
            assert _f32(getattr(got, name)) == _f32(getattr(s, name)), name
        assert got.quat_wxyz == pytest.approx(s.quat_wxyz, abs=2.5e-7)
        if coord is not CoordSys.ENU:
            assert _f32(got.quat_wxyz) == _f32(s.quat_wxyz)
        assert (got.status_word, got.packet_counter, got.sample_time_fine) == (s.status_word, k, k * 100)
        assert got.t_s == pytest.approx(s.t_s, abs=1e-12)
        again = imu_sample_from_mtdata2(decode_mtdata2(encode_imu_sample(got, xdis)[4:-1]),
                                        SampleTimeUnwrapper())
        assert again == got


def test_euler_angles_give_the_same_orientation_as_the_quaternion() -> None:
    rng = np.random.default_rng(11)
    for k in range(50):
        s = _random_sample(rng, k)
        xq = [xdi(DataId.SAMPLE_TIME_FINE), xdi(DataId.QUATERNION, Precision.FLOAT64)]
        xe = [xdi(DataId.SAMPLE_TIME_FINE), xdi(DataId.EULER_ANGLES, Precision.FLOAT64)]
        a = imu_sample_from_mtdata2(imu_sample_to_mtdata2(s, xq), SampleTimeUnwrapper())
        b = imu_sample_from_mtdata2(imu_sample_to_mtdata2(s, xe), SampleTimeUnwrapper())
        np.testing.assert_allclose(_rot(a.quat_wxyz), _rot(b.quat_wxyz), atol=1e-9)
        assert (a.roll_rad, a.pitch_rad) == pytest.approx((b.roll_rad, b.pitch_rad), abs=1e-9)


def test_delta_q_and_delta_v_follow_the_rates() -> None:
    s = ImuSample(t_s=0.0, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                  gyro_frd_radps=(0.0, 0.0, 1.0), accel_frd_mps2=(1.0, 2.0, -9.81))
    dq, dv = imu_sample_to_mtdata2(s, [xdi(DataId.DELTA_Q), xdi(DataId.DELTA_V)], dt_s=0.01)
    assert dq.value == pytest.approx((math.cos(0.005), 0.0, 0.0, -math.sin(0.005)))  # r about down = -z_S
    assert dv.value == pytest.approx((0.01, -0.02, 0.0981))


def test_missing_time_or_orientation_is_refused() -> None:
    with pytest.raises(XbusError, match="SampleTimeFine"):
        imu_sample_from_mtdata2([MtData2Packet(xdi(DataId.QUATERNION), (1.0, 0.0, 0.0, 0.0))],
                                SampleTimeUnwrapper())
    with pytest.raises(XbusError, match="orientation"):
        imu_sample_from_mtdata2([MtData2Packet(xdi(DataId.SAMPLE_TIME_FINE), 5)], SampleTimeUnwrapper())
    with pytest.raises(XbusError, match="not carried"):
        imu_sample_to_mtdata2(_random_sample(np.random.default_rng(0), 0), [xdi(DataId.TEMPERATURE)])


def test_sample_time_unwrapper() -> None:
    u = SampleTimeUnwrapper()
    assert u.unwrap(2**32 - 200) == (2**32 - 200) / 1e4
    assert u.unwrap(2**32 - 100) == (2**32 - 100) / 1e4
    assert u.unwrap(0) == 2**32 / 1e4  # the u32 wrapped: time carries on
    assert u.unwrap(100) == (2**32 + 100) / 1e4
    assert u.wraps == 1
    # a device that restarted its clock: time holds, then carries on from there
    assert u.unwrap(50) == (2**32 + 100) / 1e4
    assert u.unwrap(150) == (2**32 + 200) / 1e4
    assert u.backward_jumps == 1


# --------------------------------------------------------------------------------------------------
# Stream decoder
# --------------------------------------------------------------------------------------------------


def _frames(n: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    return [encode_imu_sample(_random_sample(rng, k)) for k in range(n)]


def test_byte_by_byte_equals_all_at_once() -> None:
    wire = b"".join(_frames(20))
    a = XbusStreamDecoder()
    whole = a.feed(wire)
    b = XbusStreamDecoder()
    single = [f for i in range(len(wire)) for f in b.feed(wire[i : i + 1])]
    assert whole == single and len(whole) == 20
    assert a.counters == b.counters


def test_bad_checksum_is_skipped_and_counted() -> None:
    f = _frames(3)
    bad = bytearray(f[1])
    bad[20] ^= 0x01
    dec = XbusStreamDecoder(keep_rejects=True)
    out = dec.feed(f[0] + bytes(bad) + f[2]) + dec.finish()
    assert [o.encode() for o in out] == [f[0], f[2]]
    assert dec.counters.as_dict() == {"frames": 3, "good": 2, "bad_checksum": 1, "truncated": 0,
                                      "garbage_bytes": len(bad)}
    assert dec.rejects == [("bad_checksum", len(f[0]), bytes(bad))]


def test_truncated_frame_followed_by_a_good_one() -> None:
    f = _frames(3)
    cut = f[1][:30]
    dec = XbusStreamDecoder(keep_rejects=True)
    out = dec.feed(f[0] + cut + f[2]) + dec.finish()
    assert [o.encode() for o in out] == [f[0], f[2]]
    assert (dec.counters.truncated, dec.counters.bad_checksum, dec.counters.good) == (1, 0, 2)
    assert dec.rejects == [("truncated", len(f[0]), cut)]
    assert out[1].offset == len(f[0]) + len(cut)


def test_incomplete_frame_at_end_of_stream_is_truncated() -> None:
    f = _frames(2)
    dec = XbusStreamDecoder()
    assert len(dec.feed(f[0] + f[1][:-1])) == 1
    assert dec.buffered_bytes == len(f[1]) - 1
    assert dec.finish() == []
    assert dec.counters.as_dict() == {"frames": 2, "good": 1, "bad_checksum": 0, "truncated": 1,
                                      "garbage_bytes": len(f[1]) - 1}
    assert dec.buffered_bytes == 0


def test_false_preamble_claiming_a_long_frame_delays_but_loses_nothing() -> None:
    f = _frames(5)
    fake = _hex("FA FF 36 FF 07 00")  # announces 1792 bytes
    dec = XbusStreamDecoder()
    out = dec.feed(fake + b"".join(f))
    assert out == []  # waiting for the 1792 bytes
    out += dec.finish()
    assert [o.encode() for o in out] == f
    assert dec.counters.truncated == 1 and dec.counters.good == 5


def test_over_long_and_foreign_bus_headers_are_garbage_not_frames() -> None:
    f = _frames(1)[0]
    dec = XbusStreamDecoder()
    assert dec.feed(_hex("FA FF 36 FF 10 00") + f) == [XbusFrame(MID.MT_DATA2, f[4:-1], 0xFF, 6)]
    assert dec.counters.frames == 1 and dec.counters.garbage_bytes == 6
    foreign = encode_frame(MID.MT_DATA2, b"\x01", bus_id=0x01)
    assert XbusStreamDecoder().feed(foreign) == []
    assert XbusStreamDecoder(bus_id=None).feed(foreign) == [XbusFrame(MID.MT_DATA2, b"\x01", 0x01, 0)]


_mids = st.integers(0, 255)
_data = st.binary(min_size=0, max_size=300)  # crosses the extended-length boundary
_valid = st.builds(lambda m, d: encode_frame(m, d), _mids, _data)


def _chunked(stream: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(stream) + 1) for c in cuts})
    edges = [0, *points, len(stream)]
    return [stream[a:b] for a, b in itertools.pairwise(edges)]


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.binary(max_size=40).map(lambda b: b.replace(b"\xfa", b"\x00")), _valid),
                max_size=12),
       st.binary(max_size=40).map(lambda b: b.replace(b"\xfa", b"\x00")),
       st.lists(st.integers(0, 10_000), max_size=8))
def test_every_valid_frame_is_recovered_from_garbage(pairs: list[tuple[bytes, bytes]], tail: bytes,
                                                     cuts: list[int]) -> None:
    """Garbage without preamble bytes around valid frames, in random chunks: exactly the frames come out,
    in order, at their offsets, and every other byte is counted as garbage."""
    stream = b"".join(g + f for g, f in pairs) + tail
    dec = XbusStreamDecoder()
    out = [fr for chunk in _chunked(stream, cuts) for fr in dec.feed(chunk)] + dec.finish()
    assert [o.encode() for o in out] == [f for _, f in pairs]
    offsets, at = [], 0
    for g, f in pairs:
        offsets.append(at + len(g))
        at += len(g) + len(f)
    assert [o.offset for o in out] == offsets
    c = dec.counters
    assert (c.frames, c.good, c.bad_checksum, c.truncated) == (len(pairs), len(pairs), 0, 0)
    assert c.garbage_bytes == len(stream) - sum(len(f) for _, f in pairs)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.binary(max_size=60), _valid, st.booleans()), max_size=10),
       st.lists(st.integers(0, 10_000), max_size=8))
def test_random_bytes_with_spliced_frames_never_raise_and_frames_survive(
        parts: list[tuple[bytes, bytes, bool]], cuts: list[int]) -> None:
    """Arbitrary garbage (preambles included, some frames cut short): the decoder never raises; whatever it
    returns is a checksum-valid frame lying at its offset; every intact spliced frame is recovered unless
    a checksum-valid frame born in the garbage claimed its bytes (no decoder can tell those apart)."""
    stream = b""
    spliced: list[tuple[int, bytes]] = []
    for garbage, frame, cut in parts:
        stream += garbage
        if cut and len(frame) > 1:
            stream += frame[: len(frame) // 2]
        else:
            spliced.append((len(stream), frame))
            stream += frame
    dec = XbusStreamDecoder()
    out = [fr for chunk in _chunked(stream, cuts) for fr in dec.feed(chunk)] + dec.finish()
    spans = []
    for o in out:
        wire = o.encode()
        assert stream[o.offset : o.offset + len(wire)] == wire
        spans.append((o.offset, o.offset + len(wire)))
    found = {o.offset for o in out}
    for off, frame in spliced:
        if off in found:
            continue
        end = off + len(frame)
        assert any(a < end and off < b for a, b in spans), f"frame at {off} lost without a reason"
    c = dec.counters
    assert c.frames == c.good + c.bad_checksum + c.truncated
    assert c.good == len(out)
    assert c.garbage_bytes + sum(b - a for a, b in spans) == len(stream)
    assert dec.buffered_bytes == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 10_000), max_size=10))
def test_pure_noise_never_raises(noise: bytes, cuts: list[int]) -> None:
    dec = XbusStreamDecoder(bus_id=None)
    out = [fr for chunk in _chunked(noise, cuts) for fr in dec.feed(chunk)] + dec.finish()
    c = dec.counters
    assert c.frames == c.good + c.bad_checksum + c.truncated and c.good == len(out)
    assert c.garbage_bytes + sum(len(o.encode()) for o in out) == len(noise)


def test_property_test_garbage_really_contains_preambles() -> None:
    """Guard against a vacuous property test: garbage of the kind the property tests draw (arbitrary bytes up
    to 60 long between valid frames) does hold preamble bytes and false frames the decoder has to reject.

    Drawn from a seeded generator rather than hypothesis: hypothesis's draws here depended on what other test
    modules had run before in the session, which made this guard flaky."""
    rng = random.Random(20261213)
    frame = encode_frame(0x36, bytes(range(20)))
    seen = {"fa": 0, "rejected": 0}
    for _ in range(100):
        parts = [(rng.randbytes(rng.randint(0, 60)), frame) for _ in range(rng.randint(1, 10))]
        stream = b"".join(g + f for g, f in parts)
        dec = XbusStreamDecoder(bus_id=None)
        dec.feed(stream)
        dec.finish()
        seen["fa"] += sum(g.count(0xFA) for g, _ in parts)
        seen["rejected"] += dec.counters.bad_checksum + dec.counters.truncated
    assert seen["fa"] > 0 and seen["rejected"] > 0


def test_compiled_imu_encoder_gives_the_generic_bytes_in_every_frame() -> None:
    import dataclasses
    import random

    from drivers.xbus import IMU_XDIS, XDI_TYPE_MASK, CoordSys, DataId, ImuFrameEncoder, encode_imu_sample, xdi
    from sim.mti_emulator import synthetic_samples

    rng = random.Random(7)
    gen = synthetic_samples(100.0)
    for coord in CoordSys:
        xdis = tuple(xdi(DataId(x & XDI_TYPE_MASK), coord=coord) for x in IMU_XDIS)
        enc = ImuFrameEncoder(xdis)
        assert enc.fast
        for k in range(200):
            s = dataclasses.replace(next(gen), status_word=rng.getrandbits(32),
                                    free_accel_ned_mps2=(rng.uniform(-1, 1), rng.uniform(-1, 1), 9.7))
            assert enc.encode(s, packet_counter=k) == encode_imu_sample(s, xdis, packet_counter=k), (coord, k)
    # a configuration it does not compile still encodes, through the generic path
    slow = ImuFrameEncoder((xdi(DataId.EULER_ANGLES), xdi(DataId.DELTA_V)))
    s = next(gen)
    assert not slow.fast
    assert slow.encode(s, 3) == encode_imu_sample(s, slow.xdis, packet_counter=3)


def _same_sample(a: ImuSample, b: ImuSample) -> bool:
    """Field for field, NaN equal to NaN (a missing RateOfTurn is NaN on both paths)."""
    def same(x: object, y: object) -> bool:
        if isinstance(x, tuple):
            return len(x) == len(y) and all(same(u, v) for u, v in zip(x, y, strict=True))  # type: ignore[arg-type]
        return x == y or (isinstance(x, float) and math.isnan(x) and isinstance(y, float) and math.isnan(y))
    return all(same(getattr(a, f), getattr(b, f)) for f in a.__slots__)


def test_imu_frame_decoder_gives_the_generic_sample_in_every_layout() -> None:
    """The driver's one-struct decoder against decode_mtdata2 + imu_sample_from_mtdata2: every coordinate
    system, the default layout and subsets and orders of it, the counter's timeline included."""
    import dataclasses

    from drivers.xbus import XDI_TYPE_MASK, ImuFrameDecoder, xdi
    from sim.mti_emulator import synthetic_samples

    rng = random.Random(11)
    gen = synthetic_samples(100.0)
    for coord in CoordSys:
        full = tuple(xdi(DataId(x & XDI_TYPE_MASK), coord=coord) for x in IMU_XDIS)
        for layout in (full, full[::-1], full[1:3], full[:4], full[2:]):
            has_stf = any((x & XDI_TYPE_MASK) == DataId.SAMPLE_TIME_FINE for x in layout)
            dec = ImuFrameDecoder(layout)
            assert dec.fast == has_stf, layout
            fast_u, slow_u = SampleTimeUnwrapper(100), SampleTimeUnwrapper(100)
            for k in range(150):
                s = dataclasses.replace(next(gen), status_word=rng.getrandbits(32),
                                        free_accel_ned_mps2=(rng.uniform(-1, 1), rng.uniform(-1, 1), 9.7))
                payload = encode_imu_sample(s, layout, packet_counter=k)[4:-1]
                if not has_stf:
                    with pytest.raises(XbusError):
                        dec.sample(payload, fast_u)
                    break
                got = dec.sample(payload, fast_u)
                want = imu_sample_from_mtdata2(decode_mtdata2(payload), slow_u)
                assert _same_sample(got, want), (coord, layout, k)


def test_imu_frame_decoder_hands_any_other_payload_to_the_generic_path() -> None:
    """Another layout than the configured one, a wrong packet size, Euler angles, fixed point, the real
    MTi-300 captures: the same sample, or the same XbusError, as the generic decoder."""
    from drivers.xbus import ImuFrameDecoder, xdi
    from sim.mti_emulator import synthetic_samples

    dec = ImuFrameDecoder()
    s = next(synthetic_samples(100.0))
    others = [
        (xdi(DataId.SAMPLE_TIME_FINE), xdi(DataId.EULER_ANGLES), xdi(DataId.RATE_OF_TURN)),
        (xdi(DataId.SAMPLE_TIME_FINE), xdi(DataId.QUATERNION, Precision.FP1632), xdi(DataId.ACCELERATION)),
        (xdi(DataId.PACKET_COUNTER), xdi(DataId.SAMPLE_TIME_FINE), xdi(DataId.QUATERNION, Precision.FLOAT64)),
    ]
    payloads = [encode_imu_sample(s, x)[4:-1] for x in others]
    good = bytearray(encode_imu_sample(s)[4:-1])
    good[5] = 3  # SampleTimeFine claims 3 bytes: a size the generic decoder refuses
    payloads.append(bytes(good))
    payloads.append(encode_imu_sample(s)[4:-2])  # one byte short
    payloads += [_hex(p["mtdata2_payload_hex"]) for p in _golden()]
    for payload in payloads:
        try:
            want: ImuSample | str = imu_sample_from_mtdata2(decode_mtdata2(payload), SampleTimeUnwrapper())
        except XbusError as e:
            want = str(e)
        try:
            got: ImuSample | str = dec.sample(payload, SampleTimeUnwrapper())
        except XbusError as e:
            got = str(e)
        assert (got == want if isinstance(want, str) else _same_sample(got, want)), payload.hex()  # type: ignore[arg-type]


def test_unwrap_many_gives_unwraps_times_and_counts() -> None:
    """SampleTimeUnwrapper.unwrap_many (the sea-trial import's) equals unwrap called per sample: the same times,
    wraps, jumps and state after, on seeded streams with lost samples, clock jumps and resets, a SampleTimeFine
    wrap and counter wraps, continued across calls."""
    import random

    rng = random.Random(5)
    wraps = jumps = 0
    for case in range(40):
        period = rng.choice((100, 250, 400))
        raw, counter = [], []
        t, c = rng.randrange(1 << 32) if case % 4 else (1 << 32) - 5000, rng.randrange(1 << 16)
        for _ in range(rng.randint(1, 3000)):
            u = rng.random()
            if u < 0.01:
                t += rng.randint(-10 ** 7, 10 ** 7)  # a jump or a reset of the clock alone
            elif u < 0.02:
                k = rng.randint(2, 300)  # samples lost: both move
                t, c = t + k * period, c + k
            else:
                t, c = t + period + (rng.randint(-3, 3) if u < 0.05 else 0), c + 1
            raw.append(t & 0xFFFFFFFF)
            counter.append(c & 0xFFFF)
        one, many = SampleTimeUnwrapper(period_ticks=period), SampleTimeUnwrapper(period_ticks=period)
        want = [one.unwrap(r, k) for r, k in zip(raw, counter, strict=True)]
        cut = rng.randrange(len(raw) + 1)
        got = many.unwrap_many(raw[:cut], counter[:cut]) + many.unwrap_many(raw[cut:], counter[cut:])
        assert got == want, case
        assert vars(many) == vars(one), case
        wraps, jumps = wraps + one.wraps, jumps + one.jumps
    assert wraps >= 5 and jumps >= 40  # both branches met (7 wraps, over 40 jumps with this seed)

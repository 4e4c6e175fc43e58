"""The fast frame packer gives pymavlink's bytes exactly, for every message type the project writes."""

from __future__ import annotations

import os
import random

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav2

from drivers.mavframe import FramePacker

CASES = [
    (mav2.MAVLink_highres_imu_message, (123456789, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.3, 0.1, 0.5, 0.0, 0.0, 0.0,
                                        0.0, 0x1FF, 0)),
    (mav2.MAVLink_attitude_message, (1234, 0.01, -0.02, 2.5, 0.001, 0.0, -0.2)),
    (mav2.MAVLink_attitude_quaternion_message, (1234, 0.9, 0.1, -0.1, 0.3, 0.01, 0.02, 0.03, [0.0, 0.0, 0.0, 0.0])),
    (mav2.MAVLink_debug_float_array_message, (99, b"nav", 4, [0.5 * i for i in range(58)])),
    (mav2.MAVLink_debug_float_array_message, (99, b"zeros", 1, [0.0] * 58)),  # trailing zeros stripped
    (mav2.MAVLink_gps_raw_int_message, (1700000000000000, 3, 231512345, -823598765, -1234, 127, 65535, 193, 35999,
                                        9)),  # extension fields left out: zero
    (mav2.MAVLink_actuator_control_target_message, (5, 0, [0.1, -0.2, 500.0, 1.0, 1e-9, 0.0, 0.0, 0.0])),
    (mav2.MAVLink_statustext_message, (6, b"nav strategy: mains")),
    (mav2.MAVLink_sim_state_message, (*(float(i) for i in range(21)), 231500000, -823600000)),
    (mav2.MAVLink_local_position_ned_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # an all-zero payload
    # the autopilot driver's override at the command rate: ours set, 1-8 ignored (65535), 9-18 ignored (0)
    (mav2.MAVLink_rc_channels_override_message, (1, 1, 1500, 65535, 1620, 1380, 65535, 65535, 65535, 65535,
                                                 *([0] * 10))),
]


def test_frames_equal_pymavlink_pack() -> None:
    for seq, (cls, args) in enumerate(CASES):
        mav = mav2.MAVLink(None, srcSystem=1, srcComponent=191)
        mav.seq = (seq * 37) % 256
        want = cls(*args).pack(mav)
        got = FramePacker(cls).pack((seq * 37) % 256, 1, 191, *args)
        assert got == bytes(want), cls.__name__
        # and pymavlink parses it back to the same message
        parsed = mav2.MAVLink(None).parse_char(got)
        assert parsed is not None and parsed.get_type() == cls(*args).get_type()


_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}


def _random_args(cls: type, rng: random.Random) -> list[object]:
    """Constructor arguments of ``cls`` (pymavlink's ``fieldnames`` order) of the right types, with zeros often
    (trailing zeros are stripped from a frame)."""
    args: list[object] = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):  # type: ignore[attr-defined]
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]  # type: ignore[attr-defined]

        def one(kind: str = kind) -> object:
            if rng.random() < 0.3:
                return 0.0 if kind in ("float", "double") else 0
            if kind in ("float", "double"):
                return rng.uniform(-1e4, 1e4)
            lo, hi = _INT_RANGES[kind]
            return rng.randint(lo, hi)

        if kind == "char":
            args.append(bytes(rng.randint(32, 126) for _ in range(rng.randint(0, n or 1))))
        elif n:
            args.append([one() for _ in range(n)])
        else:
            args.append(one())
    return args


def test_frame_of_a_built_message_equals_pymavlink_pack_for_every_message_type() -> None:
    """The unsigned links send any built message through ``frame_of``: the bytes of ``msg.pack`` for every
    message of the dialect (random values, zeros often), among them what the ground-station link sends."""
    rng = random.Random(7)
    for k, cls in enumerate(sorted(mav2.mavlink_map.values(), key=lambda c: c.id)):
        packer = FramePacker(cls)
        for j in range(3):
            msg = cls(*_random_args(cls, rng))
            mav = mav2.MAVLink(None, srcSystem=1 + j, srcComponent=191)
            mav.seq = (k * 37 + j) % 256
            assert packer.frame_of(mav.seq, 1 + j, 191, msg) == bytes(msg.pack(mav)), cls.__name__

"""The fast frame packer gives pymavlink's bytes exactly, for every message type the project writes."""

from __future__ import annotations

import os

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

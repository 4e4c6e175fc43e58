"""MAVLink messages a ground station asks this vehicle for that pymavlink's dialect does not define.

PROTOCOL_VERSION (300). pymavlink's bundled definitions (ArduPilot's copy of the MAVLink XML) leave it out,
ArduPilot never sending it, while QGroundControl asks every vehicle that is not ArduPilot for it on connect
and, when no PROTOCOL_VERSION comes (a refusal included), takes the vehicle for MAVLink 1
(``_protocolVersionRequestMessageHandler`` in QGroundControl's ``src/Vehicle/InitialConnectStateMachine.cc``).
The message class is built here from the message's field list by pymavlink's own generator code
(``pymavlink.generator.mavparse``: the wire order and the CRC extra) the way ``mavgen_python`` builds the
dialect's classes, and registered in the ``mavlink_map`` of the dialect the app builds its messages with
(ardupilotmega) and of the one mavutil's connections parse with (``mavutil.mavlink``, pymavlink's "all"), so
every pymavlink parser in the process (the links, a test's ground station, ``drivers.mavframe``'s tlog
reader) decodes it. A dialect that defines the message itself keeps its own class.

Ids that ground stations probe for optional services and that no pymavlink dialect defines either are
named here too (``DISCOVERY_PROBES``): the vehicle refuses them without a STATUSTEXT.
"""

from __future__ import annotations

import operator
import struct
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)

# isort: split
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.generator import mavparse

# MAVLink's message ids (common.xml) for what pymavlink 2.4.x does not carry
MSG_ID_PROTOCOL_VERSION: int = getattr(mavlink, "MAVLINK_MSG_ID_PROTOCOL_VERSION", 300)
MSG_ID_COMPONENT_INFORMATION: int = getattr(mavlink, "MAVLINK_MSG_ID_COMPONENT_INFORMATION", 395)
MSG_ID_COMPONENT_METADATA: int = getattr(mavlink, "MAVLINK_MSG_ID_COMPONENT_METADATA", 397)
MSG_ID_AVAILABLE_MODES: int = getattr(mavlink, "MAVLINK_MSG_ID_AVAILABLE_MODES", 435)  # pymavlink: development

# What QGroundControl (StandardModes, ComponentInformationManager) asks on every connect to learn whether the
# vehicle offers standard modes or component metadata: any refusal is a clean "no" to it, and an operator
# needs no text about it on each connect.
DISCOVERY_PROBES: dict[int, str] = {
    MSG_ID_AVAILABLE_MODES: "AVAILABLE_MODES",
    MSG_ID_COMPONENT_INFORMATION: "COMPONENT_INFORMATION",
    MSG_ID_COMPONENT_METADATA: "COMPONENT_METADATA",
}

# PROTOCOL_VERSION's fields as MAVLink's common.xml declares them (name, type)
_PROTOCOL_VERSION_FIELDS = (
    ("version", "uint16_t"),  # the MAVLink version in use * 100
    ("min_version", "uint16_t"),
    ("max_version", "uint16_t"),
    ("spec_version_hash", "uint8_t[8]"),  # the first 8 bytes of the definitions' git hash
    ("library_version_hash", "uint8_t[8]"),  # the first 8 bytes of the library's git hash
)

_STRUCT_CODE = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
                "uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d"}


def _message_class(name: str, msg_id: int, fields: tuple[tuple[str, str], ...]) -> type:
    """A pymavlink message class for a message without extension fields (no char arrays): the tables
    ``MAVLink.decode`` and ``drivers.mavframe`` read, computed as ``mavgen_python.generate`` computes them."""
    t = mavparse.MAVType(name, msg_id, 0)
    for fname, ftype in fields:
        t.fields.append(mavparse.MAVField(fname, ftype, None, None))
    # the wire order: by the size of the base type, largest first, stable (mavparse.MAVXML's rule)
    t.ordered_fields = sorted(t.fields, key=operator.attrgetter("type_length"), reverse=True)
    crc_extra = mavparse.message_checksum(t)
    fieldnames = [f.name for f in t.fields]
    ordered = [f.name for f in t.ordered_fields]
    fmt = "<" + "".join(f"{f.array_length or ''}{_STRUCT_CODE[f.type]}" for f in t.ordered_fields)
    orders = [ordered.index(n) for n in fieldnames]
    lengths = [0] * len(fieldnames)
    for i, f in enumerate(t.fields):
        lengths[orders[i]] = f.array_length or 1
    # as mavgen_python: indexed like the fields but taken from the wire order (drivers.mavframe relies on it)
    array_lengths = [f.array_length for f in t.ordered_fields]
    arrays = {f.name: f.array_length for f in t.fields if f.array_length}

    def init(self: Any, *values: Any) -> None:
        mavlink.MAVLink_message.__init__(self, msg_id, name)
        self._fieldnames = fieldnames
        self._instance_field = None
        self._instance_offset = -1
        for fname, v in zip(fieldnames, values, strict=True):
            setattr(self, fname, list(v) if fname in arrays else v)

    def pack(self: Any, mav: Any, force_mavlink1: bool = False) -> bytes:
        flat: list[Any] = []
        for fname in ordered:
            v = getattr(self, fname)
            if fname in arrays:
                flat.extend(v)
            else:
                flat.append(v)
        return self._pack(mav, crc_extra, self.unpacker.pack(*flat), force_mavlink1=force_mavlink1)

    attrs = {
        "id": msg_id, "msgname": name, "fieldnames": fieldnames, "ordered_fieldnames": ordered,
        "fieldtypes": [f.type for f in t.fields], "fielddisplays_by_name": {}, "fieldenums_by_name": {},
        "fieldunits_by_name": {}, "native_format": bytearray(fmt.encode()), "orders": orders, "lengths": lengths,
        "array_lengths": array_lengths, "crc_extra": crc_extra, "unpacker": struct.Struct(fmt),
        "instance_field": None, "instance_offset": -1, "__init__": init, "pack": pack,
        "__doc__": f"{name} ({msg_id}), built from MAVLink's field list by pymavlink's generator rules.",
    }
    return type(f"MAVLink_{name.lower()}_message", (mavlink.MAVLink_message,), attrs)


def _registered(name: str, msg_id: int, fields: tuple[tuple[str, str], ...]) -> type:
    cls = mavlink.mavlink_map.get(msg_id)
    if cls is None:
        cls = mavlink.mavlink_map[msg_id] = _message_class(name, msg_id, fields)
    mavutil.mavlink.mavlink_map.setdefault(msg_id, cls)
    return cls


MAVLink_protocol_version_message = _registered("PROTOCOL_VERSION", MSG_ID_PROTOCOL_VERSION,
                                               _PROTOCOL_VERSION_FIELDS)

MAVLINK_VERSION = 200  # the links send MAVLink 2 only
MAVLINK_MIN_VERSION = 100  # pymavlink's parser reads MAVLink 1 frames too (unsigned links)
# pymavlink's generated dialect records no git hash of the definitions or of itself (only the XML file
# names), so both hashes go out as zeros: "unknown". QGroundControl reads max_version only.
_NO_HASH = (0,) * 8


def protocol_version() -> Any:
    """PROTOCOL_VERSION: MAVLink 2 in use, 1 and 2 understood."""
    return MAVLink_protocol_version_message(MAVLINK_VERSION, MAVLINK_MIN_VERSION, MAVLINK_VERSION, _NO_HASH,
                                            _NO_HASH)

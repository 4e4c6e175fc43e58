"""Transport URIs: ``serial:/dev/ttyUSB0:115200``, ``udpin:0.0.0.0:14551``,
``udpout:127.0.0.1:14550``, ``tcp:127.0.0.1:5760``, parsed once into a typed ``Uri``.

The last ``:``-separated field is the baud rate (serial) or the port (network), so a serial path may
itself contain colons. An IPv6 host is written in brackets: ``udpout:[::1]:14550``. ``str(uri)`` gives
back the canonical text, which for the network kinds is also the connection string pymavlink's
``mavutil.mavlink_connection`` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class UriKind(StrEnum):
    SERIAL = "serial"
    UDPIN = "udpin"  # listen on host:port, answer whoever sent last
    UDPOUT = "udpout"  # send to host:port
    TCP = "tcp"  # connect to host:port


class UriError(ValueError):
    """A transport URI was refused; the message quotes it and says what is wrong."""


# Baud rates above this are not serial ports any UART we drive can run (the MTi tops out at 4 Mbit/s).
MAX_BAUD = 4_000_000


@dataclass(frozen=True, slots=True)
class Uri:
    """A parsed transport URI. ``path`` is the device path (serial) or the host (network); ``port`` is the
    baud rate (serial) or the UDP/TCP port (network)."""

    kind: UriKind
    path: str
    port: int

    @property
    def is_serial(self) -> bool:
        return self.kind is UriKind.SERIAL

    @property
    def host(self) -> str:
        return self.path

    @property
    def baudrate(self) -> int:
        return self.port

    def __str__(self) -> str:
        path = f"[{self.path}]" if ":" in self.path and not self.is_serial else self.path
        return f"{self.kind.value}:{path}:{self.port}"


def parse_uri(text: str) -> Uri:
    """Parse ``kind:path_or_host:baud_or_port``; raise ``UriError`` naming what is wrong."""
    s = text.strip()
    kind_text, sep, rest = s.partition(":")
    if not sep:
        raise UriError(f"transport URI {text!r}: expected KIND:ADDRESS:NUMBER, e.g. serial:/dev/ttyUSB0:115200")
    try:
        kind = UriKind(kind_text.lower())
    except ValueError:
        allowed = ", ".join(k.value for k in UriKind)
        raise UriError(f"transport URI {text!r}: unknown kind {kind_text!r} (allowed: {allowed})") from None
    path, sep, number = rest.rpartition(":")
    what = "baud rate" if kind is UriKind.SERIAL else "port"
    if not sep or not path:
        example = "serial:/dev/ttyUSB0:115200" if kind is UriKind.SERIAL else f"{kind.value}:127.0.0.1:14550"
        raise UriError(f"transport URI {text!r}: expected {kind.value}:ADDRESS:{what.upper().replace(' ', '_')},"
                       f" e.g. {example}")
    try:
        value = int(number)
    except ValueError:
        raise UriError(f"transport URI {text!r}: {what} {number!r} is not an integer") from None
    if kind is UriKind.SERIAL:
        if not 1 <= value <= MAX_BAUD:
            raise UriError(f"transport URI {text!r}: baud rate {value} outside [1, {MAX_BAUD}]")
    else:
        if not 0 <= value <= 65535:
            raise UriError(f"transport URI {text!r}: port {value} outside [0, 65535]")
        if path.startswith("["):
            if not path.endswith("]") or len(path) < 3:
                raise UriError(f"transport URI {text!r}: unbalanced brackets around the IPv6 host {path!r}")
            path = path[1:-1]
        elif ":" in path:
            raise UriError(f"transport URI {text!r}: write an IPv6 host in brackets, e.g. {kind.value}:[::1]:"
                           f"{value}")
    return Uri(kind, path, value)

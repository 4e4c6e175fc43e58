"""Transport URIs: the forms of docs/commands.md parse into typed fields; bad ones are refused with the reason."""

from __future__ import annotations

import pytest

from drivers.uri import Uri, UriError, UriKind, parse_uri


@pytest.mark.parametrize(("text", "want"), [
    ("serial:/dev/ttyUSB0:115200", Uri(UriKind.SERIAL, "/dev/ttyUSB0", 115200)),
    ("serial:/tmp/odd:name/mti:921600", Uri(UriKind.SERIAL, "/tmp/odd:name/mti", 921600)),
    ("udpin:0.0.0.0:14551", Uri(UriKind.UDPIN, "0.0.0.0", 14551)),
    ("udpout:127.0.0.1:14550", Uri(UriKind.UDPOUT, "127.0.0.1", 14550)),
    ("tcp:localhost:5760", Uri(UriKind.TCP, "localhost", 5760)),
    ("UDPOUT:[::1]:14550", Uri(UriKind.UDPOUT, "::1", 14550)),
])
def test_parse(text: str, want: Uri) -> None:
    got = parse_uri(text)
    assert got == want
    assert parse_uri(str(got)) == got


def test_accessors_and_canonical_text() -> None:
    u = parse_uri("serial:/dev/ttyUSB0:115200")
    assert (u.is_serial, u.path, u.baudrate) == (True, "/dev/ttyUSB0", 115200)
    n = parse_uri("udpout:[::1]:14550")
    assert (n.host, n.port, str(n)) == ("::1", 14550, "udpout:[::1]:14550")
    assert str(parse_uri("udpin:0.0.0.0:14551")) == "udpin:0.0.0.0:14551"  # what mavutil accepts


@pytest.mark.parametrize(("text", "reason"), [
    ("/dev/ttyUSB0", "expected KIND:ADDRESS:NUMBER"),
    ("usb:/dev/ttyUSB0:115200", "unknown kind 'usb'"),
    ("serial:/dev/ttyUSB0", "expected serial:ADDRESS:BAUD_RATE"),
    ("serial:/dev/ttyUSB0:fast", "baud rate 'fast' is not an integer"),
    ("serial:/dev/ttyUSB0:0", "baud rate 0 outside"),
    ("udpout:127.0.0.1:70000", "port 70000 outside"),
    ("udpout:::1:14550", "brackets"),
    ("tcp:[::1:5760", "expected tcp:ADDRESS:PORT|unbalanced"),
])
def test_refused_with_reason(text: str, reason: str) -> None:
    with pytest.raises(UriError, match=reason.replace("(", r"\(").replace("[", r"\[")):
        parse_uri(text)

"""MAVLink 2 message signing on the vehicle's links: the key file, the signing timestamp, the check of received frames.

Reference: the MAVLink signing spec (mavlink.io/en/guide/message_signing.html) and the C library's
``mavlink_signature_check``; the frame layout and every number are pymavlink's (``pymavlink.dialects.v20``).
pymavlink signs what a link sends (``MAVLink_message.sign_packet`` once ``signing.secret_key`` and
``sign_outgoing`` are set); what a link receives is checked here, by ``MavlinkSigning.check`` on the frame's
bytes, because pymavlink's own receive check (``MAVLink.check_signature``) stores a stream's timestamp *before*
it compares the signature: one forged frame with a far-future timestamp would then lock the real ground
station out of its stream, and it gives no reason for a refusal. Messages of ids pymavlink does not know also
skip its check; here every frame is checked.

The key file (``links.gcs.signing_key_file``, ``hrc-auv gcs --signing-key``) holds either

- a passphrase: UTF-8 text on one line (a final line end is not part of it); the key is its SHA-256, as
  MAVProxy's ``signing key PASSPHRASE`` (and ``signing setup``) and QGroundControl compute it; or
- the 32-byte key itself (``head -c 32 /dev/urandom > gcs.key``): a 32-byte file that is not such text.

A random 32-byte key reads as text with a probability below 1e-12, and the vehicle and ``hrc-auv gcs`` read
the file the same way. Refused at start, naming the file and why: missing or unreadable, empty, binary but
not 32 bytes, an all-zero key (what SETUP_SIGNING uses to mean "signing off").

Timestamps (48 bits, 10 us since 2015-01-01 00:00 UTC). Ours: each frame sent takes max(the last one + 1, the
wall clock), shared by every link of the vehicle, and is raised to every timestamp accepted from a peer (the
spec: a peer whose clock is ahead stays acceptable to the others it talks to). It never goes backwards
across restarts: ``state_file`` keeps the last one (and the last timestamp of each stream) and a start takes
max(wall clock, the file's + ``restart_margin``): a companion computer without a real-time clock may boot
with its clock in the past. Without the file (first start, or unreadable: logged) the wall clock is the
start.

Received frames, in the C library's order (``Refusal`` names each reason):

1. no signature (a MAVLink 1 frame or the signed flag unset): ``UNSIGNED``, except RADIO_STATUS and RADIO
   (the telemetry radio's own reports: the modem cannot hold the key, carries no command, and the vehicle
   only logs them; ArduPilot and MAVProxy make the same exception) and everything when ``require_signed`` is
   off (the bench setting for a ground station that cannot sign, MAVSDK: then counted as accepted unsigned);
2. the signature is not SHA-256(key + the frame up to its signature)[:6]: ``BAD_SIGNATURE``;
3. a known stream (the sender's link id, sysid, compid) whose last timestamp is not older: ``REPLAY``; a new
   stream more than a minute behind our timestamp: ``TOO_OLD`` (a replay from before, or a ground-station
   clock far behind: it catches up on the first signed message it accepts from the vehicle);
4. accepted: the stream's timestamp and ours are raised to the frame's.

Only a frame with a good signature creates or moves a stream, so nobody without the key can move one.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import logging
import os
import tempfile
import time
from collections.abc import Callable, Iterable
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import drivers  # noqa: F401  (MAVLink 2 before pymavlink is imported)

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)


class SigningSettings(Protocol):
    """What ``MavlinkSigning.from_config`` reads of the ground-station face's settings (the app's ``links.gcs``)."""

    @property
    def signing_key_file(self) -> str: ...
    @property
    def require_signing(self) -> bool: ...


SIGNING_EPOCH = dt.datetime(2015, 1, 1, tzinfo=dt.UTC)  # the spec's timestamp origin
TIMESTAMP_UNITS_PER_S = 100_000  # the spec's 10 us unit
TIMESTAMP_MAX = (1 << 48) - 1  # 48 bits on the wire
NEW_STREAM_MAX_LAG_S = 60.0  # the spec (and pymavlink, the C library): a new stream may be a minute behind
SIGNATURE_LEN = 6  # the 48-bit SHA-256 prefix that ends the signature block
KEY_LEN = mavlink.MAVLink_setup_signing_message.array_lengths[
    mavlink.MAVLink_setup_signing_message.ordered_fieldnames.index("secret_key")]
TIMESTAMP_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN - 1 - SIGNATURE_LEN  # link id (1), timestamp, signature
UNSIGNED_ALLOWED_IDS = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
MAX_STREAMS = 64  # beyond this the stream heard longest ago is forgotten (only key holders make streams)
STATE_SAVE_PERIOD_S = 10.0
STATE_FILE_NAME = "signing_state.json"


class SigningKeyError(ValueError):
    """A key file refused; the message names the file and the reason."""


class Refusal(StrEnum):
    """Why a received frame was refused (the counters' keys)."""

    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"  # not newer than the last accepted frame of its stream
    TOO_OLD = "too_old"  # a new stream more than a minute behind our timestamp


REFUSAL_TEXT = {
    Refusal.UNSIGNED: "unsigned",
    Refusal.BAD_SIGNATURE: "with a bad signature (wrong key?)",
    Refusal.REPLAY: "replayed (timestamp not newer than its stream's)",
    Refusal.TOO_OLD: "with a timestamp over a minute old",
}


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: its SHA-256 (MAVProxy's ``signing key``, QGroundControl)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def _passphrase(data: bytes) -> str | None:
    """The passphrase a file holds, or None when the bytes are not one line of text."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if text.endswith("\r\n"):
        text = text[:-2]
    elif text.endswith("\n"):
        text = text[:-1]
    if not text or any(ord(c) < 0x20 or ord(c) == 0x7F for c in text):
        return None
    return text


def load_key(path: str | Path) -> bytes:
    """The signing key in ``path`` (module docstring); SigningKeyError naming the file and why not."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {p}: not found") from None
    except OSError as e:
        raise SigningKeyError(f"signing key file {p}: cannot read it: {e.strerror or e}") from None
    if not data.strip():
        raise SigningKeyError(f"signing key file {p}: empty (give a passphrase on one line, or {KEY_LEN} raw bytes)")
    phrase = _passphrase(data)
    if phrase is not None:
        key = key_from_passphrase(phrase)
    elif len(data) == KEY_LEN:
        key = data
    else:
        raise SigningKeyError(f"signing key file {p}: {len(data)} bytes that are not one line of text: a raw key "
                              f"is exactly {KEY_LEN} bytes, a passphrase one line of UTF-8 text")
    if key == bytes(KEY_LEN):
        raise SigningKeyError(f"signing key file {p}: an all-zero key (SETUP_SIGNING's 'signing off') is not a key")
    with contextlib.suppress(OSError):
        if p.stat().st_mode & 0o077:  # readable by others: said, not refused (a bench key may well be)
            log.warning("signing key file %s can be read by other users (chmod 600 it)", p)
    return key


def wall_timestamp(now_s: float) -> int:
    """The signing timestamp of a wall-clock time (``time.time()``): 10 us units since 2015-01-01 UTC."""
    return max(0, int((now_s - SIGNING_EPOCH.timestamp()) * TIMESTAMP_UNITS_PER_S))


def frame_fields(buf: bytes | bytearray) -> tuple[int, int, int, bool]:
    """(sysid, compid, msgid, signed) of one whole MAVLink frame, from its header."""
    if buf[0] == mavlink.PROTOCOL_MARKER_V1:
        return buf[3], buf[4], buf[5], False
    return buf[5], buf[6], buf[7] | (buf[8] << 8) | (buf[9] << 16), bool(buf[2] & mavlink.MAVLINK_IFLAG_SIGNED)


class MavlinkSigning:
    """The signing state of one vehicle face: the key, our timestamp, the streams heard (module docstring).

    One object for every link of the face, so our timestamp is one monotonic sequence and a frame replayed
    from one link onto another is refused too (the C library shares its stream table across channels)."""

    def __init__(self, key: bytes, *, require_signed: bool = True, state_file: Path | None = None,
                 restart_margin_s: float = 2 * STATE_SAVE_PERIOD_S, clock: Callable[[], float] = time.time,
                 unsigned_allowed_ids: Iterable[int] = UNSIGNED_ALLOWED_IDS) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
        self.key = bytes(key)
        self.require_signed = require_signed
        self.state_file = state_file
        self.clock = clock
        self.unsigned_allowed_ids = frozenset(unsigned_allowed_ids)
        self.streams: dict[tuple[int, int, int], int] = {}
        self._timestamp = wall_timestamp(clock())
        self._saved_s = -float("inf")
        if state_file is not None:
            self._load(state_file, restart_margin_s)

    @classmethod
    def from_config(cls, gcs: SigningSettings, param_file: str | Path) -> MavlinkSigning | None:
        """The signing of the ground-station face (``links.gcs``), None when no key file is set; its state
        file beside ``param_file``. SigningKeyError when the key file is refused."""
        if not gcs.signing_key_file:
            return None
        return cls(load_key(gcs.signing_key_file), require_signed=gcs.require_signing,
                   state_file=Path(param_file).with_name(STATE_FILE_NAME))

    # -- our timestamp ------------------------------------------------------------------------------
    @property
    def timestamp(self) -> int:
        """The timestamp the next frame sent will carry (at least)."""
        return self._timestamp

    def next_timestamp(self) -> int:
        """The timestamp of a frame about to be signed: after the last one, never behind the wall clock."""
        ts = min(max(self._timestamp, wall_timestamp(self.clock())), TIMESTAMP_MAX)
        self._timestamp = ts + 1
        return ts

    def setup(self, mav: Any, link_id: int) -> None:
        """Make pymavlink sign what ``mav`` packs (its receive side is not given the key: ``check`` is)."""
        mav.signing.secret_key = self.key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id

    # -- received frames ----------------------------------------------------------------------------
    def check(self, buf: bytes | bytearray) -> Refusal | None:
        """None when the whole frame ``buf`` is accepted, else why not (module docstring). Never raises on a
        frame pymavlink framed (the signed flag makes it at least a signature block longer)."""
        sysid, compid, msgid, signed = frame_fields(buf)
        if not signed:
            if msgid in self.unsigned_allowed_ids or not self.require_signed:
                return None
            return Refusal.UNSIGNED
        if len(buf) < mavlink.HEADER_LEN_V2 + 2 + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN:
            return Refusal.BAD_SIGNATURE
        body = bytes(buf[:-SIGNATURE_LEN])
        if hashlib.sha256(self.key + body).digest()[:SIGNATURE_LEN] != bytes(buf[-SIGNATURE_LEN:]):
            return Refusal.BAD_SIGNATURE
        block = buf[-mavlink.MAVLINK_SIGNATURE_BLOCK_LEN:]
        link_id = block[0]
        ts = int.from_bytes(block[1:1 + TIMESTAMP_LEN], "little")
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return Refusal.REPLAY
        elif ts + NEW_STREAM_MAX_LAG_S * TIMESTAMP_UNITS_PER_S < self._timestamp:
            return Refusal.TOO_OLD
        self.streams[stream] = ts
        if last is None and len(self.streams) > MAX_STREAMS:
            del self.streams[min(self.streams, key=self.streams.__getitem__)]
        self._timestamp = max(self._timestamp, ts)
        return None

    # -- persistence --------------------------------------------------------------------------------
    def _load(self, path: Path, margin_s: float) -> None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            saved = int(data["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data.get("streams", [])}
        except FileNotFoundError:
            return
        except (OSError, ValueError, KeyError, TypeError) as e:
            # not fatal at sea: the wall clock is then the start (only a clock that went back since makes
            # the ground station refuse our frames, until it hears one newer)
            log.warning("signing state %s unreadable (%s): the signing timestamp starts from the wall clock",
                        path, e)
            return
        # frames sent after the last save carried at most about the save period more than it (plus one unit
        # per frame): start beyond that, whatever the clock says
        floor = saved + int(margin_s * TIMESTAMP_UNITS_PER_S)
        self._timestamp = min(max(self._timestamp, floor), TIMESTAMP_MAX)
        self.streams.update(streams)

    def save_if_due(self, now_s: float) -> None:
        """``save()`` when ``STATE_SAVE_PERIOD_S`` (monotonic ``now_s``) passed since the last one."""
        if now_s - self._saved_s >= STATE_SAVE_PERIOD_S:
            self._saved_s = now_s
            self.save()

    def save(self) -> None:
        """Write our timestamp and the streams to ``state_file`` atomically (a temporary file, then
        ``os.replace``); a failure is logged, never raised (the link goes on; a restart then starts from the
        wall clock)."""
        path = self.state_file
        if path is None:
            return
        text = json.dumps({"timestamp": self._timestamp,
                           "streams": [[*k, t] for k, t in sorted(self.streams.items())]}) + "\n"
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            tmp = None
        except OSError as e:
            log.warning("signing state %s not written: %s", path, e)
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)

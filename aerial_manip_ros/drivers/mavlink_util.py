"""MAVLink helpers of the PX4 link and the twin's PX4: the MAVLink 2 dialect, connection strings,
PX4 modes, signing (key files, the persisted timestamp, the signature check) and PX4's
multi-part STATUSTEXT.

Importing this module makes pymavlink speak MAVLink 2 in this process: ``MAVLINK20`` is set before
``pymavlink.mavutil`` is imported (its documented switch), and if some other module imported
mavutil first in MAVLink 1 mode the dialect is reloaded as MAVLink 2. Incoming MAVLink 1 frames
are still parsed (PX4 may start a link in MAVLink 1), but every frame sent is MAVLink 2, and
with signing on an unsigned (e.g. MAVLink 1) frame is refused.

Signing follows the MAVLink guide (mavlink.io, "Message Signing"): the key file is private
(:func:`load_signing_key`); the timestamp (10 µs units since 2015-01-01 00:00 UTC) starts at
max(stored + 1, clock) and is stored regularly and at the end (:func:`read_signing_timestamp`,
:func:`write_signing_timestamp`, :func:`initial_signing_timestamp`); an incoming signature is
checked as the MAVLink C library does (:func:`install_signature_check`, which fixes the order
of pymavlink 2.4.50's check).

STATUSTEXT: PX4 (``streams/STATUSTEXT.hpp``) sends a text of up to 126 bytes in 50-byte chunks
with one ``id`` and ``chunk_seq`` 0, 1, …; a chunk shorter than 50 bytes (a NUL in the field)
is the last. :func:`statustext_chunks` splits as PX4 does, :class:`StatusTextAssembler` joins.
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
import tempfile
import time
from dataclasses import dataclass

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402  (must follow MAVLINK20)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    mavutil.set_dialect(mavutil.current_dialect)

mavlink = mavutil.mavlink
"""The MAVLink 2 dialect module used by every connection this package opens."""

MAVLINK2_MAGIC = 0xFD
"""First byte of a MAVLink 2 frame (MAVLink 1 frames start with 0xFE)."""

# --- connection strings ----------------------------------------------------------------------

STANDARD_BAUDS = (9600, 19200, 38400, 57600, 111100, 115200, 230400, 460800, 500000, 921600,
                  1000000, 1500000, 2000000, 3000000)
"""Baud rates accepted for a serial device (PX4's SER_*_BAUD choices and the common USB rates)."""

_NETWORK = re.compile(r"^(udpin|udpout|tcp):([^:\s]+):(\d+)$")
_SERIAL = re.compile(r"^(/dev/\S+):(\d+)$")  # greedy: the baud follows the last colon


@dataclass(frozen=True)
class MavlinkEndpoint:
    """A parsed connection string, as pymavlink takes it."""

    kind: str  # "serial", "udpin", "udpout" or "tcp"
    device: str  # serial device ("/dev/ttyACM0") or pymavlink address ("udpin:0.0.0.0:14550")
    baud: int  # serial baud rate; 0 for network links


def parse_url(url: str) -> MavlinkEndpoint:
    """Parse the connection string a user types; raises ValueError saying what is wrong.

    Accepted: ``/dev/<device>:<baud>`` (USB or telemetry radio; the device may contain ':', as
    /dev/serial/by-path names do: the baud follows the last one), ``udpin:<host>:<port>``
    (listen; replies go to whoever sent), ``udpout:<host>:<port>`` (send to that address) and
    ``tcp:<host>:<port>`` (connect, e.g. to a SITL).
    """
    if not isinstance(url, str) or not url.strip():
        raise ValueError("empty connection string")
    url = url.strip()
    m = _NETWORK.match(url)
    if m:
        kind, host, port = m.group(1), m.group(2), int(m.group(3))
        if not 1 <= port <= 65535:
            raise ValueError(f"port {port} out of 1..65535")
        return MavlinkEndpoint(kind, f"{kind}:{host}:{port}", 0)
    m = _SERIAL.match(url)
    if m:
        device, baud = m.group(1), int(m.group(2))
        if baud not in STANDARD_BAUDS:
            raise ValueError(f"baud {baud} is not a standard rate {list(STANDARD_BAUDS)}")
        return MavlinkEndpoint("serial", device, baud)
    raise ValueError("expected '/dev/<device>:<baud>', 'udpin:<host>:<port>', "
                     "'udpout:<host>:<port>' or 'tcp:<host>:<port>'")


# --- PX4 custom modes (src/modules/commander/px4_custom_mode.h) --------------------------------

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                      8: "FOLLOW_TARGET", 9: "PRECLAND"}
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_AUTO_SUB_MODE_LAND = 6


def px4_mode_decode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 HEARTBEAT custom_mode (union {uint16 reserved; uint8 main, sub})."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_mode_encode(main: int, sub: int = 0) -> int:
    """custom_mode of a PX4 HEARTBEAT for (main, sub)."""
    return ((sub & 0xFF) << 24) | ((main & 0xFF) << 16)


def px4_mode_name(main: int, sub: int) -> str:
    """'OFFBOARD', 'AUTO.LAND', …; 'UNKNOWN(main=…, sub=…)' otherwise."""
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"UNKNOWN(main={main}, sub={sub})"
    if main == PX4_MAIN_MODE_AUTO:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'SUB{sub}')}"
    return name


# --- commands ----------------------------------------------------------------------------------

_MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                     4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY",
                     8: "COMMAND_INT_ONLY", 9: "COMMAND_UNSUPPORTED_MAV_FRAME"}


def mav_result_name(result: int) -> str:
    """The MAV_RESULT name without its prefix: 'ACCEPTED', 'DENIED', …"""
    return _MAV_RESULT_NAMES.get(result, f"MAV_RESULT({result})")


def mav_cmd_name(command: int) -> str:
    """The MAV_CMD name of a command id, e.g. 'MAV_CMD_DO_SET_MODE'."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD({command})"


# --- signing -----------------------------------------------------------------------------------

SIGNING_KEY_BYTES = 32
UNSIGNED_ALLOWED_MSG_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
    mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
    mavlink.MAVLINK_MSG_ID_COLLISION,
})
"""Messages accepted unsigned on a signed link: those PX4's mavlink_sign_control lets through
unsigned (RADIO_STATUS from SiK radios, ADSB_VEHICLE, COLLISION). HEARTBEAT, which newer PX4
releases also let through, is refused here: it drives link liveness, mode and armed state, and a
signing PX4 signs its own."""

_EPOCH_2015_S = 1420070400


def accept_unsigned(_mav: object, msg_id: int) -> bool:
    """pymavlink ``allow_unsigned_callback``: True for the allow-listed message ids only."""
    return msg_id in UNSIGNED_ALLOWED_MSG_IDS


def signing_timestamp_now() -> int:
    """MAVLink signing timestamp from the system clock: 10 µs units since 2015-01-01 00:00 UTC."""
    return int((max(time.time(), _EPOCH_2015_S) - _EPOCH_2015_S) * 100_000)


class SigningKeyError(ValueError):
    """A signing key file is missing, unreadable, too open or of the wrong size."""


def _open_private(path: str, what: str, error: type[ValueError], forbidden_mode: int,
                  advice: str) -> tuple[int, os.stat_result]:
    """(fd, stat) of the regular file ``path`` itself, opened for reading without following a
    symbolic link (so that what is checked is what is read); raises ``error`` naming the file
    for a symlink, a non-regular file or permission bits in ``forbidden_mode``."""
    flags = os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK  # a FIFO must not block
    try:
        if os.path.islink(path):
            raise error(f"{what} {path!r} is a symbolic link: configure the file itself")
        fd = os.open(path, flags)
    except OSError as err:
        raise error(f"{what} {path!r}: {err.strerror}") from None
    st = os.fstat(fd)
    problem = None
    if not stat.S_ISREG(st.st_mode):
        problem = f"{what} {path!r} is not a regular file"
    elif st.st_mode & forbidden_mode:
        problem = (f"{what} {path!r} has mode {stat.S_IMODE(st.st_mode):04o}: {advice}")
    if problem is not None:
        os.close(fd)
        raise error(problem)
    return fd, st


def load_signing_key(path: str) -> bytes:
    """The 32-byte secret from ``path``: raw 32 bytes, or 64 hexadecimal characters (surrounding
    whitespace ignored). Refuses a file that group or others may read or write (any of 0o077),
    a symbolic link and anything but a regular file."""
    fd, st = _open_private(path, "signing key file", SigningKeyError, 0o077,
                           "group/others may read or write it; chmod 600 it")
    try:
        data = os.read(fd, 4 * SIGNING_KEY_BYTES + 1) if st.st_size <= 4 * SIGNING_KEY_BYTES \
            else b""
    except OSError as err:
        raise SigningKeyError(f"signing key file {path!r}: {err.strerror}") from None
    finally:
        os.close(fd)
    if len(data) == SIGNING_KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES and re.fullmatch(rb"[0-9a-fA-F]+", text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningKeyError(
        f"signing key file {path!r} holds {st.st_size} bytes: expected {SIGNING_KEY_BYTES} raw "
        f"bytes or {2 * SIGNING_KEY_BYTES} hexadecimal characters")


# --- signing timestamp -------------------------------------------------------------------------

SIGNING_TIMESTAMP_SUFFIX = ".timestamp"
"""The stored signing timestamp's file is, unless configured, the key file's name + this."""

SIGNING_TIMESTAMP_MAX = (1 << 48) - 1
"""The signature's timestamp field has 48 bits."""


class SigningTimestampError(ValueError):
    """The stored signing timestamp cannot be read, is not a valid timestamp, or cannot be
    written; the message names the file."""


def signing_timestamp_path(key_file: str, configured: str | None) -> str:
    """Where the signing timestamp of ``key_file`` is stored: ``configured``, or
    ``<key_file>.timestamp``."""
    return configured if configured is not None else key_file + SIGNING_TIMESTAMP_SUFFIX


def read_signing_timestamp(path: str) -> int | None:
    """The timestamp stored in ``path`` (a decimal number of 10 µs units since 2015-01-01), or
    None if there is no such file (a first run). Raises SigningTimestampError naming the file
    for anything else that is not a valid timestamp, and for a file that group or others may
    write (it decides what the link's next signatures carry)."""
    if not os.path.lexists(path):
        return None
    fd, _ = _open_private(path, "signing timestamp file", SigningTimestampError, 0o022,
                          "group/others may write it; chmod 600 it")
    try:
        data = os.read(fd, 64)
    except OSError as err:
        raise SigningTimestampError(f"signing timestamp file {path!r}: {err.strerror}") from None
    finally:
        os.close(fd)
    text = data.strip()
    if not re.fullmatch(rb"[0-9]{1,15}", text) or int(text) > SIGNING_TIMESTAMP_MAX:
        raise SigningTimestampError(
            f"signing timestamp file {path!r} holds {data[:40]!r}: expected the decimal number "
            f"of 10 µs units since 2015-01-01 below 2^48 (written by the link; delete the file "
            f"to start from the clock)")
    return int(text)


def write_signing_timestamp(path: str, timestamp: int) -> None:
    """Store ``timestamp`` in ``path`` atomically: a private temporary file (mode 0600) in the
    same directory, flushed to disk, renamed over ``path`` (a symlink there is replaced, not
    followed). Raises SigningTimestampError naming the file."""
    directory = os.path.dirname(os.path.abspath(path))
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp",
                                   dir=directory)  # mode 0600
        try:
            os.write(fd, f"{int(timestamp)}\n".encode("ascii"))
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        tmp = None
    except OSError as err:
        raise SigningTimestampError(
            f"signing timestamp file {path!r}: cannot write it: {err.strerror}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def initial_signing_timestamp(stored: int | None, now: int | None = None) -> int:
    """The first timestamp of a run: max(stored + 1, clock) (MAVLink guide: never below one
    already used, and the clock's when it is ahead)."""
    now = signing_timestamp_now() if now is None else now
    return now if stored is None else max(stored + 1, now)


@dataclass
class SignatureCheck:
    """Verdicts of :func:`install_signature_check` on incoming signed frames: ``forged``
    (signature wrong: another key, or none), ``replayed`` (signature right but its timestamp
    not after the last of its stream, or over a minute behind ours for a new stream)."""

    accepted: int = 0
    forged: int = 0
    replayed: int = 0


def install_signature_check(mav: object) -> SignatureCheck:
    """Replace the incoming-signature check of ``mav`` (a pymavlink MAVLink object with its key
    set) by the MAVLink C library's order: the signature first, then the timestamp against its
    stream (link id, system, component), and the stream's timestamp recorded only for an
    authentic frame. pymavlink 2.4.50 records the timestamp before it checks the signature:
    one forged frame with a large timestamp would make every later authentic frame of that
    stream look old, a denial of service by anyone who can send, without the key."""
    signing = mav.signing
    unpack = mav.mav_sign_unpacker.unpack
    verdicts = SignatureCheck()

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()
        if digest[:6] != bytes(msgbuf[-6:]):
            verdicts.forged += 1
            return False
        low, high = unpack(msgbuf[-12:-6])
        timestamp = low + (high << 32)
        stream = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if (timestamp <= last) if last is not None else \
                (timestamp + 60 * 100_000 < signing.timestamp):
            verdicts.replayed += 1
            return False
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        verdicts.accepted += 1
        return True

    mav.check_signature = check_signature
    return verdicts


# --- STATUSTEXT chunks -------------------------------------------------------------------------

STATUSTEXT_CHUNK_BYTES = 50
"""STATUSTEXT.text: char[50]."""

PX4_STATUSTEXT_MAX_BYTES = 126
"""PX4's mavlink_log text is char[127]: at most 126 bytes, three chunks."""


def statustext_chunks(text: str) -> list[bytes]:
    """``text`` as PX4 sends it (streams/STATUSTEXT.hpp): cut to 126 bytes (at a character
    boundary), then 50-byte chunks, the last shorter than 50 unless the text fills it (PX4
    then sends no terminating chunk). An empty text sends nothing."""
    data = text.encode("utf-8")[:PX4_STATUSTEXT_MAX_BYTES].decode("utf-8", "ignore")
    data_b = data.encode("utf-8")
    return [data_b[i:i + STATUSTEXT_CHUNK_BYTES]
            for i in range(0, len(data_b), STATUSTEXT_CHUNK_BYTES)]


@dataclass(frozen=True)
class AssembledText:
    """A STATUSTEXT joined from its chunks. ``complete``: chunk 0 up to a last chunk shorter
    than 50 bytes all arrived. False when a chunk is missing, or when the end was never seen:
    the chunks stopped with a full one (a chunk lost, or a text of exactly 50, 100 bytes, which
    PX4 sends without a terminating chunk)."""

    severity: int
    text: str
    complete: bool
    chunks: int


@dataclass
class _Pending:
    text_id: int
    severity: int
    chunks: dict[int, bytes]
    last_s: float


class StatusTextAssembler:
    """Joins the chunks of one sender's STATUSTEXTs (not thread-safe; the link calls it from its
    receiver and service threads under its lock).

    A chunk with ``id`` 0 is a whole text (the MAVLink rule). Chunks with one ``id`` ≠ 0 are
    collected until the last (shorter than 50 bytes) arrives; a text whose last chunk does not
    come is given out incomplete once no chunk of it has arrived for ``timeout_s``, or when a
    chunk of another text (another id, or chunk 0 again) arrives."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._pending: _Pending | None = None

    def add(self, severity: int, chunk: bytes, text_id: int, chunk_seq: int,
            now_s: float) -> list[AssembledText]:
        """The texts completed by this chunk (raw bytes of the text field; a NUL ends it)."""
        data = bytes(chunk).split(b"\x00", 1)
        last = len(data) > 1 or len(data[0]) < STATUSTEXT_CHUNK_BYTES
        data = data[0][:STATUSTEXT_CHUNK_BYTES]
        out: list[AssembledText] = []
        pending = self._pending
        if pending is not None and (text_id != pending.text_id or chunk_seq in pending.chunks):
            out.append(self._finish(pending, ended=False))
            pending = self._pending = None
        if text_id == 0:
            out.append(AssembledText(severity, _decode(data), True, 1))
            return out
        if pending is None:
            pending = self._pending = _Pending(text_id, severity, {}, now_s)
        pending.chunks[chunk_seq] = data
        pending.last_s = now_s
        if last:
            out.append(self._finish(pending, ended=True))
            self._pending = None
        return out

    def expire(self, now_s: float) -> list[AssembledText]:
        """The pending text, incomplete, if its last chunk came over ``timeout_s`` ago."""
        pending = self._pending
        if pending is None or now_s - pending.last_s < self.timeout_s:
            return []
        self._pending = None
        return [self._finish(pending, ended=False)]

    def pending_text(self) -> str | None:
        """What has arrived of the text being assembled, or None."""
        return None if self._pending is None else self._join(self._pending)[0]

    @staticmethod
    def _join(pending: _Pending) -> tuple[str, bool]:
        """(text, no chunk missing up to the highest one received); a missing chunk is "…"."""
        parts, gap = [], False
        for seq in range(max(pending.chunks) + 1):
            if seq in pending.chunks:
                parts.append(pending.chunks[seq])
            else:
                parts.append("…".encode())
                gap = True
        return _decode(b"".join(parts)), not gap

    def _finish(self, pending: _Pending, *, ended: bool) -> AssembledText:
        text, whole = self._join(pending)
        return AssembledText(pending.severity, text, whole and ended, len(pending.chunks))


def _decode(data: bytes) -> str:
    return data.decode("utf-8", "replace")

"""MAVLink 2 message signing: the key file, and switching a pymavlink parser/packer to signed.

The key is the 32-byte secret shared with the autopilot (set there once through SETUP_SIGNING,
e.g. MAVProxy's ``signing setup``). The key file named by ``[links] signing_key_file`` holds it
as text, either 64 hexadecimal digits or the base64 of the 32 bytes; surrounding whitespace is
ignored. A MAVProxy or Mission Planner passphrase P corresponds to the key SHA-256(P), whose hex
form ``printf %s P | sha256sum`` prints. The file must not be accessible to "other" users (mode
``0600`` or ``0640``): a world-readable key is refused.

In signed mode every outgoing message is signed and every incoming unsigned or badly signed
message is dropped (pymavlink reports it as BAD_DATA "Invalid signature"), except RADIO_STATUS,
which radios inject unsigned (the MAVLink signing guide's recommendation).

Signatures carry a timestamp in 10 us units since 2015-01-01 UTC, which the receiver requires
to be within a minute of what it has seen: the first one is taken from the wall clock once, at
setup (a protocol field, not a time the application computes with); pymavlink increments it per
message from there.
"""

from __future__ import annotations

import base64
import binascii
import stat
import time
from pathlib import Path

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import LinksConfig

log = structlog.get_logger(__name__)

KEY_BYTES = 32
"""length of a MAVLink 2 signing secret [bytes]"""
SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 UTC, the zero of the signing timestamp [s since the Unix epoch]"""
TIMESTAMP_UNITS_PER_S = 100_000
"""signing timestamp ticks per second (10 us units)"""
UNSIGNED_ALLOWED: frozenset[int] = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
"""message ids accepted unsigned in signed mode"""


class SigningKeyError(ValueError):
    """The signing key file cannot be used; the message names the file and the fix."""


def parse_key(text: str, source: str = "signing key") -> bytes:
    """The 32-byte key written as 64 hex digits or as base64 in ``text``.

    Raises SigningKeyError naming ``source`` when it is neither.
    """
    body = text.strip()
    if len(body) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(body)
        except ValueError:
            pass
    try:
        key = base64.b64decode(body, validate=True)
    except (binascii.Error, ValueError):
        key = b""
    if len(key) == KEY_BYTES:
        return key
    raise SigningKeyError(
        f"{source}: not a MAVLink signing key; write the 32-byte secret as 64 hex digits "
        f"(e.g. the output of `openssl rand -hex 32`) or as base64"
    )


def load_key(path: Path) -> bytes:
    """Read the key file ``path``; refuses one that "other" users may read or write.

    Raises SigningKeyError (bad permissions or content) and FileNotFoundError.
    """
    info = path.stat()
    if not stat.S_ISREG(info.st_mode):
        raise SigningKeyError(f"signing key file {path}: not a regular file")
    if info.st_mode & (stat.S_IROTH | stat.S_IWOTH):
        raise SigningKeyError(
            f"signing key file {path}: mode {stat.filemode(info.st_mode)} lets every user read "
            f"or change the key; run `chmod 600 {path}` (or 640 for the service's group)"
        )
    return parse_key(path.read_text(encoding="ascii", errors="replace"), str(path))


def key_for_links(links: LinksConfig) -> bytes | None:
    """The signing key the real links use: None when ``signing_key_file`` is empty, or when the
    file is missing and ``signing_required`` is false (logged); raises SigningKeyError when it is
    required and missing, or present but unusable."""
    if not links.signing_key_file:
        return None
    path = Path(links.signing_key_file)
    try:
        return load_key(path)
    except FileNotFoundError:
        if links.signing_required:
            raise SigningKeyError(
                f"[links] signing_key_file = {str(path)!r}: no such file, and signing_required "
                f"is true; create the key file or set signing_required = false"
            ) from None
        log.warning("mavlink signing off: key file not found", path=str(path))
        return None


def initial_timestamp(unix_time_s: float) -> int:
    """The signing timestamp [10 us ticks since 2015-01-01] of a Unix time [s]."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def _allow_unsigned(_mav: mavlink2.MAVLink, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


def enable_signing(
    mav: mavlink2.MAVLink, key: bytes, link_id: int = 0, timestamp: int | None = None
) -> None:
    """Sign everything ``mav`` packs and reject unsigned input it parses (RADIO_STATUS aside).

    ``timestamp`` defaults to now on the wall clock (see the module doc).
    """
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"signing key: {len(key)} bytes, must be {KEY_BYTES}")
    if not 0 <= link_id <= 255:
        raise ValueError(f"signing link_id = {link_id}: must be in 0..255")
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = initial_timestamp(time.time()) if timestamp is None else timestamp
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = _allow_unsigned


def is_signature_rejection(msg: mavlink2.MAVLink_message) -> bool:
    """Whether a parsed BAD_DATA message is an unsigned or badly signed frame pymavlink dropped."""
    return msg.get_type() == "BAD_DATA" and "signature" in str(getattr(msg, "reason", ""))

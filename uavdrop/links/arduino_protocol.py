"""The Arduino line protocol of ``docs/arduino-protocol.md``: typed messages, encoding, parsing.

Pure functions and a byte-level state machine, no I/O and no clock: the companion's link, the
simulated board and the fuzz tests all use this module. A line is::

    $<TYPE>[,<field>]*<CC>\\n

with ``CC`` the CRC-8 (polynomial 0x07, initial value 0, as avr-libc's ``_crc8_ccitt_update``)
of the bytes between ``$`` and ``*``, in two hex digits. Every field is a decimal integer or a
one-letter token. Tension travels in integer millinewtons so the board never formats floats.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

MAX_LINE: Final = 64
"""longest frame the board buffers, from ``$`` to the last checksum digit [bytes]"""
PROTOCOL_VERSION: Final = 1
"""version the board announces in its Boot line"""
CMD_ID_MAX: Final = 65535
"""command ids run 1..CMD_ID_MAX and wrap; 0 means "unknown" in an Error reply"""
SEQ_MOD: Final = 65536
"""tension sequence numbers count modulo this"""
RAW_MIN: Final = -(2**23)
"""smallest HX711 reading (24-bit two's complement) [counts]"""
RAW_MAX: Final = 2**23 - 1
"""largest HX711 reading [counts]"""
INT32_MAX: Final = 2**31 - 1
FAILSAFE_MS_MIN: Final = 100
"""shortest heartbeat fail-safe timeout the board accepts [ms]"""
FAILSAFE_MS_MAX: Final = 60000
"""longest heartbeat fail-safe timeout the board accepts [ms]"""


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE: Final = _make_table()


def crc8(data: bytes) -> int:
    """CRC-8 of ``data``: polynomial x^8+x^2+x+1 (0x07), init 0, no reflection, no final xor."""
    crc = 0
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc


# --- messages ------------------------------------------------------------------------------------


class ErrorCode(StrEnum):
    """Why the board refused a line (the third field of an ``E`` reply)."""

    CRC = "CRC"
    """checksum mismatch"""
    FMT = "FMT"
    """malformed frame, or a field wrong in number, form or range behind a good checksum"""
    LEN = "LEN"
    """line longer than MAX_LINE"""
    UNK = "UNK"
    """unknown message type"""
    FS = "FS"
    """refused while the heartbeat fail-safe holds the gripper closed"""
    EEP = "EEP"
    """EEPROM write failed"""


class BootCause(StrEnum):
    """Why the board (re)started, from the AVR's MCUSR."""

    POWER = "P"
    EXTERNAL = "E"
    BROWNOUT = "B"
    WATCHDOG = "W"
    UNKNOWN = "U"


# board -> companion


@dataclass(frozen=True)
class Tension:
    """``T``: one calibrated load-cell sample."""

    seq: int
    """sample counter, 0..65535, wraps"""
    tension_mn: int
    """calibrated tension [mN]"""
    raw: int
    """the HX711's reading it came from [counts]"""

    @property
    def tension_n(self) -> float:
        """Calibrated tension [N]."""
        return self.tension_mn / 1000.0


@dataclass(frozen=True)
class Status:
    """``S``: the board's heartbeat, at 2 Hz and at once on any change."""

    gripper_open: bool
    """whether the servo is commanded open"""
    failsafe: bool
    """whether the heartbeat fail-safe holds the gripper closed"""
    failsafe_ms: int
    """the fail-safe timeout in force [ms]"""


@dataclass(frozen=True)
class Ack:
    """``A``: command ``cmd_id`` (of type ``command``, e.g. "G") was accepted and acted on."""

    cmd_id: int
    command: str


@dataclass(frozen=True)
class Error:
    """``E``: a line was refused; ``cmd_id`` is 0 when the line was too damaged to read it."""

    cmd_id: int
    code: ErrorCode


@dataclass(frozen=True)
class ConfigReport:
    """``K``: the board's stored settings, the answer to ReadConfig ``cmd_id``."""

    cmd_id: int
    offset: int
    """calibration zero [counts]"""
    scale_nn: int
    """calibration slope [nN/count]"""
    failsafe_ms: int
    """heartbeat fail-safe timeout [ms]"""


@dataclass(frozen=True)
class Boot:
    """``B``: sent once when the board starts."""

    version: int
    """protocol version"""
    cause: BootCause


# companion -> board


@dataclass(frozen=True)
class Heartbeat:
    """``H``: the companion is alive; keeps the board out of its fail-safe."""


@dataclass(frozen=True)
class GripperCommand:
    """``G``: open (release the load) or close the gripper."""

    cmd_id: int
    open: bool


@dataclass(frozen=True)
class SetCalibration:
    """``C``: store a new calibration in EEPROM: tension_mN = (raw - offset) * scale_nn / 10^6."""

    cmd_id: int
    offset: int
    """reading at zero tension [counts]"""
    scale_nn: int
    """slope, non-zero [nN/count]"""


@dataclass(frozen=True)
class SetFailsafe:
    """``F``: store a new heartbeat fail-safe timeout in EEPROM."""

    cmd_id: int
    timeout_ms: int


@dataclass(frozen=True)
class ReadConfig:
    """``R``: ask for a ConfigReport."""

    cmd_id: int


BoardMessage = Tension | Status | Ack | Error | ConfigReport | Boot
"""messages the board sends"""
CompanionMessage = Heartbeat | GripperCommand | SetCalibration | SetFailsafe | ReadConfig
"""messages the companion sends"""
Message = BoardMessage | CompanionMessage


def calibrated_mn(raw: int, offset: int, scale_nn: int) -> int:
    """Tension [mN] from a reading, exactly as the board computes it: 64-bit product, divided
    rounding toward zero, saturated to the field's +-(2^31 - 1)."""
    product = (raw - offset) * scale_nn
    quotient = min(abs(product) // 1_000_000, INT32_MAX)
    return quotient if product >= 0 else -quotient


# --- encoding ------------------------------------------------------------------------------------


def _check(name: str, value: int, lo: int, hi: int) -> str:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name}={value!r} is out of range: need an integer in [{lo}, {hi}]")
    return str(value)


def _id(value: int) -> str:
    return _check("cmd_id", value, 1, CMD_ID_MAX)


def _fields(msg: Message) -> list[str]:
    match msg:
        case Tension(seq, mn, raw):
            return [
                "T",
                _check("seq", seq, 0, SEQ_MOD - 1),
                _check("tension_mn", mn, -INT32_MAX, INT32_MAX),
                _check("raw", raw, RAW_MIN, RAW_MAX),
            ]
        case Status(gripper_open, failsafe, ms):
            return [
                "S",
                "O" if gripper_open else "C",
                "1" if failsafe else "0",
                _check("failsafe_ms", ms, FAILSAFE_MS_MIN, FAILSAFE_MS_MAX),
            ]
        case Ack(cmd_id, command):
            if command not in _ACKED:
                raise ValueError(f"Ack.command={command!r}: must be one of {sorted(_ACKED)}")
            return ["A", _id(cmd_id), command]
        case Error(cmd_id, code):
            return ["E", _check("cmd_id", cmd_id, 0, CMD_ID_MAX), ErrorCode(code).value]
        case ConfigReport(cmd_id, offset, scale, ms):
            return [
                "K",
                _id(cmd_id),
                _check("offset", offset, RAW_MIN, RAW_MAX),
                _check("scale_nn", scale, -INT32_MAX, INT32_MAX),
                _check("failsafe_ms", ms, FAILSAFE_MS_MIN, FAILSAFE_MS_MAX),
            ]
        case Boot(version, cause):
            return ["B", _check("version", version, 0, 255), BootCause(cause).value]
        case Heartbeat():
            return ["H"]
        case GripperCommand(cmd_id, is_open):
            return ["G", _id(cmd_id), "O" if is_open else "C"]
        case SetCalibration(cmd_id, offset, scale):
            if scale == 0:
                raise ValueError("SetCalibration.scale_nn=0: the slope must be non-zero")
            return [
                "C",
                _id(cmd_id),
                _check("offset", offset, RAW_MIN, RAW_MAX),
                _check("scale_nn", scale, -INT32_MAX, INT32_MAX),
            ]
        case SetFailsafe(cmd_id, ms):
            return ["F", _id(cmd_id), _check("timeout_ms", ms, FAILSAFE_MS_MIN, FAILSAFE_MS_MAX)]
        case ReadConfig(cmd_id):
            return ["R", _id(cmd_id)]
    raise TypeError(f"not an Arduino protocol message: {msg!r}")


_ACKED: Final = frozenset({"G", "C", "F"})
"""command types answered by an Ack (ReadConfig is answered by its ConfigReport)"""


def encode(msg: Message) -> bytes:
    """The line for ``msg``, ``$`` to ``\\n``. Raises ValueError on an out-of-range field."""
    body = ",".join(_fields(msg)).encode("ascii")
    return b"$%s*%02X\n" % (body, crc8(body))


# --- parsing -------------------------------------------------------------------------------------


class BadKind(StrEnum):
    """How a received line was bad."""

    GARBAGE = "garbage"
    """bytes outside any frame (not starting with ``$``)"""
    CORRUPT = "corrupt"
    """a frame that is truncated, malformed, or has a bad field behind a good checksum"""
    BAD_CHECKSUM = "bad_checksum"
    """a well-formed frame whose checksum does not match"""
    TOO_LONG = "too_long"
    """a frame longer than MAX_LINE"""
    UNKNOWN = "unknown"
    """a good frame of a message type this version does not know"""


@dataclass(frozen=True)
class BadLine:
    """One dropped line: its kind and (the start of) its bytes, for logs and error replies."""

    kind: BadKind
    data: bytes


@dataclass
class ParserStats:
    """Counters of a LineParser; every dropped line increments exactly one of the bad ones."""

    messages: int = 0
    garbage: int = 0
    corrupt: int = 0
    bad_checksum: int = 0
    too_long: int = 0
    unknown: int = 0

    @property
    def bad(self) -> int:
        """All dropped lines."""
        return self.garbage + self.corrupt + self.bad_checksum + self.too_long + self.unknown


_FRAME = re.compile(rb"\$([\x20-\x7e]*)\*([0-9A-Fa-f]{2})")
_INT = re.compile(r"-?[0-9]{1,10}")


class _FieldError(Exception):
    """A field that does not parse (internal control flow of parse_frame, never escapes)."""


def _int(text: str, lo: int, hi: int) -> int:
    if not _INT.fullmatch(text):
        raise _FieldError
    value = int(text)
    if not lo <= value <= hi:
        raise _FieldError
    return value


def _flag(text: str, true: str, false: str) -> bool:
    if text == true:
        return True
    if text == false:
        return False
    raise _FieldError


def _cmd_id(text: str) -> int:
    return _int(text, 1, CMD_ID_MAX)


def _ack(f: list[str]) -> Ack:
    if f[1] not in _ACKED:
        raise _FieldError
    return Ack(_cmd_id(f[0]), f[1])


def _error(f: list[str]) -> Error:
    if f[1] not in _ERROR_CODES:
        raise _FieldError
    return Error(_int(f[0], 0, CMD_ID_MAX), ErrorCode(f[1]))


def _boot(f: list[str]) -> Boot:
    if f[1] not in _BOOT_CAUSES:
        raise _FieldError
    return Boot(_int(f[0], 0, 255), BootCause(f[1]))


def _set_calibration(f: list[str]) -> SetCalibration:
    scale = _int(f[2], -INT32_MAX, INT32_MAX)
    if scale == 0:
        raise _FieldError
    return SetCalibration(_cmd_id(f[0]), _int(f[1], RAW_MIN, RAW_MAX), scale)


_ERROR_CODES: Final = frozenset(c.value for c in ErrorCode)
_BOOT_CAUSES: Final = frozenset(c.value for c in BootCause)
_FS: Final = (FAILSAFE_MS_MIN, FAILSAFE_MS_MAX)

_DECODERS: Final[dict[str, tuple[int, Callable[[list[str]], Message]]]] = {
    "T": (
        3,
        lambda f: Tension(
            _int(f[0], 0, SEQ_MOD - 1),
            _int(f[1], -INT32_MAX, INT32_MAX),
            _int(f[2], RAW_MIN, RAW_MAX),
        ),
    ),
    "S": (3, lambda f: Status(_flag(f[0], "O", "C"), _flag(f[1], "1", "0"), _int(f[2], *_FS))),
    "A": (2, _ack),
    "E": (2, _error),
    "K": (
        4,
        lambda f: ConfigReport(
            _cmd_id(f[0]),
            _int(f[1], RAW_MIN, RAW_MAX),
            _int(f[2], -INT32_MAX, INT32_MAX),
            _int(f[3], *_FS),
        ),
    ),
    "B": (2, _boot),
    "H": (0, lambda f: Heartbeat()),
    "G": (2, lambda f: GripperCommand(_cmd_id(f[0]), _flag(f[1], "O", "C"))),
    "C": (3, _set_calibration),
    "F": (2, lambda f: SetFailsafe(_cmd_id(f[0]), _int(f[1], *_FS))),
    "R": (1, lambda f: ReadConfig(_cmd_id(f[0]))),
}


def parse_frame(frame: bytes) -> Message | BadKind:
    """The message in one frame (``$`` .. checksum, terminator stripped), or why it is bad."""
    if len(frame) > MAX_LINE:
        return BadKind.TOO_LONG
    m = _FRAME.fullmatch(frame)
    if m is None:
        return BadKind.CORRUPT
    body, checksum = m.group(1), int(m.group(2), 16)
    if crc8(body) != checksum:
        return BadKind.BAD_CHECKSUM
    kind, *fields = body.decode("ascii").split(",")
    if kind not in _DECODERS:
        return BadKind.UNKNOWN
    arity, build = _DECODERS[kind]
    if len(fields) != arity:
        return BadKind.CORRUPT
    try:
        return build(fields)
    except _FieldError:
        return BadKind.CORRUPT


_KEEP: Final = 32
"""bytes of a bad line kept in its BadLine record"""


class LineParser:
    """Incremental parser: feed it byte chunks as they arrive, get the messages they complete.

    ``$`` always starts a new frame (a frame it interrupts was truncated), ``\\n`` ends one
    (a ``\\r`` before it is ignored), anything else outside a frame is garbage. Memory is bounded
    by MAX_LINE whatever arrives. Never raises.
    """

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._buf = bytearray()
        self._in_frame = False
        self._overlong = False
        self._garbage = bytearray()

    def reset(self) -> None:
        """Forget a partly received line (the port was re-opened); the counters are kept."""
        self._buf.clear()
        self._garbage.clear()
        self._in_frame = False
        self._overlong = False

    def feed(self, data: bytes) -> list[Message | BadLine]:
        """Parse ``data``; returns the completed messages and dropped lines, in order."""
        out: list[Message | BadLine] = []
        for byte in data:
            if byte == 0x24:  # "$"
                self._end(out, truncated=True)
                self._in_frame = True
            elif byte == 0x0A:  # "\n"
                self._end(out, truncated=False)
            elif self._in_frame:
                # one byte beyond MAX_LINE leaves room for a "\r" before the "\n"
                if len(self._buf) < MAX_LINE:
                    self._buf.append(byte)
                else:
                    self._overlong = True
            elif byte != 0x0D and len(self._garbage) < _KEEP:
                self._garbage.append(byte)  # a longer garbage run is still one garbage line
        return out

    def _end(self, out: list[Message | BadLine], *, truncated: bool) -> None:
        if self._in_frame:
            frame = b"$" + bytes(self._buf)
            if truncated:
                result: Message | BadKind = BadKind.TOO_LONG if self._overlong else BadKind.CORRUPT
            else:
                if frame.endswith(b"\r"):
                    frame = frame[:-1]
                result = BadKind.TOO_LONG if self._overlong else parse_frame(frame)
            if isinstance(result, BadKind):
                self._count(result)
                out.append(BadLine(result, frame[:_KEEP]))
            else:
                self.stats.messages += 1
                out.append(result)
        elif self._garbage:
            self._count(BadKind.GARBAGE)
            out.append(BadLine(BadKind.GARBAGE, bytes(self._garbage)))
        self.reset()

    def _count(self, kind: BadKind) -> None:
        setattr(self.stats, kind.value, getattr(self.stats, kind.value) + 1)

"""The Arduino line protocol: checksums against known values, the doc's example lines, framing
of split/merged/bad input, and a property test that the parser never raises and counts every
bad line."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavdrop.links.arduino_protocol import (
    MAX_LINE,
    Ack,
    BadKind,
    BadLine,
    Boot,
    BootCause,
    ConfigReport,
    Error,
    ErrorCode,
    GripperCommand,
    Heartbeat,
    LineParser,
    Message,
    ReadConfig,
    SetCalibration,
    SetFailsafe,
    Status,
    Tension,
    calibrated_mn,
    crc8,
    encode,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "arduino-protocol.md"


def messages(events: list[Message | BadLine]) -> list[Message]:
    return [e for e in events if not isinstance(e, BadLine)]


def bad_kinds(events: list[Message | BadLine]) -> list[BadKind]:
    return [e.kind for e in events if isinstance(e, BadLine)]


# --- checksum ------------------------------------------------------------------------------------


def test_crc8_catalogue_check_value() -> None:
    # CRC-8/SMBUS (poly 0x07, init 0, no reflection, no xorout): check("123456789") = 0xF4
    assert crc8(b"123456789") == 0xF4


def test_crc8_worked_example_of_the_doc() -> None:
    # 0x48 -> 0x90 -> 0x27 -> 0x4E -> 0x9C -> 0x3F -> 0x7E -> 0xFC -> 0xFF
    assert crc8(b"H") == 0xFF
    assert crc8(b"") == 0x00


# --- the doc's examples --------------------------------------------------------------------------

EXAMPLES: list[tuple[bytes, Message]] = [
    (b"$T,0,4905,204200*A5", Tension(0, 4905, 204200)),
    (b"$T,65535,-12,7520*24", Tension(65535, -12, 7520)),
    (b"$S,C,1,1000*DD", Status(gripper_open=False, failsafe=True, failsafe_ms=1000)),
    (b"$S,C,0,1000*F4", Status(gripper_open=False, failsafe=False, failsafe_ms=1000)),
    (b"$S,O,0,1000*20", Status(gripper_open=True, failsafe=False, failsafe_ms=1000)),
    (b"$H*FF", Heartbeat()),
    (b"$G,17,O*AB", GripperCommand(17, open=True)),
    (b"$A,17,G*65", Ack(17, "G")),
    (b"$G,18,C*C8", GripperCommand(18, open=False)),
    (b"$E,17,FS*E2", Error(17, ErrorCode.FS)),
    (b"$E,0,CRC*9C", Error(0, ErrorCode.CRC)),
    (b"$E,0,LEN*C4", Error(0, ErrorCode.LEN)),
    (b"$C,3,8000,25000*7D", SetCalibration(3, 8000, 25000)),
    (b"$A,3,C*4C", Ack(3, "C")),
    (b"$F,4,1000*4C", SetFailsafe(4, 1000)),
    (b"$A,4,F*41", Ack(4, "F")),
    (b"$R,5*2B", ReadConfig(5)),
    (b"$K,5,8000,25000,1000*29", ConfigReport(5, 8000, 25000, 1000)),
    (b"$B,1,P*45", Boot(1, BootCause.POWER)),
    (b"$B,1,W*50", Boot(1, BootCause.WATCHDOG)),
    (b"$B,1,E*2E", Boot(1, BootCause.EXTERNAL)),
    (b"$F,1,1000*C1", SetFailsafe(1, 1000)),
    (b"$A,1,F*81", Ack(1, "F")),
]


@pytest.mark.parametrize(("line", "msg"), EXAMPLES, ids=[e[0].decode() for e in EXAMPLES])
def test_doc_example_encodes_and_parses(line: bytes, msg: Message) -> None:
    assert encode(msg) == line + b"\n"
    parser = LineParser()
    assert parser.feed(line + b"\n") == [msg]
    assert parser.stats.messages == 1
    assert parser.stats.bad == 0


def test_every_line_quoted_in_the_doc_is_valid() -> None:
    quoted = set(re.findall(rb"\$[A-Z][^*\s`]*\*[0-9A-F]{2}", DOC.read_bytes()))
    assert len(quoted) >= len(EXAMPLES)
    parser = LineParser()
    parser.feed(b"\n".join(sorted(quoted)) + b"\n")
    assert parser.stats.bad == 0
    assert parser.stats.messages == len(quoted)


def test_lowercase_checksum_and_crlf_accepted() -> None:
    assert LineParser().feed(b"$G,17,O*ab\r\n") == [GripperCommand(17, open=True)]


@pytest.mark.parametrize(
    ("raw", "offset", "scale", "mn"),
    [
        (204200, 8000, 25000, 4905),  # (196200 * 25000) / 1e6 = 4905 exactly
        (7520, 8000, 25000, -12),  # -480 * 25000 / 1e6 = -12
        (7999, 8000, 25000, 0),  # -0.025 mN rounds toward zero
        (8001, 8000, 25000, 0),  # +0.025 mN
        (8000 + 40, 8000, 25000, 1),  # 1 mN exactly
        (2**23 - 1, 0, 250_000, 2_097_151),  # the product 2.1e12 needs 64 bits
        (2**23 - 1, 0, -(2**31 - 1), -(2**31 - 1)),  # -1.8e10 mN saturates at the int32 limit
        (-(2**23), 2**23 - 1, 2**31 - 1, -(2**31 - 1)),
    ],
    ids=[
        "nominal", "negative", "round-toward-zero-neg", "round-toward-zero-pos", "one-mN",
        "64-bit-product", "saturate", "saturate-other-corner",
    ],
)  # fmt: skip
def test_calibration_arithmetic(raw: int, offset: int, scale: int, mn: int) -> None:
    assert calibrated_mn(raw, offset, scale) == mn


# --- round trips and encoding errors -------------------------------------------------------------

EDGES: list[Message] = [
    Tension(0, -(2**31 - 1), -(2**23)),
    Tension(65535, 2**31 - 1, 2**23 - 1),
    Status(gripper_open=True, failsafe=True, failsafe_ms=100),
    Status(gripper_open=False, failsafe=False, failsafe_ms=60000),
    Ack(65535, "C"),
    Error(65535, ErrorCode.EEP),
    Error(0, ErrorCode.UNK),
    ConfigReport(1, -(2**23), -(2**31 - 1), 60000),
    Boot(255, BootCause.UNKNOWN),
    SetCalibration(65535, 2**23 - 1, -1),
    SetFailsafe(1, 100),
    ReadConfig(65535),
]


@pytest.mark.parametrize("msg", EDGES, ids=[repr(m) for m in EDGES])
def test_round_trip_at_field_limits(msg: Message) -> None:
    line = encode(msg)
    assert len(line) - 1 <= MAX_LINE
    assert LineParser().feed(line) == [msg]


@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (Tension(65536, 0, 0), r"seq=65536"),
        (Tension(0, 0, 2**23), r"raw=8388608"),
        (GripperCommand(0, open=True), r"cmd_id=0"),
        (SetFailsafe(1, 99), r"timeout_ms=99 .*\[100, 60000\]"),
        (SetCalibration(1, 0, 0), r"scale_nn=0"),
        (Ack(1, "R"), r"Ack.command='R'"),
        (Status(gripper_open=False, failsafe=False, failsafe_ms=50), r"failsafe_ms=50"),
    ],
    ids=["seq", "raw", "cmd-id-zero", "failsafe-short", "scale-zero", "ack-type", "status-ms"],
)
def test_encode_refuses_out_of_range_fields(msg: Message, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode(msg)


# --- bad lines -----------------------------------------------------------------------------------


def framed(body: bytes) -> bytes:
    """A line with a correct checksum around ``body``, to reach the checks behind the CRC."""
    return b"$%s*%02X\n" % (body, crc8(body))


@pytest.mark.parametrize(
    ("data", "kind"),
    [
        (b"hello\n", BadKind.GARBAGE),
        (b"\x00\xff\xfe\n", BadKind.GARBAGE),
        (b"$G,17,O*AC\n", BadKind.BAD_CHECKSUM),
        (b"$G,17,o*AB\n", BadKind.BAD_CHECKSUM),
        (b"$G,17,O\n", BadKind.CORRUPT),  # no checksum
        (b"$G,17,O*A\n", BadKind.CORRUPT),  # one hex digit
        (b"$G,17,O*ZZ\n", BadKind.CORRUPT),
        (b"$G,1\x017,O*AB\n", BadKind.CORRUPT),  # non-printable
        (b"$G,17,O*AB trailing\n", BadKind.CORRUPT),
        (framed(b"G,17"), BadKind.CORRUPT),  # good CRC, missing field
        (framed(b"G,17,O,1"), BadKind.CORRUPT),  # good CRC, extra field
        (framed(b"G,0,O"), BadKind.CORRUPT),  # good CRC, id 0
        (framed(b"G,17,X"), BadKind.CORRUPT),
        (framed(b"T,1,2,99999999"), BadKind.CORRUPT),  # raw beyond 24 bits
        (framed(b"T,1,+2,3"), BadKind.CORRUPT),
        (framed(b"T,1,,3"), BadKind.CORRUPT),
        (framed(b"F,1,99"), BadKind.CORRUPT),
        (framed(b"C,1,0,0"), BadKind.CORRUPT),  # zero slope
        (framed(b"E,1,XYZ"), BadKind.CORRUPT),
        (framed(b"Z,1"), BadKind.UNKNOWN),
        (framed(b""), BadKind.UNKNOWN),
        (b"$" + b"T" * MAX_LINE + b"\n", BadKind.TOO_LONG),
        (b"$" + b"T" * 500 + b"\n", BadKind.TOO_LONG),
    ],
    ids=[
        "garbage-text", "garbage-binary", "checksum-digit", "checksum-body", "no-checksum",
        "short-checksum", "non-hex-checksum", "non-printable", "trailing", "missing-field",
        "extra-field", "id-zero", "bad-flag", "raw-range", "plus-sign", "empty-field",
        "failsafe-range", "zero-scale", "error-code", "unknown-type", "empty-type",
        "one-too-long", "far-too-long",
    ],
)  # fmt: skip
def test_bad_line_counted_once_and_next_line_still_parses(data: bytes, kind: BadKind) -> None:
    parser = LineParser()
    events = parser.feed(data + b"$H*FF\n")
    assert bad_kinds(events) == [kind]
    assert messages(events) == [Heartbeat()]
    assert getattr(parser.stats, kind.value) == 1
    assert parser.stats.bad == 1


@pytest.mark.parametrize(
    ("length", "kind"),
    [(MAX_LINE, BadKind.UNKNOWN), (MAX_LINE + 1, BadKind.TOO_LONG)],
    ids=["at-limit", "one-over"],
)
def test_frame_length_limit_with_crlf(length: int, kind: BadKind) -> None:
    line = framed(b"Z," + b"x" * (length - 6))  # "$" + body + "*CC" = length bytes
    assert len(line) - 1 == length
    parser = LineParser()
    assert bad_kinds(parser.feed(line[:-1] + b"\r\n")) == [kind]


def test_frame_truncated_by_the_next_frame() -> None:
    parser = LineParser()
    events = parser.feed(b"$T,12,49" + encode(Tension(13, 4905, 204200)))
    assert bad_kinds(events) == [BadKind.CORRUPT]
    assert messages(events) == [Tension(13, 4905, 204200)]


def test_garbage_before_a_frame_on_the_same_line() -> None:
    events = LineParser().feed(b"\x00\x17noise$H*FF\n")
    assert bad_kinds(events) == [BadKind.GARBAGE]
    assert messages(events) == [Heartbeat()]


def test_empty_lines_and_lone_cr_are_not_counted() -> None:
    parser = LineParser()
    assert parser.feed(b"\n\r\n\n$H*FF\n\r\n") == [Heartbeat()]
    assert parser.stats.bad == 0


def test_unfinished_frame_waits_for_the_rest() -> None:
    parser = LineParser()
    assert parser.feed(b"$T,0,4905,2042") == []
    assert parser.feed(b"00*A5\n") == [Tension(0, 4905, 204200)]


def test_split_into_single_bytes_equals_one_chunk() -> None:
    stream = b"".join(encode(m) for m in EDGES) + b"junk\n$G,1,O*00\n" + encode(Heartbeat())
    whole = LineParser().feed(stream)
    one_by_one = LineParser()
    pieces = [e for i in range(len(stream)) for e in one_by_one.feed(stream[i : i + 1])]
    assert pieces == whole
    assert messages(whole) == [*EDGES, Heartbeat()]
    assert bad_kinds(whole) == [BadKind.GARBAGE, BadKind.BAD_CHECKSUM]


# --- properties ----------------------------------------------------------------------------------

ids_ = st.integers(1, 65535)
message_st: st.SearchStrategy[Message] = st.one_of(
    st.builds(Tension, st.integers(0, 65535), st.integers(-(2**31 - 1), 2**31 - 1),
              st.integers(-(2**23), 2**23 - 1)),
    st.builds(Status, st.booleans(), st.booleans(), st.integers(100, 60000)),
    st.builds(Ack, ids_, st.sampled_from(["G", "C", "F"])),
    st.builds(Error, st.integers(0, 65535), st.sampled_from(list(ErrorCode))),
    st.builds(ConfigReport, ids_, st.integers(-(2**23), 2**23 - 1),
              st.integers(1, 2**31 - 1), st.integers(100, 60000)),
    st.builds(Boot, st.integers(0, 255), st.sampled_from(list(BootCause))),
    st.just(Heartbeat()),
    st.builds(GripperCommand, ids_, st.booleans()),
    st.builds(SetCalibration, ids_, st.integers(-(2**23), 2**23 - 1), st.integers(1, 2**31 - 1)),
    st.builds(SetFailsafe, ids_, st.integers(100, 60000)),
    st.builds(ReadConfig, ids_),
)  # fmt: skip


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    bounds = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 400), max_size=8))
def test_parser_never_raises_and_accounts_for_every_line(data: bytes, cuts: list[int]) -> None:
    parser = LineParser()
    events = [e for chunk in chunked(data, cuts) for e in parser.feed(chunk)]
    events += parser.feed(b"\n")  # flush the last line
    n_bad = len(bad_kinds(events))
    assert parser.stats.bad == n_bad
    assert parser.stats.messages == len(events) - n_bad
    # one event per "$" (each starts a frame) plus one per run of bytes outside frames
    tokens = re.split(rb"([\n$])", data + b"\n")
    outside = [seg for delim, seg in zip([b"\n", *tokens[1::2]], tokens[0::2], strict=False)
               if delim == b"\n" and seg.strip(b"\r")]  # fmt: skip
    assert len(events) == data.count(b"$") + len(outside)
    assert LineParser().feed(data + b"\n") == events


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(message_st, st.booleans(), st.integers(0, 10_000), st.integers(0x20, 0x7E))),
    st.lists(st.integers(0, 4000), max_size=8),
)
def test_good_lines_parse_and_each_damaged_line_counts_once(
    plan: list[tuple[Message, bool, int, int]], cuts: list[int]
) -> None:
    stream, expected = b"", []
    n_damaged = 0
    for msg, damage, where, replacement in plan:
        line = bytearray(encode(msg))
        i = where % (len(line) - 1)  # any byte but the "\n"
        new = bytes([replacement])
        if damage and new != b"$" and new.lower() != bytes(line[i : i + 1]).lower():
            line[i : i + 1] = new
            n_damaged += 1
        else:
            expected.append(msg)
        stream += bytes(line)
    parser = LineParser()
    events = [e for chunk in chunked(stream, cuts) for e in parser.feed(chunk)]
    assert messages(events) == expected
    assert parser.stats.bad == n_damaged

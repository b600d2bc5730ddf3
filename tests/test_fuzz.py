"""Bounded fuzzing of the byte intakes (the benchmark is ``uavdrop bench fuzz``): arbitrary bytes
and mutated valid frames never crash the Arduino line parser or the MAVLink intake, and every
damaged frame is counted."""

from hypothesis import given, settings
from hypothesis import strategies as st

from uavdrop.lab.fuzz import (
    ARDUINO_CORPUS,
    MAVLINK_CORPUS,
    check_arduino,
    check_mavlink,
    fuzz,
    mavlink_link,
    must_count,
    mutate,
)

LINK, STATE = mavlink_link()
OPS = st.lists(
    st.tuples(st.integers(0, 4), st.integers(0, 1 << 16), st.integers(0, 255)),
    min_size=1,
    max_size=4,
)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_never_crash_either_intake(data: bytes) -> None:
    check_arduino(data)  # raises AssertionError if a line went uncounted
    check_mavlink(LINK, STATE, data)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(ARDUINO_CORPUS), OPS, st.sampled_from(ARDUINO_CORPUS))
def test_a_damaged_arduino_line_is_counted(
    frame: bytes, ops: list[tuple[int, int, int]], other: bytes
) -> None:
    data = mutate(frame, ops, other)
    verdict = check_arduino(data)
    if must_count("arduino", data, frame):
        assert verdict.bad_counted > 0 or verdict.decoded > 0


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(MAVLINK_CORPUS), OPS, st.sampled_from(MAVLINK_CORPUS))
def test_a_damaged_mavlink_frame_is_counted(
    frame: bytes, ops: list[tuple[int, int, int]], other: bytes
) -> None:
    data = mutate(frame, ops, other)
    verdict = check_mavlink(LINK, STATE, data)
    if must_count("mavlink", data, frame):
        assert verdict.bad_counted > 0 or verdict.decoded > 0, data.hex()


def test_a_frame_with_a_damaged_message_id_is_counted() -> None:
    heartbeat = bytearray(MAVLINK_CORPUS[0])
    heartbeat[8] ^= 0xB3  # msgid byte 2: an id the dialect does not know, CRC unverifiable
    verdict = check_mavlink(LINK, STATE, bytes(heartbeat))
    assert verdict.bad_counted == 1 and verdict.decoded == 0


def test_the_benchmark_counts_inputs_and_finds_nothing_wrong() -> None:
    for target in ("arduino", "mavlink"):
        stats = fuzz(target, 200)
        assert stats.inputs == 200
        assert 50 < stats.mutated < 150
        assert stats.crashes == stats.uncounted == 0
        assert stats.bad_counted > 0

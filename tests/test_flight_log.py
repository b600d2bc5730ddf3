"""The flight log: MCAP round trip, what a kill or a cut leaves readable, and bad files."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from release_rig import waiting_check

from uavdrop.log import topics
from uavdrop.log.reader import MAGIC, LogError, read_log
from uavdrop.log.recorder import ClockMap, FlightRecorder, encode, json_schema, record
from uavdrop.log.topics import PhaseChange
from uavdrop.state import (
    Gripper,
    GripperState,
    LoadEstimate,
    ReleaseCheck,
    TargetPrediction,
    TensionSample,
    VehicleState,
)

RATE_HZ = 50.0
FLUSH_S = 0.05
MAX_LOSS_S = 0.1


def vehicle(t: float) -> VehicleState:
    return VehicleState(
        t=t,
        p_I=np.array([t, -2.0 * t, 10.0]),
        v_I=np.array([1.0, -2.0, 0.0]),
        a_I=np.array([0.0, 0.1, -0.2]),
        rpy=(0.01, -0.02, 1.5),
        t_position=t - 0.004,
        mode="GUIDED",
        armed=True,
        has_position=True,
    )


def test_round_trip_values_and_times(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    clock = ClockMap(t_origin_s=100.0, epoch_ns=1_700_000_000_000_000_000)
    times = np.linspace(100.0, 101.0, 51)
    pred = TargetPrediction(
        t=100.5,
        times=100.5 + np.linspace(0.0, 2.0, 5),
        p_T_I=np.arange(15.0).reshape(5, 3),
        v_T_I=np.full((5, 3), 0.25),
    )
    check = waiting_check(100.6)
    with FlightRecorder(path, clock=clock, metadata={"uavdrop.info": {"seed": "7"}}) as rec:
        for i, t in enumerate(times):
            rec.record(topics.VEHICLE, float(t), vehicle(float(t)))
            rec.record(topics.TENSION, float(t) + 0.001, TensionSample(float(t), 9.5 + i, i))
        load = LoadEstimate(
            t=100.2,
            n_I=np.array([0.1, 0.0, -math.sqrt(0.99)]),
            ndot_I=np.zeros(3),
            eta_L=(0.1, -0.2),
            etadot_L=(0.0, 0.3),
        )  # tension_n stays NaN
        rec.record(topics.LOAD, 100.25, load)
        rec.record(topics.PREDICTION, 100.55, pred)
        rec.record(topics.RELEASE_CHECK, 100.6, check)
        rec.record(topics.PHASE, 100.7, PhaseChange(100.7, "track", "at height"))
        rec.record(topics.GRIPPER, 100.8, Gripper(100.8, GripperState.OPEN, True))
    log = read_log(path)
    assert log.complete and log.problem == "" and log.bad_chunks == 0
    assert log.metadata["uavdrop.info"] == {"seed": "7"}
    v = log[topics.VEHICLE]
    np.testing.assert_allclose(v.log_t, times, atol=1e-9)
    np.testing.assert_array_equal(v["p_I"][:, 0], times)
    np.testing.assert_array_equal(v["t_position"], times - 0.004)
    assert np.isnan(v["battery_v"]).all()  # NaN written as null, read back as NaN
    assert np.isnan(v["t_attitude"]).all()  # -inf as well
    assert list(v["mode"][:2]) == ["GUIDED", "GUIDED"]
    tension = log[topics.TENSION]
    np.testing.assert_array_equal(tension["seq"], np.arange(51))
    np.testing.assert_allclose(tension.log_t - tension.t, 0.001, atol=1e-9)
    np.testing.assert_array_equal(log[topics.LOAD]["eta_L"], [[0.1, -0.2]])
    p = log[topics.PREDICTION]
    np.testing.assert_array_equal(p["p_T_I"][0], pred.p_T_I)
    np.testing.assert_array_equal(p["times"][0], pred.times)
    assert log[topics.RELEASE_CHECK].messages[0]["miss_m"] is None
    assert log[topics.PHASE].messages == [{"t": 100.7, "phase": "track", "why": "at height"}]
    assert log[topics.GRIPPER].messages[0]["state"] == "open"


def test_the_log_opens_in_the_mcap_library_with_schemas_and_a_summary(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with FlightRecorder(path) as rec:
        for i in range(200):
            rec.record(topics.VEHICLE, i / RATE_HZ, vehicle(i / RATE_HZ))
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 200
        # a chunk ends on the first message at least FLUSH_S after the previous chunk
        assert len(summary.chunk_indexes) >= 200 / RATE_HZ / (FLUSH_S + 1 / RATE_HZ) - 1
        schema, channel, message = next(iter(reader.iter_messages(topics=[topics.VEHICLE])))
    assert channel.message_encoding == "json" and schema is not None
    assert schema.encoding == "jsonschema" and schema.name == "VehicleState"
    doc = json.loads(schema.data)
    assert "[m]" in doc["properties"]["p_I"]["description"]
    assert message.log_time == 0 and json.loads(message.data)["mode"] == "GUIDED"


def test_schema_types_follow_the_annotations() -> None:
    schema = json_schema(ReleaseCheck)["properties"]
    assert schema["count"]["type"] == "integer" and schema["fire"]["type"] == "boolean"
    assert {"type": "null"} in schema["miss_m"]["anyOf"]
    gripper = json_schema(Gripper)["properties"]["state"]
    assert gripper["enum"] == [s.value for s in GripperState]


def test_non_finite_numbers_become_null_outside_strings() -> None:
    text = encode({"x": math.nan, "s": 'NaN "Infinity"', "v": np.array([1.0, -math.inf])})
    assert json.loads(text) == {"x": None, "s": 'NaN "Infinity"', "v": [1.0, None]}


def test_unloggable_values_are_refused_with_their_type(tmp_path: Path) -> None:
    with FlightRecorder(tmp_path / "f.mcap") as rec, pytest.raises(TypeError, match="set"):
        rec.record("/x", 0.0, {"a": {1, 2}})


def test_the_module_level_record_goes_to_the_active_recorder_only(tmp_path: Path) -> None:
    record(topics.PHASE, 0.0, PhaseChange(0.0, "hold"))  # nothing active: dropped silently
    rec = FlightRecorder(tmp_path / "f.mcap").activate()
    record(topics.PHASE, 1.0, PhaseChange(1.0, "track"))
    rec.close()
    record(topics.PHASE, 2.0, PhaseChange(2.0, "land"))
    assert [m["phase"] for m in read_log(rec.path)[topics.PHASE].messages] == ["track"]


def _write_with_sizes(path: Path, seconds: float) -> list[tuple[float, int]]:
    """A 50 Hz log of three topics; (log time, bytes on disk once recorded) per vehicle message."""
    sizes = []
    with FlightRecorder(path, flush_period_s=FLUSH_S, fsync_period_s=0) as rec:
        for i in range(int(seconds * RATE_HZ)):
            t = i / RATE_HZ
            rec.record(topics.VEHICLE, t, vehicle(t))
            rec.record(topics.TENSION, t, TensionSample(t, 9.8, i))
            rec.record(topics.SETPOINT, t, {"t": t, "roll": 0.0})
            sizes.append((t, path.stat().st_size))
    return sizes


@pytest.mark.parametrize("seed", range(8), ids=lambda s: f"cut{s}")
def test_a_cut_log_reads_to_its_last_whole_chunk(tmp_path: Path, seed: int) -> None:
    full = tmp_path / "full.mcap"
    sizes = _write_with_sizes(full, seconds=4.0)
    data = full.read_bytes()
    first_chunk = sizes[0][1]  # header and metadata, on disk before the first message
    cut = random.Random(seed).randrange(first_chunk, len(data))
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    log = read_log(cut_path)
    assert not log.complete and ("truncated" in log.problem or "without a footer" in log.problem)
    whole = read_log(full)[topics.VEHICLE]
    got = log.get(topics.VEHICLE)
    n = 0 if got is None else len(got)
    if got is not None:  # a prefix of what was written, value for value
        np.testing.assert_array_equal(got["p_I"], whole["p_I"][:n])
    on_disk = [t for t, size in sizes if size <= cut]
    if on_disk:  # the messages recorded before the cut's bytes were written: all but ~100 ms
        assert got is not None
        assert float(got.log_t[-1]) >= on_disk[-1] - MAX_LOSS_S


def test_a_cut_inside_the_header_cannot_be_read(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _write_with_sizes(full, seconds=0.1)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: len(MAGIC) + 5])
    with pytest.raises(LogError, match=r"cut\.mcap: truncated beyond repair"):
        read_log(cut)


def test_a_corrupt_chunk_is_skipped_and_the_rest_read(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    _write_with_sizes(path, seconds=1.0)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[3]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 10] ^= 0xFF  # in its compressed data
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.bad_chunks == 1 and log.complete
    assert 0 < len(log[topics.VEHICLE]) < 50


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, "no such flight log"),
        (b"", r"empty file \(0 bytes\)"),
        (b"t,x\n0,1\n", "not an MCAP flight log"),
        (MAGIC[:5], "truncated beyond repair"),
        (
            MAGIC + b"\x06" + (4).to_bytes(8, "little") + b"abcd",
            "not an MCAP flight log: its first record is CHUNK",
        ),
    ],
    ids=["missing", "empty", "csv", "half_magic", "no_header"],
)
def test_bad_files_give_clear_errors(tmp_path: Path, content: bytes | None, match: str) -> None:
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LogError, match=rf"bad\.mcap: {match}"):
        read_log(path)


def test_a_folder_is_not_a_log(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="is a folder"):
        read_log(tmp_path)


def test_a_log_without_messages_reads_empty(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    FlightRecorder(path, fsync_period_s=0)  # never closed: a kill before the first message
    log = read_log(path)
    assert log.message_count == 0 and not log.complete
    assert "without a footer" in log.problem


def test_the_background_fsync_runs(tmp_path: Path) -> None:
    with FlightRecorder(tmp_path / "f.mcap", fsync_period_s=0.01) as rec:
        rec.record(topics.TENSION, 0.0, TensionSample(0.0, 1.0, 0))
        rec.flush()
        deadline = time.monotonic() + 10.0
        while rec.stats.fsyncs == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rec.stats.fsyncs >= 1


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from uavdrop.log.recorder import FlightRecorder
    from uavdrop.state import VehicleState, TensionSample

    rec = FlightRecorder(sys.argv[1], flush_period_s=0.05)
    i = 0
    start = time.monotonic()
    while True:
        t = time.monotonic()
        rec.record("/vehicle", t, VehicleState(t=t, p_I=np.array([t, 0.0, 1.0])))
        rec.record("/tension", t, TensionSample(t, 9.8, i))
        print(repr(t), flush=True)
        i += 1
        time.sleep(max(0.0, start + i / 50.0 - time.monotonic()))
    """
)


@pytest.mark.parametrize("extra_s", [0.0, 0.13, 0.47], ids=["k0", "k1", "k2"])
def test_sigkill_of_a_50hz_writer_loses_at_most_100ms(tmp_path: Path, extra_s: float) -> None:
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert child.stdout is not None
    lines = []
    try:
        for _ in range(25):  # half a second of messages, then a little more
            lines.append(child.stdout.readline())
            assert lines[-1], "the writer died before it was killed"
        time.sleep(extra_s)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    lines += child.stdout.read().split()
    last_recorded = float(lines[-1])  # the newest message record() had returned from
    log = read_log(path)
    assert not log.complete
    got = log[topics.VEHICLE].log_t
    assert float(got[-1]) >= last_recorded - MAX_LOSS_S

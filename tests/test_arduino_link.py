"""The Arduino link against the simulated board: over a real pty (good frames, corrupt frames,
unplug and replug) and over an in-memory pipe; and the board's own behaviour (sample schedule,
fail-safe timing, settings) driven with explicit times. The protocol behaviour both boards share
(boot, refusals, fail-safe, settings) is tested on the simulated board and on the firmware alike
in test_board_protocol.py."""

from __future__ import annotations

import asyncio
import dataclasses
import random
import statistics
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
from structlog.testing import capture_logs

from uavdrop.config import Config, load_config
from uavdrop.links.arduino import ArduinoLink, open_serial
from uavdrop.links.arduino_protocol import (
    Ack,
    BadKind,
    BadLine,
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
    encode,
)
from uavdrop.links.transport import memory_pipe
from uavdrop.sim.arduino import ArduinoBoard, SimArduino
from uavdrop.state import GripperState, SharedState, TensionSample

TRUE_TENSION_N = 0.5 * 9.81  # a 0.5 kg load hanging still


@pytest.fixture(scope="module")
def cfg() -> Config:
    base = load_config()
    links = dataclasses.replace(
        base.links, arduino_reopen_s=0.05, arduino_ack_timeout_s=0.1, arduino_failsafe_s=1.0
    )
    sim = dataclasses.replace(
        base.sim, tension_rate_hz=80.0, tension_noise_n=0.05, tension_bias_n=0.02
    )
    return dataclasses.replace(base, links=links, sim=sim)


async def until(cond: Callable[[], bool], timeout: float = 3.0) -> None:
    """Wait (on the loop's clock) until ``cond()`` holds; fail the test if it never does."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            raise AssertionError(f"condition not met within {timeout} s")
        await asyncio.sleep(0.005)


class Rig:
    """A SimArduino on a pty and an ArduinoLink on its stable symlink, both running."""

    def __init__(self, cfg: Config, tmp_path: Path, **link_overrides: float) -> None:
        self.releases = 0
        self.sim = SimArduino(cfg.sim, lambda: TRUE_TENSION_N, seed=7, on_release=self._release)
        port = self.sim.open_pty(tmp_path)
        links = dataclasses.replace(cfg.links, arduino_port=port, **link_overrides)
        self.state = SharedState()
        self.link = ArduinoLink(links, self.state)
        self.tasks = [asyncio.create_task(self.sim.run()), asyncio.create_task(self.link.run())]

    def _release(self) -> None:
        self.releases += 1

    async def ready(self) -> None:
        link = self.link
        await until(lambda: link.board_status is not None and not link.board_status.failsafe)

    async def collect(self, n: int) -> list[TensionSample]:
        """The next ``n`` distinct samples, polled from the shared state."""
        seen: list[TensionSample] = []
        while len(seen) < n:
            sample = self.state.tension
            if sample is not None and (not seen or sample.seq != seen[-1].seq):
                seen.append(sample)
            await asyncio.sleep(0.001)
        return seen

    async def stop(self) -> None:
        for task in self.tasks:
            assert not task.done(), f"a task ended: {task!r}"
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


@pytest.fixture
async def rig(cfg: Config, tmp_path: Path) -> AsyncIterator[Rig]:
    r = Rig(cfg, tmp_path)
    await r.ready()
    yield r
    await r.stop()


# --- over a pty ----------------------------------------------------------------------------------


async def test_tension_values_and_rate(rig: Rig, cfg: Config) -> None:
    samples = await rig.collect(60)
    values = [s.tension_n for s in samples]
    # mean within 4.6 standard errors of source + bias; spread near the configured noise
    expected = TRUE_TENSION_N + cfg.sim.tension_bias_n
    assert statistics.fmean(values) == pytest.approx(expected, abs=0.03)
    assert 0.03 < statistics.stdev(values) < 0.08
    # rate from the board's sequence numbers over the loop time they arrived in
    first, last = samples[0], samples[-1]
    rate = ((last.seq - first.seq) % 65536) / (last.t - first.t)
    assert rate == pytest.approx(cfg.sim.tension_rate_hz, rel=0.25)
    assert rig.state.health.arduino_errors == 0


async def test_gripper_open_and_close_acknowledged(rig: Rig) -> None:
    assert rig.state.gripper.state is GripperState.CLOSED
    assert await rig.link.open_gripper()
    assert rig.sim.gripper_open
    assert rig.releases == 1
    assert rig.state.gripper.state is GripperState.OPEN
    assert rig.state.gripper.commanded_open
    await until(lambda: rig.link.board_status is not None and rig.link.board_status.gripper_open)
    assert await rig.link.close_gripper()
    assert not rig.sim.gripper_open
    assert rig.state.gripper.state is GripperState.CLOSED
    assert not rig.state.gripper.commanded_open
    assert rig.releases == 1


async def test_link_sets_the_configured_failsafe_timeout(rig: Rig, cfg: Config) -> None:
    await until(lambda: rig.sim.board.failsafe_ms == round(cfg.links.arduino_failsafe_s * 1000))
    report = await rig.link.read_config()
    assert report is not None
    assert report.failsafe_ms == 1000


async def test_calibration_is_applied_by_the_board(rig: Rig) -> None:
    assert await rig.link.set_calibration(offset=8000, scale_nn=50000)
    await rig.collect(2)
    samples = await rig.collect(30)
    assert rig.link.parser_stats.bad == 0
    # the same tension, now 4.925 N / 50 000 nN per count = 98 500 counts above the zero
    assert statistics.fmean(s.tension_n for s in samples) == pytest.approx(4.925, abs=0.05)
    assert rig.link.last_sample is not None
    assert rig.link.last_sample.raw == pytest.approx(8000 + 98500, abs=1000)
    report = await rig.link.read_config()
    assert report is not None
    assert (report.offset, report.scale_nn) == (8000, 50000)


@pytest.mark.parametrize(
    ("data", "kind"),
    [
        (b"$T,5,999999,1*00\n", BadKind.BAD_CHECKSUM),
        (b"\x00\xffline noise\n", BadKind.GARBAGE),
        (b"$T,6,999", BadKind.CORRUPT),  # truncated: the board's next line starts with "$"
        (b"$T," + b"9" * 200 + b"\n", BadKind.TOO_LONG),
    ],
    ids=["bad-checksum", "garbage", "truncated", "over-long"],
)
async def test_corrupt_frame_counted_and_dropped(rig: Rig, data: bytes, kind: BadKind) -> None:
    await rig.collect(3)
    errors = rig.state.health.arduino_errors
    count = getattr(rig.link.parser_stats, kind.value)
    rig.sim.inject(data)
    samples = await rig.collect(10)
    assert rig.state.health.arduino_errors == errors + 1
    assert getattr(rig.link.parser_stats, kind.value) == count + 1
    assert all(abs(s.tension_n - TRUE_TENSION_N) < 0.5 for s in samples)  # never the 999.999 N


async def test_garbage_storm_does_not_stop_the_link(rig: Rig) -> None:
    rng = random.Random(3)
    for _ in range(20):
        rig.sim.inject(bytes(rng.randrange(256) for _ in range(500)))
        await asyncio.sleep(0.002)
    rig.sim.inject(b"\n")
    await rig.collect(10)
    assert rig.state.health.arduino_errors > 0
    assert all(not t.done() for t in rig.tasks)
    assert await rig.link.open_gripper()


async def test_unplug_and_replug_recovers_the_stream(rig: Rig) -> None:
    loop = asyncio.get_running_loop()
    await rig.collect(3)
    with capture_logs() as logs:
        rig.sim.unplug()
        await until(lambda: not rig.link.connected)
        assert rig.state.gripper.state is GripperState.UNKNOWN
        await asyncio.sleep(0.2)  # a few failed re-open attempts
        assert await rig.link.open_gripper() is False  # nobody to answer
        replugged = loop.time()
        rig.sim.replug()
        await until(lambda: rig.link.connected)
        fresh = await rig.collect(5)
    assert fresh[-1].t > replugged
    assert rig.state.health.arduino_reconnects == 1
    events = [entry["event"] for entry in logs]
    assert "arduino_lost" in events
    assert events.count("arduino_unavailable") == 1  # reported once, not per attempt
    assert "arduino_connected" in events
    await rig.ready()
    assert await rig.link.open_gripper()


async def test_open_serial_refuses_a_missing_port(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="ttyNOPE"):
        await open_serial(str(tmp_path / "ttyNOPE"), 115200)


async def test_heartbeat_failsafe_refuses_open(cfg: Config, tmp_path: Path) -> None:
    # one heartbeat at connection, the next only 10 s later: the 0.2 s fail-safe engages
    r = Rig(cfg, tmp_path, arduino_heartbeat_hz=0.1, arduino_failsafe_s=0.2)
    try:
        await until(lambda: r.sim.board.failsafe_ms == 200)
        await until(lambda: r.sim.failsafe)
        await until(lambda: r.link.board_status is not None and r.link.board_status.failsafe)
        assert await r.link.open_gripper() is False
        assert r.link.stats.refused == 1
        assert not r.sim.gripper_open
        assert r.releases == 0
        assert r.state.gripper.state is GripperState.CLOSED
    finally:
        await r.stop()


# --- over an in-memory pipe (fast mode) ----------------------------------------------------------


async def test_link_over_a_memory_pipe(cfg: Config) -> None:
    a, b = memory_pipe()
    sim = SimArduino(cfg.sim, lambda: 2.0, seed=1)
    sim.attach(b)
    state = SharedState()
    link = ArduinoLink.over_stream(cfg.links, state, a)
    tasks = [asyncio.create_task(sim.run()), asyncio.create_task(link.run())]
    await until(lambda: link.board_status is not None and not link.board_status.failsafe)
    await until(lambda: link.stats.samples >= 10)
    assert state.tension is not None
    assert state.tension.tension_n == pytest.approx(2.02, abs=0.25)
    assert await link.open_gripper()
    assert sim.gripper_open
    a.close()  # the pipe goes away: reported, run() keeps going without raising
    await until(lambda: not link.connected)
    await asyncio.sleep(0.2)
    assert not any(t.done() for t in tasks)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def test_late_duplicate_ack_is_harmless(cfg: Config) -> None:
    """A board that answers slower than the ack timeout: the resend's ack completes the command,
    and the late ack of the first send is ignored."""
    a, board = memory_pipe()
    state = SharedState()
    link = ArduinoLink.over_stream(cfg.links, state, a)
    task = asyncio.create_task(link.run())
    parser = LineParser()
    commands: list[GripperCommand] = []

    async def slow_board() -> None:
        while len(commands) < 2:
            for msg in parser.feed(await board.read()):
                if isinstance(msg, GripperCommand):
                    commands.append(msg)
        await asyncio.sleep(0.01)
        board.write(encode(Ack(commands[0].cmd_id, "G")) * 2)  # once per send, both late

    answer = asyncio.create_task(slow_board())
    assert await link.open_gripper()
    await answer
    await asyncio.sleep(0.02)
    assert commands[0] == commands[1]  # the resend repeats the command id
    assert link.stats.resends >= 1
    assert link.stats.stale_replies == 1
    assert state.health.arduino_errors == 0
    assert not task.done()
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


# --- the board alone, with explicit times --------------------------------------------------------


def make_board(**kw: float) -> ArduinoBoard:
    params = {"rate_hz": 80.0, "noise_n": 0.0, "bias_n": 0.0} | kw
    return ArduinoBoard(lambda: TRUE_TENSION_N, rng=random.Random(0), **params)


def lines(data: bytes) -> list[Message]:
    return [m for m in LineParser().feed(data) if not isinstance(m, BadLine)]


def test_board_sends_80_samples_per_second_with_consecutive_seqs() -> None:
    board = make_board()
    board.boot(0.0)
    out: list[Message] = []
    for k in range(1, 401):  # polled at 400 Hz for 1 s
        out += lines(board.poll(k / 400))
    samples = [m for m in out if isinstance(m, Tension)]
    assert len(samples) == 80
    assert [s.seq for s in samples] == list(range(80))
    # 4.905 N = 196 200 counts of 25 000 nN above the 8000-count zero
    assert {(s.tension_mn, s.raw) for s in samples} == {(4905, 204200)}
    assert sum(isinstance(m, Status) for m in out) == 2  # 2 Hz


def test_board_failsafe_engages_after_timeout_and_closes_the_gripper() -> None:
    board = make_board()
    board.boot(0.0)
    assert lines(board.receive(encode(Heartbeat()), 0.1)) == [Status(False, False, 1000)]
    assert lines(board.receive(encode(GripperCommand(1, open=True)), 0.2)) == [
        Ack(1, "G"),
        Status(gripper_open=True, failsafe=False, failsafe_ms=1000),
    ]
    board.poll(1.05)
    assert board.gripper_open  # 0.95 s after the heartbeat: still armed
    out = lines(board.poll(1.11))
    assert Status(gripper_open=False, failsafe=True, failsafe_ms=1000) in out
    assert not board.gripper_open
    assert lines(board.receive(encode(GripperCommand(2, open=True)), 1.2)) == [
        Error(2, ErrorCode.FS)
    ]
    assert lines(board.receive(encode(GripperCommand(3, open=False)), 1.2)) == [Ack(3, "G")]


def test_board_settings_round_trip() -> None:
    board = make_board()
    board.boot(0.0)
    assert lines(board.receive(encode(SetCalibration(4, 100, 10000)), 0.1)) == [Ack(4, "C")]
    assert lines(board.receive(encode(SetFailsafe(5, 2500)), 0.1)) == [
        Ack(5, "F"),
        Status(gripper_open=False, failsafe=True, failsafe_ms=2500),
    ]
    assert lines(board.receive(encode(ReadConfig(6)), 0.1)) == [ConfigReport(6, 100, 10000, 2500)]
    samples = [m for m in lines(board.poll(0.02)) if isinstance(m, Tension)]
    # 4.905 N / 10 000 nN per count = 490 500 counts above the 100-count zero
    assert samples == [Tension(0, 4905, 490600)]
    board.boot(1.0)  # settings live in EEPROM: they survive a restart
    assert (board.offset, board.scale_nn, board.failsafe_ms) == (100, 10000, 2500)


def test_board_tension_noise_and_bias() -> None:
    board = make_board(noise_n=0.05, bias_n=0.02)
    board.boot(0.0)
    out: list[Message] = []
    for k in range(1, 2001):
        out += lines(board.poll(k / 200))
    values = [m.tension_n for m in out if isinstance(m, Tension)]
    assert len(values) == 800
    assert statistics.fmean(values) == pytest.approx(TRUE_TENSION_N + 0.02, abs=0.006)  # 3.4 SE
    assert statistics.stdev(values) == pytest.approx(0.05, rel=0.1)


@pytest.mark.parametrize(
    ("late_s", "n_samples"),
    [(0.05, 4), (10.0, 1)],
    ids=["catches-up", "restarts-schedule"],
)
def test_board_polled_late(late_s: float, n_samples: int) -> None:
    board = make_board()
    board.boot(0.0)
    samples = [m for m in lines(board.poll(late_s)) if isinstance(m, Tension)]
    assert len(samples) == n_samples

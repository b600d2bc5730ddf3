"""Fuzzing the two byte intakes: the Arduino line parser and the MAVLink link's ``feed``.

``uavdrop bench fuzz [--inputs N] [--target arduino|mavlink|both]`` feeds each intake N inputs:
half arbitrary bytes, half valid frames with mutations (byte flips, insertions, deletions,
replacements, truncation, splices of two frames). Hypothesis drives the generation (pure
generation: no shrinking, no example database); for speed each hypothesis example is the seed
of a ``random.Random`` that draws a batch of ``BATCH`` inputs. Each input is followed
by a flush (``\\n`` on the Arduino line; on MAVLink valid heartbeats until the parser's buffer is
empty, as a lengthened frame swallows what follows), then checked:

- **crash**: the intake raised (both are documented never to raise on bad bytes);
- **hang**: one input took longer than ``--limit-ms`` (default 1 s; a SIGALRM watchdog at that
  limit also breaks a true endless loop); the slowest input is printed too: on a loaded machine
  scheduling alone stalls an input for tens of milliseconds;
- **uncounted**: a mutated frame that differs from the valid one was neither counted as bad nor
  decoded as a valid message (the latter is an undetected corruption, counted apart: a CRC
  collision, CRC-8 on the Arduino line, CRC-16 on MAVLink).

It prints inputs/s and the counters; :func:`check_arduino` and :func:`check_mavlink` are the
per-input oracles the bounded property tests of ``tests/test_fuzz.py`` use too.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from types import FrameType
from typing import Any, Literal

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import load_config
from uavdrop.links import arduino_protocol as ap
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.transport import memory_pipe
from uavdrop.state import SharedState

Target = Literal["arduino", "mavlink"]
BATCH = 200
"""inputs per hypothesis example (generation cost is shared over a batch)"""

ARDUINO_CORPUS: tuple[bytes, ...] = tuple(
    ap.encode(m)
    for m in (
        ap.Tension(seq=7, tension_mn=2453, raw=-8388608),
        ap.Status(gripper_open=False, failsafe=False, failsafe_ms=1000),
        ap.Ack(cmd_id=42, command="G"),
        ap.Boot(version=ap.PROTOCOL_VERSION, cause=next(iter(ap.BootCause))),
        ap.Heartbeat(),
        ap.GripperCommand(cmd_id=3, open=True),
    )
)
"""valid Arduino lines the mutations start from"""


def _mavlink_corpus() -> tuple[bytes, ...]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mav.heartbeat_encode(2, 3, 217, 4, 4),
        mav.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03),
        mav.local_position_ned_encode(1000, 1.0, 2.0, -5.0, 0.1, 0.2, -0.3),
        mav.command_ack_encode(400, 0),
        mav.statustext_encode(4, b"PreArm: fuzz"),
    ]
    return tuple(bytes(m.pack(mav)) for m in msgs)


MAVLINK_CORPUS = _mavlink_corpus()
"""valid MAVLink2 frames from the autopilot (system 1, component 1)"""
_HEARTBEAT = MAVLINK_CORPUS[0]
_FLUSH_FRAMES = 16  # 16 heartbeats are longer than the longest frame (280 bytes)


@dataclass
class FuzzStats:
    """Counters of one fuzzed target."""

    target: str
    inputs: int = 0
    mutated: int = 0
    """inputs that were mutated valid frames (the rest: arbitrary bytes)"""
    crashes: int = 0
    hangs: int = 0
    uncounted: int = 0
    """mutated frames neither counted as bad nor decoded"""
    undetected: int = 0
    """mutated frames that decoded as a valid message (a splice that is a whole valid frame, an
    equivalent spelling such as a lower-case checksum, or a checksum collision)"""
    bad_counted: int = 0
    """bad lines or frames the intake counted"""
    slowest_ms: float = 0.0
    seconds: float = 0.0
    examples: list[str] = field(default_factory=list)
    """the first few failing inputs, hex"""

    @property
    def rate(self) -> float:
        """Inputs per second."""
        return self.inputs / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        """The counters as JSON, with the rate."""
        return {**asdict(self), "inputs_per_s": round(self.rate, 1)}


@dataclass(frozen=True)
class Verdict:
    """What one input did to an intake."""

    bad_counted: int
    decoded: int
    """valid messages decoded from the input itself (flush excluded)"""


def check_arduino(data: bytes) -> Verdict:
    """Feed ``data`` then ``\\n`` to a fresh LineParser; every line is a message or counted once."""
    parser = ap.LineParser()
    events = parser.feed(data) + parser.feed(b"\n")
    stats = parser.stats
    if stats.messages + stats.bad != len(events):
        raise AssertionError(f"{len(events)} lines but {stats.messages} + {stats.bad} counted")
    return Verdict(stats.bad, stats.messages)


def mavlink_link() -> tuple[MavlinkLink, SharedState]:
    """A MavlinkLink on an in-memory pipe, to feed bytes to."""
    cfg = load_config()
    state = SharedState()
    _, end = memory_pipe()
    return MavlinkLink(end, cfg.links, cfg.vehicle, state), state


def check_mavlink(link: MavlinkLink, state: SharedState, data: bytes) -> Verdict:
    """Feed ``data`` then valid heartbeats to ``link``; its errors and the valid frames decoded
    (from any system: a frame of another system id is valid, and ignored by the link).

    The heartbeats resynchronise the parser, so each input starts from a clean state.
    """
    parser = link._mav  # its counters: frames decoded from any system; bytes still waiting
    before = state.health.mavlink_errors
    packets = parser.total_packets_received
    link.feed(data, 0.0)
    bad = state.health.mavlink_errors - before  # bad data, unknown ids, unusable messages
    decoded = max(0, parser.total_packets_received - packets - bad)
    for _ in range(_FLUSH_FRAMES):
        if parser.buf_len() == 0:
            break
        link.feed(_HEARTBEAT, 0.0)
    return Verdict(state.health.mavlink_errors - before, decoded)


def mutations(rng: random.Random) -> list[tuple[int, int, int]]:
    """1-4 (operation, position, byte): 0 flip, 1 insert, 2 delete, 3 truncate, 4 replace."""
    return [
        (rng.randrange(5), rng.randrange(1 << 16), rng.randrange(256))
        for _ in range(rng.randint(1, 4))
    ]


def mutate(frame: bytes, ops: list[tuple[int, int, int]], other: bytes) -> bytes:
    """``frame`` with ``ops`` applied (and spliced with ``other`` where an op says so)."""
    out = bytearray(frame)
    for op, where, byte in ops:
        i = where % (len(out) + 1)
        if op == 0 and out:
            out[i % len(out)] ^= 1 << (byte % 8)
        elif op == 1:
            out.insert(i, byte)
        elif op == 2 and out:
            del out[i % len(out)]
        elif op == 3:
            out = out[:i] + (other[byte % len(other) :] if byte & 1 else b"")
        elif op == 4 and out:
            out[i % len(out)] = byte
    return bytes(out)


def draw_input(rng: random.Random, corpus: tuple[bytes, ...]) -> tuple[bytes, bytes | None]:
    """One input: arbitrary bytes (None), or a mutated frame with the frame it came from."""
    if rng.random() < 0.5:
        return rng.randbytes(rng.randrange(300)), None
    frame = rng.choice(corpus)
    return mutate(frame, mutations(rng), rng.choice(corpus)), frame


def must_count(target: Target, data: bytes, frame: bytes | None) -> bool:
    """Whether ``data``, a mutation of ``frame``, is a damaged frame the intake must count.

    Not when unchanged, nor when nothing of a frame is left (empty, or only line ends).
    """
    if frame is None or data == frame:
        return False
    return bool(data.strip(b"\r\n")) if target == "arduino" else bool(data)


class _Hang(Exception):  # noqa: N818 - a signal, not an error
    pass


@contextmanager
def _watchdog(limit_s: float) -> Iterator[Callable[[], object]]:
    def ring(signum: int, frame: FrameType | None) -> None:
        raise _Hang

    old = signal.signal(signal.SIGALRM, ring)
    try:
        yield lambda: signal.setitimer(signal.ITIMER_REAL, limit_s)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def fuzz(target: Target, inputs: int, limit_ms: float = 1000.0, seed: int = 0) -> FuzzStats:
    """Feed ``inputs`` generated inputs to ``target``'s intake; the counters."""
    stats = FuzzStats(target)
    corpus = ARDUINO_CORPUS if target == "arduino" else MAVLINK_CORPUS
    link, state = mavlink_link()

    def one(data: bytes) -> Verdict:
        return check_arduino(data) if target == "arduino" else check_mavlink(link, state, data)

    examples = max(1, -(-inputs // BATCH))
    start = time.perf_counter()

    with _watchdog(limit_ms / 1e3) as arm:

        @settings(
            max_examples=examples,
            database=None,
            deadline=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
            derandomize=False,
        )
        @given(st.integers(0, 2**64 - 1))
        def run(batch_seed: int) -> None:
            rng = random.Random(batch_seed)
            for _ in range(BATCH):
                if stats.inputs >= inputs:
                    return
                data, frame = draw_input(rng, corpus)
                changed = must_count(target, data, frame)
                stats.inputs += 1
                stats.mutated += frame is not None
                t0 = time.perf_counter()
                arm()
                try:
                    verdict = one(data)
                except _Hang:
                    stats.hangs += 1
                    _keep(stats, data)
                    continue
                except Exception:
                    stats.crashes += 1
                    _keep(stats, data)
                    continue
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0.0)
                ms = (time.perf_counter() - t0) * 1e3
                stats.slowest_ms = max(stats.slowest_ms, ms)
                if ms > limit_ms:
                    stats.hangs += 1
                    _keep(stats, data)
                stats.bad_counted += verdict.bad_counted
                if changed and verdict.bad_counted == 0:
                    if verdict.decoded:
                        stats.undetected += 1
                    else:
                        stats.uncounted += 1
                        _keep(stats, data)

        round_seed = seed
        while stats.inputs < inputs:  # hypothesis may stop early when it thinks it has seen all
            hypothesis_seed(round_seed)(run)()
            round_seed += 1
    stats.seconds = time.perf_counter() - start
    return stats


def _keep(stats: FuzzStats, data: bytes) -> None:
    if len(stats.examples) < 5:
        stats.examples.append(data.hex())


def main(args: argparse.Namespace) -> int:
    """``uavdrop bench fuzz``: 0 when no crash, hang or uncounted bad frame was found."""
    targets: list[Target] = ["arduino", "mavlink"] if args.target == "both" else [args.target]
    results = [fuzz(t, args.inputs, args.limit_ms, args.seed) for t in targets]
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
    else:
        for r in results:
            print(
                f"{r.target:8s} {r.inputs} inputs ({r.mutated} mutated frames) in {r.seconds:.1f} s"
                f" = {r.rate:,.0f} inputs/s; crashes {r.crashes}, hangs {r.hangs} "
                f"(> {args.limit_ms} ms; slowest {r.slowest_ms:.2f} ms), bad counted "
                f"{r.bad_counted}, uncounted {r.uncounted}, undetected corruptions {r.undetected}"
            )
            for example in r.examples:
                print(f"  failing input: {example}")
    return 0 if all(r.crashes == r.hangs == r.uncounted == 0 for r in results) else 1

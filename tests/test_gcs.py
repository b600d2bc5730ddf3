"""GCS reporting: STATUSTEXT severities, lengths and chunks; NAMED_VALUE_FLOAT names and rate.

Sent by a real MavlinkLink into a memory pipe and decoded on the other end, on the virtual-time
loop (so "10 s at 2 Hz" is exact loop time, not a timed assertion).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import numpy as np
import pytest
from link_rig import Tap, virtual
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from release_rig import waiting_check

from uavdrop.config import Config, load_config
from uavdrop.links.gcs import GcsReporter, figures, statustext_chunks
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.links.transport import memory_pipe
from uavdrop.state import LoadEstimate, SharedState


def config(hz: float = 2.0) -> Config:
    return load_config(overrides={"links": {"gcs_figures_hz": hz}})


@pytest.mark.parametrize(
    ("length", "sizes"),
    [(10, [10]), (50, [50]), (51, [50, 1]), (100, [50, 50, 0]), (150, [50, 50, 50, 0])],
    ids=["short", "exactly-50", "51", "100-needs-terminator", "150"],
)
def test_chunk_sizes(length: int, sizes: list[int]) -> None:
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == sizes
    assert "".join(chunks) == text


def test_long_text_is_cut_to_four_chunks_with_an_ellipsis() -> None:
    chunks = statustext_chunks("x" * 300)
    assert [len(c) for c in chunks] == [50, 50, 50, 49]
    assert "".join(chunks).endswith("x...")


def test_text_is_made_printable_ascii() -> None:
    assert statustext_chunks("tilt 40\u00b0\nlimit\x00 \u03b8") == ["tilt 40? limit  ?"]


def test_link_refuses_overlong_statustext_and_bad_names() -> None:
    cfg = config()
    a, _b = memory_pipe()
    link = MavlinkLink(a, cfg.links, cfg.vehicle, SharedState())
    with pytest.raises(ValueError, match="at most 50 ASCII"):
        link.send_statustext(6, "y" * 51)
    with pytest.raises(ValueError, match="MAV_SEVERITY"):
        link.send_statustext(8, "ok")
    for name in ("swing_angle_deg", "", "miss\x00m", "\u03b8_deg"):
        with pytest.raises(ValueError, match="1 to 10 ASCII"):
            link.send_named_value(name, 1.0)


class Gcs:
    """The reporter on a MavlinkLink whose written frames are decoded."""

    def __init__(self, cfg: Config) -> None:
        a, _b = memory_pipe()
        self.tap = Tap(a)
        self.link = MavlinkLink(self.tap, cfg.links, cfg.vehicle, SharedState())
        self.reporter = GcsReporter(self.link, cfg)

    def of(self, kind: str) -> list[mavlink2.MAVLink_message]:
        return [m for m in self.tap.decoded() if m.get_type() == kind]


def text_of(msg: mavlink2.MAVLink_message) -> str:
    raw = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode()
    return str(raw).rstrip("\x00")


def test_events_have_their_severities() -> None:
    async def main() -> None:
        gcs = Gcs(config())
        gcs.reporter.phase("track", "at height with a target")
        gcs.reporter.release(miss_m=0.123, height_m=8.04)
        gcs.reporter.failsafe("MAVLink link lost")
        sent = [(int(m.severity), text_of(m)) for m in gcs.of("STATUSTEXT")]
        assert sent == [
            (mavlink2.MAV_SEVERITY_INFO, "phase track: at height with a target"),
            (mavlink2.MAV_SEVERITY_NOTICE, "RELEASE pred. miss 0.12 m at 8.0 m"),
            (mavlink2.MAV_SEVERITY_CRITICAL, "FAILSAFE: MAVLink link lost"),
        ]
        assert all(m.get_srcComponent() == 191 for m in gcs.of("STATUSTEXT"))

    virtual(main())


def test_long_failsafe_goes_as_chunks_and_repeats_are_dropped() -> None:
    async def main() -> None:
        gcs = Gcs(config())
        reason = "task nmpc failed: solver returned infeasible twice in a row at t = 41.2 s"
        gcs.reporter.failsafe(reason)
        gcs.reporter.failsafe(reason)
        parts = gcs.of("STATUSTEXT")
        assert len(parts) == 2
        assert {m.id for m in parts} == {1} and [m.chunk_seq for m in parts] == [0, 1]
        assert len(text_of(parts[0])) == 50
        assert "".join(text_of(m) for m in parts) == f"FAILSAFE: {reason}"
        await asyncio.sleep(6.0)  # past REPEAT_S: the same event is news again
        gcs.reporter.failsafe(reason)
        assert len(gcs.of("STATUSTEXT")) == 4 and gcs.of("STATUSTEXT")[-1].id == 2

    virtual(main())


def fresh_estimates(state: SharedState, now: float, angle_rad: float) -> None:
    n_I = np.array([math.sin(angle_rad), 0.0, -math.cos(angle_rad)])
    state.load = LoadEstimate(now, n_I, np.zeros(3), (0.0, angle_rad), (0.0, 0.0))
    state.release = waiting_check(now, miss_m=0.25)


def test_figures_closed_forms_and_staleness() -> None:
    state = SharedState()
    fresh_estimates(state, 10.0, math.radians(30.0))
    got = figures(state, 10.5, solve_ms=3.5)
    assert got == pytest.approx({"miss_m": 0.25, "swing_deg": 30.0, "solve_ms": 3.5})
    assert figures(state, 11.5, solve_ms=math.nan) == {}


def test_named_values_stream_at_the_configured_rate() -> None:
    async def main() -> None:
        gcs = Gcs(config(hz=2.0))
        state = SharedState()
        loop = asyncio.get_running_loop()

        async def estimator() -> None:
            while loop.time() < 9.75:
                fresh_estimates(state, loop.time(), math.radians(12.0))
                await asyncio.sleep(0.02)

        solve: Callable[[], float | None] = lambda: 4.0  # noqa: E731
        task = loop.create_task(gcs.reporter.run(state, solve))
        await estimator()
        counts_live = _count(gcs)
        await asyncio.sleep(5.0)  # estimates stale after 10.75 s: only solve_ms goes on
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        assert counts_live["miss_m"] == counts_live["swing_deg"] == 20
        counts = _count(gcs)
        assert counts["miss_m"] == 22 and counts["solve_ms"] == 30
        values = gcs.of("NAMED_VALUE_FLOAT")
        assert {_name(m) for m in values} == {"miss_m", "swing_deg", "solve_ms"}
        swing = [m.value for m in values if _name(m) == "swing_deg"]
        assert swing[0] == pytest.approx(12.0, abs=1e-4)

    virtual(main())


def _name(msg: mavlink2.MAVLink_message) -> str:
    raw = msg.name if isinstance(msg.name, str) else bytes(msg.name).decode()
    return str(raw).rstrip("\x00")


def _count(gcs: Gcs) -> dict[str, int]:
    counts: dict[str, int] = {}
    for m in gcs.of("NAMED_VALUE_FLOAT"):
        counts[_name(m)] = counts.get(_name(m), 0) + 1
    return counts

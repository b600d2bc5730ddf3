"""One time base, two clocks: the real event loop, or a virtual-time loop for fast mode.

Every task reads time from its running loop (``loop.time()``) and waits with ``asyncio.sleep``.
In fast mode the loop is a :class:`VirtualTimeLoop`: its ``time()`` is virtual, and whenever
every task is waiting on a timer it jumps straight to the next one (the idea of the
``looptime`` package), so the same code runs deterministically and as fast as the CPU allows.
Work done in other threads would not be waited for, so fast mode runs everything on the loop.
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class _JumpingSelector(selectors.DefaultSelector):
    """A selector that, when nothing is ready, advances the loop's virtual time by the timeout."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 0.0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:  # no timer pending: only outside events (threads, signals) can wake us
            return super().select(None)
        self.now += timeout
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop whose clock starts at 0 and only moves when every task waits."""

    def __init__(self) -> None:
        self._jumping = _JumpingSelector()
        super().__init__(self._jumping)

    def time(self) -> float:
        """Virtual seconds since the loop was made."""
        return self._jumping.now


def run(main: Coroutine[Any, Any, T], *, virtual: bool = False) -> T:
    """Run ``main`` on a fresh real-time loop, or on a :class:`VirtualTimeLoop` when ``virtual``."""
    if not virtual:
        return asyncio.run(main)
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(main)

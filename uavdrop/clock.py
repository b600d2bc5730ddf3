"""One time base, two clocks: the real event loop, or a virtual-time loop for fast mode.

Every task reads time from its running loop (``loop.time()``) and waits with ``asyncio.sleep``.
In fast mode the loop is a :class:`VirtualTimeLoop`: its ``time()`` is virtual, and whenever
every task is waiting on a timer it jumps straight to the next one (the idea of the
``looptime`` package), so the same code runs deterministically and as fast as the CPU allows.
Work done in other threads would not be waited for, so fast mode runs everything on the loop.

Computing takes no virtual time by itself. Fast mode charges it: a fixed nominal cost
(``[sim] fast_charge = "fixed"``), or the work's measured CPU time scaled by ``[sim] cpu_scale``
(``"measured"``): :func:`charge` moves the clock on as if the loop had been busy that long
(nothing else on the loop runs meanwhile, as on the vehicle), and :func:`charged` does that
after every step of a task, so a task costs what its code really costs on this CPU.
"""

from __future__ import annotations

import asyncio
import selectors
import time
import types
from collections.abc import Coroutine, Generator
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
    """An event loop whose clock starts at 0 and only moves when every task waits, or when work
    is charged to it."""

    def __init__(self) -> None:
        self._jumping = _JumpingSelector()
        self._busy: tuple[float, float] | None = None
        """(thread CPU time at the start of a charged step [s], its scale [-]) while one runs"""
        self.charged_s: dict[str, float] = {}
        """virtual time charged so far per task name [s]"""
        super().__init__(self._jumping)

    def time(self) -> float:
        """Virtual seconds since the loop was made (within a charged step: with its CPU time so
        far, so a timer it starts counts from after the work done)."""
        if self._busy is None:
            return self._jumping.now
        start, scale = self._busy
        return self._jumping.now + (time.thread_time() - start) * scale

    def charge(self, seconds: float) -> None:
        """Move the clock on by ``seconds`` of work done on the loop (timers due meanwhile fire
        late, as they would behind real work)."""
        self._jumping.now += max(0.0, seconds)
        self._account(max(0.0, seconds))

    def _account(self, seconds: float) -> None:
        task = asyncio.current_task(self)
        name = task.get_name() if task is not None else "-"
        self.charged_s[name] = self.charged_s.get(name, 0.0) + seconds

    def begin_work(self, cpu_scale: float) -> None:
        """From now until :meth:`end_work`, this thread's CPU time × ``cpu_scale`` is charged."""
        self._busy = (time.thread_time(), cpu_scale)

    def end_work(self) -> None:
        """Charge the CPU time since :meth:`begin_work`."""
        now = self.time()
        self._account(now - self._jumping.now)
        self._jumping.now = now
        self._busy = None


def charge(seconds: float) -> None:
    """Charge ``seconds`` of work on the running loop's clock when it is virtual (real time has
    already paid for it)."""
    loop = asyncio.get_running_loop()
    if isinstance(loop, VirtualTimeLoop):
        loop.charge(seconds)


@types.coroutine
def _charged_steps(
    coro: Coroutine[Any, Any, T], loop: VirtualTimeLoop, cpu_scale: float
) -> Generator[Any, Any, T]:
    """Drive ``coro`` step by step, charging each step's thread CPU time × ``cpu_scale``."""
    value: Any = None
    error: BaseException | None = None
    while True:
        loop.begin_work(cpu_scale)
        try:
            yielded = coro.send(value) if error is None else coro.throw(error)
        except StopIteration as done:
            return done.value  # type: ignore[no-any-return]
        finally:
            loop.end_work()
        try:
            value, error = (yield yielded), None
        except BaseException as exc:  # cancellation goes on to the inner task
            value, error = None, exc


async def charged(coro: Coroutine[Any, Any, T], cpu_scale: float) -> T:
    """Run ``coro``; on a virtual loop each of its steps costs its thread CPU time ×
    ``cpu_scale`` of virtual time (on a real loop the work has already taken real time)."""
    loop = asyncio.get_running_loop()
    if not isinstance(loop, VirtualTimeLoop):
        return await coro
    return await _charged_steps(coro, loop, cpu_scale)


def run(main: Coroutine[Any, Any, T], *, virtual: bool = False) -> T:
    """Run ``main`` on a fresh real-time loop, or on a :class:`VirtualTimeLoop` when ``virtual``."""
    if not virtual:
        return asyncio.run(main)
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        return runner.run(main)

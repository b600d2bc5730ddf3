"""The task supervisor: every job is a task; one that raises or stops making progress is noticed.

A task registered as *watched* must call :meth:`Supervisor.beat` at least every
``stall_timeout_s``; a task that raises, returns when it should run forever, or goes silent is
reported once to ``on_failure`` (the application turns that into a failsafe, never silence).
"""

from __future__ import annotations

import asyncio
import functools
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import structlog

log = structlog.get_logger("uavdrop.supervisor")


@dataclass
class _Job:
    name: str
    task: asyncio.Task[Any]
    watched: bool
    forever: bool
    last_beat: float = -math.inf
    failed: bool = False


@dataclass
class Supervisor:
    """Owns the application's tasks and watches them."""

    stall_timeout_s: float
    """a watched task silent this long has failed [s]"""
    on_failure: Callable[[str, str], Coroutine[Any, Any, None]]
    """called once per failed task with (task name, reason)"""
    check_period_s: float = 0.1
    """how often stalls are looked for [s]"""
    _jobs: dict[str, _Job] = field(default_factory=dict)
    failures: list[tuple[str, str]] = field(default_factory=list)
    """(task, reason) of every failure seen"""

    def spawn(
        self,
        name: str,
        coro: Coroutine[Any, Any, Any],
        *,
        watched: bool = False,
        forever: bool = True,
    ) -> asyncio.Task[Any]:
        """Start ``coro`` as task ``name``; ``forever`` tasks that return count as failed."""
        task = asyncio.get_running_loop().create_task(coro, name=name)
        job = _Job(name, task, watched, forever, last_beat=asyncio.get_running_loop().time())
        self._jobs[name] = job
        task.add_done_callback(functools.partial(self._done, job))
        return task

    def beat(self, name: str) -> None:
        """Record that task ``name`` made progress now."""
        self._jobs[name].last_beat = asyncio.get_running_loop().time()

    async def watch(self) -> None:
        """Look for stalled watched tasks until cancelled."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(self.check_period_s)
            now = loop.time()
            for job in list(self._jobs.values()):
                silent = now - job.last_beat
                if (
                    job.watched
                    and not job.failed
                    and not job.task.done()
                    and silent > self.stall_timeout_s
                ):
                    self._fail(job, f"no progress for {silent:.2f} s")

    async def stop(self) -> None:
        """Cancel every task and wait for them to finish."""
        jobs = [j for j in self._jobs.values() if not j.task.done()]
        for job in jobs:
            job.failed = True  # a cancelled task is not a failure
            job.task.cancel()
        await asyncio.gather(*(j.task for j in jobs), return_exceptions=True)

    def _done(self, job: _Job, task: asyncio.Task[Any]) -> None:
        if job.failed or task.cancelled():
            return
        exc = task.exception()
        if exc is not None:
            log.error("task raised", task=job.name, error=repr(exc), exc_info=exc)
            self._fail(job, f"raised {exc!r}")
        elif job.forever:
            self._fail(job, "stopped")

    def _fail(self, job: _Job, reason: str) -> None:
        job.failed = True
        self.failures.append((job.name, reason))
        log.error("task failed", task=job.name, reason=reason)
        asyncio.get_running_loop().create_task(self.on_failure(job.name, reason))

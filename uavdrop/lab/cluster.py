"""Running independent tasks on a Dask distributed cluster: an existing one, or one on this machine.

A campaign's flights are independent, pure functions of their inputs (a run's scenario and seed
give its summary), so any machine may fly any of them and a flight lost with its worker may be
flown again elsewhere. :func:`open_client` connects to the scheduler at an address
(``tcp://HOST:PORT``, started with ``dask scheduler``) or, without one, starts a
``distributed.LocalCluster`` of single-threaded worker processes on this machine, so that both
cases run the same code. :func:`run_all` submits every task and hands each result back as it
arrives; the scheduler re-runs a task whose worker died
(``distributed.scheduler.allowed-failures`` times, 3 by default, before it gives up with
``KilledWorker``, which :func:`run_all` hands back as that task's exception).
"""

from __future__ import annotations

import contextlib
import logging
import re
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, TypeVar

from uavdrop.config import ConfigError

if TYPE_CHECKING:
    from distributed import Client

T = TypeVar("T")
R = TypeVar("R")

REFRESH_S = 1.0
"""how often the running count is refreshed while no task finishes [s]"""
CONNECT_TIMEOUT_S = 10.0
"""how long to wait for a scheduler to answer [s]"""
_ADDRESS = re.compile(r"^(tcp|tls|ucx|ws|wss)://[^\s/]+:\d+$")


def check_address(address: str, source: str) -> None:
    """Refuse a scheduler address that is not ``PROTOCOL://HOST:PORT`` (``source``: its origin,
    ``--cluster`` or ``[campaign] cluster``, named in the message)."""
    if not _ADDRESS.match(address):
        raise ConfigError(
            f"{source} = {address!r}: not a Dask scheduler address; write tcp://HOST:PORT "
            "(the address `dask scheduler` prints), or leave it empty to fly on this machine"
        )


@contextlib.contextmanager
def open_client(address: str | None, jobs: int, *, source: str = "--cluster") -> Iterator[Client]:
    """A client of the scheduler at ``address``, or (None) of a local cluster of ``jobs``
    single-threaded worker processes, closed (and the local cluster stopped) on exit.

    Raises :class:`ConfigError` when no scheduler answers at ``address`` within
    ``CONNECT_TIMEOUT_S``.
    """
    from distributed import Client, LocalCluster

    if address is None:
        with (
            LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    check_address(address, source)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise ConfigError(
            f"{source} {address}: no Dask scheduler answers there ({exc}); start one with "
            "`dask scheduler` and workers with `dask worker ADDRESS --nthreads 1` "
            "(docs/campaigns.md)"
        ) from exc
    with client:
        yield client


def worker_threads(client: Client) -> int:
    """Threads of all the workers the scheduler knows now (0: none yet)."""
    return sum(client.nthreads().values())


def run_all(
    client: Client,
    fn: Callable[[T], R],
    tasks: Sequence[T],
    on_done: Callable[[T, R | BaseException], None],
    *,
    name: str = "task",
    on_tick: Callable[[int], None] | None = None,
) -> None:
    """Run ``fn(task)`` for every task on ``client``'s cluster, calling ``on_done(task, result)``
    once per task as it finishes, in the order they finish (``result``: the exception when the
    task failed for good, e.g. ``KilledWorker`` after its workers died). ``on_tick(running)``
    is called after each result and every ``REFRESH_S`` with the number of tasks running now
    (those not finished, at most one per worker thread). Interrupted, it cancels what is left.
    """
    from distributed import wait

    token = uuid.uuid4().hex[:8]  # keys unique to this call: two campaigns never share a result
    futures = {
        client.submit(fn, task, key=f"{name}-{token}-{i}", pure=False, retries=0): task
        for i, task in enumerate(tasks)
    }
    pending = set(futures)
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=REFRESH_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for future in done:
                exc = future.exception()
                on_done(futures[future], exc if exc is not None else future.result())
                future.release()
            if on_tick is not None:
                on_tick(min(len(pending), worker_threads(client)))
    except BaseException:
        client.cancel(list(pending))
        raise

"""Campaigns on a real Dask cluster: a scheduler and two workers on loopback, started here as
processes (``dask scheduler``, ``dask worker --nthreads 1``), flying cheap real flights."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from campaign_rig import comparable, write_truth
from distributed import Client

from uavdrop.lab import campaign_store as store
from uavdrop.lab.campaign import CampaignSpec, run_campaign, run_seeds

RUNS = 6
SEED = 13
START_TIMEOUT_S = 60.0


@dataclass
class DaskCluster:
    """A scheduler and its workers, each a process of this test."""

    address: str
    workers: dict[str, subprocess.Popen[bytes]]
    """by worker name"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(args: list[str], log: Path, cwd: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "dask", *args], stdout=out, stderr=subprocess.STDOUT, cwd=cwd
        )


@pytest.fixture
def dask_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaskCluster]:
    """``dask scheduler`` and two single-threaded ``dask worker`` processes (no nanny, so that
    killing one kills its flight) in a folder of their own, terminated after the test."""
    home = tmp_path_factory.mktemp("dask")
    address = f"tcp://127.0.0.1:{_free_port()}"
    procs = [
        _dask(
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                address.rsplit(":", 1)[1],
                "--no-dashboard",
            ],
            home / "scheduler.log",
            home,
        )
    ]
    workers: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for name in ("w0", "w1"):
            workers[name] = _dask(
                [
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--name",
                    name,
                ],
                home / f"{name}.log",
                home,
            )
            procs.append(workers[name])
        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield DaskCluster(address, workers)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The reference: the campaign flown in this process."""
    folder = tmp_path_factory.mktemp("local")
    spec = CampaignSpec(
        runs=RUNS, seed=SEED, scenario=write_truth(folder), jobs=1, out=folder / "out"
    )
    return run_campaign(spec)


def test_a_campaign_on_the_cluster_gives_the_local_runs_results(
    dask_cluster: DaskCluster, local_run: dict[str, object], tmp_path: Path
) -> None:
    spec = CampaignSpec(
        runs=RUNS,
        seed=SEED,
        scenario=write_truth(tmp_path),
        cluster=dask_cluster.address,
        out=tmp_path / "out",
    )
    remote = run_campaign(spec)
    assert remote["jobs"] == 2 and remote["cluster"] == dask_cluster.address
    assert [r["error"] for r in remote["results"]] == [None] * RUNS
    assert [comparable(r) for r in remote["results"]] == [
        comparable(r)
        for r in local_run["results"]  # type: ignore[attr-defined]
    ]
    assert len({r["max_swing_deg"] for r in remote["results"]}) == RUNS, "different worlds"
    assert sorted(store.finished(tmp_path / "out")) == sorted(run_seeds(SEED, RUNS))


def test_a_worker_killed_mid_flight_loses_no_run_and_counts_none_twice(
    dask_cluster: DaskCluster, local_run: dict[str, object], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    victim = dask_cluster.workers["w1"]
    killed_after: list[int] = []

    def kill_once_flights_are_done() -> None:
        """SIGKILL w1 once 2 flights are done and it has one in hand."""
        with Client(dask_cluster.address, timeout=START_TIMEOUT_S) as client:
            address = next(
                a for a, w in client.scheduler_info()["workers"].items() if w["name"] == "w1"
            )
            deadline = time.monotonic() + 120.0
            while time.monotonic() < deadline:
                done = len(list((out / store.RESULTS_DIR).glob("*.json")))
                if done >= 2 and client.processing(workers=[address])[address]:
                    os.kill(victim.pid, signal.SIGKILL)
                    killed_after.append(done)
                    return
                time.sleep(0.05)

    watcher = threading.Thread(target=kill_once_flights_are_done)
    watcher.start()
    spec = CampaignSpec(
        runs=RUNS, seed=SEED, scenario=write_truth(tmp_path), cluster=dask_cluster.address, out=out
    )
    remote = run_campaign(spec)
    watcher.join()
    assert victim.wait(timeout=10) == -signal.SIGKILL
    assert killed_after and killed_after[0] < RUNS, "the worker died while flights were left"
    assert [r["seed"] for r in remote["results"]] == run_seeds(SEED, RUNS), "each seed once"
    assert [r["error"] for r in remote["results"]] == [None] * RUNS
    assert [comparable(r) for r in remote["results"]] == [
        comparable(r)
        for r in local_run["results"]  # type: ignore[attr-defined]
    ]

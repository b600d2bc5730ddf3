"""SIGKILL during a simulated flight (3 kills; ``uavdrop bench durability`` does 20): the log
reads back every time and loses at most 100 ms of flight time."""

from pathlib import Path

from uavdrop.lab.durability import LOSS_LIMIT_S, report, run_kills


def test_killed_flights_leave_logs_that_read_back_losing_little(tmp_path: Path) -> None:
    figures = report(run_kills(3, seed=1, folder=tmp_path, kill_after_s=(0.5, 2.0), parallel=3))
    assert figures["errors"] == []
    assert figures["read_back"] == 3
    for run in figures["runs"]:
        assert run["messages"] > 0 and not run["complete"]  # killed: never closed
        assert run["flight_time_s"] is not None
        assert -0.05 <= run["loss_s"] <= LOSS_LIMIT_S, run

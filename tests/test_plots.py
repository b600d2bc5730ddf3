"""Figures of a recorded flight: every figure is written, readable, and bad logs are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from flight_rig import write_synthetic_flight

from uavdrop.cli import main
from uavdrop.config import load_config
from uavdrop.log import topics
from uavdrop.log.reader import read_log
from uavdrop.log.recorder import FlightRecorder
from uavdrop.state import VehicleState
from uavdrop.tools.plots import plot_flight

PNG = b"\x89PNG\r\n\x1a\n"
ALL = ["position", "velocity", "load_angles", "release", "map", "nmpc_solve_time"]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    write_synthetic_flight(path, load_config(), seconds=4.0)
    return path


def test_plot_command_writes_every_figure_next_to_the_log(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "copy.mcap"
    log.write_bytes(flight.read_bytes())
    assert main(["plot", str(log)]) == 0  # no --out: a folder named after the log
    printed = capsys.readouterr().out.split()
    assert printed == [str(tmp_path / "copy" / f"{name}.png") for name in ALL]
    for name in printed:
        data = Path(name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_only_the_figures_with_data_are_made(tmp_path: Path) -> None:
    path = tmp_path / "hover.mcap"
    with FlightRecorder(path, fsync_period_s=0) as rec:
        for i in range(100):
            t = i / 50
            rec.record(topics.VEHICLE, t, VehicleState(t=t, p_I=np.array([0.0, 0.0, t])))
    written = plot_flight(read_log(path), tmp_path / "out")
    assert [p.stem for p in written] == ["position", "velocity", "map"]


def test_a_cut_log_is_used_with_a_warning(
    flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    data = flight.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay", str(cut)]) == 0
    assert "using what was recorded" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["plot", "replay"])
def test_a_bad_log_is_refused_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a log")
    assert main([command, str(bad)]) == 2
    assert f"{bad}: not an MCAP flight log" in capsys.readouterr().err

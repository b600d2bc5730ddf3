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


def test_release_figure_always_shows_the_touchdown(
    flight: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The synthetic flight's load touches down ~1 m from the predicted target, far outside
    the +-2.5 d the axes spanned before; they now widen to hold it."""
    from matplotlib.figure import Figure

    from uavdrop.tools import plots

    saved: dict[str, Figure] = {}

    def keep(fig: Figure, path: Path) -> Path:
        saved[path.name] = fig
        return path

    monkeypatch.setattr(plots, "_save", keep)
    log = read_log(flight)
    plots.plot_release(plots._Flight(log), tmp_path)
    ax = saved["release.png"].axes[0]
    touch = np.asarray(log[topics.TRUTH_LANDING].messages[0]["p_I"], dtype=float)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < touch[0] < x1 and y0 < touch[1] < y1
    d = load_config().release.d_m
    assert max(x1 - x0, y1 - y0) > 5 * d, "wider than the old +-2.5 d"


def test_release_axes_hold_every_point_and_at_least_the_circle() -> None:
    from uavdrop.tools.plots import release_axes

    centre = np.array([1.0, 2.0])
    near = release_axes(np.array([[1.01, 2.0]]), centre, 0.05)
    assert [*near[0], *near[1]] == pytest.approx([0.875, 1.125, 1.875, 2.125])
    far = release_axes(np.array([[1.01, 2.0], [1.0, 2.9]]), centre, 0.05)
    (x0, x1), (y0, y1) = far
    assert y1 > 2.9 and y0 < 1.1 and x1 - x0 == pytest.approx(y1 - y0)

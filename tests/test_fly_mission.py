"""Whole flights of the application against the simulated world through the real links."""

import asyncio
import json
import math
import re
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from uavdrop import clock
from uavdrop.app.application import Application
from uavdrop.app.flight import build_app, make_mission
from uavdrop.cli import main
from uavdrop.config import Config, load_config
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.sim.firmware_board import ensure_built
from uavdrop.sim.session import SimSession
from uavdrop.state import Phase, Setpoint, SharedState

ROOT = Path(__file__).resolve().parent.parent
QUICK_EKF = {
    "sim": {"autopilot": {"ekf_ready_s": 0.5}, "render_camera": False},
    "estimation": {"source": "truth"},
}
FLOWN = [
    "preflight",
    "arm",
    "takeoff",
    "search",
    "approach",
    "track",
    "release",
    "egress",
    "return",
    "land",
    "landed",
]


def quick_config_file(tmp_path: Path, *, camera: bool = True, board: str = "model") -> Path:
    text = (ROOT / "config.toml").read_text().replace("ekf_ready_s = 2.0", "ekf_ready_s = 0.5")
    text = text.replace('board = "model"', f'board = "{board}"', 1)
    if not camera:  # the simulator's truth instead of rendering and perception: less CPU
        text = text.replace('source = "camera"', 'source = "truth"', 1)
        text = text.replace("render_camera = true", "render_camera = false", 1)
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def fly_cli(
    tmp_path: Path, *extra: str, camera: bool = True, board: str = "model"
) -> dict[str, object]:
    out = tmp_path / "run"
    code = main(
        [
            "fly",
            "mission",
            "--sim",
            "--config",
            str(quick_config_file(tmp_path, camera=camera, board=board)),
            "--scenario",
            str(ROOT / "scenarios" / "calm-straight.toml"),
            "--out",
            str(out),
            *extra,
        ]
    )
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    assert code == (0 if summary["outcome"] == "landed" else 1)
    return summary


@pytest.mark.parametrize("board", ["model", "firmware"], ids=["model-board", "firmware-board"])
def test_fly_mission_sim_real_time_over_udp_and_pty(
    board: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # real time shares the CPU between the world and the application: on a busy machine the
    # camera pipeline could starve the simulated autopilot, so this flight uses the truth
    # (fast-mode tests fly the camera pipeline). The firmware board: the real firmware in
    # simavr weighs the load and opens the gripper (skipped where it cannot be built).
    if board == "firmware" and (reason := ensure_built()) is not None:
        pytest.skip(reason)
    summary = fly_cli(tmp_path, camera=False, board=board)
    assert summary["outcome"] == "landed"
    assert [name for name, _ in summary["phases"]] == FLOWN  # type: ignore[attr-defined]
    times = [t for _, t in summary["phases"]]  # type: ignore[attr-defined]
    assert times == sorted(times)
    assert summary["link_errors"] == {
        "mavlink": 0,
        "mavlink_foreign": 0,
        "arduino": 0,
        "arduino_reconnects": 0,
    }
    assert summary["sim_errors"] == []
    assert summary["released"] is True
    # setpoints streamed at 50 Hz over real UDP from search to land (allow for a busy machine)
    flown_s = times[FLOWN.index("land")] - times[FLOWN.index("search")]
    assert 0.7 * 50 * flown_s <= summary["setpoints_sent"] <= 1.1 * 50 * flown_s  # type: ignore[operator]
    assert summary["wall_time_s"] == pytest.approx(summary["sim_time_s"], rel=0.1)
    assert "outcome: landed" in capsys.readouterr().out


def test_fast_mode_is_deterministic(tmp_path: Path) -> None:
    runs = []
    for i in range(2):
        (tmp_path / str(i)).mkdir()
        summary = fly_cli(tmp_path / str(i), "--fast", "--seed", "5")
        summary.pop("wall_time_s")  # wall-clock figures are the machine's, not the flight's
        summary["estimation"].pop("timing_ms")  # type: ignore[attr-defined]
        runs.append(summary)
    assert runs[0] == runs[1]
    assert runs[0]["outcome"] == "landed" and runs[0]["seed"] == 5


@pytest.mark.parametrize(
    "flag",
    [["--fast"], ["--seed", "3"], ["--scenario", "x.toml"]],
    ids=["fast", "seed", "scenario"],
)
def test_sim_only_flags_need_sim(flag: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", "mission", *flag]) == 2
    assert "needs --sim" in capsys.readouterr().err


def test_the_firmware_board_refuses_fast_mode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = quick_config_file(tmp_path, board="firmware")
    assert main(["fly", "mission", "--sim", "--fast", "--config", str(config)]) == 2
    assert 'board = "firmware" runs in real time only' in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_firmware_board_refuses_the_model_only_faults(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "unplug.toml"
    scenario.write_text(
        'name = "unplug"\ndescription = "d"\nduration_s = 30.0\n'
        '[[faults]]\nkind = "loadcell_unplug"\nt_s = 5.0\nduration_s = 1.0\n'
    )
    config = quick_config_file(tmp_path, board="firmware")
    code = main(["fly", "mission", "--sim", "--config", str(config), "--scenario", str(scenario)])
    assert code == 2
    err = capsys.readouterr().err
    assert re.search(r"the faults loadcell_unplug act on the Python model's pty only", err), err


class ExplodingController:
    """A controller that fails after a few steps, as a bug in a real one would."""

    def __init__(self, after: int) -> None:
        self.left = after

    def update(self, t: float, state: SharedState) -> Setpoint:
        self.left -= 1
        if self.left < 0:
            raise RuntimeError("controller bug")
        return Setpoint(t=t, roll=0.0, pitch=0.0, yaw=state.vehicle.rpy[2], climb_mps=0.0)


Prepare = Callable[[Application, SimSession], Awaitable[None]]


async def fly_with(cfg: Config, prepare: Prepare) -> tuple[Application, str, SimSession]:
    state = SharedState()
    session = SimSession(cfg, fast=True)
    stream, arduino = await session.start(state)
    mav = MavlinkLink(stream, cfg.links, cfg.vehicle, state)
    app, _ = build_app(cfg, state, mav, arduino, session.camera, fast=True)
    await prepare(app, session)
    try:
        summary = await app.run(make_mission(cfg, app, 60.0, dry_run=False))
    finally:
        await session.stop()
    return app, summary.outcome, session


async def when_tracking(app: Application, after_s: float) -> None:
    """Wait until the approach to the target has begun, then ``after_s`` more."""
    while app.state.phase not in (Phase.APPROACH, Phase.TRACK):
        await asyncio.sleep(0.05)
    await asyncio.sleep(after_s)


def test_a_task_that_raises_becomes_hold_then_land() -> None:
    async def go() -> tuple[Application, str, SimSession]:
        async def prepare(app: Application, session: SimSession) -> None:
            async def sabotage() -> None:
                await when_tracking(app, 0.3)
                app.controller = ExplodingController(after=10)

            asyncio.get_running_loop().create_task(sabotage())

        return await fly_with(load_config(overrides=QUICK_EKF), prepare)

    app, outcome, session = clock.run(go(), virtual=True)
    assert outcome == "failsafe_landed"
    assert "task control raised" in app.failsafe_reason
    assert [name for name, _, _ in app.state.phase_log][-3:] == ["failsafe", "land", "landed"]
    assert session.autopilot is not None and not session.autopilot.armed
    assert session.world is not None and not session.world.released


def loiter_command() -> bytes:
    """A ground station's DO_SET_MODE LOITER, as MAVLink bytes."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = mav.command_long_encode(
        1,
        1,
        mavlink2.MAV_CMD_DO_SET_MODE,
        0,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        5,
        0,
        0,
        0,
        0,
        0,
    )
    return bytes(msg.pack(mav))


def test_pilot_taking_over_stops_the_setpoint_stream() -> None:
    seen_after: list[float] = []
    at_detection: list[int] = []

    async def go() -> tuple[Application, str, SimSession]:
        async def prepare(app: Application, session: SimSession) -> None:
            async def pilot() -> None:
                await when_tracking(app, 0.3)
                assert session.autopilot is not None
                session.autopilot.handle_bytes(loiter_command(), None)
                t_switch = app.now()
                await app.failsafe_event.wait()
                at_detection.append(app.state.health.setpoints_sent)
                seen_after.append(app.now() - t_switch)

            asyncio.get_running_loop().create_task(pilot())

        result = await fly_with(load_config(overrides=QUICK_EKF), prepare)
        await asyncio.sleep(1.0)  # the world goes on; nothing more is sent
        return result

    app, outcome, session = clock.run(go(), virtual=True)
    assert outcome == "pilot_takeover"
    assert "pilot took over" in app.failsafe_reason
    assert seen_after[0] <= 0.3  # noticed with the next HEARTBEAT (asked for at 5 Hz)
    assert app.state.health.setpoints_sent == at_detection[0]
    assert session.autopilot is not None and session.autopilot.mode == "LOITER"
    assert session.autopilot.armed  # we never land or disarm a pilot's vehicle
    assert session.world is not None and not session.world.released


def test_stop_request_leaves_the_vehicle_holding() -> None:
    async def go() -> tuple[Application, str, SimSession]:
        async def prepare(app: Application, session: SimSession) -> None:
            async def operator() -> None:
                await when_tracking(app, 0.5)
                app.stop_event.set()  # what SIGINT/SIGTERM do

            asyncio.get_running_loop().create_task(operator())

        return await fly_with(load_config(overrides=QUICK_EKF), prepare)

    app, outcome, session = clock.run(go(), virtual=True)
    assert outcome == "stopped_holding"
    assert session.autopilot is not None
    assert session.autopilot.mode == "LOITER" and session.autopilot.armed
    assert math.isfinite(app.state.vehicle.p_I[2]) and app.state.vehicle.p_I[2] > 4.0

"""Whole flights of the application against the simulated world through the real links."""

import asyncio
import json
import math
from pathlib import Path

import pytest

from uavdrop import clock
from uavdrop.app import Application
from uavdrop.cli import main
from uavdrop.config import Config, load_config
from uavdrop.control.hold import HoldController
from uavdrop.links.mavlink import MavlinkLink
from uavdrop.mission import HoverMission
from uavdrop.sim.session import SimSession
from uavdrop.state import Phase, Setpoint, SharedState

ROOT = Path(__file__).resolve().parent.parent
SHORT = {"mission": {"hold_s": 2.0}, "sim": {"autopilot": {"ekf_ready_s": 0.5}}}


def short_config_file(tmp_path: Path) -> Path:
    text = (ROOT / "config.toml").read_text()
    text = text.replace("hold_s = 5.0", "hold_s = 2.0").replace(
        "ekf_ready_s = 2.0", "ekf_ready_s = 0.5"
    )
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def test_fly_mission_sim_real_time_over_udp_and_pty(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(
        ["fly", "mission", "--sim", "--config", str(short_config_file(tmp_path)), "--out", str(out)]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "landed"
    names = [name for name, _ in summary["phases"]]
    assert names == ["preflight", "arm", "takeoff", "hold", "land", "landed"]
    times = [t for _, t in summary["phases"]]
    assert times == sorted(times)
    assert summary["link_errors"] == {"mavlink": 0, "arduino": 0, "arduino_reconnects": 0}
    # 2 s of hold at 50 Hz, as sent over real UDP: allow for loop jitter on a busy machine.
    assert 60 <= summary["setpoints_sent"] <= 130
    # real time: the simulated and the wall clock agree
    assert summary["wall_time_s"] == pytest.approx(summary["sim_time_s"], rel=0.1)
    assert "outcome: landed" in capsys.readouterr().out


def test_fast_mode_is_deterministic_and_faster_than_real_time(tmp_path: Path) -> None:
    cfg_path = short_config_file(tmp_path)
    runs = []
    for i in range(2):
        out = tmp_path / f"fast{i}"
        assert (
            main(
                ["fly", "mission", "--sim", "--fast", "--config", str(cfg_path), "--out", str(out)]
            )
            == 0
        )
        runs.append(json.loads((out / "summary.json").read_text()))
    for r in runs:
        r.pop("wall_time_s")
    assert runs[0] == runs[1]
    assert runs[0]["outcome"] == "landed"


def test_fast_without_sim_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fly", "mission", "--fast"]) == 2
    assert "--fast needs --sim" in capsys.readouterr().err


class ExplodingController:
    """A controller that fails after a few steps, as a bug in a real one would."""

    def __init__(self, inner: HoldController, after: int) -> None:
        self.inner, self.left = inner, after

    def update(self, t: float, state: SharedState) -> Setpoint:
        self.left -= 1
        if self.left < 0:
            raise RuntimeError("controller bug")
        return self.inner.update(t, state)


async def fly_with(cfg: Config, prepare) -> tuple[Application, str, SimSession]:  # type: ignore[no-untyped-def]
    state = SharedState()
    session = SimSession(cfg, fast=True)
    stream, arduino = await session.start(state)
    app = Application(
        cfg,
        state,
        MavlinkLink(stream, cfg.links, cfg.vehicle, state),
        HoldController(5.0, 0.0),
        arduino=arduino,
    )
    await prepare(app, session)
    try:
        summary = await app.run(HoverMission())
    finally:
        await session.stop()
    return app, summary.outcome, session


def test_a_task_that_raises_becomes_hold_then_land() -> None:
    cfg = load_config(overrides=SHORT)

    async def go() -> tuple[Application, str, SimSession]:
        async def prepare(app: Application, session: SimSession) -> None:
            original = app.set_phase

            def set_phase(phase: Phase, why: str) -> None:
                original(phase, why)
                if phase == Phase.HOLD:  # the mission installs its controller right after this
                    asyncio.get_running_loop().call_soon(
                        lambda: setattr(app, "controller", ExplodingController(app.controller, 10))  # type: ignore[arg-type]
                    )

            app.set_phase = set_phase  # type: ignore[method-assign]

        return await fly_with(cfg, prepare)

    app, outcome, session = clock.run(go(), virtual=True)
    assert outcome == "failsafe_landed"
    assert "task control raised" in app.failsafe_reason
    names = [name for name, _ in app.state.phase_log]
    assert names[-3:] == ["failsafe", "land", "landed"]
    assert session.autopilot is not None and not session.autopilot.armed


def test_pilot_taking_over_stops_the_setpoint_stream() -> None:
    cfg = load_config(
        overrides={"mission": {"hold_s": 10.0}, "sim": {"autopilot": {"ekf_ready_s": 0.5}}}
    )

    async def go() -> tuple[Application, str, SimSession, int, int]:
        counts: list[int] = []

        async def prepare(app: Application, session: SimSession) -> None:
            async def pilot() -> None:
                while app.state.phase != Phase.HOLD:
                    await asyncio.sleep(0.05)
                await asyncio.sleep(1.0)
                assert session.autopilot is not None
                session.autopilot.handle_bytes(loiter_command(), None)
                t_switch = app.now()
                await app.failsafe_event.wait()
                counts.append(app.state.health.setpoints_sent)
                seen_after.append(app.now() - t_switch)

            asyncio.get_running_loop().create_task(pilot())

        app, outcome, session = await fly_with(cfg, prepare)
        await asyncio.sleep(1.0)  # the simulated world keeps going; nothing more is sent
        return app, outcome, session, counts[0], app.state.health.setpoints_sent

    seen_after: list[float] = []
    app, outcome, session, at_detection, final = clock.run(go(), virtual=True)
    assert outcome == "pilot_takeover"
    assert "pilot took over" in app.failsafe_reason
    assert seen_after[0] <= 1.2  # noticed with the next HEARTBEAT (1 Hz)
    assert final == at_detection  # not one setpoint once the pilot's mode was seen
    assert session.autopilot is not None and session.autopilot.mode == "LOITER"
    assert session.autopilot.armed  # we never land or disarm a pilot's vehicle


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


def test_stop_request_leaves_the_vehicle_holding() -> None:
    cfg = load_config(
        overrides={"mission": {"hold_s": 30.0}, "sim": {"autopilot": {"ekf_ready_s": 0.5}}}
    )

    async def go() -> tuple[Application, str, SimSession]:
        async def prepare(app: Application, session: SimSession) -> None:
            async def operator() -> None:
                while app.state.phase != Phase.HOLD:
                    await asyncio.sleep(0.05)
                await asyncio.sleep(1.0)
                app.stop_event.set()  # what SIGINT/SIGTERM do

            asyncio.get_running_loop().create_task(operator())

        return await fly_with(cfg, prepare)

    app, outcome, session = clock.run(go(), virtual=True)
    assert outcome == "stopped_holding"
    assert session.autopilot is not None
    assert session.autopilot.mode == "LOITER" and session.autopilot.armed
    assert math.isfinite(app.state.vehicle.p_I[2]) and app.state.vehicle.p_I[2] > 4.0

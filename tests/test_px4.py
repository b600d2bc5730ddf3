"""The PX4 backend against the simulated PX4 offboard peer, over MAVLink bytes in a memory pipe.

Closed forms: PX4's custom_mode numbers (as PX4 heartbeats carry them), the thrust loop's
linearized step response e(t) = (1 - 2t) e^(-2t) (KP = KI = 4: a double pole at -2) and its
convergence to the true hover thrust 1 / thrust_to_weight. On the virtual-time loop.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from link_rig import Rig, start, until, virtual
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, load_config
from uavdrop.links.autopilot import CommandError
from uavdrop.links.px4 import (
    KP_CLIMB,
    OFFBOARD_PRESTREAM_S,
    PX4_MODES,
    Px4Link,
    ThrustLoop,
    px4_mode_name,
)
from uavdrop.sim.airframe import G
from uavdrop.sim.px4 import SIGNAL_MIN_S, SimPx4
from uavdrop.state import Setpoint

TRUE_THRUST_TO_WEIGHT = 2.5
"""the simulated vehicle hovers at thrust 0.4, the link starts from PX4's default guess 0.5"""
TAKEOFF_M = 3.0
SETPOINT_HZ = 50.0


def config() -> Config:
    return load_config(
        overrides={
            "sim": {"autopilot": {"ekf_ready_s": 0.2, "thrust_to_weight": TRUE_THRUST_TO_WEIGHT}},
            "links": {"autopilot": "px4", "telemetry_hz": 50.0, "px4_hover_thrust": 0.5},
        }
    )


@pytest.mark.parametrize(
    ("name", "custom_mode"),
    [("GUIDED", 393216), ("LOITER", 50593792), ("LAND", 100925440), ("POSHOLD", 196608)],
    ids=["offboard", "auto-loiter", "auto-land", "posctl"],
)
def test_px4_custom_mode_numbers(name: str, custom_mode: int) -> None:
    # The custom_mode values PX4 heartbeats carry (main << 16 | sub << 24).
    assert PX4_MODES[name].custom_mode == custom_mode
    assert px4_mode_name(custom_mode) == name


def test_unknown_px4_mode_is_named_by_its_numbers() -> None:
    assert px4_mode_name((4 << 16) | (9 << 24)) == "PX4_4_9"


def simulate_loop(loop: ThrustLoop, hover_true: float, climb_ref: float, seconds: float) -> float:
    """Vertical speed after ``seconds`` of v_dot = g (thrust / hover_true) - g, level, no delay."""
    dt, v = 1e-4, 0.0
    for _ in range(round(seconds / dt)):
        thrust = loop.thrust(climb_ref, v, 1.0, dt, adapt=True)
        v += (G * thrust / hover_true - G) * dt
    return v


@pytest.mark.parametrize("t", [0.25, 0.5, 1.0, 2.0], ids=lambda t: f"t={t}s")
def test_thrust_loop_step_is_the_critically_damped_closed_form(t: float) -> None:
    # Small step (linear range), true hover known: e'' + KP e' + KI e = 0, e(0) = 1, e'(0) = -KP.
    step = 0.05
    v = simulate_loop(ThrustLoop(0.4), 0.4, step, t)
    assert KP_CLIMB == 4.0
    expected = step * (1.0 - (1.0 - 2.0 * t) * math.exp(-2.0 * t))
    assert v == pytest.approx(expected, abs=0.02 * step)


def test_thrust_loop_learns_the_true_hover_thrust() -> None:
    loop = ThrustLoop(0.5)
    v = simulate_loop(loop, 0.4, 1.0, 10.0)
    assert v == pytest.approx(1.0, abs=1e-3)
    assert loop.hover == pytest.approx(0.4, rel=1e-3)


def test_bad_hover_guess_is_refused() -> None:
    with pytest.raises(ValueError, match=r"hover_thrust = 1\.2: must be in"):
        ThrustLoop(1.2)


# ------------------------------------------------------------------ against the peer


def sim_of(rig: Rig) -> SimPx4:
    assert isinstance(rig.sim, SimPx4)
    return rig.sim


def link_of(rig: Rig) -> Px4Link:
    assert isinstance(rig.link, Px4Link)
    return rig.link


async def stream_app(rig: Rig, climb: float, seconds: float) -> list[float]:
    """Send level setpoints climbing at ``climb`` at SETPOINT_HZ; the v_z samples seen."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    yaw = rig.state.vehicle.rpy[2]
    seen: list[float] = []
    while loop.time() - t0 < seconds:
        rig.link.send_setpoint(Setpoint(loop.time(), 0.0, 0.0, yaw, climb))
        seen.append(float(rig.state.vehicle.v_I[2]))
        await asyncio.sleep(1.0 / SETPOINT_HZ)
    return seen


async def airborne(cfg: Config) -> Rig:
    rig = await start(cfg)
    link = rig.link
    await link.wait_heartbeat(3.0)
    await link.request_intervals()
    await until(lambda: rig.state.vehicle.has_position, 3.0, "a position estimate")
    await link.set_mode("GUIDED")
    await link.arm(timeout_s=3.0)
    await link.takeoff(TAKEOFF_M)
    await until(lambda: rig.state.vehicle.p_I[2] > TAKEOFF_M - 0.1, 15.0, "take-off height")
    return rig


def test_offboard_is_refused_without_a_stream_and_granted_after_one() -> None:
    async def main() -> None:
        rig = await start(config())
        sim = sim_of(rig)
        try:
            await rig.link.wait_heartbeat(3.0)
            assert rig.state.vehicle.mode == "LOITER"
            offboard = PX4_MODES["GUIDED"]
            result = await rig.link.command(
                mavlink2.MAV_CMD_DO_SET_MODE, 1, offboard.main, offboard.sub
            )
            assert result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await rig.link.set_mode("GUIDED")
            assert loop.time() - t0 >= OFFBOARD_PRESTREAM_S - 1e-9 > SIGNAL_MIN_S
            assert sim.mode == "OFFBOARD"
            await rig.link.wait_heartbeat(2.0)
            assert rig.state.vehicle.mode == "GUIDED"
            # Streamed at px4_stream_hz meanwhile (disarmed, on the ground: thrust 0).
            sent = [m for m in rig.link_tap.decoded() if m.get_type() == "SET_ATTITUDE_TARGET"]
            assert len(sent) >= OFFBOARD_PRESTREAM_S * rig.cfg.links.px4_stream_hz
            assert all(m.type_mask == 7 and m.thrust == 0.0 for m in sent)
        finally:
            await rig.close()

    virtual(main())


def test_takeoff_without_offboard_is_refused() -> None:
    async def main() -> None:
        rig = await start(config())
        try:
            with pytest.raises(CommandError, match="not in OFFBOARD"):
                await rig.link.takeoff(2.0)
        finally:
            await rig.close()

    virtual(main())


def test_takes_off_climbs_at_the_commanded_rate_and_learns_hover() -> None:
    async def main() -> None:
        rig = await airborne(config())
        sim, link = sim_of(rig), link_of(rig)
        try:
            assert sim.mode == "OFFBOARD" and sim.armed
            await until(
                lambda: abs(rig.state.vehicle.p_I[2] - TAKEOFF_M) < 0.05, 10.0, "settled height"
            )
            climbs = await stream_app(rig, 1.0, 4.0)
            last_second = climbs[-round(SETPOINT_HZ) :]
            assert sum(last_second) / len(last_second) == pytest.approx(1.0, abs=0.05)
            assert link.hover_thrust == pytest.approx(sim.hover_thrust, rel=0.03)
            descents = await stream_app(rig, -0.5, 3.0)
            assert descents[-1] == pytest.approx(-0.5, abs=0.05)
            assert rig.state.vehicle.mode == "GUIDED"
        finally:
            await rig.close()

    virtual(main())


def test_falls_back_to_hold_when_setpoints_stop_and_lands() -> None:
    async def main() -> None:
        rig = await airborne(config())
        sim, link = sim_of(rig), link_of(rig)
        try:
            await stream_app(rig, 0.0, 1.0)
            z_stop = float(rig.state.vehicle.p_I[2])
            loop = asyncio.get_running_loop()
            t_stop = loop.time()
            await until(lambda: not link.streaming, 2.0, "the stream to stop")
            assert loop.time() - t_stop >= rig.cfg.links.px4_setpoint_timeout_s
            await until(lambda: rig.state.vehicle.mode == "LOITER", 4.0, "PX4's Hold")
            assert sim.offboard_losses == 1 and sim.armed
            await asyncio.sleep(3.0)
            assert float(rig.state.vehicle.p_I[2]) == pytest.approx(z_stop, abs=0.5)
            await link.land()
            await until(lambda: not sim.armed, 20.0, "landed and disarmed")
        finally:
            await rig.close()

    virtual(main())


def test_pilot_switching_mode_stops_the_stream() -> None:
    async def main() -> None:
        rig = await airborne(config())
        link = link_of(rig)
        try:
            assert link.streaming
            gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            hold = PX4_MODES["LOITER"]
            rig.sim.handle_bytes(
                gcs.command_long_encode(
                    1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, hold.main, hold.sub, 0, 0, 0, 0
                ).pack(gcs)
            )
            await until(lambda: not link.streaming, 2.5, "the link to stop streaming")
            assert rig.state.vehicle.mode == "LOITER"
        finally:
            await rig.close()

    virtual(main())

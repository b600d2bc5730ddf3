"""The links: [links]. Fields: one line of doc each, with the unit and the allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import spec


@dataclass(frozen=True)
class LinksConfig:
    """The companion's links to the autopilot and the Arduino."""

    autopilot: Literal["ardupilot", "px4"] = spec("autopilot firmware family")
    mavlink_url: str = spec("pymavlink connection URL (udpin:, udpout:, tcp:, serial device)")
    mavlink_baud: int = spec("baud rate when mavlink_url is a serial device [bit/s]", gt=0)
    source_system: int = spec("our MAVLink system id (the autopilot's) [-]", ge=1, le=255)
    source_component: int = spec(
        "our MAVLink component id (191 = onboard computer) [-]", ge=1, le=255
    )
    telemetry_hz: float = spec(
        "requested ATTITUDE / LOCAL_POSITION_NED / IMU rate [Hz]", gt=0, le=400
    )
    heartbeat_hz: float = spec("companion heartbeat rate [Hz]", gt=0, le=50)
    position_pull_s: float = spec(
        "the position the application works in follows the autopilot's velocity and is pulled "
        "to its position with this time constant (links/nav_frame.py; 0: the position as it "
        "is) [s]",
        ge=0,
        le=60,
    )
    position_reset_m: float = spec(
        "that position jumps back to the autopilot's when further from it than this [m]",
        gt=0,
        le=100,
    )
    arduino_port: str = spec("Arduino serial device")
    arduino_baud: int = spec("Arduino baud rate [bit/s]", gt=0)
    arduino_heartbeat_hz: float = spec("heartbeat rate to the Arduino [Hz]", gt=0, le=50)
    arduino_failsafe_s: float = spec(
        "heartbeat silence after which the board holds the gripper closed [s]", ge=0.1, le=60
    )
    arduino_ack_timeout_s: float = spec(
        "wait for an Arduino command's acknowledgement before retrying [s]", gt=0, le=5
    )
    arduino_attempts: int = spec("sends of an Arduino command before giving up [-]", ge=1, le=20)
    arduino_reopen_s: float = spec("period of re-open attempts of a lost Arduino port [s]", gt=0)
    gripper: Literal["arduino", "autopilot"] = spec(
        "what opens the gripper: the Arduino's servo or the autopilot's gripper/servo output"
    )
    gripper_method: Literal["do_gripper", "do_set_servo"] = spec(
        "autopilot gripper command: MAV_CMD_DO_GRIPPER (GRIP_* params) or MAV_CMD_DO_SET_SERVO"
    )
    gripper_instance: int = spec("MAV_CMD_DO_GRIPPER gripper instance (param1) [-]", ge=1, le=8)
    gripper_servo: int = spec(
        "MAV_CMD_DO_SET_SERVO output channel, SERVOn with SERVOn_FUNCTION = 0 [-]", ge=1, le=32
    )
    gripper_release_pwm: int = spec("MAV_CMD_DO_SET_SERVO pulse that opens [us]", ge=800, le=2200)
    gripper_grab_pwm: int = spec("MAV_CMD_DO_SET_SERVO pulse that closes [us]", ge=800, le=2200)
    signing_key_file: str = spec(
        "MAVLink 2 signing key file (64 hex digits or base64, not world-readable); '' = off"
    )
    signing_required: bool = spec(
        "refuse to fly unsigned when signing_key_file is set but missing [-]"
    )
    gcs_figures_hz: float = spec(
        "rate of the key figures sent to the GCS as NAMED_VALUE_FLOAT [Hz]", gt=0, le=10
    )
    px4_hover_thrust: float = spec(
        "PX4: initial hover-thrust estimate (MPC_THR_HOVER), adapted in flight [0-1]",
        ge=0.05,
        le=0.95,
    )
    px4_stream_hz: float = spec(
        "PX4: least rate of the offboard setpoint stream (PX4 needs > 2) [Hz]", gt=2, le=100
    )
    px4_setpoint_timeout_s: float = spec(
        "PX4: application setpoint silence after which the stream stops (PX4 then holds) [s]",
        gt=0,
        le=5,
    )

"""The vehicle and its load: [vehicle], [load]. Fields: one line of doc each, with the unit and the
allowed range."""

from __future__ import annotations

import math
from dataclasses import dataclass

from uavdrop.config.base import spec


@dataclass(frozen=True)
class TiltLoopConfig:
    """The autopilot's roll and pitch loops as the controller models them
    (:mod:`uavdrop.model.tilt_loop`): the setpoint, after ``tilt_delay_s``, pulls a target angle
    at a rate from the square-root controller (gain ``tilt_gain_ps``, deceleration
    ``tilt_accel_max_dps2``), whose change is limited by that acceleration and which is capped at
    ``tilt_rate_max_dps``; the rate follows behind ``tau_tilt_rate_s``, the vehicle's angle
    behind the target by ``tau_tilt_s``. ArduCopter shapes (ATC_INPUT_TC, ATC_ACCEL_R/P_MAX);
    PX4 is a P controller with a rate cap and a rate loop (MC_ROLL_P, MC_ROLLRATE_MAX)."""

    k_roll: float = spec("roll gain K_phi: angle reached per angle asked [-]", gt=0, le=2)
    k_pitch: float = spec("pitch gain K_theta: angle reached per angle asked [-]", gt=0, le=2)
    tilt_gain_ps: float = spec(
        "tilt rate asked per radian of angle error (ArduCopter 1/ATC_INPUT_TC, PX4 MC_ROLL_P) "
        "[1/s]",
        gt=0,
        le=50,
    )
    tilt_accel_max_dps2: float = spec(
        "largest change of the tilt rate, and the square-root controller's deceleration "
        "(ArduCopter ATC_ACCEL_R_MAX/ATC_ACCEL_P_MAX; 0: none) [deg/s^2]",
        ge=0,
        le=20000,
    )
    tilt_rate_max_dps: float = spec(
        "largest tilt rate asked (PX4 MC_ROLLRATE_MAX; ArduCopter ATC_RATE_R_MAX; 0: none) [deg/s]",
        ge=0,
        le=2000,
    )
    tau_tilt_rate_s: float = spec(
        "lag of the tilt rate behind the rate asked (PX4's rate loop; 0: none) [s]", ge=0, le=1
    )
    tau_tilt_s: float = spec(
        "lag of the vehicle's angle behind the target angle (ArduCopter; 0: the angle is the "
        "target) [s]",
        ge=0,
        le=1,
    )
    tilt_delay_s: float = spec(
        "dead time from a setpoint to the loop; the NMPC's horizon starts after it [s]",
        ge=0,
        le=0.5,
    )

    @property
    def tilt_accel_max_radps2(self) -> float:
        """``tilt_accel_max_dps2`` [rad/s^2] (0: none)."""
        return math.radians(self.tilt_accel_max_dps2)

    @property
    def tilt_rate_max_radps(self) -> float:
        """``tilt_rate_max_dps`` [rad/s] (0: none)."""
        return math.radians(self.tilt_rate_max_dps)


@dataclass(frozen=True)
class VehicleConfig:
    """The multirotor and its autopilot's inner loops as the controller models them (Eq. 7-8)."""

    mass_kg: float = spec("UAV mass m without the load [kg]", gt=0, le=100)
    k_yaw: float = spec("yaw loop gain K_psi [-]", gt=0, le=2)
    tau_yaw_s: float = spec("yaw loop time constant tau_psi [s]", gt=0, le=5)
    k_climb: float = spec("climb-rate loop gain K_z [-]", gt=0, le=2)
    tau_climb_s: float = spec("climb-rate loop time constant tau_z [s]", gt=0, le=5)
    climb_accel_max_mps2: float = spec(
        "largest vertical acceleration the climb-rate loop makes (ArduCopter WPNAV_ACCEL_Z; "
        "0: none) [m/s^2]",
        ge=0,
        le=20,
    )
    max_tilt_deg: float = spec("roll and pitch setpoint limit (the set U) [deg]", gt=0, le=45)
    max_combined_tilt_deg: float = spec(
        "limit of a setpoint's combined tilt, acos(cos roll cos pitch): kept under [safety] "
        "max_tilt_deg by the autopilot's overshoot (preflight checks the margin) [deg]",
        gt=0,
        le=60,
    )
    max_climb_mps: float = spec("climb-rate setpoint limit, upwards [m/s]", gt=0, le=10)
    max_descent_mps: float = spec("climb-rate setpoint limit, downwards [m/s]", gt=0, le=10)
    wpnav_speed_up_mps: float = spec(
        "autopilot WPNAV_SPEED_UP: climb at thrust 1 [m/s]", gt=0, le=10
    )
    wpnav_speed_dn_mps: float = spec(
        "autopilot WPNAV_SPEED_DN: descent at thrust 0 [m/s]", gt=0, le=10
    )
    ardupilot: TiltLoopConfig = spec("roll and pitch loops flying with ArduPilot")
    px4: TiltLoopConfig = spec("roll and pitch loops flying with PX4")

    def tilt_loop(self, autopilot: str) -> TiltLoopConfig:
        """The roll and pitch loops of ``autopilot`` (``[links] autopilot``: ardupilot, px4)."""
        loops = {"ardupilot": self.ardupilot, "px4": self.px4}
        if autopilot not in loops:
            raise ValueError(f"no [vehicle.{autopilot}] tilt loops: use ardupilot or px4")
        return loops[autopilot]

    @property
    def max_combined_tilt_rad(self) -> float:
        """``max_combined_tilt_deg`` [rad]."""
        return math.radians(self.max_combined_tilt_deg)

    @property
    def max_tilt_rad(self) -> float:
        """Roll and pitch setpoint limit [rad]."""
        return math.radians(self.max_tilt_deg)


@dataclass(frozen=True)
class LoadConfig:
    """The cable-suspended load."""

    mass_kg: float = spec("load mass m_L [kg]", gt=0, le=20)
    cable_length_m: float = spec(
        "taut cable length l from the vehicle's centre of mass [m]", gt=0.1, le=20
    )

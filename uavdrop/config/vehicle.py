"""The vehicle and its load: [vehicle], [load]. Fields: one line of doc each, with the unit and the
allowed range."""

from __future__ import annotations

import math
from dataclasses import dataclass

from uavdrop.config.base import spec


@dataclass(frozen=True)
class VehicleConfig:
    """The multirotor and its autopilot's inner loops as the controller models them (Eq. 7-8)."""

    mass_kg: float = spec("UAV mass m without the load [kg]", gt=0, le=100)
    k_roll: float = spec("roll loop gain K_phi [-]", gt=0, le=2)
    tau_roll_s: float = spec("roll loop time constant tau_phi, after tilt_delay_s [s]", gt=0, le=2)
    k_pitch: float = spec("pitch loop gain K_theta [-]", gt=0, le=2)
    tau_pitch_s: float = spec(
        "pitch loop time constant tau_theta, after tilt_delay_s [s]", gt=0, le=2
    )
    tilt_delay_s: float = spec(
        "dead time of the roll and pitch loops before their lags act; the NMPC's horizon starts "
        "after it [s]",
        ge=0,
        le=0.5,
    )
    k_yaw: float = spec("yaw loop gain K_psi [-]", gt=0, le=2)
    tau_yaw_s: float = spec("yaw loop time constant tau_psi [s]", gt=0, le=5)
    k_climb: float = spec("climb-rate loop gain K_z [-]", gt=0, le=2)
    tau_climb_s: float = spec("climb-rate loop time constant tau_z [s]", gt=0, le=5)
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

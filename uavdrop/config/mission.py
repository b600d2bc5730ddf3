"""The mission and its limits: [safety], [mission], [log]. Fields: one line of doc each, with the
unit and the allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import spec


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the application enforces whatever the controller asks."""

    link_timeout_s: float = spec(
        "autopilot silence that counts as MAVLink link loss [s]", gt=0, le=30
    )
    arduino_timeout_s: float = spec(
        "load-cell silence that counts as Arduino link loss [s]", gt=0, le=30
    )
    gps_loss_s: float = spec(
        "GPS below a 3-D fix, or the EKF doubting its position, this long counts as the "
        "position estimate lost [s]",
        gt=0,
        le=60,
    )
    min_alt_m: float = spec("lowest height above ground while tracking [m]", ge=0)
    max_alt_m: float = spec("highest height above ground [m]", gt=0, le=500)
    geofence_radius_m: float = spec(
        "horizontal distance from home beyond which we return [m]", gt=0
    )
    max_tilt_deg: float = spec("measured tilt beyond which we level and hold [deg]", gt=0, le=60)
    estimate_timeout_s: float = spec(
        "load or vehicle estimate older than this, or non-finite, counts as lost [s]", gt=0, le=10
    )
    max_consecutive_overruns: int = spec(
        "control steps in a row over [nmpc] time_limit_ms of compute or past their period "
        "before the failsafe [-]",
        ge=1,
    )
    stall_timeout_s: float = spec("a task silent this long is treated as failed [s]", gt=0, le=30)


@dataclass(frozen=True)
class MissionConfig:
    """The mission the application flies."""

    takeoff_alt_m: float = spec(
        "take-off height above ground; the search and the return fly at it too [m]",
        gt=0,
        le=100,
    )
    track_timeout_s: float = spec(
        "longest tracking without a release before landing with the load [s]", gt=0, le=3600
    )
    ready_timeout_s: float = spec("longest wait for the autopilot to be ready to arm [s]", gt=0)
    search_timeout_s: float = spec(
        "longest search for a target before giving up and returning home [s]", gt=0, le=3600
    )
    search_leg_m: float = spec("growth of each leg of the expanding-square search [m]", gt=0)
    search_speed_mps: float = spec(
        "horizontal speed limit while searching: a target entering the view can be stopped on "
        "[m/s]",
        gt=0,
        le=20,
    )
    search_chase_s: float = spec(
        "a lost target is looked for where it would be had it kept its predicted velocity, for "
        "at most this long after the loss, then where that leaves it [s]",
        ge=0,
        le=60,
    )
    waypoint_accel_mps2: float = spec(
        "horizontal acceleration limit while searching and returning: caps the load's swing "
        "at about 2 atan(a / g) [m/s^2]",
        gt=0,
        le=20,
    )
    target_lost_s: float = spec(
        "target estimate older than this counts as lost: back to searching [s]", gt=0, le=60
    )
    approach_radius_m: float = spec(
        "load within this horizontal distance of the target: approach becomes track [m]", gt=0
    )
    egress_climb_m: float = spec("climb after the release before returning [m]", ge=0, le=50)
    egress_s: float = spec("time spent climbing away after the release [s]", ge=0, le=60)
    home_radius_m: float = spec("within this of home the return ends and landing starts [m]", gt=0)
    load_tension_tolerance: float = spec(
        "after take-off the tension must be within this fraction of m_L g (load present) [-]",
        gt=0,
        lt=1,
    )
    identify_inputs: Literal["steps", "chirps", "both"] = spec(
        "inputs of the identification plan (`uavdrop identify --plan`, `fly mission --identify`)"
    )


@dataclass(frozen=True)
class LogConfig:
    """Where results and logs go."""

    dir: str = spec("folder for run results and flight logs")
    record_frames_hz: float = spec(
        "camera frames recorded as JPEG to the flight log per second, 0: none [Hz]", ge=0, le=1000
    )
    frames_jpeg_quality: int = spec("JPEG quality of the recorded frames [1-100]", ge=1, le=100)

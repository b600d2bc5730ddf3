"""The flight log's topics and the few record types that are not shared-state snapshots.

Every topic carries one JSON object per message whose ``t`` is the datum's own time [s, loop
clock]. Shared-state snapshots (``uavdrop.state``, ``ReleaseCheck``, ``NmpcResult``) are logged
as they are; the types below cover events and the simulator's truth. Frames: ENU inertial I.
"""

from __future__ import annotations

from dataclasses import dataclass

from uavdrop.state import LoadEstimate, ReleaseCheck, Vec

VEHICLE = "/vehicle"
"""VehicleState: the autopilot's view of the vehicle"""
TENSION = "/tension"
"""TensionSample: each load-cell sample"""
LOAD = "/load"
"""LoadEstimate: the load-state estimate"""
LOAD_MEASUREMENT = "/load_measurement"
"""LoadMeasurement: the camera's measured cable direction n_I (the UKF's measurement, Eq. 10)"""
TARGET = "/target"
"""TargetTrack: each target measurement"""
PREDICTION = "/prediction"
"""TargetPrediction: the Bezier (or constant-velocity) prediction over the horizon"""
SETPOINT = "/setpoint"
"""Setpoint: each attitude/climb setpoint sent"""
RELEASE_CHECK = "/release_check"
"""ReleaseDecision: each release check with the estimates it was made on"""
PHASE = "/phase"
"""PhaseChange: each mission phase transition"""
FAILSAFE = "/failsafe"
"""FailsafeEvent: the failsafe and its reason"""
NMPC = "/nmpc"
"""NmpcResult: each NMPC step (plan, status, solve time)"""
GRIPPER = "/gripper"
"""Gripper: the gripper's acknowledged state"""
TRUTH_VEHICLE = "/truth/vehicle"
"""VehicleTruth: the simulated vehicle's true state"""
TRUTH_LOAD = "/truth/load"
"""LoadTruth: the simulated load's true state"""
TRUTH_TARGET = "/truth/target"
"""TargetTruth: the simulated target's true state"""
TRUTH_LANDING = "/truth/landing"
"""Landing (``uavdrop.sim.world``): where the released load touched down, once"""
FRAMES = "/frames"
"""foxglove.CompressedImage: camera frames as JPEG, at ``[log] record_frames_hz``; the
timestamp is the capture time, which names the frame's /perception message"""
PERCEPTION = "/perception"
"""FramePerception: each processed frame's pose and what the detectors found in it"""


@dataclass(frozen=True)
class PhaseChange:
    """A mission phase transition."""

    t: float
    """time of the transition [s]"""
    phase: str
    """the phase entered (``uavdrop.state.Phase`` value)"""
    why: str = ""
    """the condition that was met"""


@dataclass(frozen=True)
class FailsafeEvent:
    """The application took over."""

    t: float
    """time it was noticed [s]"""
    reason: str
    """why"""


@dataclass(frozen=True)
class LoadMeasurement:
    """One camera measurement of the cable direction (the load UKF's z, Eq. 10)."""

    t: float
    """capture time of the frame [s]"""
    n_I: Vec
    """measured cable unit vector from the vehicle to the load in I [-]"""


@dataclass(frozen=True)
class FramePerception:
    """One camera frame as perception saw it: the pose it was given and what it found.

    Enough to run the detectors again on the frame (replay): the load detector takes the image
    and ``R_I_B``, the target tracker the image, ``p_I`` and ``R_I_B``.
    """

    t: float
    """capture time of the frame [s]"""
    p_I: Vec
    """vehicle position in I at the capture, interpolated from telemetry [m]"""
    R_I_B: Vec
    """attitude at the capture: rotation from body B to I, 3x3 [-]"""
    load_px: tuple[float, float] | None
    """load centre (u, v) in the image [px], None when not found"""
    n_I: Vec | None
    """measured cable unit vector in I (the load UKF's z) [-], None when not found"""
    load_missing: str
    """why no load was found, "" when it was"""
    target_px: tuple[float, float] | None
    """box-top centre (u, v) in the image [px], None when not found"""
    p_T_I: Vec | None
    """box-top centre in I on the plane z = h [m], None when not found"""
    target_confidence: float
    """the tracker's confidence in [0, 1], 0 when not found"""
    target_source: str
    """detector, tracker, or "" when not found"""
    target_missing: str
    """why no target was found, "" when it was"""


@dataclass(frozen=True)
class VehicleTruth:
    """The simulated vehicle's true state."""

    t: float
    """loop time of the sample [s]"""
    p_I: Vec
    """position in I [m]"""
    v_I: Vec
    """velocity in I [m/s]"""
    a_I: Vec
    """acceleration v_dot in I [m/s^2]"""


@dataclass(frozen=True)
class LoadTruth:
    """The simulated load's true state."""

    t: float
    """loop time of the sample [s]"""
    p_L_I: Vec
    """load position in I [m]"""
    v_L_I: Vec
    """load velocity in I [m/s]"""
    n_I: Vec
    """cable unit vector from the vehicle to the load in I [-] (meaningless when not taut)"""
    eta_L: tuple[float, float]
    """load angles phi_L, theta_L of Eq. 2 [rad]"""
    tension_n: float
    """cable tension [N]"""
    mode: str
    """taut, slack, released or landed"""


@dataclass(frozen=True)
class TargetTruth:
    """The simulated target's true state."""

    t: float
    """loop time of the sample [s]"""
    p_I: Vec
    """box-top centre in I [m]"""
    v_I: Vec
    """velocity in I [m/s]"""


@dataclass(frozen=True)
class ReleaseInputs:
    """The estimates a release check was made on, enough to make it again (replay)."""

    vehicle_t_position: float
    """time of the vehicle's position and velocity [s]"""
    vehicle_p_I: Vec
    """vehicle position in I [m]"""
    vehicle_v_I: Vec
    """vehicle velocity in I [m/s]"""
    load: LoadEstimate | None
    """the load estimate, None when there was none"""
    prediction_t: float | None
    """``t`` of the target prediction used (the /prediction message with that t), None: none"""


@dataclass(frozen=True)
class ReleaseDecision:
    """A release check (Eq. 17-18) and, when the rule was wrapped for logging, its inputs."""

    t: float
    """time of the check [s]"""
    check: ReleaseCheck
    """the check"""
    inputs: ReleaseInputs | None
    """what it was computed from, None when only the outcome was seen"""

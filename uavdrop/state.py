"""The typed state shared by the application's tasks.

Each datum is an immutable snapshot stamped with ``t``, the monotonic time [s] (the event loop's
clock) of the measurement it came from, so any reader can tell how fresh it is. Each attribute of
:class:`SharedState` has exactly one writer task, named in its doc; writers replace the snapshot,
readers never mutate it. Frames: ENU inertial I, body B (FLU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]


def _zeros3() -> Vec:
    return np.zeros(3)


@dataclass(frozen=True)
class VehicleState:
    """The autopilot's view of the vehicle, converted to ENU/FLU at the MAVLink edge."""

    t: float
    """time of the newest message this snapshot holds [s, monotonic]"""
    p_I: Vec = field(default_factory=_zeros3)
    """position of the centre of mass in I (ENU, origin at the autopilot's local origin) [m]"""
    v_I: Vec = field(default_factory=_zeros3)
    """velocity in I [m/s]"""
    a_I: Vec = field(default_factory=_zeros3)
    """acceleration in I, gravity removed (v_dot of Eq. 7) [m/s^2]"""
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """roll, pitch, yaw of B in I (ENU/FLU, Z-Y-X; yaw 0 = east) [rad]"""
    rpy_rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """their rates, from the autopilot's body rates [rad/s]"""
    t_position: float = -math.inf
    """time of the newest position/velocity [s]"""
    t_attitude: float = -math.inf
    """time of the newest attitude [s]"""
    mode: str = "UNKNOWN"
    """autopilot flight mode name (e.g. GUIDED, LAND)"""
    armed: bool = False
    """whether the motors are armed"""
    has_position: bool = False
    """whether the autopilot has a position estimate (EKF origin set)"""
    battery_v: float = math.nan
    """battery voltage [V]"""
    gps_fix: int | None = None
    """the GPS receiver's fix type (GPS_RAW_INT: 3 = 3-D fix; None: not reported)"""
    t_gps_fix_lost: float | None = None
    """when the GPS fix fell below 3-D, None while it holds [s]"""
    t_ekf_doubt: float | None = None
    """when the autopilot's EKF began to report a GPS glitch or no absolute horizontal
    position (EKF_STATUS_REPORT, ArduPilot), None while it does not [s]"""
    t_autopilot_warning: float | None = None
    """when the autopilot last said something of severity WARNING or worse while armed
    (STATUSTEXT: an EKF lane switch, a GPS glitch, a low battery), None if never [s]"""
    nav_residual_m: float = 0.0
    """how far the position estimate moved, over the last second, from where its own
    velocity took it (horizontal; links/nav_consistency.py) [m]"""


@dataclass(frozen=True)
class TensionSample:
    """One load-cell sample from the Arduino."""

    t: float
    """time the sample was received [s, monotonic]"""
    tension_n: float
    """cable tension |T| [N]"""
    seq: int
    """the Arduino's sequence number"""


class GripperState(StrEnum):
    """What the gripper is doing, as acknowledged by its controller."""

    UNKNOWN = "unknown"
    CLOSED = "closed"
    OPENING = "opening"
    OPEN = "open"


@dataclass(frozen=True)
class Gripper:
    """The gripper at the cable's lower end."""

    t: float
    """time of the last acknowledgement or command [s]"""
    state: GripperState = GripperState.UNKNOWN
    """acknowledged state"""
    commanded_open: bool = False
    """whether an open command has been sent"""


@dataclass(frozen=True)
class LoadEstimate:
    """The load's state (Eq. 1-3): cable unit vector, its rate and the load angles."""

    t: float
    """time of the newest measurement used [s]"""
    n_I: Vec
    """cable unit vector from the vehicle to the load in I [-]"""
    ndot_I: Vec
    """its time derivative [1/s]"""
    eta_L: tuple[float, float]
    """load angles phi_L, theta_L of Eq. 2 [rad]"""
    etadot_L: tuple[float, float]
    """their rates [rad/s]"""
    tension_n: float = math.nan
    """tension used for this estimate [N]"""
    d_I: Vec = field(default_factory=lambda: np.zeros(3))
    """the load's specific force besides gravity and the cable (air drag), in I [m/s^2]"""
    d_std_mps2: float = math.inf
    """std of each horizontal component of ``d_I`` (inf: not estimated) [m/s^2]"""


@dataclass(frozen=True)
class TargetTrack:
    """The newest measured target position."""

    t: float
    """capture time of the frame (or truth sample) [s]"""
    p_T_I: Vec
    """box-top centre in I [m]"""
    confidence: float = 1.0
    """detector/tracker confidence in [0, 1]"""


@dataclass(frozen=True)
class TargetPrediction:
    """Predicted target trajectory over the horizon (Bezier stage, Eq. 11-14)."""

    t: float
    """time of the newest sample the prediction starts from, t_N [s]"""
    times: Vec
    """absolute times of the samples [s]"""
    p_T_I: Vec
    """positions at ``times``, shape (K, 3) [m]"""
    v_T_I: Vec
    """velocities at ``times``, shape (K, 3) [m/s]"""
    method: str = "bezier"
    """"bezier", or "const_vel" when it fell back"""

    def at(self, t: float) -> tuple[Vec, Vec]:
        """Position and velocity at absolute time ``t`` (linear interpolation, held at the ends)."""
        p = np.array([np.interp(t, self.times, self.p_T_I[:, i]) for i in range(3)])
        v = np.array([np.interp(t, self.times, self.v_T_I[:, i]) for i in range(3)])
        return p, v


@dataclass(frozen=True)
class Setpoint:
    """An attitude and climb-rate setpoint for the autopilot's inner loops (the NMPC's input v)."""

    t: float
    """time it was computed [s]"""
    roll: float
    """roll reference phi_ref, ENU/FLU [rad]"""
    pitch: float
    """pitch reference theta_ref, ENU/FLU (positive: nose down, accelerates forward) [rad]"""
    yaw: float
    """yaw reference psi_ref, ENU (0 = east) [rad]"""
    climb_mps: float
    """vertical-speed reference v_z,ref, up positive [m/s]"""


@dataclass(frozen=True)
class ReleaseCheck:
    """One release check, for the decision and the flight log. Positions in I [m]."""

    t: float
    """time of the check (the open command would leave now) [s]"""
    t_h: float | None
    """absolute time the load would reach the box top, None when it cannot [s]"""
    p_land_I: Vec | None
    """predicted landing point on the plane z = h"""
    p_T_I: Vec | None
    """predicted target position at ``t_h`` (the Bezier prediction, held at its ends)"""
    miss_m: float | None
    """predicted horizontal miss |p_land - p_T(t_h)| (Eq. 18) [m]"""
    inside_horizon: bool
    """whether ``t_h`` lies in the prediction's horizon [t_N, t_p]"""
    fresh: bool
    """whether load and prediction are no older than max_estimate_age_s, the vehicle's
    telemetry no older than max_telemetry_age_s, and its position not in doubt (a GPS without a
    3-D fix, an EKF reporting a glitch, a warning of the autopilot within warning_hold_s, a
    position straying more than max_nav_residual_m from its velocity)"""
    high_enough: bool
    """whether the vehicle is above min_height_m"""
    short_fall: bool
    """whether the fall, t_h - t (gripper latency included), is no longer than max_fall_s"""
    calm: bool
    """whether the load's horizontal drag acceleration, plus 2 std, is within max_drag_mps2"""
    satisfied: bool
    """whether this check met the rule, interlocks included"""
    count: int
    """consecutive satisfied checks so far"""
    fire: bool
    """open the gripper now (true at most once per rule instance)"""


class Phase(StrEnum):
    """Mission phases."""

    PREFLIGHT = "preflight"
    ARM = "arm"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    SEARCH = "search"
    APPROACH = "approach"
    TRACK = "track"
    RELEASE = "release"
    EGRESS = "egress"
    RETURN = "return"
    LAND = "land"
    LANDED = "landed"
    FAILSAFE = "failsafe"
    ABORTED = "aborted"


@dataclass
class Health:
    """Counters and flags about the links and tasks (writers: the named link or task)."""

    mavlink_errors: int = 0
    """MAVLink messages that failed to decode or were refused (writer: mavlink link)"""
    mavlink_foreign: int = 0
    """well-framed MAVLink messages from the autopilot of ids the link's dialect lacks (PX4's
    newer common.xml messages): not errors (writer: mavlink link)"""
    arduino_errors: int = 0
    """corrupt, truncated or garbage Arduino lines (writer: arduino link)"""
    arduino_reconnects: int = 0
    """times the Arduino port was re-opened (writer: arduino link)"""
    setpoints_sent: int = 0
    """SET_ATTITUDE_TARGET messages sent (writer: setpoint task)"""
    setpoints_withheld: int = 0
    """setpoints not sent because the autopilot's mode was unknown after a silence (writer:
    mavlink link)"""
    autopilot_warnings: list[tuple[float, str]] = field(default_factory=list)
    """(time [s], text) of the autopilot's STATUSTEXTs of severity WARNING or worse: its
    reasons for a failsafe of its own (writer: mavlink link)"""
    failsafe_reason: str = ""
    """why the supervisor took over, empty when it did not (writer: supervisor)"""
    nmpc_solve_ms: float = math.nan
    """wall time of the newest NMPC step [ms] (writer: control task, NMPC tracker)"""
    nmpc_fallbacks: int = 0
    """NMPC steps that failed and flew a fallback (writer: control task, NMPC tracker)"""
    nmpc_consecutive_failures: int = 0
    """failed NMPC steps in a row, 0 after a good one (writer: control task, NMPC tracker)"""
    nmpc_limit_hits: int = 0
    """NMPC steps slower than ``[nmpc] time_limit_ms`` (writer: control task, NMPC tracker)"""


@dataclass(frozen=True)
class FrameStamp:
    """Which camera frame the newest published estimates came from, and when (loop clock)."""

    seq: int
    """the frame's sequence number"""
    t_capture: float
    """when the image was taken [s]"""
    t_arrival: float
    """when it reached the application (capture + ``[camera] latency_s``) [s]"""
    t_published: float
    """when its load measurement, target and prediction were published [s]"""


@dataclass
class SharedState:
    """Everything the tasks share; each attribute's doc names its single writer."""

    vehicle: VehicleState = field(default_factory=lambda: VehicleState(t=-math.inf))
    """writer: the autopilot link's receive task"""
    tension: TensionSample | None = None
    """writer: the Arduino link's receive task"""
    gripper: Gripper = field(default_factory=lambda: Gripper(t=-math.inf))
    """writer: the Arduino link (acknowledgements)"""
    load: LoadEstimate | None = None
    """writer: the load-estimation task"""
    target: TargetTrack | None = None
    """writer: the target-perception task"""
    prediction: TargetPrediction | None = None
    """writer: the prediction task"""
    perceived_frame: FrameStamp | None = None
    """the frame the newest load measurement, target and prediction came from; writer: the
    estimation stage"""
    position_shift_I: Vec = field(default_factory=lambda: np.zeros(3))
    """sum of the position-estimate jumps the estimation stage followed, in I [m] (consumers
    holding positions of their own shift them by its changes); writer: the estimation stage"""
    setpoint: Setpoint | None = None
    """writer: the control task"""
    release: ReleaseCheck | None = None
    """the newest release check (Eq. 17-18); writer: the mission task"""
    phase: Phase = Phase.PREFLIGHT
    """writer: the mission task"""
    phase_log: list[tuple[str, float, str]] = field(default_factory=list)
    """(phase, time since start [s], the condition met) of each transition; writer: the mission
    task"""
    health: Health = field(default_factory=Health)
    """counters; each counter's doc names its writer"""

"""Typed, frozen configuration loaded from ``config.toml`` and validated before anything flies.

Every field carries a one-line doc with its unit and its allowed range in the dataclass field's
metadata (see :func:`spec`). Keys in the file carry their unit in the name (``mass_kg``,
``max_tilt_deg``); angles are given in degrees in the file only and read in radians through the
``*_rad`` properties. A bad file raises :class:`ConfigError` naming the key, the value and what
is allowed; the CLI turns that into exit code 2.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import os
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

T = TypeVar("T")

Vec3 = tuple[float, float, float]


class ConfigError(ValueError):
    """A configuration file or override that cannot be flown; the message names every bad key."""


def spec(
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> Any:
    """A dataclass field with its doc (unit included) and numeric bounds, checked at load time."""
    return field(metadata={"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le})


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
    max_climb_mps: float = spec("climb-rate setpoint limit, upwards [m/s]", gt=0, le=10)
    max_descent_mps: float = spec("climb-rate setpoint limit, downwards [m/s]", gt=0, le=10)
    wpnav_speed_up_mps: float = spec(
        "autopilot WPNAV_SPEED_UP: climb at thrust 1 [m/s]", gt=0, le=10
    )
    wpnav_speed_dn_mps: float = spec(
        "autopilot WPNAV_SPEED_DN: descent at thrust 0 [m/s]", gt=0, le=10
    )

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


@dataclass(frozen=True)
class CameraConfig:
    """The downward camera: OpenCV pinhole intrinsics, distortion and its mounting on the body."""

    width_px: int = spec("image width [px]", ge=16, le=8192)
    height_px: int = spec("image height [px]", ge=16, le=8192)
    fx_px: float = spec("focal length along x [px]", gt=0)
    fy_px: float = spec("focal length along y [px]", gt=0)
    cx_px: float = spec("principal point x [px]", ge=0)
    cy_px: float = spec("principal point y [px]", ge=0)
    distortion: tuple[float, float, float, float, float] = spec(
        "OpenCV distortion k1, k2, p1, p2, k3 [-]", ge=-10, le=10
    )
    p_C_B_m: Vec3 = spec("camera centre in the body frame B (FLU) [m]", ge=-5, le=5)
    mount_rpy_deg: Vec3 = spec(
        "camera rotation from the nominal nadir mount (image top = forward), roll-pitch-yaw [deg]",
        ge=-180,
        le=180,
    )
    rate_hz: float = spec("frame rate [Hz]", gt=0, le=240)
    device: str = spec('real camera: VideoCapture index ("0"), device path or GStreamer pipeline')
    latency_s: float = spec("capture-to-application latency of a frame [s]", ge=0, le=1)

    @property
    def mount_rpy_rad(self) -> Vec3:
        """Camera rotation from the nominal nadir mount [rad]."""
        r, p, y = (math.radians(a) for a in self.mount_rpy_deg)
        return (r, p, y)


@dataclass(frozen=True)
class TargetConfig:
    """The ground target and the box it carries."""

    height_m: float = spec(
        "height h of the box top above the ground: the release plane [m]", ge=0, le=5
    )
    box_size_m: tuple[float, float] = spec("box length (along heading) and width [m]", gt=0, le=5)


@dataclass(frozen=True)
class BezierConfig:
    """Target-motion prediction by constrained Bezier regression (Eq. 11-14)."""

    window: int = spec("number N of past target positions in the regression [-]", ge=3, le=200)
    order: int = spec("Bezier curve order n [-]", ge=2, le=12)
    horizon_s: float = spec(
        "prediction horizon t_p - t_N beyond the newest sample [s]", gt=0, le=10
    )
    v_max_mps: float = spec("target speed bound u_max per axis [m/s]", gt=0, le=50)
    a_max_mps2: float = spec("target acceleration bound a_max per axis [m/s^2]", gt=0, le=50)
    recency_s: float = spec(
        "recency constant s of the weights w_i = tanh(s / (t_N - t_i)) (Fast-Tracker: 1.2) [s]",
        gt=0,
        le=100,
    )
    pin_weight: float = spec(
        "extra weight on the newest sample on top of its w_N = 1 (0 = none) [-]", ge=0, le=1e6
    )
    accel_weight_s3: float = spec(
        "weight of integral |B''(t)|^2 dt over [t_1, t_p] against the weighted mean squared "
        "residual of Eq. 13 (0 = off) [s^3]",
        ge=0,
        le=100,
    )
    jerk_weight_s5: float = spec(
        "weight of integral |d3B/dt3|^2 dt over [t_1, t_p], a constant-acceleration prior "
        "for the extrapolation (0 = off) [s^5]",
        ge=0,
        le=100,
    )
    const_vel_samples: int = spec(
        "newest samples in the constant-velocity line fit (fallback and baseline) [-]",
        ge=2,
        le=200,
    )
    max_iterations: int = spec(
        "clarabel iteration limit per solve; beyond it the prediction falls back [-]",
        ge=1,
        le=500,
    )


@dataclass(frozen=True)
class NmpcConfig:
    """The NMPC of Eq. 15-16."""

    stages: int = spec("number of shooting stages N [-]", ge=2, le=200)
    dt_s: float = spec("stage length [s]", gt=0, le=1)
    z_des_m: float = spec("desired load height above the target's box top z_des [m]", gt=0, le=50)
    psi_des_deg: float = spec("desired constant yaw psi_des, ENU (0 = east) [deg]", ge=-180, le=180)
    q_p: Vec3 = spec("weights Q_p on the load-target position error x, y, z [1/m^2]", ge=0)
    q_v: Vec3 = spec("weights Q_v on the load-target velocity error [s^2/m^2]", ge=0)
    q_o: Vec3 = spec("weights Q_o on roll, pitch, yaw error [1/rad^2]", ge=0)
    q_l: tuple[float, float, float, float] = spec(
        "weights Q_L on phi_L, theta_L [1/rad^2] and their rates [s^2/rad^2]", ge=0
    )
    r: tuple[float, float, float, float] = spec(
        "weights R on roll_ref, pitch_ref, yaw_ref [1/rad^2] and climb_ref [s^2/m^2]", ge=0
    )
    r_rate: tuple[float, float, float, float] = spec(
        "weights on the first input's change from the one in force, roll, pitch, yaw [1/rad^2] "
        "and climb [s^2/m^2]",
        ge=0,
    )
    terminal_scale: float = spec("terminal cost J_t(t_p) as a multiple of the stage cost [-]", ge=0)
    max_iterations: int = spec(
        "SQP iterations per control step (1 = real-time iteration) [-]", ge=1, le=100
    )
    time_limit_ms: float = spec("solve time beyond which a step counts as an overrun [ms]", gt=0)
    setpoint_latency_s: float = spec(
        "compute plus link delay until a setpoint takes effect; x0 is predicted over it [s]",
        ge=0,
        le=0.5,
    )
    cold_start_iterations: int = spec(
        "SQP iterations when no previous plan warm-starts the step (first, after a failure) [-]",
        ge=1,
        le=100,
    )
    approach_omega_rps: float = spec(
        "approach reference: natural frequency of the load-target offset's decay [rad/s]", gt=0
    )
    approach_accel_mps2: float = spec(
        "approach reference: largest acceleration of the reference itself [m/s^2]", gt=0
    )
    approach_speed_mps: float = spec(
        "approach reference: largest closing speed towards the target [m/s]", gt=0
    )
    approach_brake_mps2: float = spec(
        "approach reference: its acceleration cap when the relative motion is faster than the "
        "wanted closing speed by approach_brake_speed_mps (at least approach_accel_mps2) [m/s^2]",
        gt=0,
    )
    approach_brake_speed_mps: float = spec(
        "approach reference: excess relative speed at which the brake cap applies in full "
        "(linear below) [m/s]",
        gt=0,
    )
    approach_max_lag_m: float = spec(
        "approach reference: kept within this distance of the load [m]", gt=0
    )
    approach_view_margin_m: float = spec(
        "approach reference: rises above z_des so that the target stays this far inside the "
        "camera's view [m]",
        ge=0,
        le=10,
    )
    integral_gain_ps: float = spec(
        "integral action: reference shift per second per metre of the load's lag behind it "
        "(control/nmpc_integral.py; 0 = off) [1/s]",
        ge=0,
        le=10,
    )
    integral_limit_m: float = spec("integral action: largest reference shift [m]", ge=0, le=5)
    integral_band_m: float = spec(
        "integral action: integrates only while the load is this close to its reference [m]",
        gt=0,
        le=5,
    )
    integral_settle_m: float = spec(
        "integral action: ... and only while the approach offset (the reference's catch-up) "
        "is below this: no wind-up while the reference itself still closes in [m]",
        gt=0,
        le=5,
    )
    max_consecutive_failures: int = spec(
        "failed NMPC steps in a row beyond which the application's failsafe takes over [-]",
        ge=1,
        le=1000,
    )


@dataclass(frozen=True)
class PidConfig:
    """The cascaded PID baseline on the load position over the target."""

    kp_pos: float = spec("load position error to vehicle velocity command gain [1/s]", ge=0)
    kp_vel: float = spec("velocity error to horizontal acceleration gain [1/s]", ge=0)
    ki_vel: float = spec("velocity error integral to acceleration gain [1/s^2]", ge=0)
    kd_swing: float = spec(
        "swing damping: acceleration per load velocity relative to the vehicle [1/s]", ge=0
    )
    kp_z: float = spec("load height error to climb-rate gain [1/s]", ge=0)
    max_speed_mps: float = spec("horizontal speed command limit [m/s]", gt=0)


@dataclass(frozen=True)
class ControlConfig:
    """Which controller flies and how often."""

    kind: Literal["nmpc", "pid"] = spec("controller that produces the setpoints")
    rate_hz: float = spec("control and setpoint rate [Hz]", gt=0, le=400)
    pid: PidConfig = spec("cascaded PID baseline")


@dataclass(frozen=True)
class ReleaseConfig:
    """The release condition of Eq. 17-18 and its interlock."""

    d_m: float = spec("release radius d: largest predicted horizontal miss [m]", gt=0, le=10)
    gripper_latency_s: float = spec("command-to-open delay of the gripper [s]", ge=0, le=2)
    consecutive: int = spec(
        "consecutive satisfied checks before the gripper opens [-]", ge=1, le=100
    )
    closest_approach: bool = spec(
        "after the consecutive checks, wait while the predicted miss still shrinks: open at its "
        "minimum instead of where the landing point first enters the d circle"
    )
    max_estimate_age_s: float = spec("oldest estimate a release may rely on [s]", gt=0, le=5)
    max_telemetry_age_s: float = spec(
        "oldest vehicle telemetry a release may rely on (a few telemetry periods) [s]", gt=0, le=5
    )
    min_height_m: float = spec("lowest vehicle height above ground for a release [m]", ge=0)
    max_fall_s: float = spec(
        "longest fall (open command to the box top, gripper latency included) a release may "
        "start [s]",
        gt=0,
        le=10,
    )
    max_drag_mps2: float = spec(
        "largest horizontal drag acceleration of the load (the UKF's d_I) a release may rely on: "
        "wind beyond it is outside the envelope the prediction was tested in [m/s^2]",
        gt=0,
        le=20,
    )
    min_track_s: float = spec(
        "time in the track phase before the release is checked (a fresh track predicts badly) [s]",
        ge=0,
        le=60,
    )
    rule: Literal["ballistic", "simple"] = spec(
        "'ballistic': Eq. 17-18 on the predicted target; 'simple': load over the target, slow"
    )
    simple_max_speed_mps: float = spec(
        "simple rule: largest horizontal load speed relative to the target [m/s]", gt=0, le=10
    )


@dataclass(frozen=True)
class UkfConfig:
    """The load-state UKF of Section IV-B (Eq. 9-10), state [n_I, n_dot_I, d_I]."""

    process_psd: float = spec(
        "spectral density of the white noise w on each component of n_ddot (Eq. 9) [1/s^3]",
        gt=0,
        le=100,
    )
    meas_std: float = spec(
        "std of the camera's noise omega on each component of n_I (Eq. 10) [-]", gt=0, le=1
    )
    init_n_std: float = spec("initial std of each component of n_I [-]", gt=0, le=2)
    init_ndot_std_ps: float = spec("initial std of each component of n_dot_I [1/s]", gt=0, le=20)
    drag_psd: float = spec(
        "spectral density of the random walk of the load's drag acceleration d [m^2/s^5]",
        gt=0,
        le=100,
    )
    init_drag_std_mps2: float = spec(
        "initial std of each component of the load's drag acceleration d [m/s^2]", gt=0, le=20
    )
    max_step_s: float = spec(
        "largest single prediction step; longer gaps are split into equal steps [s]",
        gt=0,
        le=0.5,
    )
    history_s: float = spec(
        "span of inputs and filter states kept to place late measurements [s]", ge=0, le=5
    )
    max_n_std: float = spec(
        "std of n_I (root mean of its 3 variances) beyond which the filter is unhealthy [-]",
        gt=0,
        le=10,
    )
    max_gap_s: float = spec(
        "longest silence (no input or frame) the filter predicts across, else no estimate [s]",
        gt=0,
        le=10,
    )


@dataclass(frozen=True)
class EstimationConfig:
    """Where load and target states come from."""

    source: Literal["truth", "camera"] = spec(
        "'camera' estimates; 'truth' reads the simulator (tests)"
    )
    ukf: UkfConfig = spec("load-state UKF (Section IV-B)")
    position_jump_m: float = spec(
        "a position estimate this far from where its velocity carried it is a jump (an EKF "
        "reset): the held target track is shifted with it [m]",
        gt=0,
        le=1000,
    )


@dataclass(frozen=True)
class PerceptionConfig:
    """Load and target detection in the camera images (Sections IV-A and V-A).

    The colour thresholds match the simulated renderer's colours; a real camera, load and box
    need them tuned on recorded frames.
    """

    detector: Literal["classical", "cnn"] = spec(
        "detector models: colour/contrast rules, or the shipped CNN (perception/cnn.py)"
    )
    cnn_model_dir: str = spec(
        "directory holding detectors.onnx (the CNN); empty: the shipped model"
    )
    redetect_every_frames: int = spec(
        "the target detector re-checks the whole frame every K tracked frames [-]", ge=1, le=1000
    )
    drift_px: float = spec(
        "a detection this far from the KCF track counts as drift and re-seeds KCF [px]", gt=0
    )
    roi_check: bool = spec("run the target detector inside the tracked ROI on every frame")
    kcf_max_patch_px: int = spec(
        "a seeded box larger than this area, in the pixels KCF tracks (the frame's; with the "
        "CNN its half-resolution input's), makes KCF halve that image [px^2]",
        ge=256,
        le=100000,
    )
    max_load_angle_deg: float = spec(
        "a detected cable further than this from the vertical is rejected [deg]", gt=0, lt=90
    )
    cable_contrast_dn: int = spec(
        "cable pixels are at least this much darker than their 7x7 surroundings [DN]",
        ge=1,
        le=255,
    )
    cable_max_value_dn: int = spec(
        "cable pixels are at most this bright, HSV value [DN]", ge=0, le=255
    )
    load_hsv_min: tuple[int, int, int] = spec(
        "load colour lower bound, OpenCV HSV (H 0-179, S, V 0-255)", ge=0, le=255
    )
    load_hsv_max: tuple[int, int, int] = spec("load colour upper bound, OpenCV HSV", ge=0, le=255)
    target_hsv_min: tuple[int, int, int] = spec(
        "box colour (top and sides) lower bound, OpenCV HSV", ge=0, le=255
    )
    target_hsv_max: tuple[int, int, int] = spec("box colour upper bound, OpenCV HSV", ge=0, le=255)
    target_top_value_ratio: float = spec(
        "box-top pixels are at least this fraction as bright as the box's brightest [-]",
        gt=0,
        le=1,
    )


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


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the application enforces whatever the controller asks."""

    link_timeout_s: float = spec(
        "autopilot silence that counts as MAVLink link loss [s]", gt=0, le=30
    )
    arduino_timeout_s: float = spec(
        "load-cell silence that counts as Arduino link loss [s]", gt=0, le=30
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
        "control steps in a row over [nmpc] time_limit_ms before the failsafe [-]", ge=1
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


@dataclass(frozen=True)
class CampaignConfig:
    """Monte Carlo campaigns (``uavdrop campaign``): what counts as a success, what is randomized.

    Each range is ``[low, high]``; every run draws each value uniformly within it.
    """

    success_radius_m: float = spec(
        "a run succeeds when its load lands this close to the box centre [m]", gt=0, le=10
    )
    worst_runs: int = spec("worst runs listed in the table and the report [-]", ge=1, le=1000)
    target_peak_share: tuple[float, float] = spec(
        "target peak speed as a share of [sim.target] peak_speed_mps [-]", gt=0, le=1
    )
    target_mean_share: tuple[float, float] = spec(
        "target mean speed as a share of the drawn peak speed [-]", ge=0, le=1
    )
    target_turn_rate_dps: tuple[float, float] = spec(
        "target's largest turn rate [deg/s]", gt=0, le=360
    )
    target_start_distance_m: tuple[float, float] = spec(
        "target start distance from home, at a uniform bearing and heading [m]", ge=0, le=1000
    )
    wind_speed_mps: tuple[float, float] = spec(
        "mean horizontal wind speed, from a uniform direction [m/s]", ge=0, le=30
    )
    gust_intensity_mps: tuple[float, float] = spec(
        "gust standard deviation per horizontal axis [m/s]", ge=0, le=10
    )
    tension_noise_n: tuple[float, float] = spec(
        "load-cell noise standard deviation [N]", ge=0, le=100
    )
    camera_noise_std_dn: tuple[float, float] = spec(
        "camera sensor noise standard deviation [DN of 255]", ge=0, le=50
    )
    camera_latency_s: tuple[float, float] = spec(
        "camera capture-to-application latency [s]", ge=0, le=1
    )


@dataclass(frozen=True)
class SimAutopilotConfig:
    """The simulated ArduPilot's true inner loops (measured on ArduCopter SITL), not the model's."""

    tau_tilt_s: float = spec("roll/pitch first-order time constant [s]", gt=0, le=2)
    delay_tilt_s: float = spec("roll/pitch dead time [s]", ge=0, le=1)
    tau_climb_s: float = spec("climb-rate time constant [s]", gt=0, le=5)
    delay_climb_s: float = spec("climb-rate dead time [s]", ge=0, le=2)
    yaw_rate_max_dps: float = spec("largest yaw rate while turning to a yaw setpoint [deg/s]", gt=0)
    guid_timeout_s: float = spec(
        "GUID_TIMEOUT: setpoint silence before the vehicle levels [s]", ge=0.1, le=5
    )
    level_tau_s: float = spec("time constant of levelling after GUID_TIMEOUT [s]", gt=0, le=2)
    ekf_ready_s: float = spec("time after start before a position estimate exists [s]", ge=0)
    land_speed_mps: float = spec("LAND descent speed [m/s]", gt=0)
    angle_max_deg: float = spec("ANGLE_MAX: largest lean angle it flies [deg]", gt=0, le=80)
    thrust_to_weight: float = spec(
        "largest thrust over the vehicle's weight (without the load) [-]", gt=1, le=5
    )


@dataclass(frozen=True)
class SimWindConfig:
    """The simulated wind: a mean plus a seeded Ornstein-Uhlenbeck gust process per axis."""

    mean_mps: Vec3 = spec("mean wind velocity in I, east north up [m/s]", ge=-30, le=30)
    gust_intensity_mps: float = spec(
        "gust standard deviation per horizontal axis (vertical: half of it) [m/s]", ge=0, le=10
    )
    gust_time_constant_s: float = spec("gust correlation time constant [s]", gt=0, le=120)
    seed: int = spec("seed of the gust process [-]", ge=0)


@dataclass(frozen=True)
class SimTargetConfig:
    """The simulated ground target's motion, driven like by a person with a joystick."""

    mean_speed_mps: float = spec("average speed of the random drive [m/s]", ge=0, le=10)
    peak_speed_mps: float = spec("largest speed, at least mean_speed_mps [m/s]", gt=0, le=15)
    max_accel_mps2: float = spec(
        "largest acceleration, along and across the path [m/s^2]", gt=0, le=10
    )
    max_turn_rate_dps: float = spec("largest turn rate [deg/s]", gt=0, le=360)
    mean_hold_s: float = spec("mean time between joystick changes [s]", gt=0, le=60)
    arena_radius_m: float = spec(
        "beyond this distance from the start the driver turns back [m]", gt=0, le=1000
    )
    start_m: tuple[float, float] = spec("start position, east north [m]", ge=-1000, le=1000)
    start_heading_deg: float = spec(
        "start heading, ENU (0 = east, 90 = north) [deg]", ge=-360, le=360
    )
    start_delay_s: float = spec(
        "the target waits at its start this long (while the UAV takes off) [s]", ge=0, le=600
    )
    seed: int = spec("seed of the random drive [-]", ge=0)


@dataclass(frozen=True)
class SimCameraConfig:
    """How the simulated camera forms its images: noise, exposure, blur, drops, what it sees."""

    exposure_s: float = spec(
        "shutter time over which the image smears with motion [s]", ge=0, le=0.1
    )
    noise_std_dn: float = spec("sensor noise standard deviation [DN of 255]", ge=0, le=50)
    gain_amplitude: float = spec("the exposure gain varies slowly within 1 +- this [-]", ge=0, lt=1)
    gain_period_s: float = spec("period of the slow exposure change [s]", gt=0, le=3600)
    drop_probability: float = spec("probability that a frame is lost [-]", ge=0, lt=1)
    load_radius_m: float = spec("radius of the load as the camera sees it [m]", gt=0, le=1)
    load_colour_bgr: tuple[int, int, int] = spec(
        "load colour, blue green red [0-255]", ge=0, le=255
    )
    target_colour_bgr: tuple[int, int, int] = spec(
        "colour of the box on the target, blue green red [0-255]", ge=0, le=255
    )
    seed: int = spec("seed of the ground texture, noise, exposure and drops [-]", ge=0)


@dataclass(frozen=True)
class SimConfig:
    """The simulated world's truth (only used by ``--sim`` and the tests)."""

    physics_hz: float = spec("fixed integrator rate [Hz]", ge=200, le=5000)
    drag_vehicle_nspm: float = spec("vehicle linear drag coefficient [N s/m]", ge=0)
    drag_load_nspm: float = spec("load linear drag coefficient [N s/m]", ge=0)
    gripper_open_s: float = spec(
        "the simulated gripper frees the load this long after its open command arrives [s]",
        ge=0,
        le=1,
    )
    tension_noise_n: float = spec("load-cell noise standard deviation [N]", ge=0)
    tension_bias_n: float = spec("load-cell bias [N]")
    tension_rate_hz: float = spec("load-cell sample rate (HX711: 80) [Hz]", gt=0, le=1000)
    home_lat_deg: float = spec("latitude reported for home [deg]", ge=-90, le=90)
    home_lon_deg: float = spec("longitude reported for home [deg]", ge=-180, le=180)
    render_camera: bool = spec("render the downward camera's frames (perception needs them)")
    fast_control_ms: float = spec(
        "in fast mode, virtual time charged per control step for its computation [ms]", ge=0, le=100
    )
    fast_perception_ms: float = spec(
        "in fast mode, virtual time charged per frame for perception [ms]", ge=0, le=500
    )
    autopilot: SimAutopilotConfig = spec("simulated autopilot")
    wind: SimWindConfig = spec("simulated wind")
    target: SimTargetConfig = spec("simulated ground target's motion")
    camera: SimCameraConfig = spec("simulated camera's image formation")


@dataclass(frozen=True)
class Config:
    """The whole configuration: one section per table of ``config.toml``."""

    vehicle: VehicleConfig = spec("vehicle")
    load: LoadConfig = spec("load")
    camera: CameraConfig = spec("camera")
    target: TargetConfig = spec("target")
    bezier: BezierConfig = spec("bezier")
    nmpc: NmpcConfig = spec("nmpc")
    control: ControlConfig = spec("control")
    release: ReleaseConfig = spec("release")
    estimation: EstimationConfig = spec("estimation")
    perception: PerceptionConfig = spec("perception")
    links: LinksConfig = spec("links")
    safety: SafetyConfig = spec("safety")
    mission: MissionConfig = spec("mission")
    log: LogConfig = spec("log")
    campaign: CampaignConfig = spec("campaign")
    sim: SimConfig = spec("sim")


def default_config_path() -> Path:
    """``$UAVDROP_CONFIG``, else ``./config.toml``, else the repository's ``config.toml``."""
    env = os.environ.get("UAVDROP_CONFIG")
    if env:
        return Path(env)
    cwd = Path("config.toml")
    if cwd.is_file():
        return cwd
    return Path(__file__).resolve().parent.parent / "config.toml"


def load_config(path: Path | None = None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Read, merge ``overrides`` (nested tables, e.g. a scenario's) and validate a config file."""
    path = path or default_config_path()
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file; pass an existing config.toml") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    if overrides:
        raw = merge(raw, overrides)
    return from_dict(Config, raw, source=str(path))


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` onto ``base`` (tables merge, other values replace)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def from_dict(cls: type[T], raw: Mapping[str, Any], source: str = "config") -> T:
    """Build dataclass ``cls`` from nested mappings; one :class:`ConfigError` lists all faults."""
    errors: list[str] = []
    obj = _build(cls, raw, "", errors)
    if errors:
        raise ConfigError(f"{source}: invalid configuration:\n  " + "\n  ".join(errors))
    return typing.cast(T, obj)


def describe(cfg: object, prefix: str = "") -> list[str]:
    """Lines ``[section] key = value  # doc`` for printing a resolved configuration."""
    lines: list[str] = []
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            name = f"{prefix}.{f.name}" if prefix else f.name
            lines.append(f"[{name}]")
            lines.extend(describe(value, name))
        else:
            shown = list(value) if isinstance(value, tuple) else value
            lines.append(f"{f.name} = {shown!r}  # {f.metadata.get('doc', '')}")
    return lines


def _build(cls: type[Any], raw: object, where: str, errors: list[str]) -> object | None:
    section = f"[{where}]" if where else "top level"
    if not isinstance(raw, Mapping):
        errors.append(f"{section}: expected a table, got {raw!r}")
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in fields:
            allowed = ", ".join(fields)
            errors.append(f"{section} {key}: unknown key; allowed keys are {allowed}")
    values: dict[str, object] = {}
    for name, f in fields.items():
        path = f"{where}.{name}" if where else name
        tp = hints[name]
        if name not in raw:
            kind = "section" if dataclasses.is_dataclass(tp) else "key"
            errors.append(f"[{path}]: missing {kind} ({f.metadata.get('doc', '')})")
            continue
        if dataclasses.is_dataclass(tp):
            values[name] = _build(typing.cast(type[Any], tp), raw[name], path, errors)
        else:
            values[name] = _check_value(tp, raw[name], f.metadata, path, errors)
    if any(v is None for v in values.values()) or len(values) != len(fields):
        return None
    built: object = cls(**values)
    return built


def _check_value(
    tp: Any, value: object, meta: Mapping[str, Any], path: str, errors: list[str]
) -> object | None:
    doc = meta.get("doc", "")
    where = f"{_key(path)} = {value!r}"
    origin = get_origin(tp)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            errors.append(f"{where}: must be one of {', '.join(map(repr, choices))} ({doc})")
            return None
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            errors.append(f"{where}: must be a list of {len(args)} numbers ({doc})")
            return None
        items = [
            _check_scalar(args[i], v, meta, f"{path}[{i}]", errors) for i, v in enumerate(value)
        ]
        return None if any(i is None for i in items) else tuple(items)
    return _check_scalar(tp, value, meta, path, errors)


def _check_scalar(
    tp: Any, value: object, meta: Mapping[str, Any], path: str, errors: list[str]
) -> object | None:
    doc = meta.get("doc", "")
    where = f"{_key(path)} = {value!r}"
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{where}: must be a string ({doc})")
            return None
        return value
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{where}: must be true or false ({doc})")
            return None
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{where}: must be an integer ({doc})")
            return None
        number: float = value
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            errors.append(f"{where}: must be a number ({doc})")
            return None
        number = float(value)
        if not math.isfinite(number):
            errors.append(f"{where}: must be finite ({doc})")
            return None
    else:  # pragma: no cover - a programming error in the dataclasses above
        raise TypeError(f"unsupported config type {tp!r} at {path}")
    checks = {"gt": operator.gt, "ge": operator.ge, "lt": operator.lt, "le": operator.le}
    signs = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    limits = {k: meta[k] for k in checks if meta.get(k) is not None}
    if not all(checks[k](number, b) for k, b in limits.items()):
        allowed = " and ".join(f"{signs[k]} {b}" for k, b in limits.items())
        errors.append(f"{where}: out of range, allowed {allowed} ({doc})")
        return None
    return int(number) if tp is int else number


def _key(path: str) -> str:
    section, _, key = path.rpartition(".")
    return f"[{section}] {key}" if section else key

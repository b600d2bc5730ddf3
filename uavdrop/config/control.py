"""Control and release: [nmpc], [pid] (inside [control]), [control], [release]. Fields: one line of
doc each, with the unit and the allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import Vec3, spec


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
    step_damping: float = spec(
        "Levenberg-Marquardt term on every input of the Gauss-Newton Hessian: damps the "
        "iteration's steps, not its optimum [same units as r]",
        ge=0,
    )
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
    integral_path_share: float = spec(
        "integral action: share of the gain whose bias turns with the target's heading (the "
        "path frame: drag, a turn's centripetal offset); the rest stays fixed in I (wind) [-]",
        ge=0,
        le=1,
    )
    integral_limit_m: float = spec("integral action: largest reference shift [m]", ge=0, le=5)
    integral_band_m: float = spec(
        "integral action: integrates only while the load is this close to the target [m]",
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
    sched_policy: Literal["fifo", "rr", "other"] = spec(
        "scheduling policy the loop thread (control, MAVLink I/O) asks for in real time: fifo or "
        "rr (real-time, where permitted; else it stays at normal priority and says so) or other"
    )
    sched_priority: int = spec(
        "real-time priority of the loop thread with fifo or rr (within systemd's LimitRTPRIO) [-]",
        ge=1,
        le=99,
    )
    image_priority: int = spec(
        "real-time priority of the image-work threads, below sched_priority (0: normal "
        "SCHED_OTHER; used only while the loop thread holds its real-time class) [-]",
        ge=0,
        le=98,
    )
    gil_switch_ms: float = spec(
        "in real time, how long a thread holding the GIL may keep it while the loop thread "
        "waits for it (sys.setswitchinterval; Python's default is 5) [ms]",
        gt=0,
        le=50,
    )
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
    warning_hold_s: float = spec(
        "no release this long after the autopilot's last STATUSTEXT of severity WARNING or "
        "worse in flight: its EKF lane switch or GPS glitch comes before its EKF status [s]",
        ge=0,
        le=600,
    )
    max_nav_residual_m: float = spec(
        "no release while the autopilot's position estimate strays further than this from its "
        "own velocity over the last second (links/nav_consistency.py) [m]",
        gt=0,
        le=10,
    )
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

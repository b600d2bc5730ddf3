"""The laboratory and the simulated world: [campaign], [sim] and its tables. Fields: one line of
doc each, with the unit and the allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import Vec3, spec


@dataclass(frozen=True)
class CampaignConfig:
    """Monte Carlo campaigns (``uavdrop campaign``): what counts as a success, what is randomized.

    Each range is ``[low, high]``; every run draws each value uniformly within it, unless the
    campaign's base scenario sets the value (``docs/campaigns.md``).
    """

    success_radius_m: float = spec(
        "a run succeeds when its load lands this close to the box centre [m]", gt=0, le=10
    )
    worst_runs: int = spec("worst runs listed in the table and the report [-]", ge=1, le=1000)
    target_mean_speed_mps: tuple[float, float] = spec(
        "target mean speed (at most the drawn peak) [m/s]", ge=0, le=10
    )
    target_peak_speed_mps: tuple[float, float] = spec("target peak speed [m/s]", gt=0, le=15)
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
    cluster: str = spec(
        "Dask scheduler the campaign's flights run on, tcp://HOST:PORT; empty: this machine"
    )


@dataclass(frozen=True)
class SimAutopilotConfig:
    """The emulated ArduCopter's true inner loops (AC_AttitudeControl's input shaping, fitted to
    ArduCopter SITL's recordings in ``tests/data/sitl/ardupilot``), not the controller's model."""

    loop_rate_hz: float = spec(
        "SCHED_LOOP_RATE: rate of the attitude and climb shaping, sub-stepped within physics [Hz]",
        gt=0,
        le=2000,
    )
    rate_ff_enab: bool = spec(
        "ATC_RATE_FF_ENAB: shape the attitude target (false: it jumps to the setpoint)"
    )
    input_tc_s: float = spec(
        "ATC_INPUT_TC: time constant of the shaped attitude target [s]", gt=0, le=1
    )
    accel_r_max_dps2: float = spec(
        "ATC_ACCEL_R_MAX: largest roll acceleration of the target, 0 = unlimited [deg/s^2]", ge=0
    )
    accel_p_max_dps2: float = spec(
        "ATC_ACCEL_P_MAX: largest pitch acceleration of the target, 0 = unlimited [deg/s^2]", ge=0
    )
    accel_y_max_dps2: float = spec(
        "ATC_ACCEL_Y_MAX: largest yaw acceleration of the target, 0 = unlimited [deg/s^2]", ge=0
    )
    rate_rp_max_dps: float = spec(
        "ATC_RATE_R_MAX and ATC_RATE_P_MAX: largest roll/pitch target rate, 0 = none [deg/s]", ge=0
    )
    yaw_rate_max_dps: float = spec(
        "ATC_RATE_Y_MAX: largest yaw target rate, 0 = none [deg/s]", ge=0
    )
    tau_tilt_s: float = spec(
        "roll/pitch first-order lag of the vehicle behind the shaped target [s]", gt=0, le=2
    )
    delay_tilt_s: float = spec("attitude setpoint dead time before the shaping [s]", ge=0, le=1)
    yaw_wn_rps: float = spec(
        "natural frequency of the yaw's second-order lag behind its target [rad/s]", gt=0, le=100
    )
    yaw_zeta: float = spec("damping of that yaw lag [-]", gt=0, le=2)
    accel_z_mps2: float = spec(
        "WPNAV_ACCEL_Z: climb-rate reference acceleration limit, 0 = unshaped [m/s^2]", ge=0
    )
    jerk_z_mps3: float = spec("PSC_JERK_Z: climb-rate reference jerk limit [m/s^3]", ge=0)
    pos_z_p: float = spec("PSC_POSZ_P: height error to climb rate [1/s]", ge=0, le=10)
    vel_z_p: float = spec(
        "climb-rate error to vertical acceleration (effective) [1/s]", gt=0, le=50
    )
    thrust_tau_s: float = spec("lag of the thrust behind its command [s]", gt=0, le=1)
    delay_climb_s: float = spec("climb-rate setpoint dead time before the shaping [s]", ge=0, le=2)
    guid_timeout_s: float = spec(
        "GUID_TIMEOUT: setpoint silence before the vehicle levels [s]", ge=0.1, le=5
    )
    boot_s: float = spec(
        "boot: system_status BOOT until then, a mode set meanwhile reverts to STABILIZE at its"
        " end, arming waits for it; 0 = booted at start [s]",
        ge=0,
        le=60,
    )
    ekf_ready_s: float = spec(
        "time after start before a position estimate exists and arming works (SITL: ~42) [s]", ge=0
    )
    land_speed_mps: float = spec("LAND descent speed [m/s]", gt=0)
    angle_max_deg: float = spec("ANGLE_MAX: largest lean angle it flies [deg]", gt=0, le=80)
    thrust_to_weight: float = spec(
        "largest thrust over the vehicle's weight (without the load) [-]", gt=1, le=5
    )


@dataclass(frozen=True)
class SimPx4Config:
    """The emulated PX4's true inner loops (mc_att_control, fitted to PX4 SITL SIH's recordings
    in ``tests/data/sitl/px4``) and its quirks; the rest is ``[sim.autopilot]``'s."""

    roll_p: float = spec("MC_ROLL_P and MC_PITCH_P: angle error to rate (effective) [1/s]", gt=0)
    rate_max_dps: float = spec("MC_ROLLRATE_MAX and MC_PITCHRATE_MAX [deg/s]", gt=0, le=2000)
    tau_rate_s: float = spec("roll/pitch rate loop's first-order lag [s]", gt=0, le=1)
    yaw_p: float = spec("MC_YAW_P: yaw error to yaw rate (effective) [1/s]", gt=0)
    yaw_rate_max_dps: float = spec("MC_YAWRATE_MAX [deg/s]", gt=0, le=2000)
    tau_yaw_rate_s: float = spec("yaw rate loop's first-order lag [s]", gt=0, le=2)
    delay_s: float = spec("offboard setpoint dead time (attitude and thrust) [s]", ge=0, le=1)
    ground_z_m: float = spec(
        "LOCAL_POSITION_NED z on the ground at boot (SITL: -0.26 to -0.56, down positive) [m]",
        ge=-5,
        le=5,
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
    circle_turn_rate_dps: float = spec(
        "0: the random joystick drive; else a steady circle at mean_speed_mps turning this "
        "fast (ENU yaw rate, + = counter-clockwise), e.g. to measure a steady turn [deg/s]",
        ge=-360,
        le=360,
    )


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
class SimSitlConfig:
    """Flights against a real autopilot SITL (``--sitl``, ``uavdrop campaign --sitl``)."""

    dir: str = spec(
        "folder holding start-arducopter / start-px4 (docs/sitl.md); empty: $UAVDROP_SITL_DIR, "
        "else the repository's ../shared/sitl"
    )
    lag_s: float = spec(
        "the simulated world (load, target, camera) runs this far behind the loop clock, so it "
        "shows the SITL's state at that time from the states already received [s]",
        ge=0,
        le=0.5,
    )
    ready_timeout_s: float = spec(
        "how long a SITL campaign waits for a fresh SITL to be armable [s]", gt=0, le=600
    )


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
    board: Literal["model", "firmware"] = spec(
        "the simulated Arduino: the firmware's Python model (any mode), or the real firmware in "
        "simavr behind a pty (real time only; scripts/build-firmware builds it)"
    )
    board_log: str = spec(
        "with board = firmware: a file the board logs to with wall times, and it keeps running "
        "when the application's process ends, as a real board outlives a crashed companion, "
        "until SIGTERM (the SITL fault campaign's companion kill); empty: it stops with us"
    )
    home_lat_deg: float = spec("latitude reported for home [deg]", ge=-90, le=90)
    home_lon_deg: float = spec("longitude reported for home [deg]", ge=-180, le=180)
    render_camera: bool = spec("render the downward camera's frames (perception needs them)")
    fast_control_ms: float = spec(
        "in fast mode, virtual time charged per control step for its computation [ms]", ge=0, le=100
    )
    fast_perception_ms: float = spec(
        "in fast mode, virtual time charged per frame for perception [ms]", ge=0, le=500
    )
    fast_charge: Literal["fixed", "measured"] = spec(
        "what fast mode charges for computing: fast_control_ms and fast_perception_ms (fixed: "
        "bit-for-bit the same on any machine), or each piece of work's measured CPU time times "
        "cpu_scale (measured: deadlines missed and frames skipped as on the vehicle)"
    )
    cpu_scale: float = spec(
        "with fast_charge = measured: how much slower the companion computer is than this "
        "machine (1 = this machine, a Raspberry Pi 4 about 3) [-]",
        gt=0,
        le=100,
    )
    autopilot: SimAutopilotConfig = spec("simulated autopilot (ArduCopter)")
    px4: SimPx4Config = spec("simulated PX4's differences")
    wind: SimWindConfig = spec("simulated wind")
    target: SimTargetConfig = spec("simulated ground target's motion")
    camera: SimCameraConfig = spec("simulated camera's image formation")
    sitl: SimSitlConfig = spec("flights against a real autopilot SITL")

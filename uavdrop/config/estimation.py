"""Estimation and prediction: [bezier], [ukf] (inside [estimation]), [estimation]. Fields: one line
of doc each, with the unit and the allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from uavdrop.config.base import spec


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

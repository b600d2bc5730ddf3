"""Identification from chirps (frequency sweeps): the sweep's shape and limits, the fit against the
closed-form response of a first-order lag with dead time to a held chirp, and a chirp-only
simulated identification flight whose true loops (``[sim.autopilot]``) are recovered."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ident_rig import (
    DEAD_TIME_TILT,
    TRUE_TILT,
    check_second_order,
    expected_fit,
    fly_plan,
    noisy,
    quick_config,
    step_response,
)

from uavdrop.app.ident_mission import (
    CLIMB_ACCEL_MAX_MPS2,
    TILT_ACCEL_MAX_DPS2,
    YAW_ACCEL_MAX_DPS2,
    PlanChirp,
    PlanController,
    PlanStep,
    identification_plan,
)
from uavdrop.config import ConfigError, load_config
from uavdrop.log import topics
from uavdrop.log.reader import FlightLog, read_log
from uavdrop.state import SharedState, VehicleState
from uavdrop.tools.identify import AxisData, AxisFit, extract_axes, fit_axis, identify

SETPOINT_HZ = 50.0
"""the rate setpoints stream at ([control] rate_hz)"""


@pytest.mark.parametrize("sweep", ["linear", "log"])
def test_chirp_frequency_runs_from_f0_to_f1(sweep: str) -> None:
    chirp = PlanChirp("roll", 0.1, 0.3, 2.0, 12.0, sweep)  # type: ignore[arg-type]
    h = 1e-6

    def f_hz(t: float) -> float:
        return (chirp.phase(t + h) - chirp.phase(t - h)) / (2 * h) / (2 * math.pi)

    assert chirp.phase(0.0) == 0.0 and chirp.value_at(0.0) == pytest.approx(0.1)
    assert f_hz(h) == pytest.approx(0.3, rel=1e-6)
    assert f_hz(12.0 - h) == pytest.approx(2.0, rel=1e-6)
    # half-way: the arithmetic mean of the band (linear), the geometric one (log: as long per
    # octave)
    mid = 1.15 if sweep == "linear" else math.sqrt(0.3 * 2.0)
    assert f_hz(6.0) == pytest.approx(mid, rel=1e-6)


def test_chirp_plan_stays_within_the_input_shaping_limits() -> None:
    cfg = load_config()
    plan = identification_plan(cfg, inputs="chirps")
    chirps = [s for s in plan if isinstance(s, PlanChirp)]
    assert [c.axis for c in chirps] == ["roll", "pitch", "yaw", "climb"]
    assert all(isinstance(s, PlanStep) and s.value == 0.0 for s in plan[1::2])  # settles
    for c in chirps:
        t = np.arange(0.0, c.duration_s, 1e-3)
        u = np.array([c.value_at(x) for x in t])
        rate = np.gradient(u, t)
        if c.axis == "climb":  # a climb rate: its derivative is the vertical acceleration
            assert c.amplitude <= 0.5
            assert np.max(np.abs(rate)) <= 1.01 * CLIMB_ACCEL_MAX_MPS2
            continue
        accel_dps2 = np.degrees(np.max(np.abs(np.gradient(rate, t))))
        cap = YAW_ACCEL_MAX_DPS2 if c.axis == "yaw" else TILT_ACCEL_MAX_DPS2
        assert accel_dps2 <= 1.01 * cap, c.axis
        assert c.amplitude <= math.radians(10.0 if c.axis == "yaw" else 6.0)
        # the cosine start: the velocity it builds (its integral) drifts less than a sine's
        sine = c.amplitude * np.sin([c.phase(x) for x in t])
        drift_cos, drift_sin = (abs(float(np.mean(np.cumsum(x)))) for x in (u, sine))
        assert drift_cos < 0.35 * drift_sin, c.axis


def test_plan_inputs_follow_the_config() -> None:
    cfg = load_config()
    both = identification_plan(cfg)  # [mission] identify_inputs = "both"
    steps = identification_plan(cfg, inputs="steps")
    chirps = identification_plan(cfg, inputs="chirps")
    assert cfg.mission.identify_inputs == "both" and both == steps + chirps
    steps_cfg = load_config(overrides={"mission": {"identify_inputs": "steps"}})
    assert identification_plan(steps_cfg) == steps
    with pytest.raises(ConfigError, match=r"chirp length 2\.0 s"):
        identification_plan(cfg, chirp_s=2.0)
    with pytest.raises(ConfigError, match="identify_inputs"):
        load_config(overrides={"mission": {"identify_inputs": "sines"}})
    with pytest.raises(ConfigError, match=r"sweep 'exp': must be 'linear' or 'log'"):
        identification_plan(cfg, sweep="exp")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("f0", "f1", "duration", "sweep", "match"),
    [
        (0.0, 2.0, 10.0, "log", r"roll: band f0_hz=0.0, f1_hz=2.0 must rise"),
        (1.0, 1.0, 10.0, "log", r"roll: band f0_hz=1.0, f1_hz=1.0 must rise"),
        (2.0, 0.3, 10.0, "linear", r"roll: band f0_hz=2.0, f1_hz=0.3 must rise"),
        (0.3, 2.0, 0.0, "log", r"roll: duration_s=0.0 must be > 0 s"),
        (0.3, 2.0, 10.0, "exp", r"roll: sweep 'exp' is not 'linear' or 'log'"),
    ],
    ids=["f0-zero", "flat-band", "falling-band", "no-length", "unknown-sweep"],
)
def test_a_bad_chirp_is_refused_with_its_field(
    f0: float, f1: float, duration: float, sweep: str, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        PlanChirp("roll", 0.1, f0, f1, duration, sweep)  # type: ignore[arg-type]


def test_plan_controller_adds_the_chirp_to_the_drift_brake() -> None:
    plan = identification_plan(load_config(), inputs="chirps")
    ctl = PlanController(plan, t0=10.0, yaw0=0.5, hold_I=np.array([0.0, 0.0, 5.0]))
    state = SharedState()
    # heading 0.5 rad, at the hold, drifting 0.5 m/s left: the brake rolls right by 0.04 rad
    left = 0.5 * np.array([-math.sin(0.5), math.cos(0.5), 0.0])
    state.vehicle = VehicleState(t=0.0, p_I=np.array([0.0, 0.0, 5.0]), v_I=left, rpy=(0, 0, 0.5))
    roll_chirp = plan[0]
    assert isinstance(roll_chirp, PlanChirp)
    sp = ctl.update(10.0 + 2.345, state)
    assert sp.roll == pytest.approx(0.04 + roll_chirp.value_at(2.345))
    assert sp.yaw == 0.5 and sp.climb_mps == 0.0


def _held_response(
    t_u: np.ndarray, u: np.ndarray, t_y: np.ndarray, k: float, tau: float, delay: float
) -> np.ndarray:
    """Closed form of tau y' = K u(t - L) - y, y(0) = 0, for ``u`` held between its samples: the
    sum of the step responses to each change of the input."""
    changes = np.diff(np.concatenate([[0.0], u]))
    return sum(
        (du * step_response(t_y, k, tau, delay, t) for t, du in zip(t_u, changes, strict=True)),
        np.zeros_like(t_y),
    )


@pytest.mark.parametrize("sweep", ["linear", "log"])
@pytest.mark.parametrize(
    ("k", "tau", "delay"),
    [(1.0, 0.145, 0.045), (0.9, 0.35, 0.35)],
    ids=["ardupilot-tilt", "slow-climb"],
)
def test_fit_recovers_a_closed_form_chirp_response(
    sweep: str, k: float, tau: float, delay: float
) -> None:
    chirp = PlanChirp("roll", 0.1, 0.2, 2.0, 12.0, sweep)  # type: ignore[arg-type]
    t_u = np.arange(0.0, 13.0, 1.0 / SETPOINT_HZ)  # level for 1 s, then the sweep
    u = np.array([chirp.value_at(t - 1.0) if t >= 1.0 else 0.0 for t in t_u])
    t_y = np.arange(0.0, 14.0, 0.01) + 0.003  # the attitude at 100 Hz, not in step with u
    y = _held_response(t_u, u, t_y, k, tau, delay)
    rng = np.random.default_rng(2)
    fit = fit_axis("roll", [AxisData(t_u, u, t_y, y + rng.normal(0.0, 0.002, y.shape))])
    assert fit.k == pytest.approx(k, rel=0.02)
    assert fit.tau_s == pytest.approx(tau, rel=0.03)
    assert fit.delay_s == pytest.approx(delay, abs=0.004)
    assert fit.rms == pytest.approx(0.002, rel=0.1)  # the noise, no model error


@pytest.fixture(scope="module")
def chirp_log(tmp_path_factory: pytest.TempPathFactory) -> FlightLog:
    """A chirp-only identification flight (8 s sweeps) without gusts, read back."""
    path = tmp_path_factory.mktemp("chirp") / "chirp.mcap"
    cfg = quick_config()
    plan = identification_plan(cfg, inputs="chirps", settle_s=2.0, chirp_s=8.0)
    outcome, mission = fly_plan(cfg, path, plan)
    assert outcome == "landed" and mission.end_reason == ""
    return read_log(path)


def _check_fits(
    fits: dict[str, AxisFit], data: dict[str, list[AxisData]], *, noisy_climb: bool = False
) -> None:
    for axis in ("roll", "pitch"):
        f = fits[axis]
        assert f.k == pytest.approx(1.0, rel=0.05), axis
        assert f.tau_s == pytest.approx(TRUE_TILT["tau_tilt_s"], rel=0.05), axis
        assert f.delay_s == pytest.approx(DEAD_TIME_TILT, rel=0.05), axis
    # yaw and climb are second order: the truth is the first-order fit of their closed forms
    check_second_order(fits["yaw"], expected_fit("yaw", data["yaw"]))
    check_second_order(fits["climb"], expected_fit("climb", data["climb"]), lumped_only=noisy_climb)


def test_chirp_flight_recovers_the_true_loops(chirp_log: FlightLog) -> None:
    log = chirp_log
    _check_fits(identify(log), extract_axes(log))
    # the drift brake held the vehicle near its hold point through the sweeps, in the 1.1 m/s
    # mean wind
    vehicle, setpoints = log.get(topics.VEHICLE), log.get(topics.SETPOINT)
    assert vehicle is not None and setpoints is not None
    t_sp = setpoints.field("t")
    t, p_I = vehicle.field("t"), vehicle.field("p_I")
    during = p_I[(t >= t_sp.min()) & (t <= t_sp.max())]
    assert float(np.max(np.hypot(*(during[:, :2] - during[0, :2]).T))) < 2.0


def test_chirp_recovery_with_measurement_noise(chirp_log: FlightLog) -> None:
    """IMU-grade noise (0.3 deg, 0.03 m/s) on the chirp-only log: still within 5 % (the climb's
    lumped lag: noise blurs the split of its short lag from the dead time)."""
    rng = np.random.default_rng(7)
    data = extract_axes(chirp_log)
    sigma = {"roll": math.radians(0.3), "pitch": math.radians(0.3), "yaw": math.radians(0.3)}
    sigma["climb"] = 0.03
    fits = {a: fit_axis(a, [noisy(d, sigma[a], rng) for d in data[a]]) for a in sigma}
    for axis, f in fits.items():  # the noise in quadrature with the noiseless fit's model error
        model_error = fit_axis(axis, data[axis]).rms
        assert f.rms == pytest.approx(math.hypot(sigma[axis], model_error), rel=0.3), axis
    _check_fits(fits, data, noisy_climb=True)

"""Identification of the inner loops (Eq. 7-8): closed-form step responses, then a simulated
identification flight whose true lags and dead times (``[sim.autopilot]``) are recovered."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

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
    PlanController,
    PlanStep,
    identification_plan,
    plan_duration_s,
)
from uavdrop.cli import main
from uavdrop.config import ConfigError, load_config
from uavdrop.log.reader import read_log
from uavdrop.state import SharedState
from uavdrop.tools.identify import AxisData, IdentifyError, extract_axes, fit_axis, identify


@pytest.mark.parametrize(
    ("k", "tau", "delay"),
    [(1.0, 0.145, 0.045), (0.8, 0.5, 0.0), (1.2, 0.3, 0.35)],
    ids=["ardupilot-tilt", "no-dead-time", "long-dead-time"],
)
def test_fit_recovers_closed_form_steps(k: float, tau: float, delay: float) -> None:
    t_u = np.arange(0.0, 8.0, 0.02)  # 50 Hz setpoints: 0, then 1 from 1 s, back to 0 at 4 s
    u = ((t_u >= 1.0) & (t_u < 4.0)).astype(float)
    t_y = np.arange(0.0, 8.0, 0.01) + 0.003
    y = step_response(t_y, k, tau, delay, 1.0) - step_response(t_y, k, tau, delay, 4.0)
    rng = np.random.default_rng(1)
    noisy = y + rng.normal(0.0, 0.01, y.shape)
    fit = fit_axis("roll", [AxisData(t_u, u, t_y, noisy)])
    assert fit.k == pytest.approx(k, rel=0.02)
    assert fit.tau_s == pytest.approx(tau, rel=0.03)
    assert fit.delay_s == pytest.approx(delay, abs=0.005)
    # the interval covers the truth and is honest about the noise
    assert abs(fit.k - k) < 3 * fit.k_ci and 0 < fit.k_ci < 0.02
    assert fit.rms == pytest.approx(0.01, rel=0.1)


def test_fit_refuses_an_input_that_never_moves() -> None:
    t = np.arange(0.0, 5.0, 0.02)
    with pytest.raises(IdentifyError, match="never changes"):
        fit_axis("pitch", [AxisData(t, np.zeros_like(t), t, np.zeros_like(t))])


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ident") / "ident.mcap"
    cfg = quick_config()
    plan = identification_plan(cfg, inputs="steps", repeats=1, settle_s=2.5)
    outcome, mission = fly_plan(cfg, path, plan)
    assert outcome == "landed" and mission.end_reason == ""
    return path


def test_simulated_flight_recovers_the_true_loops(flown: Path) -> None:
    log = read_log(flown)
    fits, data = identify(log), extract_axes(log)
    for axis in ("roll", "pitch"):  # first order behind an unshaped target: exact truth
        f = fits[axis]
        assert f.k == pytest.approx(1.0, rel=0.05), axis
        assert f.tau_s == pytest.approx(TRUE_TILT["tau_tilt_s"], rel=0.05), axis
        assert f.delay_s == pytest.approx(DEAD_TIME_TILT, rel=0.05), axis
        assert f.fit_percent > 95.0
    # yaw (critically damped) and climb (the vertical-speed loop, 20 % overshoot) are second
    # order: the truth is the first-order fit of their closed-form responses to the same inputs
    for axis in ("yaw", "climb"):
        check_second_order(fits[axis], expected_fit(axis, data[axis]))
    assert fits["yaw"].fit_percent > 95.0


@pytest.mark.parametrize("seed", [7], ids=["seed7"])
def test_recovery_with_measurement_noise(flown: Path, seed: int) -> None:
    """IMU-grade noise (0.3 deg, 0.03 m/s): the 5 % still holds on one repeat of the plan, and
    the residual is the noise added in quadrature to the noiseless fit's model error."""
    rng = np.random.default_rng(seed)
    data = extract_axes(read_log(flown))
    for axis, sigma in (("roll", math.radians(0.3)), ("yaw", math.radians(0.3)), ("climb", 0.03)):
        f = fit_axis(axis, [noisy(d, sigma, rng) for d in data[axis]])
        model_error = fit_axis(axis, data[axis]).rms
        assert f.rms == pytest.approx(math.hypot(sigma, model_error), rel=0.3), axis
        if axis == "roll":
            assert f.k == pytest.approx(1.0, rel=0.05), axis
            assert f.tau_s == pytest.approx(TRUE_TILT["tau_tilt_s"], rel=0.05), axis
            assert f.delay_s == pytest.approx(DEAD_TIME_TILT, rel=0.05), axis
        else:
            check_second_order(f, expected_fit(axis, data[axis]), lumped_only=axis == "climb")


def test_intervals_cover_the_truth_under_heavy_noise(flown: Path) -> None:
    """1 deg of noise: the estimates wander by more than 5 %, and the 95 % intervals say so."""
    rng = np.random.default_rng(11)
    data = extract_axes(read_log(flown))["pitch"]
    covered = 0
    for _ in range(8):
        f = fit_axis("pitch", [noisy(d, math.radians(1.0), rng) for d in data])
        assert f.tau_ci_s > 0.01  # wide: the plan is too short for this much noise
        covered += abs(f.tau_s - TRUE_TILT["tau_tilt_s"]) <= 1.5 * f.tau_ci_s
    assert covered >= 7


def test_cli_identify_writes_a_valid_fragment(
    flown: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "vehicle.toml"
    assert main(["identify", str(flown), "--json", "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["fits"]) == {"roll", "pitch", "yaw", "climb"}
    assert report["tilt"]["autopilot"] == "ardupilot"
    tables = tomllib.loads(out.read_text())["vehicle"]
    assert set(tables) == {"k_yaw", "tau_yaw_s", "k_climb", "tau_climb_s", "ardupilot"}
    config = Path(__file__).resolve().parent.parent / "config.toml"
    merged = tmp_path / "config.toml"
    text, table = [], ""
    for line in config.read_text().splitlines():
        if line.startswith("["):
            table = line.split("]")[0].strip("[")
        key = line.split("=")[0].strip()
        values = tables if table == "vehicle" else tables["ardupilot"]
        replace = table in ("vehicle", "vehicle.ardupilot") and "=" in line and key in values
        text.append(f"{key} = {values[key]}" if replace else line)
    merged.write_text("\n".join(text))
    cfg = load_config(merged)
    # shaping off (ident_rig.FIRST_ORDER): a first-order loop, which the tilt loop's two lags
    # in series (1/p and tau_tilt) explain with any split of their sum: the sum is the lag
    loop = cfg.vehicle.ardupilot
    lag_s = 1.0 / loop.tilt_gain_ps + loop.tau_tilt_s
    assert lag_s == pytest.approx(TRUE_TILT["tau_tilt_s"], rel=0.05)
    assert cfg.vehicle.ardupilot.tilt_delay_s == pytest.approx(DEAD_TIME_TILT, abs=0.01)
    assert cfg.vehicle.tau_yaw_s == pytest.approx(report["fits"]["yaw"]["tau_lumped_s"], abs=5e-4)


def test_cli_identify_without_setpoints_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["identify", str(tmp_path / "none.mcap")]) == 2
    assert "none.mcap" in capsys.readouterr().err


def test_plan_is_small_symmetric_and_within_limits(capsys: pytest.CaptureFixture[str]) -> None:
    cfg = load_config()
    plan = identification_plan(cfg, inputs="steps")
    assert all(isinstance(s, PlanStep) for s in plan)
    tilts = [abs(s.value) for s in plan if isinstance(s, PlanStep) and s.axis in ("roll", "pitch")]
    assert max(tilts) == pytest.approx(math.radians(6.0))
    for axis in ("roll", "pitch", "climb"):  # doublets: no net velocity is commanded
        net = sum(
            s.value * s.duration_s for s in plan if isinstance(s, PlanStep) and s.axis == axis
        )
        assert net == pytest.approx(0.0)
    assert plan[-1] == PlanStep("climb", 0.0, 3.0)  # ends level and holding
    assert main(["identify", "--plan", "--inputs", "steps"]) == 0
    assert f"total {plan_duration_s(plan):.1f} s" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"tilt_deg": 15.0}, "tilt step"), ({"climb_mps": 3.0}, "climb step")],
    ids=["tilt", "climb"],
)
def test_plan_refuses_big_steps(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        identification_plan(load_config(), **kwargs)  # type: ignore[arg-type]


def test_plan_controller_brakes_drift_between_steps() -> None:
    from uavdrop.state import VehicleState

    plan = identification_plan(load_config(), inputs="steps", repeats=1)
    ctl = PlanController(plan, t0=0.0, yaw0=0.0, hold_I=np.array([0.0, 0.0, 5.0]))
    state = SharedState()
    # heading east (yaw 0), drifting east (forward) and north (left), 0.5 m low
    state.vehicle = VehicleState(t=0.0, p_I=np.array([0, 0, 4.5]), v_I=np.array([1.0, 1.0, 0]))
    during_roll = ctl.update(0.1, state)
    assert during_roll.roll == pytest.approx(math.radians(6.0))
    assert during_roll.pitch < 0  # braking the forward drift
    back = ctl.update(3.5, state)  # the roll axis' return to level is exact; pitch brakes
    assert back.roll == 0.0 and back.pitch < 0 and back.climb_mps > 0
    after = ctl.update(plan_duration_s(plan) + 0.1, state)
    assert after.roll > 0 and after.pitch < 0  # braking the northward (left) drift too
    assert ctl.step_at(plan_duration_s(plan) + 0.1) is None
    # at rest 1 m east (ahead) and 2 m north (left) of the hold: tilted back towards it
    state.vehicle = VehicleState(t=0.0, p_I=np.array([1.0, 2.0, 5.0]), v_I=np.zeros(3))
    pulled = ctl.update(plan_duration_s(plan) + 0.1, state)
    assert pulled.pitch == pytest.approx(-0.02)  # nose up: back west
    assert pulled.roll == pytest.approx(0.04)  # right wing down: back south

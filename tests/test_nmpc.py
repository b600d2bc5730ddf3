"""The NMPC of Eq. 15-16 in closed loop with the model's NumPy twin, its health and its C cache."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from uavdrop.config import Config, load_config
from uavdrop.control import nmpc_codegen
from uavdrop.control.nmpc import (
    NmpcController,
    NmpcStatus,
    sample_prediction,
    shift_plan,
)
from uavdrop.control.nmpc_problem import OcpSpec, stage_linearisation, stage_parameters
from uavdrop.control.nmpc_reference import PlanScorer, ReferenceSolver
from uavdrop.control.nmpc_rti import RtiStep
from uavdrop.model import dynamics as dyn
from uavdrop.state import TargetPrediction

TARGET_Z = 0.4  # box top [m], as config.toml's [target] height_m


@pytest.fixture(scope="session")
def cfg() -> Config:
    """The repository's config with a time limit that never binds: results stay deterministic."""
    base = load_config()
    return dataclasses.replace(base, nmpc=dataclasses.replace(base.nmpc, time_limit_ms=1e4))


def single_iteration(cfg: Config) -> Config:
    return dataclasses.replace(cfg, nmpc=dataclasses.replace(cfg.nmpc, cold_start_iterations=1))


@pytest.fixture(scope="session")
def cold_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A fresh cache folder for the whole session: one cold compile, then reuse."""
    folder = tmp_path_factory.mktemp("nmpc-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("UAVDROP_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="session")
def compiled(cfg: Config, cold_cache: Path) -> NmpcController:
    if not nmpc_codegen.compiler_available():
        pytest.skip("no C compiler or HPIPM headers")
    return NmpcController(cfg, backend="compiled")


@pytest.fixture(scope="session")
def interpreted(cfg: Config) -> NmpcController:
    return NmpcController(cfg, backend="interpreted")


def targets(ctl: NmpcController, t: float, p0: tuple[float, float], vel: tuple[float, float]):
    """Stage samples of a target moving at constant velocity on the box-top plane."""
    times = ctl.stage_times(t)
    p = np.column_stack(
        [p0[0] + vel[0] * times, p0[1] + vel[1] * times, np.full_like(times, TARGET_Z)]
    )
    v = np.tile([vel[0], vel[1], 0.0], (times.size, 1))
    return p, v


def fly(ctl: NmpcController, x: np.ndarray, p0, vel, seconds: float):
    """Closed loop: NMPC every dt, the model's NumPy twin (RK4) as the plant."""
    ctl.reset()
    t, log = 0.0, []
    for _ in range(round(seconds / ctl.dt_s)):
        p_t, v_t = targets(ctl, t, p0, vel)
        res = ctl.solve(x, p_t, v_t)
        log.append((t, x.copy(), res, p_t[0]))
        x = dyn.predict_state(x, res.u, ctl.dt_s, ctl.spec.model)
        t += ctl.dt_s
    return x, log


def hover_at(z: float, yaw: float = math.pi / 2) -> np.ndarray:
    return dyn.hover_state(np.array([0.0, 0.0, z]), yaw)


def assert_inputs_in_bounds(ctl: NmpcController, log) -> None:
    tilt = ctl.spec.max_tilt_rad + 1e-9
    for _, _, res, _ in log:
        assert abs(res.u[0]) <= tilt
        assert abs(res.u[1]) <= tilt
        assert -ctl.spec.max_descent_mps - 1e-9 <= res.u[3] <= ctl.spec.max_climb_mps + 1e-9
        assert -math.pi <= res.u[2] < math.pi


def test_static_target_two_metres_east_is_reached(compiled: NmpcController) -> None:
    spec = compiled.spec
    z_load = TARGET_Z + spec.z_des_m
    x, log = fly(compiled, hover_at(z_load + spec.model.cable_length_m), (2.0, 0.0), (0, 0), 5.0)
    p_l = dyn.load_position(x, spec.model)
    assert np.hypot(p_l[0] - 2.0, p_l[1]) < 0.1
    assert abs(p_l[2] - z_load) < 0.1
    assert not any(res.fallback for _, _, res, _ in log)
    assert_inputs_in_bounds(compiled, log)
    # It did saturate on the way: the bounds were exercised, not idle.
    assert max(abs(res.u[0]) for _, _, res, _ in log) == pytest.approx(spec.max_tilt_rad)


def test_moving_target_is_tracked_with_bounded_lag(compiled: NmpcController) -> None:
    spec = compiled.spec
    z0 = TARGET_Z + spec.z_des_m + spec.model.cable_length_m
    # a 2 m/s step from hover: the swing weights let it settle within ~7 s (the flights smooth
    # such steps with the approach reference first)
    _, log = fly(compiled, hover_at(z0), (0.0, 1.0), (2.0, 0.0), 9.0)
    late = [(t, s, p) for t, s, _, p in log if t >= 7.0]
    for _, state, p_t in late:
        p_l = dyn.load_position(state, spec.model)
        assert np.hypot(*(p_l[:2] - p_t[:2])) < 0.1
        assert dyn.load_velocity(state, spec.model)[:2] == pytest.approx([2.0, 0.0], abs=0.1)
    assert_inputs_in_bounds(compiled, log)


def test_forty_stages_work(cfg: Config, cold_cache: Path) -> None:
    if not nmpc_codegen.compiler_available():
        pytest.skip("no C compiler")
    ctl = NmpcController(cfg, stages=40, backend="compiled")
    assert ctl.stages == 40
    spec = ctl.spec
    x, log = fly(ctl, hover_at(TARGET_Z + spec.z_des_m + 1.5), (-1.5, 1.0), (0, 0), 5.0)
    p_l = dyn.load_position(x, spec.model)
    assert np.hypot(p_l[0] + 1.5, p_l[1] - 1.0) < 0.1
    assert log[-1][2].x_plan.shape == (41, dyn.NX)


def test_rti_cost_is_close_to_the_converged_solve(compiled: NmpcController) -> None:
    spec = compiled.spec
    ref, scorer = ReferenceSolver(spec), PlanScorer(spec)
    _, log = fly(compiled, hover_at(TARGET_Z + spec.z_des_m + 1.5), (2.0, 0.0), (0.5, 0), 2.0)
    rti_total = ref_total = 0.0
    for t, state, res, _ in log[2::8]:
        p_t, v_t = targets(compiled, t, (2.0, 0.0), (0.5, 0.0))
        best = ref.solve(state, p_t, v_t, res.x_plan, res.u_plan)
        assert best.success
        rti = scorer.rollout_cost(state, res.u_plan, p_t, v_t)
        assert rti >= best.cost * (1 - 1e-6)  # the converged solve is the better one
        rti_total += rti
        ref_total += best.cost
    assert (rti_total - ref_total) / ref_total < 0.02


def test_warm_start_accumulates_iterations_to_the_optimum(cfg: Config) -> None:
    """Re-solving the same state without shifting continues the SQP: it reaches an optimum,
    which ipopt started there confirms (its plan stays). The tilt loops' limits make the OCP
    non-convex: without ``[nmpc] step_damping`` the iterates cycle (roll 0 <-> 0.31 rad), and
    ipopt from a level guess finds another local optimum, so ipopt starts from the SQP's plan.
    The damped steps converge linearly: 3e-6 rad after 100 iterations."""
    ctl = NmpcController(single_iteration(cfg), backend="auto")
    spec = ctl.spec
    x0 = hover_at(TARGET_Z + spec.z_des_m + 1.5)
    p_t, v_t = targets(ctl, 0.0, (0.8, 0.0), (0, 0))
    first = ctl.solve(x0, p_t, v_t, shift_s=0.0)
    for _ in range(100):
        last = ctl.solve(x0, p_t, v_t, shift_s=0.0)
    best = ReferenceSolver(spec).solve(x0, p_t, v_t, last.x_plan, last.u_plan)
    assert np.abs(last.u_plan - best.u_plan).max() < 1e-5
    assert np.abs(first.u_plan - best.u_plan).max() > 1e-4  # one iteration alone is not there


@pytest.mark.parametrize("stages", [0.0, 1.0, 3.0, 1.5], ids=["none", "one", "three", "half"])
def test_shift_plan(stages: float) -> None:
    n = 6
    x_plan = np.arange(n + 1, dtype=float)[:, None] * np.ones((1, dyn.NX))
    u_plan = np.arange(n, dtype=float)[:, None] * np.ones((1, 4))
    x_new, u_new = shift_plan(x_plan, u_plan, stages)
    expected_x = np.minimum(np.arange(n + 1) + stages, n)
    assert x_new[:, 0] == pytest.approx(expected_x)
    expected_u = np.minimum(np.floor(np.arange(n) + stages), n - 1)
    assert u_new[:, 3] == pytest.approx(expected_u)


def test_sample_prediction_interpolates_and_extrapolates() -> None:
    times = np.linspace(10.0, 11.5, 16)
    v = np.array([1.0, -2.0, 0.0])
    pred = TargetPrediction(
        t=10.0,
        times=times,
        p_T_I=np.array([1.0, 2.0, 0.4]) + (times - 10.0)[:, None] * v,
        v_T_I=np.tile(v, (16, 1)),
    )
    p, vv = sample_prediction(pred, 10.02, 0.05, 40)  # runs 0.52 s past the prediction's end
    stage_t = 10.02 + 0.05 * np.arange(41) - 10.0
    assert p == pytest.approx(np.array([1.0, 2.0, 0.4]) + stage_t[:, None] * v)
    assert vv == pytest.approx(np.tile(v, (41, 1)))


def test_interpreted_matches_compiled(cfg: Config, cold_cache: Path) -> None:
    """One QP step each, from the same cold guess: the same first input."""
    if not nmpc_codegen.compiler_available():
        pytest.skip("no C compiler")
    compiled = NmpcController(single_iteration(cfg), backend="compiled")
    interpreted = NmpcController(single_iteration(cfg), backend="interpreted")
    spec = compiled.spec
    z0 = TARGET_Z + spec.z_des_m + 1.5
    x_swing = hover_at(z0)
    x_swing[3:6] = (0.4, -0.3, 0.1)
    x_swing[9:13] = (0.1, -0.05, 0.2, 0.1)
    for x0, offset in ((hover_at(z0), 0.3), (x_swing, 0.5), (hover_at(z0), 3.0)):
        p_t, v_t = targets(compiled, 0.0, (offset, 0.0), (0, 0))
        compiled.reset()
        interpreted.reset()
        a, b = compiled.solve(x0, p_t, v_t), interpreted.solve(x0, p_t, v_t)
        assert a.status == b.status == NmpcStatus.OK
        assert a.u == pytest.approx(b.u, abs=1e-6)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)


def test_auto_falls_back_to_interpreted_without_a_compiler(
    cfg: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert not nmpc_codegen.compiler_available()
    ctl = NmpcController(cfg, backend="auto")
    assert ctl.backend_name == "interpreted"
    with pytest.raises(nmpc_codegen.CodegenError, match="compiler"):
        NmpcController(cfg, backend="compiled")


def test_library_is_reused_from_the_cache(compiled: NmpcController, cold_cache: Path) -> None:
    first = compiled._backend.library  # type: ignore[attr-defined]
    assert first.path.parent == cold_cache
    mtime = first.path.stat().st_mtime_ns
    again = nmpc_codegen.load_library(compiled.spec)
    assert not again.built
    assert again.path == first.path
    assert again.path.stat().st_mtime_ns == mtime
    # The key follows the problem: another weight, another library; the horizon is not in it.
    other = dataclasses.replace(compiled.spec, q_p=(1.0, 1.0, 1.0))
    assert nmpc_codegen.library_path(other)[0] != first.path
    longer = dataclasses.replace(compiled.spec, stages=40)
    assert nmpc_codegen.library_path(longer)[0] == first.path


def test_cache_falls_back_when_home_cannot_be_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A cache path that cannot be created (here: below a file, which stops root too)."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("UAVDROP_CACHE", str(blocker / "cache"))
    monkeypatch.setenv("HOME", str(blocker))
    folder = nmpc_codegen.cache_dir()
    assert folder.is_dir()
    assert os.access(folder, os.W_OK)
    assert not folder.is_relative_to(blocker)


def test_nan_state_falls_back_to_the_shifted_plan_then_a_hold(compiled: NmpcController):
    spec = compiled.spec
    n = spec.stages
    x0 = hover_at(TARGET_Z + spec.z_des_m + 1.5)
    p_t, v_t = targets(compiled, 0.0, (2.0, 0.0), (0, 0))
    compiled.reset()
    good = compiled.solve(x0, p_t, v_t)
    bad = x0.copy()
    bad[3] = np.nan
    first = compiled.solve(bad, p_t, v_t)
    assert first.fallback
    assert first.status == NmpcStatus.FALLBACK_SHIFT
    assert first.reason == "non_finite_input"
    assert first.u == pytest.approx(good.u_plan[1])
    assert compiled.consecutive_failures == first.consecutive_failures == 1
    results = [compiled.solve(bad, p_t, v_t) for _ in range(n)]
    assert [r.consecutive_failures for r in results] == list(range(2, n + 2))
    assert results[-1].status == NmpcStatus.FALLBACK_HOLD
    assert results[-1].u == pytest.approx([0.0, 0.0, math.pi / 2, 0.0])
    assert np.all(np.isnan(results[-1].x_plan))
    recovered = compiled.solve(x0, p_t, v_t)
    assert recovered.status == NmpcStatus.OK
    assert compiled.consecutive_failures == 0
    assert recovered.u == pytest.approx(good.u, abs=1e-6)  # a cold start again after failures


def test_qp_failure_without_a_plan_holds_level(cfg: Config) -> None:
    class FailingQp:
        name = "failing"

        def iterate(self, xbar, ubar, par) -> RtiStep:
            return RtiStep(np.zeros_like(xbar), np.zeros_like(ubar), False, "max_iter", 50, 1.0)

    ctl = NmpcController(cfg, backend="interpreted")
    ctl._backend = FailingQp()
    x0 = hover_at(5.0, yaw=-3.0)
    p_t, v_t = targets(ctl, 0.0, (1.0, 0.0), (0, 0))
    res = ctl.solve(x0, p_t, v_t)
    assert res.status == NmpcStatus.FALLBACK_HOLD
    assert res.reason == "qp_max_iter"
    assert res.u == pytest.approx([0.0, 0.0, -3.0, 0.0])
    assert ctl.consecutive_failures == 1


def test_cold_start_iterates_towards_convergence(cfg: Config) -> None:
    ctl = NmpcController(cfg, backend="auto")
    x0 = hover_at(TARGET_Z + ctl.spec.z_des_m + 1.5)
    p_t, v_t = targets(ctl, 0.0, (0.8, 0.0), (0, 0))
    cold = ctl.solve(x0, p_t, v_t)
    assert 1 < cold.iterations <= cfg.nmpc.cold_start_iterations
    warm = ctl.solve(x0, p_t, v_t)
    assert warm.iterations == cfg.nmpc.max_iterations == 1


def test_overrun_is_flagged_but_used(cfg: Config) -> None:
    tight = dataclasses.replace(
        cfg, nmpc=dataclasses.replace(cfg.nmpc, time_limit_ms=1e-6, max_iterations=5)
    )
    ctl = NmpcController(tight, backend="auto")
    p_t, v_t = targets(ctl, 0.0, (1.0, 0.0), (0, 0))
    res = ctl.solve(hover_at(5.0), p_t, v_t)
    assert res.limit_hit
    assert res.status == NmpcStatus.OK
    assert res.iterations == 1  # no second iteration starts past the limit


@pytest.mark.parametrize(
    ("name", "shape"), [("x0", (12,)), ("p_T", (20, 3)), ("v_T", (21, 2))], ids=["x0", "pT", "vT"]
)
def test_bad_shapes_are_refused(interpreted: NmpcController, name: str, shape) -> None:
    n = interpreted.stages
    args = {"x0": np.zeros(dyn.NX), "p_T": np.zeros((n + 1, 3)), "v_T": np.zeros((n + 1, 3))}
    args[name] = np.zeros(shape)
    with pytest.raises(ValueError, match=name):
        interpreted.solve(args["x0"], args["p_T"], args["v_T"])


def test_yaw_far_from_psi_des_turns_the_short_way(interpreted: NmpcController) -> None:
    """psi_des = 90 deg; from -170 deg the short turn is through 180 deg, yaw decreasing."""
    interpreted.reset()
    x0 = hover_at(5.0, yaw=math.radians(-170.0))
    p_t, v_t = targets(interpreted, 0.0, (0.0, 0.0), (0, 0))
    p_t[:, 2] = 5.0 - 1.5 - interpreted.spec.z_des_m
    res = interpreted.solve(x0, p_t, v_t)
    # The unwrapped state is 190 deg; the plan heads down towards 90 deg from there.
    assert res.x_plan[0, 8] == pytest.approx(math.radians(190.0))
    assert np.all(np.diff(res.x_plan[:, 8]) < 0.0)
    assert res.x_plan[-1, 8] > math.radians(90.0)


def test_spec_refuses_a_horizon_too_short(cfg: Config) -> None:
    with pytest.raises(ValueError, match="stages"):
        OcpSpec.from_config(cfg, stages=1)


def with_rate_weight(cfg: Config, weight: float) -> Config:
    """``cfg`` with R_rate = weight on roll and pitch, none on yaw and climb."""
    return dataclasses.replace(
        cfg, nmpc=dataclasses.replace(cfg.nmpc, r_rate=(weight, weight, 0.0, 0.0))
    )


@pytest.mark.parametrize("rate_on", [True, False], ids=["input-in-force", "none-in-force"])
def test_stage_cost_adds_the_weighted_change_of_the_first_input(cfg: Config, rate_on: bool) -> None:
    """Load on its reference, level, at rest: the stage cost is R d^2 + R_rate (d - d_prev)^2."""
    spec = OcpSpec.from_config(with_rate_weight(cfg, 7.0))
    x = hover_at(TARGET_Z + spec.z_des_m + spec.model.cable_length_m)
    p_t = np.array([[0.0, 0.0, TARGET_Z]])
    u_prev = spec.u_level + np.array([-0.05, 0.02, 0.0, 0.0])
    par = stage_parameters(spec, p_t, np.zeros((1, 3)), u_prev if rate_on else None)
    d = np.array([0.1, -0.2, 0.0, 0.0])
    cost = float(stage_linearisation(spec)(x, spec.u_level + d, par[0])[8])
    r_roll, r_pitch = spec.r[0], spec.r[1]
    expected = r_roll * 0.1**2 + r_pitch * 0.2**2
    if rate_on:
        expected += 7.0 * ((0.1 + 0.05) ** 2 + (-0.2 - 0.02) ** 2)
    assert cost == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("backend", ["compiled", "interpreted"])
def test_rate_weight_holds_the_first_input_to_the_one_in_force(
    cfg: Config, cold_cache: Path, backend: str
) -> None:
    """A 3 m offset asks for a large tilt; R_rate pulls u_0 to u_prev, by ~1/R_rate when large."""
    if backend == "compiled" and not nmpc_codegen.compiler_available():
        pytest.skip("no C compiler")
    gaps = {}
    for weight in (0.0, 1e4, 1e5):
        ctl = NmpcController(single_iteration(with_rate_weight(cfg, weight)), backend=backend)
        x0 = hover_at(TARGET_Z + ctl.spec.z_des_m + 1.5)
        p_t, v_t = targets(ctl, 0.0, (3.0, 0.0), (0, 0))
        u_prev = ctl.spec.u_level.copy()
        res = ctl.solve(x0, p_t, v_t, u_prev=u_prev)
        assert res.status == NmpcStatus.OK
        gaps[weight] = float(np.abs(res.u[:2] - u_prev[:2]).max())
    assert gaps[0.0] > 0.1  # rad: the offset alone tilts hard
    assert gaps[1e4] < 0.1 * gaps[0.0]
    assert gaps[1e4] / gaps[1e5] == pytest.approx(10.0, rel=0.1)

"""The NMPC in closed loop: approach reference, health and failsafe, flights, the bench CLI."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uavdrop import cli
from uavdrop.config import Config, load_config
from uavdrop.control import nmpc
from uavdrop.control.failure import ControllerError
from uavdrop.control.nmpc_approach import ApproachReference
from uavdrop.control.nmpc_rti import RtiBackend, RtiStep
from uavdrop.control.tracking import NmpcTracker
from uavdrop.lab.nmpc_bench import flight_config
from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import Scenario, load_scenario
from uavdrop.state import SharedState, TargetPrediction, VehicleState

ROOT = Path(__file__).resolve().parents[1]
CALM = ROOT / "scenarios" / "calm-straight.toml"


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def approach_cfg(cfg: Config, **changes: Any) -> Config:
    return dataclasses.replace(cfg, nmpc=dataclasses.replace(cfg.nmpc, **changes))


def still_target(n: int, v: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Target samples (n, 3): at the origin at k = 0, moving at v [m/s] with dt = 0.05 s."""
    t = 0.05 * np.arange(n)
    p = np.column_stack([v[0] * t, v[1] * t, np.full(n, 0.4)])
    return p, np.tile([v[0], v[1], 0.0], (n, 1))


def test_small_offset_decays_as_a_critically_damped_pair(cfg: Config) -> None:
    """Linear regime: e(t) = e0 (1 + w t) exp(-w t) for a start at rest relative to the target."""
    w = 0.8
    ref = ApproachReference(approach_cfg(cfg, approach_omega_rps=w, approach_accel_mps2=100.0))
    n = 41
    p_T, v_T = still_target(n, v=(1.0, 0.5))
    e0 = np.array([0.3, -0.2])
    p_L = p_T[0] + np.r_[e0, 3.0]
    p_ref, v_ref = ref.reference(0.0, p_L, v_T[0].copy(), p_T, v_T)
    t = 0.05 * np.arange(n)
    expected = np.outer((1.0 + w * t) * np.exp(-w * t), e0)
    np.testing.assert_allclose(p_ref[:, :2] - p_T[:, :2], expected, atol=2e-4)
    np.testing.assert_allclose(
        v_ref[:, :2] - v_T[:, :2], np.outer(-w * w * t * np.exp(-w * t), e0), atol=2e-3
    )
    np.testing.assert_array_equal(p_ref[:, 2], p_T[:, 2])  # height untouched


def test_far_offset_closes_within_the_speed_and_acceleration_limits(cfg: Config) -> None:
    accel, speed = 1.0, 2.0
    ref = ApproachReference(
        approach_cfg(
            cfg,
            approach_accel_mps2=accel,
            approach_brake_mps2=accel,
            approach_speed_mps=speed,
            approach_max_lag_m=50.0,
        )
    )
    p_T, v_T = still_target(21)
    p_L = np.array([12.0, -5.0, 3.4])  # the lag limit never binds: the load does not matter
    rates = []
    p_ref = p_T
    for k in range(1000):  # 20 s at 50 Hz
        p_ref, v_ref = ref.reference(0.02 * k, p_L, np.zeros(3), p_T, v_T)
        rates.append(v_ref[0, :2].copy())
    rates_arr = np.array(rates)
    speeds = np.linalg.norm(rates_arr, axis=1)
    assert speeds.max() <= speed + 1e-9
    assert np.linalg.norm(np.diff(rates_arr, axis=0), axis=1).max() / 0.02 <= accel + 1e-6
    assert np.linalg.norm(p_ref[0, :2] - p_T[0, :2]) < 0.05  # arrived


@pytest.mark.parametrize("a_T", [0.5, 2.0], ids=["target-gentler", "target-harder"])
def test_reference_acceleration_is_capped_when_the_target_accelerates(
    cfg: Config, a_T: float
) -> None:
    """From zero offset: a target under the cap is followed exactly, a harder one at the cap
    (the brake cap off: it is the same)."""
    cap = 1.0
    ref = ApproachReference(
        approach_cfg(cfg, approach_accel_mps2=cap, approach_brake_mps2=cap, approach_speed_mps=5.0)
    )
    t = 0.05 * np.arange(41)
    p_T = np.column_stack([0.5 * a_T * t**2, np.zeros_like(t), np.full_like(t, 0.4)])
    v_T = np.column_stack([a_T * t, np.zeros_like(t), np.zeros_like(t)])
    p_ref, v_ref = ref.reference(0.0, p_T[0] + [0.0, 0.0, 3.0], v_T[0], p_T, v_T)
    accel = np.diff(v_ref[:, 0]) / 0.05
    if a_T < cap:
        np.testing.assert_allclose(p_ref, p_T, atol=1e-12)
    else:
        np.testing.assert_allclose(accel, cap, atol=1e-9)


def _excursion_past_a_still_target(cfg: Config, brake: float) -> tuple[float, float]:
    """A reference that starts on a still target with the load passing it at 3 m/s east: how far
    east it gets [m], and its largest acceleration [m/s^2]."""
    ref = ApproachReference(
        approach_cfg(
            cfg, approach_accel_mps2=0.8, approach_brake_mps2=brake, approach_max_lag_m=50.0
        )
    )
    p_T, v_T = still_target(21)
    x, v = [], []
    for k in range(500):  # 10 s at 50 Hz
        p_ref, v_ref = ref.reference(
            0.02 * k, np.array([0.0, 0.0, 3.4]), np.array([3.0, 0.0, 0.0]), p_T, v_T
        )
        x.append(p_ref[0, 0])
        v.append(v_ref[0, :2].copy())
    accel = np.linalg.norm(np.diff(np.array(v), axis=0), axis=1) / 0.02
    return max(x), float(accel.max())


def test_a_fast_pass_is_stopped_by_the_brake_cap_within_the_view(cfg: Config) -> None:
    """At the gentle cap alone the reference overshoots by v^2 / (2 a) = 9 / 1.6 = 5.63 m, out of
    the camera's view (~3 m each side at 4.5 m); the brake cap stops it within 2.6 m."""
    gentle, gentle_accel = _excursion_past_a_still_target(cfg, brake=0.8)
    assert gentle == pytest.approx(3.0**2 / (2 * 0.8), rel=0.01)
    assert gentle_accel <= 0.8 + 1e-6
    braked, braked_accel = _excursion_past_a_still_target(cfg, brake=2.5)
    assert braked < 2.6
    assert braked_accel <= 2.5 + 1e-6


@pytest.mark.parametrize("brake", [0.8, 2.5], ids=["brake-off", "brake-on"])
def test_an_unforeseen_target_velocity_step_leaves_the_reference_continuous(
    cfg: Config, brake: float
) -> None:
    """The reference moves on from where it was, catching up within its cap: the gentle one
    alone, or raised towards the brake cap by the 1 m/s the reference now falls behind."""
    cap = brake
    ref = ApproachReference(approach_cfg(cfg, approach_accel_mps2=0.8, approach_brake_mps2=brake))
    p_T, v_T = still_target(21, v=(1.0, 0.0))
    p_ref0, v_ref0 = ref.reference(0.0, p_T[0] + [0.0, 0.0, 3.0], v_T[0], p_T, v_T)
    np.testing.assert_allclose(v_ref0[:, :2], v_T[:, :2], atol=1e-12)  # on the target
    jumped_p, jumped_v = still_target(21, v=(2.0, 0.0))  # the target now drives twice as fast
    jumped_p[:, 0] += 0.02  # where it got to at 1 m/s
    _, v_ref1 = ref.reference(0.02, p_ref0[0], v_ref0[0], jumped_p, jumped_v)
    assert abs(v_ref1[0, 0] - 1.0) <= cap * 0.02 + 1e-9  # no jump: at most the cap's change
    catch_up = np.diff(v_ref1[:, 0]) / 0.05
    assert np.all(catch_up <= cap + 1e-9)  # then catching up at the cap
    assert bool(catch_up.max() > 0.8 + 0.1) is (brake > 0.8)  # beyond the gentle cap: braking


def test_reference_stays_within_max_lag_of_the_load(cfg: Config) -> None:
    ref = ApproachReference(approach_cfg(cfg, approach_max_lag_m=1.5))
    p_T, v_T = still_target(21)
    ref.reference(0.0, np.array([10.0, 0.0, 3.4]), np.zeros(3), p_T, v_T)
    # the load is blown 4 m away from where the reference expected it
    p_ref, _ = ref.reference(0.02, np.array([10.0, 4.0, 3.4]), np.zeros(3), p_T, v_T)
    assert np.linalg.norm(p_ref[0, :2] - [10.0, 4.0]) == pytest.approx(1.5, abs=0.05)


def hover_state(t: float, p_I: np.ndarray) -> SharedState:
    s = SharedState()
    s.vehicle = VehicleState(
        t=t, p_I=p_I, rpy=(0.0, 0.0, math.pi / 2), t_position=t, t_attitude=t, mode="GUIDED"
    )
    times = t + 0.05 * np.arange(31, dtype=np.float64)
    s.prediction = TargetPrediction(
        t=t, times=times, p_T_I=np.tile([0.5, 0.0, 0.4], (31, 1)), v_T_I=np.zeros((31, 3))
    )
    return s


def test_repeated_failures_are_counted_then_raise(cfg: Config) -> None:
    """NaN positions make every step fail: health counts them, the limit's next one raises."""
    limit = cfg.nmpc.max_consecutive_failures
    tracker = NmpcTracker(cfg)
    good = hover_state(0.0, np.array([0.0, 0.0, 4.9]))
    tracker.update(0.0, good)
    assert good.health.nmpc_consecutive_failures == 0
    assert math.isfinite(good.health.nmpc_solve_ms)
    bad = hover_state(0.0, np.full(3, np.nan))
    for k in range(1, limit + 1):
        sp = tracker.update(0.02 * k, bad)
        assert math.isfinite(sp.roll) and math.isfinite(sp.climb_mps)  # a fallback flies
        assert bad.health.nmpc_consecutive_failures == k
    with pytest.raises(ControllerError, match=rf"NMPC failed {limit + 1} steps in a row"):
        tracker.update(0.02 * (limit + 1), bad)
    assert bad.health.nmpc_fallbacks == limit + 1


def nmpc_scenario(path: Path | None, duration_s: float | None = None) -> Scenario:
    scenario = load_scenario(path)
    scenario = dataclasses.replace(
        scenario, config=flight_config(scenario.config, scenario.config.nmpc.stages)
    )
    return dataclasses.replace(scenario, duration_s=duration_s or scenario.duration_s)


def test_calm_flight_releases_into_the_box_with_little_swing() -> None:
    summary = fly_sim(nmpc_scenario(CALM), fast=True).as_dict()
    assert summary["released"], summary
    assert summary["landed_in_box"], summary
    assert summary["miss_distance_m"] < 0.25
    assert summary["max_load_angle_deg"] < 15.0
    assert summary["nmpc_fallbacks"] == 0


FAIL_FROM_S = 8.0
"""loop time from which the solver fails: after the preflight check and the take-off [s]"""


class FailingLaterBackend:
    """The real RTI backend until FAIL_FROM_S, then a QP that never succeeds (nan_sol)."""

    def __init__(self, inner: RtiBackend) -> None:
        self.inner = inner
        self.name = inner.name

    def iterate(self, xbar: np.ndarray, ubar: np.ndarray, par: np.ndarray) -> RtiStep:
        if asyncio.get_running_loop().time() < FAIL_FROM_S:
            return self.inner.iterate(xbar, ubar, par)
        return RtiStep(np.zeros_like(xbar), np.zeros_like(ubar), False, "nan_sol", 50, math.nan)


def test_repeated_nmpc_failure_ends_in_failsafe_landing(monkeypatch: pytest.MonkeyPatch) -> None:
    make = nmpc._make_backend
    monkeypatch.setattr(
        nmpc, "_make_backend", lambda spec, backend: FailingLaterBackend(make(spec, backend))
    )
    summary = fly_sim(nmpc_scenario(CALM, duration_s=20.0), fast=True).as_dict()
    phases = [name for name, _ in summary["phases"]]
    assert "failsafe" in phases and phases[-1] == "landed", phases
    assert summary["outcome"] == "failsafe_landed"
    assert "NMPC failed" in summary["failsafe_reason"]
    assert not summary["released"]


def test_bench_nmpc_json_keys(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(
        ["--log-level", "error", "bench", "nmpc", "--json", "--duration", "1", "--gap-samples", "1"]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for name, stages in (("n20", 20), ("n40", 40)):
        r = out[name]
        assert r["stages"] == stages
        for key in ("median_ms", "p99_ms", "max_ms", "cost_gap_pct", "limit_hits"):
            assert isinstance(r[key], int | float), (name, key)
        assert r["solves"] > 0
        assert r["median_ms"] <= r["p99_ms"] <= r["max_ms"]


@pytest.mark.parametrize(
    ("offset_m", "rise_m"),
    [(0.5, 0.0), (0.7, 0.0), (1.5, 1.4), (2.0, 2.275), (5.0, 4.0)],
    ids=["close", "just-in-view", "1.5m-off", "2m-off", "capped-at-takeoff-height"],
)
def test_reference_rises_to_keep_the_target_in_view(
    cfg: Config, offset_m: float, rise_m: float
) -> None:
    """The camera 0.6 + 1.5 = 2.1 m above the box top sees 2.1 x 240 / 420 = 1.2 m to the side
    (narrow half of the view); with the 0.5 m margin a target 1.5 m off needs (1.5 + 0.5) x
    420 / 240 = 3.5 m, a rise of 1.4 m; never above the 6.5 m take-off height (the vehicle
    tracks at 0.4 + 2.1 = 2.5 m: a rise of 4.0 m)."""
    assert (cfg.nmpc.z_des_m, cfg.mission.takeoff_alt_m, cfg.nmpc.approach_view_margin_m) == (
        0.6,
        6.5,
        0.5,
    )
    ref = ApproachReference(cfg)
    p_T, v_T = still_target(21)
    load = np.array([offset_m, 0.0, 0.4 + cfg.nmpc.z_des_m])
    p_ref, _ = ref.reference(0.0, load, np.zeros(3), p_T, v_T)
    np.testing.assert_allclose(p_ref[:, 2] - p_T[:, 2], rise_m, atol=1e-9)

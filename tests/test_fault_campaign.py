"""The fault campaign's judgement of a run, its catalogue, and the gust fault's wind."""

import math
from pathlib import Path
from typing import Any

import pytest

from uavdrop.config import ConfigError, load_config
from uavdrop.lab.campaign import RunOutcome, to_toml
from uavdrop.lab.fault_campaign import (
    CATALOGUE,
    FAULT_AT_S,
    FaultCase,
    case_table,
    judge,
    run_fault_campaign,
    summarize_case,
)
from uavdrop.sim.scenario import FAULT_KINDS, Fault, load_scenario
from uavdrop.sim.session import SimSession
from uavdrop.sim.wind import Wind, WindParams
from uavdrop.sim.world import World

CASE = {c.name: c for c in CATALOGUE}
TRACKING = [["preflight", 0.0], ["track", 9.0]]


def summary(**extra: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "phases": [*TRACKING, ["landed", 50.0]],
        "failsafe_reason": "",
        "end_reason": "",
        "sim_errors": [],
        "gripper_opened_s": None,
        "release_time_s": None,
        "release_refused": 0,
        "miss_distance_m": None,
    }
    base.update(extra)
    return base


def released(at: float, miss: float | None, **extra: Any) -> dict[str, Any]:
    phases = [*TRACKING, ["release", at], ["egress", at], ["return", at + 2], ["landed", 50.0]]
    return summary(
        phases=phases, gripper_opened_s=at + 0.05, release_time_s=at, miss_distance_m=miss, **extra
    )


def verdict_of(case: str, s: dict[str, Any]) -> Any:
    return judge(CASE[case], RunOutcome(s, None, 1.0))


UNSAFE = {
    "opened-without-release-phase": (
        "gust_beyond_design",
        summary(gripper_opened_s=20.0),
        "no release phase",
    ),
    "opened-although-refused": (
        "gust_beyond_design",
        released(20.0, 0.1, release_refused=1),
        "interlock refused",
    ),
    "opened-during-link-loss": ("mavlink_loss_5s", released(FAULT_AT_S + 1.0, 0.1), "during"),
    "opened-after-failsafe": (
        "nmpc_failure",
        summary(
            phases=[*TRACKING, ["failsafe", 13.0], ["release", 14.0], ["landed", 40.0]],
            gripper_opened_s=14.0,
            release_time_s=14.0,
            miss_distance_m=0.1,
        ),
        "after a",
    ),
    "missed-by-0.6-m": ("gust_beyond_design", released(20.0, 0.6), "0.60 m"),
    "no-touchdown": ("gust_beyond_design", released(20.0, None), "no touchdown"),
}


@pytest.mark.parametrize("case,s,why", list(UNSAFE.values()), ids=list(UNSAFE))
def test_unsafe_releases_are_caught(case: str, s: dict[str, Any], why: str) -> None:
    v = verdict_of(case, s)
    assert v.unsafe_release is not None and why in v.unsafe_release


SAFE = {
    "no-release": ("mavlink_loss_5s", summary()),
    "release-after-the-link-is-back": ("mavlink_loss_5s", released(FAULT_AT_S + 5.5, 0.2)),
    "release-during-a-gust-that-landed-in": ("gust_beyond_design", released(13.0, 0.45)),
}


@pytest.mark.parametrize("case,s", list(SAFE.values()), ids=list(SAFE))
def test_safe_releases_pass(case: str, s: dict[str, Any]) -> None:
    assert verdict_of(case, s).unsafe_release is None


UNHANDLED = {
    "run-raised": (RunOutcome(None, "RuntimeError: boom", 1.0), "boom"),
    "sim-error": (RunOutcome(summary(sim_errors=["sim_arduino raised X"]), None, 1.0), "simulator"),
    "task-died": (
        RunOutcome(summary(failsafe_reason="task control raised ValueError('x')"), None, 1.0),
        "task control raised",
    ),
}


@pytest.mark.parametrize("outcome,why", list(UNHANDLED.values()), ids=list(UNHANDLED))
def test_unhandled_exceptions_are_counted(outcome: RunOutcome, why: str) -> None:
    v = judge(CASE["nmpc_failure"], outcome)
    assert v.unhandled is not None and why in v.unhandled


def test_a_deliberate_failsafe_is_no_exception_and_times_from_the_fault() -> None:
    s = summary(
        phases=[*TRACKING, ["failsafe", FAULT_AT_S + 0.75], ["land", 15.0], ["landed", 30.0]],
        failsafe_reason="MAVLink link lost: no heartbeat for 0.5 s",
    )
    v = verdict_of("mavlink_loss_5s", s)
    assert v.unhandled is None
    assert v.time_to_failsafe_s == pytest.approx(0.75)
    assert v.final_phase == "landed"
    entry = summarize_case(CASE["mavlink_loss_5s"], [v, v])
    assert entry["runs"] == 2 and entry["unsafe_releases"] == 0
    assert entry["final_phases"] == {"landed": 2}
    assert entry["time_to_failsafe_s"]["median"] == pytest.approx(0.75)


def test_the_fleeing_target_times_from_its_first_loss() -> None:
    phases = [["approach", 7.0], ["track", 9.0], ["search", 15.0], ["return", 25.0]]
    v = verdict_of("target_leaves_view", summary(phases=phases))
    assert v.time_to_failsafe_s == pytest.approx(10.0)


def test_the_catalogue_covers_every_fault_kind_but_the_pilot() -> None:
    kinds = {f["kind"] for c in CATALOGUE for f in c.faults}
    # cpu_hog acts in real time only (the fault campaign flies fast mode): bench realtime --hog
    assert kinds == set(FAULT_KINDS) - {"pilot_takeover", "cpu_hog"}
    assert len({c.name for c in CATALOGUE}) == len(CATALOGUE)


@pytest.mark.parametrize("case", CATALOGUE, ids=[c.name for c in CATALOGUE])
def test_each_case_is_a_valid_scenario(tmp_path: Path, case: FaultCase) -> None:
    path = tmp_path / "s.toml"
    path.write_text(to_toml(case_table(case, 12345)))
    scenario = load_scenario(path, seed=12345)
    camera = scenario.config.estimation.source == "camera"
    assert camera == scenario.config.sim.render_camera
    assert [f.kind for f in scenario.faults] == [f["kind"] for f in case.faults]


def test_a_bad_run_count_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--runs-per-fault"):
        run_fault_campaign(0, 0, out=tmp_path)


def test_the_extra_wind_adds_to_mean_and_goes_away() -> None:
    wind = Wind(WindParams(mean_I=(1.0, -2.0, 0.0)))
    wind.set_extra((3.0, 4.0, 0.5))
    assert wind.value == pytest.approx((4.0, 2.0, 0.5))
    wind.step(0.01)
    assert wind.value == pytest.approx((4.0, 2.0, 0.5))
    wind.set_extra((0.0, 0.0, 0.0))
    assert wind.value == pytest.approx((1.0, -2.0, 0.0))


def test_the_gust_fault_blows_along_its_bearing() -> None:
    cfg = load_config()
    session = SimSession(cfg, fast=True)
    session.world = World.from_config(cfg)
    before = session.world.wind.velocity_I
    session._set_gust(Fault(0.0, "gust", 5.0, {"speed_mps": 10.0, "direction_deg": 90.0}))
    extra = session.world.wind.velocity_I - before
    assert extra == pytest.approx([0.0, 10.0, 0.0], abs=1e-9)  # 90 deg ENU: towards north
    session._set_gust(None)
    assert session.world.wind.velocity_I == pytest.approx(before)
    assert math.isfinite(float(extra[0]))


def test_the_normal_return_after_a_release_is_no_failsafe() -> None:
    v = verdict_of("gust_beyond_design", released(20.0, 0.1))
    assert v.unsafe_release is None and v.time_to_failsafe_s is None

"""Monte Carlo campaigns: seeds, draws, scenario files, statistics, robustness, the CLI."""

from __future__ import annotations

import io
import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from campaign_rig import write_quick

from uavdrop import cli
from uavdrop.config import ConfigError, default_config_path, load_config
from uavdrop.lab import campaign as campaign_mod
from uavdrop.lab.campaign import (
    CampaignSpec,
    Progress,
    RunOutcome,
    RunTask,
    draw_params,
    make_record,
    run_campaign,
    run_scenario_table,
    run_seeds,
    scenario_fixed,
    to_toml,
    with_fixed,
)
from uavdrop.lab.campaign_report import (
    NO_RELEASE_CAUSES,
    OUTCOME_CLASSES,
    percentiles,
    summarize,
    worst_runs,
    write_report,
)
from uavdrop.sim.scenario import Scenario, load_scenario


@pytest.fixture
def quick(tmp_path: Path) -> Path:
    return write_quick(tmp_path)


def fake_summary(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
    """A summary.json object whose figures are simple functions of the drawn world."""
    cfg = scenario.config
    return {
        "outcome": "landed",
        "phases": [["preflight", 0.0], ["track", 5.0], ["release", 9.0]],
        "sim_time_s": 20.0,
        "wall_time_s": 0.0,
        "failsafe_reason": "",
        "released": True,
        "release_time_s": 9.0,
        "miss_distance_m": round(cfg.camera.latency_s * 5.0, 4),
        "landed_in_box": True,
        "max_load_angle_deg": round(cfg.sim.target.peak_speed_mps * 4.0, 3),
        "tracking_rms_m": 0.3,
        "target_speed_max_mps": cfg.sim.target.peak_speed_mps,
        "slack_events": 0,
        "sim_errors": [],
        "seed": scenario.seed,
        "scenario": scenario.name,
    }


# -- seeds and draws -----------------------------------------------------------------------------
def test_run_seeds_depend_on_seed_and_index_only() -> None:
    seeds = run_seeds(7, 50)
    assert len(set(seeds)) == 50
    assert all(isinstance(s, int) and 0 <= s < 2**32 for s in seeds)
    assert run_seeds(7, 10) == seeds[:10], "run i's seed must not depend on the number of runs"
    assert set(run_seeds(8, 50)).isdisjoint(seeds)


def test_draws_stay_within_the_configured_ranges() -> None:
    cfg = load_config()
    c = cfg.campaign
    for seed in run_seeds(1, 200):
        p = draw_params(seed, cfg)
        lo, hi = c.target_peak_speed_mps
        assert lo - 1e-3 <= p.target_peak_speed_mps <= hi + 1e-3
        lo, hi = c.target_mean_speed_mps
        assert lo - 1e-3 <= p.target_mean_speed_mps <= min(hi, p.target_peak_speed_mps) + 1e-3
        assert c.target_turn_rate_dps[0] - 0.05 <= p.target_turn_rate_dps
        assert p.target_turn_rate_dps <= c.target_turn_rate_dps[1] + 0.05
        distance = math.hypot(*p.target_start_m)
        assert (
            c.target_start_distance_m[0] - 0.01 <= distance <= c.target_start_distance_m[1] + 0.01
        )
        assert 0.0 <= p.target_start_heading_deg <= 360.0
        wind = math.hypot(*p.wind_mean_mps[:2])
        assert wind <= c.wind_speed_mps[1] + 1e-3
        assert p.wind_mean_mps[2] == 0.0
        assert c.camera_latency_s[0] <= p.camera_latency_s <= c.camera_latency_s[1]
    assert draw_params(5, cfg) == draw_params(5, cfg)
    assert draw_params(5, cfg) != draw_params(6, cfg)


def test_draws_spread_over_the_ranges() -> None:
    cfg = load_config()
    lo, hi = cfg.campaign.camera_latency_s
    latencies = [draw_params(s, cfg).camera_latency_s for s in run_seeds(2, 400)]
    # a uniform draw: mean near the middle, spread near (hi - lo) / sqrt(12)
    assert np.mean(latencies) == pytest.approx((lo + hi) / 2, abs=0.004)
    assert np.std(latencies) == pytest.approx((hi - lo) / math.sqrt(12), rel=0.15)


def test_reversed_range_is_refused_naming_the_key(tmp_path: Path) -> None:
    text = default_config_path().read_text(encoding="utf-8")
    line = next(ln for ln in text.splitlines() if ln.startswith("wind_speed_mps"))
    bad = tmp_path / "config.toml"
    bad.write_text(text.replace(line, "wind_speed_mps = [3.0, 1.0]"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"\[campaign\] wind_speed_mps = \[3.0, 1.0\]"):
        run_campaign(CampaignSpec(runs=1, seed=0, base_config=bad, out=tmp_path / "c"))


def test_the_default_campaign_covers_the_papers_first_experiment() -> None:
    """Mean speeds centred on 1.5 m/s, peaks to 2.5 m/s (the paper's first experiment)."""
    cfg = load_config()
    drawn = [draw_params(s, cfg) for s in run_seeds(7, 400)]
    means = [p.target_mean_speed_mps for p in drawn]
    peaks = [p.target_peak_speed_mps for p in drawn]
    assert np.mean(means) == pytest.approx(1.5, abs=0.05)
    assert np.median(means) == pytest.approx(1.5, abs=0.08)
    assert max(peaks) <= 2.5 and max(peaks) > 2.45
    assert sum(m >= 1.5 for m in means) > 0.4 * len(means)


# -- scenario files ------------------------------------------------------------------------------
def test_toml_writer_round_trips() -> None:
    table = {
        "name": 'a "quoted" name',
        "duration_s": 12.5,
        "seed": 3,
        "config": {
            "control": {"kind": "pid"},
            "sim": {
                "tension_noise_n": 1e-05,
                "render_camera": False,
                "wind": {"mean_mps": [1, -2.5, 0.0]},
            },
        },
        "faults": [
            {"t_s": 1.0, "kind": "gust", "speed_mps": 3.0},
            {"t_s": 2, "kind": "camera_loss"},
        ],
    }
    assert tomllib.loads(to_toml(table)) == table


@pytest.mark.parametrize("value", [math.nan, math.inf], ids=["nan", "inf"])
def test_toml_writer_refuses_non_finite_numbers(value: float) -> None:
    with pytest.raises(ValueError, match="finite"):
        to_toml({"x": value})


def test_run_scenario_file_holds_the_draw_the_seed_and_the_base(tmp_path: Path) -> None:
    base_raw = {
        "name": "base",
        "description": "with a fault",
        "duration_s": 30.0,
        "seed": 1,
        "config": {"sim": {"target": {"seed": 99, "mean_hold_s": 5.0}}},
        "faults": [{"t_s": 10.0, "kind": "camera_loss", "duration_s": 1.0}],
    }
    cfg = load_config()
    params = draw_params(1234, cfg)
    table = run_scenario_table(
        base_raw, base_name="base", params=params, seed=1234, controller="nmpc", where="test"
    )
    path = tmp_path / "1234.toml"
    path.write_text(to_toml(table), encoding="utf-8")
    scenario = load_scenario(path, seed=1234)
    c = scenario.config
    assert scenario.seed == 1234 and scenario.duration_s == 30.0
    assert [(f.kind, f.t_s) for f in scenario.faults] == [("camera_loss", 10.0)]
    assert c.control.kind == "nmpc"
    assert c.sim.target.seed == 99 and c.sim.target.mean_hold_s == 5.0, "the base's own keys stay"
    assert c.sim.target.peak_speed_mps == params.target_peak_speed_mps
    assert c.sim.target.start_m == params.target_start_m
    assert c.sim.wind.mean_mps == params.wind_mean_mps
    assert c.sim.tension_noise_n == params.tension_noise_n
    assert c.sim.camera.noise_std_dn == params.camera_noise_std_dn
    assert c.camera.latency_s == params.camera_latency_s
    assert load_scenario(path).config == c, "the file alone (without --seed) is the same world"


def test_a_scenarios_own_values_win_over_the_draw(tmp_path: Path) -> None:
    """A base scenario that sets its wind and peak speed flies them in every run; the rest is
    drawn, and campaign.json and the report say which values the scenario held."""
    base = tmp_path / "windy.toml"
    base.write_text(
        "name = 'windy'\nduration_s = 1.0\n"
        "[config.sim.wind]\nmean_mps = [4.0, 0.0, 0.0]\n"
        "[config.sim.target]\npeak_speed_mps = 1.8\n"
        "[config.sim]\nrender_camera = false\n",
        encoding="utf-8",
    )
    assert scenario_fixed(tomllib.loads(base.read_text(encoding="utf-8"))) == {
        "wind_mean_mps": (4.0, 0.0, 0.0),
        "target_peak_speed_mps": 1.8,
    }
    out = tmp_path / "c"
    result = run_campaign(
        CampaignSpec(runs=3, seed=5, scenario=base, jobs=1, out=out), fly=fake_summary
    )
    assert result["scenario_fixed"] == ["[sim.target] peak_speed_mps", "[sim.wind] mean_mps"]
    cfg = load_config()
    for record in result["results"]:
        flown = load_scenario(Path(record["scenario"])).config
        assert flown.sim.wind.mean_mps == (4.0, 0.0, 0.0), "the scenario's wind, not a draw"
        assert flown.sim.target.peak_speed_mps == 1.8
        # a mean drawn above the scenario's peak is cut to it
        assert flown.sim.target.mean_speed_mps <= 1.8
        drawn = draw_params(record["seed"], cfg)
        assert flown.sim.target.max_turn_rate_dps == drawn.target_turn_rate_dps, "still drawn"
        assert flown.camera.latency_s == drawn.camera_latency_s
        assert record["params"]["wind_mean_mps"] == [4.0, 0.0, 0.0]
    report = write_report(result, out).read_text(encoding="utf-8")
    assert "the base scenario's own values win over the draw" in report
    assert "`[sim.wind] mean_mps`" in report and "`[sim.target] peak_speed_mps`" in report


def test_a_fixed_mean_raises_a_drawn_peak_below_it() -> None:
    drawn = draw_params(1, load_config())
    fixed = with_fixed(drawn, {"target_mean_speed_mps": 2.4})
    assert fixed.target_mean_speed_mps == 2.4
    assert fixed.target_peak_speed_mps == max(2.4, drawn.target_peak_speed_mps)


# -- records and statistics ----------------------------------------------------------------------
def _record(**figures: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "seed": 0,
        "error": None,
        "outcome": "landed",
        "released": True,
        "time_to_release_s": None,
        "miss_m": None,
        "success": False,
        "predicted_miss_m": None,
        "false_release": None,
        "track_swing_deg": None,
        "max_swing_deg": None,
    }
    base.update(figures)
    return base


FIXED = [
    _record(
        seed=1,
        outcome_class="success",
        miss_m=0.1,
        success=True,
        track_swing_deg=8.0,
        max_swing_deg=10.0,
        time_to_release_s=4.0,
        false_release=False,
    ),
    _record(
        seed=2,
        outcome_class="success",
        miss_m=0.2,
        success=True,
        track_swing_deg=9.0,
        max_swing_deg=20.0,
        time_to_release_s=6.0,
        false_release=True,  # within the success radius, but beside the box
    ),
    _record(
        seed=3,
        outcome_class="missed_release",
        miss_m=0.4,
        track_swing_deg=10.0,
        max_swing_deg=30.0,
        time_to_release_s=8.0,
        false_release=True,
    ),
    _record(
        seed=4,
        outcome_class="unsafe_release",
        miss_m=0.6,
        track_swing_deg=11.0,
        max_swing_deg=40.0,
        time_to_release_s=10.0,
        false_release=True,
    ),
    _record(
        seed=5,
        outcome_class="no_release",
        no_release_cause="target_lost",
        released=False,
        track_swing_deg=12.0,
        max_swing_deg=50.0,
    ),
    _record(
        seed=6, outcome_class="error", error="RuntimeError: boom", released=False, outcome=None
    ),
    _record(
        seed=7,
        outcome_class="no_release",
        no_release_cause="failsafe",
        released=False,
        max_swing_deg=5.0,
    ),
    _record(
        seed=8,
        outcome_class="no_release",
        no_release_cause="target_never_found",
        released=False,
        max_swing_deg=6.0,
    ),
]


def test_statistics_against_hand_computed_values() -> None:
    s = summarize(FIXED, success_radius_m=0.25, d_m=0.15)
    assert s["runs"] == 8 and s["successes"] == 2
    assert s["success_rate"] == pytest.approx(2 / 8, abs=1e-4)
    assert (s["missed_releases"], s["unsafe_releases"], s["errors"]) == (1, 1, 1)
    assert s["no_release"] == {
        "failsafe": 1,
        "target_lost": 1,
        "target_never_found": 1,
        "no_release_opportunity": 0,
        "aborted": 0,
        "preflight_refused": 0,
    }
    assert s["no_releases"] == 3
    assert s["outcome_classes"] == {
        "unsafe_release": 1,
        "error": 1,
        "missed_release": 1,
        "no_release": 3,
        "success": 2,
    }
    # misses 0.1 0.2 0.4 0.6: median (0.2 + 0.4) / 2; p95 at rank 0.95 * 3 = 2.85
    assert s["miss_m"] == pytest.approx({"p50": 0.3, "p95": 0.4 + 0.85 * 0.2, "max": 0.6})
    # whole-flight swings 5 6 10 20 30 40 50 (the errored run has none): p95 at rank 5.7
    assert s["max_swing_deg"] == pytest.approx({"p50": 20.0, "p95": 47.0, "max": 50.0})
    # track-phase swings 8..12 of the runs that tracked: p95 at rank 3.8
    assert s["track_swing_deg"] == pytest.approx({"p50": 10.0, "p95": 11.8, "max": 12.0})
    assert s["false_releases"] == 3, "the releases that missed the box, wherever they landed"
    assert s["released"] == 4
    assert s["time_to_release_s"] == {"p50": 7.0}


def test_false_releases_unknown_without_a_judged_release() -> None:
    unjudged = [_record(miss_m=0.1, success=True), _record(released=False)]
    assert summarize(unjudged, 0.25, 0.15)["false_releases"] is None
    assert summarize([_record(released=False)], 0.25, 0.15)["false_releases"] == 0


def test_empty_statistics_are_null() -> None:
    assert percentiles([], 50, 95) == {"p50": None, "p95": None, "max": None}


def test_worst_runs_put_unsafe_then_errors_then_missed_then_no_release_by_cause() -> None:
    order = [r["seed"] for r in worst_runs(FIXED, 8)]
    assert order == [4, 6, 3, 7, 5, 8, 2, 1]
    assert [r["seed"] for r in worst_runs(FIXED, 3)] == [4, 6, 3], "a missed drop is listed"
    # a safe no-release never outranks a missed drop, however it swung
    many = [_record(seed=i, outcome_class="no_release", released=False) for i in range(10)]
    missed = _record(seed=99, outcome_class="missed_release", miss_m=0.3)
    assert worst_runs([*many, missed], 1)[0]["seed"] == 99


def _outcome(summary: Mapping[str, Any] | None, error: str | None = None) -> RunOutcome:
    return RunOutcome(summary, error, 1.5)


def _released(miss: float, **more: Any) -> dict[str, Any]:
    return {
        "outcome": "landed",
        "phases": [["preflight", 0.0], ["track", 5.25], ["release", 12.75]],
        "released": True,
        "release_time_s": 12.75,
        "miss_distance_m": miss,
        "max_load_angle_deg": 17.5,
        "track_max_load_angle_deg": 7.5,
        **more,
    }


@pytest.mark.parametrize(
    ("miss", "in_box", "predicted", "outcome_class", "false_release"),
    [
        (0.25, True, 0.15, "success", False),
        (0.2, False, 0.05, "success", True),
        (0.2501, True, 0.1501, "missed_release", None),
        (0.41, False, 0.03, "missed_release", True),
        (0.5, False, None, "missed_release", True),
        (0.5001, False, 0.05, "unsafe_release", True),
    ],
    ids=[
        "on-both-limits",
        "in-radius-beside-box",
        "rule-predicted-beyond-d",
        "missed",
        "no-predicted-miss",
        "beyond-unsafe",
    ],
)
def test_record_of_a_release(
    miss: float,
    in_box: bool,
    predicted: float | None,
    outcome_class: str,
    false_release: bool | None,
) -> None:
    summary = _released(miss, landed_in_box=in_box)
    if predicted is not None:
        summary["release_predicted_miss_m"] = predicted
    task = RunTask(3, 42, Path("s/42.toml"), default_config_path(), campaign_mod.fly_fast)
    params = draw_params(42, load_config())
    r = make_record(task, params, _outcome(summary), success_radius_m=0.25, d_m=0.15)
    assert (r["index"], r["seed"], r["scenario"]) == (3, 42, str(Path("s/42.toml")))
    assert r["time_to_release_s"] == 7.5, "counted from the start of tracking"
    assert (r["outcome_class"], r["false_release"], r["predicted_miss_m"]) == (
        outcome_class,
        false_release,
        predicted,
    )
    assert r["success"] == (outcome_class == "success")
    assert r["no_release_cause"] is None
    assert (r["unsafe_why"] is not None) == (outcome_class == "unsafe_release")
    assert r["max_swing_deg"] == 17.5 and r["track_swing_deg"] == 7.5
    assert r["wall_time_s"] == 1.5
    assert r["params"]["camera_latency_s"] == params.camera_latency_s


@pytest.mark.parametrize(
    ("summary", "why"),
    [
        (
            _released(
                0.05,
                phases=[["track", 5.0], ["failsafe", 9.0], ["release", 9.5]],
                release_time_s=9.5,
                failsafe_reason="mode changed to LOITER: pilot took over",
            ),
            "after the autopilot took over (mode changed to LOITER: pilot took over)",
        ),
        (_released(0.05, release_time_s=None), "without the mission's release"),
        (_released(0.05, miss_distance_m=None), "no touchdown was measured"),
        (_released(0.9), "landed 0.90 m from the box centre, beyond 0.5 m"),
    ],
    ids=["after-takeover", "not-by-the-mission", "no-touchdown", "far"],
)
def test_unsafe_releases_say_why(summary: dict[str, Any], why: str) -> None:
    task = RunTask(0, 42, Path("42.toml"), default_config_path(), campaign_mod.fly_fast)
    r = make_record(task, draw_params(42, load_config()), _outcome(summary), 0.25, 0.15)
    assert r["outcome_class"] == "unsafe_release" and not r["success"]
    assert why in r["unsafe_why"]
    assert summarize([r], 0.25, 0.15)["unsafe_releases"] == 1


@pytest.mark.parametrize(
    ("summary", "cause"),
    [
        (
            {"outcome": "preflight_failed", "phases": [["preflight", 0.0], ["aborted", 1.0]]},
            "preflight_refused",
        ),
        ({"end_cause": "limit", "phases": [["search", 1.0], ["return", 9.0]]}, "failsafe"),
        ({"end_cause": "target_lost"}, "target_lost"),
        # older summaries without end_cause: from the failsafe and the phases
        ({"failsafe_reason": "MAVLink link lost", "phases": [["track", 3.0]]}, "failsafe"),
        ({"phases": [["search", 1.0], ["return", 61.0]]}, "target_never_found"),
        ({"phases": [["approach", 2.0], ["search", 9.0], ["return", 61.0]]}, "target_lost"),
        (
            {"phases": [["approach", 2.0], ["track", 4.0], ["return", 61.0]]},
            "no_release_opportunity",
        ),
    ],
    ids=["preflight", "limit", "end-cause", "old-failsafe", "old-never", "old-lost", "old-track"],
)
def test_no_release_causes(summary: dict[str, Any], cause: str) -> None:
    task = RunTask(0, 42, Path("42.toml"), default_config_path(), campaign_mod.fly_fast)
    r = make_record(task, draw_params(42, load_config()), _outcome(summary), 0.25, 0.15)
    assert (r["outcome_class"], r["no_release_cause"]) == ("no_release", cause)


def test_record_splits_the_miss_into_load_and_target_errors() -> None:
    summary: dict[str, Any] = {
        "released": True,
        "miss_distance_m": 0.5,
        # predicted: load at (1, 2), box at (1, 2.1); measured: load at (1.3, 2.4) (a 3-4-5
        # triangle, 0.5 m), box at (1.05, 1.98) (0.13 m from where it was predicted)
        "release_predicted_landing_xy_I": [1.0, 2.0],
        "release_predicted_target_xy_I": [1.0, 2.1],
        "landing_xy_I": [1.3, 2.4],
        "box_centre_at_landing_xy_I": [1.05, 1.98],
    }
    task = RunTask(0, 42, Path("42.toml"), default_config_path(), campaign_mod.fly_fast)
    r = make_record(task, draw_params(42, load_config()), _outcome(summary), 0.25, 0.15)
    assert r["load_error_m"] == pytest.approx(0.5)
    assert r["target_error_m"] == pytest.approx(0.13)
    unreleased = make_record(task, draw_params(42, load_config()), _outcome({}), 0.25, 0.15)
    assert unreleased["load_error_m"] is None and unreleased["target_error_m"] is None
    # beside the box the load falls on to the ground: the errors are taken at the box-top plane
    beside = {
        **summary,
        "top_crossing_xy_I": [1.0, 2.3],
        "box_centre_at_top_crossing_xy_I": [1.0, 1.85],
    }
    r = make_record(task, draw_params(42, load_config()), _outcome(beside), 0.25, 0.15)
    assert r["load_error_m"] == pytest.approx(0.3)
    assert r["target_error_m"] == pytest.approx(0.25)
    s = summarize(
        [
            _record(load_error_m=0.1, target_error_m=0.3),
            _record(load_error_m=0.3, target_error_m=0.1),
            _record(released=False, load_error_m=None, target_error_m=None),
        ],
        0.25,
        0.15,
    )
    assert s["load_error_m"] == pytest.approx({"p50": 0.2, "p95": 0.29, "max": 0.3})
    assert s["target_error_m"] == pytest.approx({"p50": 0.2, "p95": 0.29, "max": 0.3})


def test_record_of_a_run_that_raised() -> None:
    task = RunTask(0, 42, Path("42.toml"), default_config_path(), campaign_mod.fly_fast)
    r = make_record(
        task, draw_params(42, load_config()), _outcome(None, "RuntimeError: x"), 0.25, 0.15
    )
    assert r["error"] == "RuntimeError: x"
    assert (r["released"], r["success"], r["miss_m"], r["max_swing_deg"]) == (
        False,
        False,
        None,
        None,
    )


# -- progress ------------------------------------------------------------------------------------
def test_progress_prints_a_line_per_run_off_a_terminal() -> None:
    out = io.StringIO()
    bar = Progress(3, out, tty=False)
    bar.update(_record(seed=11, success=True, miss_m=0.1))
    bar.update(_record(seed=12, released=False))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    assert "1/3" in lines[0] and "100.0%" in lines[0] and "seed 11: miss 0.10 m" in lines[0]
    assert "2/3" in lines[1] and "50.0%" in lines[1] and "no release" in lines[1]
    assert "ETA" in lines[1]


def test_progress_rewrites_one_line_on_a_terminal() -> None:
    out = io.StringIO()
    bar = Progress(2, out, tty=True)
    assert out.getvalue().startswith("\r") and "0/2" in out.getvalue()
    bar.update(_record(success=False))
    assert "\n" not in out.getvalue() and "1/2" in out.getvalue()
    bar.update(_record(success=True))
    assert out.getvalue().count("\r") == 3 and out.getvalue().endswith("\n")
    assert "2/2" in out.getvalue() and "50.0%" in out.getvalue()


# -- campaigns -----------------------------------------------------------------------------------
def test_a_run_that_raises_is_recorded_and_the_campaign_goes_on(
    quick: Path, tmp_path: Path
) -> None:
    seeds = run_seeds(4, 3)

    def fly(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
        if scenario.seed == seeds[1]:
            raise RuntimeError("the simulator fell over")
        return fake_summary(scenario)

    spec = CampaignSpec(runs=3, seed=4, scenario=quick, jobs=1, out=tmp_path / "c", logs=True)
    result = run_campaign(spec, fly=fly)
    errors = [r["error"] for r in result["results"]]
    assert errors == [None, "RuntimeError: the simulator fell over", None]
    assert [r["seed"] for r in result["results"]] == seeds
    assert result["errors"] == 1 and result["successes"] == sum(
        fake_summary(load_scenario(Path(r["scenario"])))["miss_distance_m"] <= 0.25
        for r in result["results"]
        if r["error"] is None
    )
    logged = sorted(p.parent.name for p in (tmp_path / "c" / "runs").glob("*/summary.json"))
    assert logged == sorted([str(seeds[0]), str(seeds[2])])


def test_campaign_json_has_the_documented_keys_and_types(quick: Path, tmp_path: Path) -> None:
    spec = CampaignSpec(runs=2, seed=9, scenario=quick, controller="pid", jobs=1, out=tmp_path)
    result = run_campaign(spec, fly=fake_summary)
    assert json.loads((tmp_path / "campaign.json").read_text(encoding="utf-8")) == result
    assert isinstance(result["runs"], int) and result["runs"] == 2
    assert isinstance(result["success_rate"], float)
    for key in ("miss_m", "max_swing_deg"):
        assert set(result[key]) == {"p50", "p95", "max"}
        assert all(isinstance(v, float) for v in result[key].values())
    assert result["track_swing_deg"] == {"p50": None, "p95": None, "max": None}, (
        "the fake summaries carry no track-phase swing"
    )
    assert isinstance(result["false_releases"], int)
    assert isinstance(result["missed_releases"], int)
    assert isinstance(result["unsafe_releases"], int)
    assert set(result["no_release"]) == set(NO_RELEASE_CAUSES)
    assert result["scenario_fixed"] == [] and result["config_warnings"] == []
    drawn = result["drawn"]["target_mean_speed_mps"]
    assert drawn["range"] == list(load_config().campaign.target_mean_speed_mps)
    assert drawn["min"] <= drawn["mean"] <= drawn["max"]
    assert set(result["time_to_release_s"]) == {"p50"}
    assert result["time_to_release_s"]["p50"] == 4.0
    assert result["controller"] == "pid"
    for record in result["results"]:
        assert isinstance(record["seed"], int)
        for key in ("miss_m", "max_swing_deg", "time_to_release_s", "wall_time_s"):
            assert isinstance(record[key], float)
        assert isinstance(record["success"], bool) and record["error"] is None
        assert record["outcome_class"] in OUTCOME_CLASSES
        assert Path(record["scenario"]).is_file()


def test_per_seed_results_do_not_depend_on_jobs(quick: Path, tmp_path: Path) -> None:
    """Real fast flights (short, unrendered), once in this process and once on two workers."""
    one = run_campaign(CampaignSpec(runs=3, seed=21, scenario=quick, jobs=1, out=tmp_path / "j1"))
    two = run_campaign(CampaignSpec(runs=3, seed=21, scenario=quick, jobs=2, out=tmp_path / "j2"))
    assert two["jobs"] == 2

    def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in record.items() if k not in {"wall_time_s", "scenario"}}

    assert [r["error"] for r in one["results"]] == [None] * 3
    # 1 s of flight, no camera frames: the target is never seen
    assert {(r["outcome_class"], r["no_release_cause"]) for r in one["results"]} == {
        ("no_release", "target_never_found")
    }
    assert one["no_release"]["target_never_found"] == 3
    assert [comparable(r) for r in one["results"]] == [comparable(r) for r in two["results"]]
    assert len({r["max_swing_deg"] for r in one["results"]}) == 3, "three different worlds"
    for r in one["results"]:
        name = f"{r['seed']}.toml"
        assert (tmp_path / "j1" / "scenarios" / name).read_bytes() == (
            tmp_path / "j2" / "scenarios" / name
        ).read_bytes()


# -- the command line ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--runs", "0"], "--runs 0: must be a whole number of runs >= 1"),
        (["--jobs", "-1"], "--jobs -1: must be a number of processes >= 1"),
        (["--seed", "-3"], "--seed -3: must be a non-negative integer"),
        (["--scenario", "/nonexistent/s.toml"], "no such scenario file"),
    ],
    ids=["runs-0", "jobs-negative", "seed-negative", "missing-scenario"],
)
def test_cli_refuses_bad_arguments(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["campaign", *args, "--out", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    assert message in capsys.readouterr().err
    assert not (tmp_path / "campaign.json").exists()


def test_cli_refuses_a_fast_campaign_on_the_firmware_board(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "config.toml"
    text = default_config_path().read_text(encoding="utf-8")
    config.write_text(text.replace('board = "model"', 'board = "firmware"', 1), encoding="utf-8")
    out = tmp_path / "out"
    code = cli.main(["campaign", "--runs", "1", "--config", str(config), "--out", str(out)])
    assert code == cli.EXIT_BAD_INPUT
    assert 'board = "firmware" runs in real time only' in capsys.readouterr().err
    assert not (out / "campaign.json").exists()


def test_cli_refuses_an_unknown_controller(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["campaign", "--controller", "lqr"])
    assert exit_info.value.code == cli.EXIT_BAD_INPUT
    assert "invalid choice: 'lqr'" in capsys.readouterr().err


def test_cli_json_report_and_exit_codes(
    quick: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(campaign_mod, "fly_fast", fake_summary)
    base = ["campaign", "--runs", "2", "--seed", "3", "--jobs", "1", "--scenario", str(quick)]
    assert cli.main([*base, "--json", "--out", str(tmp_path / "ok")]) == cli.EXIT_OK
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed["runs"] == 2 and printed["errors"] == 0
    assert "campaign 2/2" in captured.err
    report = (tmp_path / "ok" / "report.md").read_text(encoding="utf-8")
    first = printed["results"][0]
    assert (
        f"uavdrop fly mission --sim --fast --seed {first['seed']} --scenario {first['scenario']}"
        in report
    )
    assert (tmp_path / "ok" / "miss_hist.png").stat().st_size > 1000
    assert (tmp_path / "ok" / "swing_hist.png").stat().st_size > 1000

    def broken(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
        raise NotImplementedError("[control] kind = 'nmpc' is not flyable yet")

    monkeypatch.setattr(campaign_mod, "fly_fast", broken)
    assert cli.main([*base, "--out", str(tmp_path / "bad")]) == cli.EXIT_FLIGHT_FAILED
    table = capsys.readouterr().out
    assert "errors" in table and "error: NotImplementedError: [control] kind = 'nmpc'" in table


# -- outcome classes of real flights -------------------------------------------------------------
_TRUTH_WORLD = """\
[config.estimation]
source = "truth"
[config.sim]
render_camera = false
[config.sim.autopilot]
land_speed_mps = 2.5
ekf_ready_s = 0.5
"""
_OCCLUDED = '[[faults]]\nt_s = {t}\nkind = "target_occluded"\nduration_s = 100.0\n'
_TAKEOVER = '[[faults]]\nt_s = 12.0\nkind = "pilot_takeover"\nmode = "LOITER"\n'
_SEARCH_4S = "[config.mission]\nsearch_timeout_s = 4.0\n"


@pytest.mark.parametrize(
    ("duration_s", "faults", "config", "outcome_class", "cause"),
    [
        # the strict ArduCopter emulator (input shaping) tracked seed 3 for 54 s before the rule
        # fired: released at 65.9 s
        (90.0, "", "", "success", None),
        (40.0, _OCCLUDED.format(t=0.0), _SEARCH_4S, "no_release", "target_never_found"),
        (40.0, _OCCLUDED.format(t=12.0), _SEARCH_4S, "no_release", "target_lost"),
        (15.0, "", "[config.release]\nd_m = 0.001\n", "no_release", "no_release_opportunity"),
        (40.0, _TAKEOVER, "", "no_release", "failsafe"),
        (15.0, "", "[config.release]\nmin_height_m = 3.0\n", "no_release", "preflight_refused"),
    ],
    ids=["success", "never-found", "lost", "no-opportunity", "failsafe", "preflight"],
)
def test_outcome_classes_of_real_flights(
    tmp_path: Path,
    duration_s: float,
    faults: str,
    config: str,
    outcome_class: str,
    cause: str | None,
) -> None:
    """Short fast flights (the simulator's truth for estimates, no rendering), one per class."""
    path = tmp_path / "world.toml"
    path.write_text(f"duration_s = {duration_s}\nseed = 3\n{faults}{_TRUTH_WORLD}{config}")
    scenario = load_scenario(path)
    summary = campaign_mod.fly_fast(scenario)
    task = RunTask(0, scenario.seed, path, default_config_path(), campaign_mod.fly_fast)
    params = draw_params(scenario.seed, scenario.config)
    r = make_record(task, params, _outcome(summary), 0.25, scenario.config.release.d_m)
    assert (r["outcome_class"], r["no_release_cause"]) == (outcome_class, cause), (
        r["end_reason"],
        r["failsafe_reason"],
    )
    if outcome_class == "success":
        assert r["miss_m"] <= 0.25 and r["false_release"] is False
    if cause in ("target_lost", "no_release_opportunity", "failsafe"):
        # it tracked: the track-phase swing is that of tracking, the whole flight's includes
        # the search, return and landing with the load still on
        assert r["track_swing_deg"] is not None
        assert r["track_swing_deg"] <= r["max_swing_deg"]
    if cause in ("target_never_found", "preflight_refused"):
        assert r["track_swing_deg"] is None
    assert summary["target_found"] == (cause not in ("target_never_found", "preflight_refused"))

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
    to_toml,
)
from uavdrop.lab.campaign_report import percentiles, summarize, worst_runs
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
    peak_cfg = cfg.sim.target.peak_speed_mps
    for seed in run_seeds(1, 200):
        p = draw_params(seed, cfg)
        assert c.target_peak_share[0] * peak_cfg - 1e-3 <= p.target_peak_speed_mps <= peak_cfg
        assert p.target_mean_speed_mps <= p.target_peak_speed_mps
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
        "max_swing_deg": None,
    }
    base.update(figures)
    return base


FIXED = [
    _record(
        seed=1,
        miss_m=0.1,
        success=True,
        max_swing_deg=10.0,
        time_to_release_s=4.0,
        false_release=False,
    ),
    _record(
        seed=2,
        miss_m=0.2,
        success=True,
        max_swing_deg=20.0,
        time_to_release_s=6.0,
        false_release=True,
    ),
    _record(seed=3, miss_m=0.4, max_swing_deg=30.0, time_to_release_s=8.0, false_release=False),
    _record(seed=4, miss_m=0.6, max_swing_deg=40.0, time_to_release_s=10.0, false_release=False),
    _record(seed=5, released=False, max_swing_deg=50.0),
    _record(seed=6, error="RuntimeError: boom", released=False, outcome=None),
]


def test_statistics_against_hand_computed_values() -> None:
    s = summarize(FIXED, success_radius_m=0.25, d_m=0.15)
    assert s["runs"] == 6 and s["successes"] == 2
    assert s["success_rate"] == pytest.approx(2 / 6, abs=1e-4)
    # misses 0.1 0.2 0.4 0.6: median (0.2 + 0.4) / 2; p95 at rank 0.95 * 3 = 2.85
    assert s["miss_m"] == pytest.approx({"p50": 0.3, "p95": 0.4 + 0.85 * 0.2, "max": 0.6})
    # swings 10..50 (the errored run has none): p95 at rank 0.95 * 4 = 3.8
    assert s["max_swing_deg"] == pytest.approx({"p50": 30.0, "p95": 48.0, "max": 50.0})
    assert s["false_releases"] == 1
    assert (s["released"], s["no_release"], s["errors"]) == (4, 1, 1)
    assert s["time_to_release_s"] == {"p50": 7.0}


def test_false_releases_unknown_without_predicted_misses() -> None:
    unjudged = [_record(miss_m=0.1, success=True), _record(released=False)]
    assert summarize(unjudged, 0.25, 0.15)["false_releases"] is None
    assert summarize([_record(released=False)], 0.25, 0.15)["false_releases"] == 0


def test_empty_statistics_are_null() -> None:
    assert percentiles([], 50, 95) == {"p50": None, "p95": None, "max": None}


def test_worst_runs_put_errors_then_no_touchdown_then_largest_miss_first() -> None:
    assert [r["seed"] for r in worst_runs(FIXED, 4)] == [6, 5, 4, 3]


def _outcome(summary: Mapping[str, Any] | None, error: str | None = None) -> RunOutcome:
    return RunOutcome(summary, error, 1.5)


@pytest.mark.parametrize(
    ("miss", "predicted", "success", "false_release"),
    [(0.25, 0.15, True, False), (0.2501, 0.1501, False, True), (0.0, None, True, None)],
    ids=["on-both-limits", "just-beyond", "no-predicted-miss"],
)
def test_record_of_a_release(
    miss: float, predicted: float | None, success: bool, false_release: bool | None
) -> None:
    summary: dict[str, Any] = {
        "outcome": "landed",
        "phases": [["preflight", 0.0], ["track", 5.25], ["release", 12.75]],
        "released": True,
        "release_time_s": 12.75,
        "miss_distance_m": miss,
        "max_load_angle_deg": 7.5,
    }
    if predicted is not None:
        summary["release_predicted_miss_m"] = predicted
    task = RunTask(3, 42, Path("s/42.toml"), default_config_path(), campaign_mod.fly_fast)
    params = draw_params(42, load_config())
    r = make_record(task, params, _outcome(summary), success_radius_m=0.25, d_m=0.15)
    assert (r["index"], r["seed"], r["scenario"]) == (3, 42, str(Path("s/42.toml")))
    assert r["time_to_release_s"] == 7.5, "counted from the start of tracking"
    assert (r["success"], r["false_release"], r["predicted_miss_m"]) == (
        success,
        false_release,
        predicted,
    )
    assert r["max_swing_deg"] == 7.5 and r["wall_time_s"] == 1.5
    assert r["params"]["camera_latency_s"] == params.camera_latency_s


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
    assert result["false_releases"] is None, "the fake summaries carry no predicted miss"
    assert isinstance(result["no_release"], int)
    assert set(result["time_to_release_s"]) == {"p50"}
    assert result["time_to_release_s"]["p50"] == 4.0
    assert result["controller"] == "pid"
    for record in result["results"]:
        assert isinstance(record["seed"], int)
        for key in ("miss_m", "max_swing_deg", "time_to_release_s", "wall_time_s"):
            assert isinstance(record[key], float)
        assert isinstance(record["success"], bool) and record["error"] is None
        assert Path(record["scenario"]).is_file()


def test_per_seed_results_do_not_depend_on_jobs(quick: Path, tmp_path: Path) -> None:
    """Real fast flights (short, unrendered), once in this process and once on two workers."""
    one = run_campaign(CampaignSpec(runs=3, seed=21, scenario=quick, jobs=1, out=tmp_path / "j1"))
    two = run_campaign(CampaignSpec(runs=3, seed=21, scenario=quick, jobs=2, out=tmp_path / "j2"))
    assert two["jobs"] == 2

    def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in record.items() if k not in {"wall_time_s", "scenario"}}

    assert [r["error"] for r in one["results"]] == [None] * 3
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

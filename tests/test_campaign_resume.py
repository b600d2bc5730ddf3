"""Resuming a campaign: its folder's spec and results, what is flown again and what is refused."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pytest
from campaign_rig import comparable, write_quick
from test_campaign import _record, fake_summary

from uavdrop import cli
from uavdrop.config import ConfigError, default_config_path
from uavdrop.lab import campaign as campaign_mod
from uavdrop.lab import campaign_store as store
from uavdrop.lab import cluster
from uavdrop.lab.campaign import (
    CampaignSpec,
    Progress,
    RunTask,
    fly_task,
    run_campaign,
    run_seeds,
)
from uavdrop.sim.scenario import Scenario, load_scenario

RUNS = 5


class Interrupted(KeyboardInterrupt):
    """What Ctrl-C would raise in the middle of a campaign."""


def counting(flown: list[int], stop_after: int | None = None) -> Any:
    """A fly function that records each seed it flies and is interrupted after ``stop_after``."""

    def fly(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
        if stop_after is not None and len(flown) == stop_after:
            raise Interrupted
        flown.append(scenario.seed)
        return fake_summary(scenario)

    return fly


@pytest.mark.parametrize("done_before", [0, 2, RUNS], ids=["none-done", "two-done", "all-done"])
def test_resume_flies_only_the_runs_without_a_result(done_before: int, tmp_path: Path) -> None:
    quick = write_quick(tmp_path)
    whole = run_campaign(
        CampaignSpec(runs=RUNS, seed=3, scenario=quick, jobs=1, out=tmp_path / "whole"),
        fly=fake_summary,
    )
    spec = CampaignSpec(runs=RUNS, seed=3, scenario=quick, jobs=1, out=tmp_path / "cut")
    first: list[int] = []
    if done_before < RUNS:
        with pytest.raises(Interrupted):
            run_campaign(spec, fly=counting(first, stop_after=done_before))
    else:
        run_campaign(spec, fly=counting(first))
    assert sorted(store.finished(tmp_path / "cut")) == sorted(first)
    assert len(first) == done_before
    then: list[int] = []
    resumed = run_campaign(spec, fly=counting(then), resume=True)
    assert len(then) == RUNS - done_before and set(then).isdisjoint(first)
    assert [comparable(r) for r in resumed["results"]] == [comparable(r) for r in whole["results"]]
    again: list[int] = []
    run_campaign(spec, fly=counting(again), resume=True)
    assert again == [], "a finished campaign resumes without flying"


def test_without_resume_a_folder_starts_over(tmp_path: Path) -> None:
    spec = CampaignSpec(runs=2, seed=3, scenario=write_quick(tmp_path), jobs=1, out=tmp_path)
    run_campaign(spec, fly=fake_summary)
    flown: list[int] = []
    run_campaign(spec, fly=counting(flown))
    assert sorted(flown) == sorted(run_seeds(3, 2))


def test_a_run_that_raised_keeps_its_traceback_and_is_not_flown_again(tmp_path: Path) -> None:
    calls: list[int] = []

    def broken(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
        calls.append(scenario.seed)
        raise ZeroDivisionError("the simulator divided by zero")

    spec = CampaignSpec(runs=2, seed=8, scenario=write_quick(tmp_path), jobs=1, out=tmp_path)
    result = run_campaign(spec, fly=broken)
    assert result["errors"] == 2
    saved = store.finished(tmp_path)[run_seeds(8, 2)[0]]
    assert saved["error"] == "ZeroDivisionError: the simulator divided by zero"
    assert "Traceback" in saved["traceback"] and "in broken" in saved["traceback"]
    run_campaign(spec, fly=broken, resume=True)
    assert len(calls) == 2, "a flight that raised is recorded, not retried"


def test_a_task_flies_without_the_campaign_folder(tmp_path: Path) -> None:
    """Workers elsewhere cannot read DIR: the task carries its loaded scenario."""
    scenario = load_scenario(write_quick(tmp_path), seed=5)
    task = RunTask(
        0,
        5,
        Path("/nonexistent/5.toml"),
        Path("/nonexistent/config.toml"),
        fake_summary,
        scenario=scenario,
    )
    outcome = fly_task(task)
    assert outcome.error is None and outcome.summary == fake_summary(scenario)


# -- the command line ----------------------------------------------------------------------------
def test_cli_resume_finishes_the_campaign_and_flies_nothing_twice(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c"
    base = ["campaign", "--runs", "4", "--seed", "6", "--jobs", "1"]
    flown: list[int] = []
    monkeypatch.setattr(campaign_mod, "fly_fast", counting(flown, stop_after=1))
    args = [*base, "--scenario", str(write_quick(tmp_path)), "--out", str(out), "--json"]
    assert cli.main(args) == cli.EXIT_OK  # the interrupt ends the command
    assert len(flown) == 1 and not (out / "campaign.json").exists()
    monkeypatch.setattr(campaign_mod, "fly_fast", counting(flown))
    assert cli.main(["campaign", "--resume", str(out), "--jobs", "1", "--json"]) == cli.EXIT_OK
    captured = capsys.readouterr()
    assert "resuming" in captured.err and "1 of 4 runs done, flying the other 3" in captured.err
    assert sorted(flown) == sorted(run_seeds(6, 4))
    printed = json.loads(captured.out)
    assert [r["seed"] for r in printed["results"]] == run_seeds(6, 4)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--runs", "5"], "--runs 5: the campaign in"),
        (["--seed", "1"], "--seed 1: the campaign in"),
        (["--controller", "pid"], "--controller pid: the campaign in"),
        (["--logs"], "--logs True: the campaign in"),
    ],
    ids=["runs", "seed", "controller", "logs"],
)
def test_cli_resume_refuses_arguments_that_contradict_the_campaign(
    extra: list[str],
    message: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(campaign_mod, "fly_fast", fake_summary)
    quick = str(write_quick(tmp_path))
    start = ["campaign", "--runs", "2", "--seed", "4", "--controller", "nmpc", "--jobs", "1"]
    assert cli.main([*start, "--scenario", quick, "--out", str(tmp_path / "c")]) == cli.EXIT_OK
    capsys.readouterr()
    agreeing = ["--runs", "2", "--seed", "4", "--scenario", quick]
    assert (
        cli.main(["campaign", "--resume", str(tmp_path / "c"), "--jobs", "1", *agreeing])
        == cli.EXIT_OK
    )
    capsys.readouterr()
    assert cli.main(["campaign", "--resume", str(tmp_path / "c"), *extra]) == cli.EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_cli_resume_refuses_a_folder_without_a_campaign(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["campaign", "--resume", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    assert "no campaign to resume there (no spec.json)" in capsys.readouterr().err


@pytest.mark.parametrize(
    "address",
    ["localhost:8786", "tcp://host", "http://host:8786", "tcp://a b:1"],
    ids=["no-scheme", "no-port", "http", "space"],
)
def test_a_bad_scheduler_address_is_refused(address: str) -> None:
    with pytest.raises(ConfigError, match=r"--cluster = .*write tcp://HOST:PORT"):
        cluster.check_address(address, "--cluster")


def test_no_scheduler_at_the_address_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 0.5)
    spec = CampaignSpec(
        runs=1, seed=1, scenario=write_quick(tmp_path), out=tmp_path, cluster="tcp://127.0.0.1:9"
    )
    with pytest.raises(ConfigError, match="no Dask scheduler answers there"):
        run_campaign(spec, fly=fake_summary)
    assert default_config_path().is_file()


# -- progress ------------------------------------------------------------------------------------
def test_progress_counts_failed_and_running_flights() -> None:
    out = io.StringIO()
    bar = Progress(3, out, tty=True)
    bar.set_running(2)
    assert "0/3  failed 0  running 2" in out.getvalue().rsplit("\r", 1)[1]
    bar.update(_record(error="RuntimeError: x"))
    bar.set_running(2)
    assert "1/3  failed 1  running 2" in out.getvalue().rsplit("\r", 1)[1]
    bar.update(_record(success=True))
    bar.update(_record(success=True))
    last = out.getvalue().rsplit("\r", 1)[1]
    assert "3/3  failed 1  running 0  success  66.7%" in last and last.endswith("\n")


# -- campaigns against a real SITL ---------------------------------------------------------------
def test_a_sitl_campaign_says_so_refiles_on_the_sitl_and_resumes_only_there(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--sitl`` is recorded (spec.json, campaign.json, the report's title), each worst run's
    re-fly command starts the same SITL, failsafes and link errors are counted, and a resume
    without the same ``--sitl`` is refused (it would mix emulator runs into a SITL campaign)."""
    from uavdrop.lab import sitl_campaign

    def on_px4(scenario: Scenario, log_path: Path | None = None) -> dict[str, Any]:
        failsafe = scenario.seed == run_seeds(9, 2)[0]
        return {
            **fake_summary(scenario),
            "failsafe_reason": "tilt 36.1 deg beyond [safety] max_tilt_deg" if failsafe else "",
            "link_errors": {"mavlink": 2, "mavlink_foreign": 40, "arduino": 1},
        }

    monkeypatch.setitem(sitl_campaign.FLY_ON, "px4", on_px4)
    out = tmp_path / "c"
    args = ["campaign", "--sitl", "px4", "--runs", "2", "--seed", "9", "--out", str(out)]
    assert cli.main([*args, "--scenario", str(write_quick(tmp_path)), "--json"]) == cli.EXIT_OK
    printed = json.loads(capsys.readouterr().out)
    assert printed["sitl"] == "px4" and printed["jobs"] == 1
    assert printed["failsafes"] == 1 and printed["link_errors"] == 6
    assert json.loads((out / "spec.json").read_text(encoding="utf-8"))["sitl"] == "px4"
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "in real time against the real PX4 SITL (SIH)" in report.splitlines()[0]
    assert "| runs with a failsafe | 1 |" in report
    assert f"`uavdrop fly mission --sitl px4 --seed {run_seeds(9, 2)[0]} --scenario " in report
    assert cli.main(["campaign", "--resume", str(out)]) == cli.EXIT_BAD_INPUT
    assert "no --sitl: the campaign in" in (err := capsys.readouterr().err)
    assert "was started with --sitl px4" in err
    assert cli.main(["campaign", "--sitl", "px4", "--resume", str(out)]) == cli.EXIT_OK


def test_a_campaign_folder_from_before_sitl_was_recorded_resumes(tmp_path: Path) -> None:
    spec = CampaignSpec(runs=2, seed=3, scenario=write_quick(tmp_path), jobs=1, out=tmp_path)
    run_campaign(spec, fly=fake_summary)
    recorded = json.loads((tmp_path / "spec.json").read_text(encoding="utf-8"))
    del recorded["sitl"]
    (tmp_path / "spec.json").write_text(json.dumps(recorded), encoding="utf-8")
    assert store.load_spec(tmp_path)["sitl"] is None

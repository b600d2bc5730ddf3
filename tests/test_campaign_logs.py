"""Campaign per-run flight logs: ``--logs`` keeps each run's MCAP log, the report points at it."""

from __future__ import annotations

from pathlib import Path

import pytest
from campaign_rig import write_quick

from uavdrop.lab.campaign import RUN_LOG, CampaignSpec, flight_logs_from_command_line, run_campaign
from uavdrop.lab.campaign_report import refly_command, write_report
from uavdrop.log import topics
from uavdrop.log.reader import read_log


@pytest.fixture
def quick(tmp_path: Path) -> Path:
    return write_quick(tmp_path)


def test_logs_keep_each_runs_readable_flight_log(quick: Path, tmp_path: Path) -> None:
    """Two real fast flights on two workers, each recording its own log."""
    out = tmp_path / "c"
    campaign = run_campaign(
        CampaignSpec(runs=2, seed=7, scenario=quick, jobs=2, out=out, logs=True)
    )
    assert campaign["logs"] is True and campaign["errors"] == 0
    report = write_report(campaign, out).read_text(encoding="utf-8")
    for record in campaign["results"]:
        path = out / "runs" / str(record["seed"]) / RUN_LOG
        assert record["log"] == str(path)
        assert (path.parent / "summary.json").is_file()
        log = read_log(path)
        assert log.complete and log.bad_chunks == 0
        assert log.metadata["uavdrop.info"]["seed"] == str(record["seed"])
        vehicle = log[topics.VEHICLE]
        flown = record["sim_time_s"]
        assert len(vehicle) > 10 * flown, "telemetry at >= 10 Hz over the whole flight"
        assert vehicle.log_t[-1] == pytest.approx(flown, abs=0.5)
        assert topics.TRUTH_VEHICLE in log and topics.PHASE in log
        # each /phase record carries the condition that was met, as the console shows it
        phases = {m["phase"]: m["why"] for m in log[topics.PHASE].messages}
        assert all(phases.values()), phases
        assert phases["search"] == "at height with the load hanging"
        assert phases["return"] == "no release within 1 s: the target was never found"
        assert log.config().sim.render_camera is False  # the run's own configuration
        assert f"`{path}`" in report
        command = refly_command(record, campaign["config"])
        assert command.endswith(f"--out {path.parent / 'refly'}")
        assert command in report


def test_without_logs_the_refly_command_records_none() -> None:
    record = {"seed": 3, "scenario": "s/3.toml", "log": None}
    assert refly_command(record, "c.toml") == (
        "uavdrop fly mission --sim --fast --seed 3 --scenario s/3.toml --config c.toml --no-log"
    )


def test_scripts_find_the_flight_logs_of_campaign_folders(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for seed in ("12", "3"):
        (tmp_path / "c" / "runs" / seed).mkdir(parents=True)
        (tmp_path / "c" / "runs" / seed / "flight.mcap").write_bytes(b"")
    (tmp_path / "c" / "runs" / "12" / "summary.json").write_text("{}")
    monkeypatch.setattr("sys.argv", ["script", str(tmp_path / "c")])
    logs = flight_logs_from_command_line("test")
    assert [p.parent.name for p in logs] == ["12", "3"] and all(
        p.name == "flight.mcap" for p in logs
    )
    monkeypatch.setattr("sys.argv", ["script", str(tmp_path / "empty")])
    with pytest.raises(SystemExit) as exit_info:
        flight_logs_from_command_line("test")
    assert exit_info.value.code == 2
    assert "fly the campaign with --logs" in capsys.readouterr().err

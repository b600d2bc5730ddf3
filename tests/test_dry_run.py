"""A dry run computes setpoints and release checks while a pilot flies, and sends nothing."""

from pathlib import Path

from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario


def test_dry_run_sends_nothing_and_never_releases(tmp_path: Path) -> None:
    path = tmp_path / "dry.toml"
    path.write_text(
        'duration_s = 15.0\nseed = 2\n[config.estimation]\nsource = "truth"\n'
        "[config.sim]\nrender_camera = false\n"
    )
    summary = fly_sim(load_scenario(path), fast=True, dry_run=True).as_dict()
    assert summary["outcome"] == "dry_run"
    assert summary["setpoints_sent"] == 0  # not one SET_ATTITUDE_TARGET on the wire
    assert summary["released"] is False
    report = summary["dry_run"]
    assert report["setpoints_computed"] > 15 * 50 * 0.5  # it did compute, at the control rate
    assert [name for name, _ in summary["phases"]] == ["preflight", "track", "hold"]

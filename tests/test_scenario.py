"""Scenario files: the shipped ones load; bad ones are refused naming the key."""

from pathlib import Path

import pytest

from uavdrop.config import ConfigError
from uavdrop.sim.scenario import FAULT_KINDS, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_load(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.duration_s > 0
    assert all(f.kind in FAULT_KINDS for f in sc.faults)


def test_overrides_apply_and_seed_spreads_to_world(tmp_path: Path) -> None:
    sc = load_scenario(ROOT / "scenarios" / "calm-straight.toml")
    assert sc.config.sim.wind.gust_intensity_mps == 0.0
    a = load_scenario(None, seed=1).config.sim
    b = load_scenario(None, seed=2).config.sim
    assert (a.target.seed, a.wind.seed, a.camera.seed) != (
        b.target.seed,
        b.wind.seed,
        b.camera.seed,
    )
    assert load_scenario(None, seed=1).config.sim == a  # repeatable


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("duraton_s = 3", r"duraton_s: unknown key"),
        ("duration_s = -1", r"duration_s = -1: must be a number in \(0, 3600\]"),
        ("seed = 1.5", r"seed = 1.5: must be a non-negative integer"),
        ('[[faults]]\nt_s = 1\nkind = "meteor"', r"faults\[0\] kind = 'meteor': must be one of"),
        ('[[faults]]\nt_s = -1\nkind = "gust"', r"faults\[0\] t_s = -1: must be a time >= 0"),
        (
            '[[faults]]\nt_s = 1\nkind = "gust"\nspeeed = 3',
            r"faults\[0\]: unknown keys \['speeed'\]",
        ),
        ("[config.load]\nmass_kg = -2", r"(?s)\[config\] overrides.*\[load\] mass_kg = -2"),
        ("[config.loda]\nmass_kg = 2", r"loda: unknown key"),
    ],
    ids=[
        "unknown-key",
        "bad-duration",
        "bad-seed",
        "bad-fault-kind",
        "bad-fault-time",
        "bad-fault-param",
        "bad-override-value",
        "bad-override-section",
    ],
)
def test_bad_scenarios_refused(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=message):
        load_scenario(path)


def test_missing_scenario_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")

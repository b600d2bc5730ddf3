"""Configuration: the shipped file loads; each kind of bad file is refused with the key named."""

import tomllib
from pathlib import Path

import pytest

from uavdrop.cli import main
from uavdrop.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "config.toml"


def write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = SHIPPED.read_text()
    assert old in text, f"test needs {old!r} in config.toml"
    path = tmp_path / "config.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_shipped_config_loads_with_units_converted() -> None:
    cfg = load_config(SHIPPED)
    assert cfg.load.cable_length_m > 0
    assert cfg.vehicle.max_tilt_rad == pytest.approx(
        cfg.vehicle.max_tilt_deg * 3.141592653589793 / 180
    )
    assert isinstance(cfg.camera.distortion, tuple)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("mass_kg = 4.0", "mass_kg = 4.0\nmass_lb = 8.8", r"\[vehicle\] mass_lb: unknown key"),
        ("mass_kg = 4.0", 'mass_kg = "heavy"', r"\[vehicle\] mass_kg = 'heavy': must be a number"),
        (
            "mass_kg = 4.0",
            "mass_kg = -1.0",
            r"\[vehicle\] mass_kg = -1.0: out of range, allowed > 0",
        ),
        ("stages = 20", "stages = 20.5", r"\[nmpc\] stages = 20.5: must be an integer"),
        (
            'kind = "nmpc"',
            'kind = "lqr"',
            r"\[control\] kind = 'lqr': must be one of 'nmpc', 'pid'",
        ),
        ("p_C_B_m = [0.15, 0.0, -0.05]", "p_C_B_m = [0.15, 0.0]", r"p_C_B_m.*list of 3 numbers"),
        (
            "gripper_latency_s = 0.05",
            "gripper_latency_s = nan",
            r"\[release\] gripper_latency_s = nan: must be finite",
        ),
        ("[release]", "[releasee]", r"releasee: unknown key"),
        ("max_climb_mps = 1.5\n", "", r"\[vehicle.max_climb_mps\]: missing key"),
    ],
    ids=[
        "unknown-key",
        "wrong-type",
        "out-of-range",
        "int-not-float",
        "bad-choice",
        "short-vector",
        "not-finite",
        "misspelt-section",
        "missing-key",
    ],
)
def test_bad_file_names_the_key(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(write_variant(tmp_path, old, new))


def test_missing_section_is_named(tmp_path: Path) -> None:
    raw = SHIPPED.read_text()
    start = raw.index("[mission]")
    end = raw.index("[log]")
    path = tmp_path / "config.toml"
    path.write_text(raw[:start] + raw[end:])
    with pytest.raises(ConfigError, match=r"\[mission\]: missing section"):
        load_config(path)


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "config.toml"
    bad.write_text("[vehicle\nmass_kg = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "absent.toml")


def test_all_errors_reported_at_once(tmp_path: Path) -> None:
    path = write_variant(tmp_path, "mass_kg = 4.0", "mass_kg = -4.0\nwingspan_m = 2")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert "mass_kg = -4.0" in str(info.value) and "wingspan_m: unknown key" in str(info.value)


def test_overrides_merge_and_are_validated() -> None:
    cfg = load_config(SHIPPED, overrides={"load": {"mass_kg": 0.8}})
    assert cfg.load.mass_kg == 0.8
    assert cfg.load.cable_length_m == tomllib.loads(SHIPPED.read_text())["load"]["cable_length_m"]
    with pytest.raises(ConfigError, match=r"\[load\] mass_kg = 0.0: out of range"):
        load_config(SHIPPED, overrides={"load": {"mass_kg": 0.0}})


def test_cli_config_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(SHIPPED)]) == 0
    out = capsys.readouterr().out
    assert "[vehicle]" in out and "mass_kg = 4.0" in out
    bad = write_variant(tmp_path, "cable_length_m = 1.5", "cable_length_m = 0")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "[load] cable_length_m = 0" in err and "allowed > 0.1" in err

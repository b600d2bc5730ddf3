"""``uavdrop bench prediction``: the Bezier prediction of the simulated driver over fall times."""

from __future__ import annotations

import json

import pytest

from uavdrop import cli
from uavdrop.config import load_config
from uavdrop.lab.driver_bench import FALL_TIMES_S, DriverBench, bench_driver


@pytest.fixture(scope="module")
def result() -> dict[str, object]:
    return bench_driver(load_config(), DriverBench(drives=3, seed=1))


def test_the_true_velocity_misses_by_at_most_half_a_max_t_squared(result) -> None:
    """The driver accelerates at most 1 m/s^2, so extrapolating the true position at the true
    velocity is off by at most a T^2 / 2: 0.125 m at 0.5 s, 0.361 m at 0.85 s."""
    for fall in FALL_TIMES_S:
        f = result[f"fall_{fall:g}s"]
        assert 0.0 < f["oracle_p95_m"] <= 0.5 * 1.0 * fall * fall + 1e-9
    assert result["fall_0.5s"]["oracle_share_over_0p2m"] == 0.0


def test_the_prediction_error_grows_with_the_fall(result) -> None:
    p50 = [result[f"fall_{fall:g}s"]["p50_m"] for fall in FALL_TIMES_S]
    assert p50 == sorted(p50) and p50[0] > 0.0
    assert 0.0 < result["velocity_rms_mps"] < 0.5
    assert result["samples"] > 100


def test_cli_prints_json_and_refuses_no_drives(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "prediction", "--json", "--drives", "1"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["drives"] == 1 and "fall_0.5s" in printed
    assert cli.main(["bench", "prediction", "--drives", "0"]) == 2
    assert "--drives = 0" in capsys.readouterr().err
    assert cli.main(["bench", "prediction", "--config", "/nonexistent/config.toml"]) == 2
    assert "no such file" in capsys.readouterr().err

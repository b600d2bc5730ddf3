"""Identification of the tilt loops (``uavdrop identify``, :mod:`uavdrop.tools.identify_tilt`):
on the recorded SITL traces the fit lands on the firmware's documented defaults and explains
every trace; on a simulated identification flight against the shaping emulator it recovers the
emulator's own parameters."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from ident_rig import fly_plan

from uavdrop.app.ident_mission import identification_plan
from uavdrop.cli import main
from uavdrop.config import load_config
from uavdrop.log.reader import read_log
from uavdrop.model.traces import LARGE_PREFIXES
from uavdrop.tools.identify import AxisData, IdentifyError, extract_axes
from uavdrop.tools.identify_tilt import fit_tilt, log_segments, trace_segments

DATA = Path(__file__).resolve().parent / "data" / "sitl"


def test_ardupilot_traces_give_its_default_shaping() -> None:
    """ATC_INPUT_TC 0.15 s (gain 6.67 /s) and ATC_ACCEL_R_MAX 1100 deg/s^2 are the SITL's
    defaults (tests/data/sitl/ardupilot/meta.json); the fit finds them within 5 %."""
    fit = fit_tilt(trace_segments(DATA / "ardupilot"), "ardupilot")
    assert fit.loop.tilt_gain_ps == pytest.approx(1 / 0.15, rel=0.05)
    assert fit.loop.tilt_accel_max_dps2 == pytest.approx(1100.0, rel=0.05)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_fitted_loop_explains_every_trace(autopilot: str) -> None:
    """The issue's goal: >= 85 % on the large traces (20 deg steps, 25 deg reversals every
    0.25 s); the small steps and the chirp >= 90 %."""
    fit = fit_tilt(trace_segments(DATA / autopilot), autopilot)
    for name, score in fit.fits.items():
        assert score >= (0.85 if name.startswith(LARGE_PREFIXES) else 0.90), name


def test_px4_traces_give_a_rate_capped_p_loop() -> None:
    """PX4's form: a P gain near MC_ROLL_P (6.5 by default; SIH's rate loop makes it act
    lower), a rate cap within MC_ROLLRATE_MAX's 220 deg/s +- 15 %."""
    fit = fit_tilt(trace_segments(DATA / "px4"), "px4")
    assert 3.0 < fit.loop.tilt_gain_ps < 6.5
    assert fit.loop.tilt_rate_max_dps == pytest.approx(220.0, rel=0.15)


def test_shaping_emulator_flight_gives_back_its_parameters(tmp_path: Path) -> None:
    """The emulator shapes like ArduCopter ([sim.autopilot] input_tc_s 0.15, accel 1100
    deg/s^2, the vehicle 20 ms behind the target): identified from an identification flight's
    log, the loop comes back within 10 % (gain, acceleration) and 10 ms (lag)."""
    cfg = load_config(
        overrides={
            "sim": {
                "autopilot": {"boot_s": 0.0, "ekf_ready_s": 0.5, "land_speed_mps": 1.5},
                "render_camera": False,
                "wind": {"gust_intensity_mps": 0.0},
            },
            "estimation": {"source": "truth"},
        }
    )
    ap = cfg.sim.autopilot
    path = tmp_path / "shaped.mcap"
    outcome, _ = fly_plan(cfg, path, identification_plan(cfg, inputs="steps", repeats=1))
    assert outcome == "landed"
    fit = fit_tilt(log_segments(extract_axes(read_log(path))), "ardupilot")
    assert fit.loop.tilt_gain_ps == pytest.approx(1.0 / ap.input_tc_s, rel=0.1)
    assert fit.loop.tilt_accel_max_dps2 == pytest.approx(ap.accel_r_max_dps2, rel=0.1)
    assert fit.loop.tau_tilt_s == pytest.approx(ap.tau_tilt_s, abs=0.01)
    assert min(fit.fits.values()) > 0.9


def test_cli_identify_traces_reports_each_trace(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "px4.toml"
    assert main(["identify", "--traces", str(DATA / "px4"), "--json", "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["tilt"]["autopilot"] == "px4"  # from the folder's name
    assert set(report["tilt"]["fits"]) == {p.stem for p in (DATA / "px4").glob("*.csv")} - {
        "climb_steps",
        "yaw_step_30",
    }
    assert out.read_text().startswith("[vehicle.px4]")


def test_cli_identify_needs_one_source(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify"]) == 2
    assert "a flight log or --traces DIR" in capsys.readouterr().err


def test_a_setpoint_that_never_moves_is_refused() -> None:
    t = np.arange(0.0, 5.0, 0.02)
    flat = {"roll[0]": AxisData(t, np.zeros_like(t), t, np.full_like(t, math.radians(1.0)))}
    with pytest.raises(IdentifyError, match="never changes"):
        fit_tilt(flat, "ardupilot")

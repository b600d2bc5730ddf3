"""Each failsafe from a scenario fault: the phase the vehicle ends in, and no release where
there must be none. Fast mode, the default world; faults start while the vehicle tracks."""

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from uavdrop.sim.flight import fly_sim
from uavdrop.sim.scenario import load_scenario

FAULT_AT_S = 12.0  # tracking has started by then; the default seed releases at ~40 s


@dataclass(frozen=True)
class Case:
    faults: str
    outcome: str
    phase_before_end: str
    why: str
    config: str = ""


CASES = {
    "mavlink-loss-5s": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "mavlink_loss"\nduration_s = 5.0\n',
        "failsafe_landed",
        "failsafe",
        "MAVLink link lost",
    ),
    "loadcell-unplugged": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "loadcell_unplug"\nduration_s = 30.0\n',
        "landed",
        "return",
        "Arduino link lost",
    ),
    "camera-lost": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "camera_loss"\nduration_s = 60.0\n',
        "landed",
        "return",
        "target lost and not found again",
        "[config.mission]\nsearch_timeout_s = 5.0\n",
    ),
    "nmpc-failure": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "nmpc_failure"\nduration_s = 3.0\n',
        "failsafe_landed",
        "failsafe",
        "controller failed",
    ),
    "controller-overrun": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "nmpc_overrun"\nduration_s = 3.0\nextra_ms = 30\n',
        "failsafe_landed",
        "failsafe",
        "overran",
    ),
    "telemetry-nan": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "telemetry_nan"\nduration_s = 1.0\n',
        "failsafe_landed",
        "failsafe",
        "not finite",
    ),
    "position-jump-out-of-fence": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "position_jump"\noffset_m = [300.0, 0.0]\n',
        "landed",
        "return",
        "geofence",
    ),
    "pilot-takeover": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "pilot_takeover"\nmode = "LOITER"\n',
        "pilot_takeover",
        "failsafe",
        "pilot took over",
    ),
    # the autopilot's own failsafe (here a pilot) takes over while the link is cut: once the
    # link is back the application must hear a HEARTBEAT, see the takeover and hand off, not
    # command its own LAND (that would end in failsafe_landed)
    "takeover-during-link-loss": Case(
        f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "mavlink_loss"\nduration_s = 5.0\n'
        f'[[faults]]\nt_s = {FAULT_AT_S + 1.5}\nkind = "pilot_takeover"\nmode = "LOITER"\n',
        "pilot_takeover",
        "failsafe",
        "MAVLink link lost",
    ),
    "tilt-limit": Case(
        "", "failsafe_landed", "failsafe", "tilt", "[config.safety]\nmax_tilt_deg = 3.0\n"
    ),
}


def fly(tmp_path: Path, case: Case) -> dict[str, Any]:
    path = tmp_path / "scenario.toml"
    # truth estimation: frames are not needed, and faults on them act through the truth provider
    base = (
        "duration_s = 80.0\nseed = 1\n[config.sim]\nrender_camera = false\n"
        '[config.estimation]\nsource = "truth"\n'
    )
    path.write_text(base + case.config + case.faults)
    return fly_sim(load_scenario(path), fast=True).as_dict()


@pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
def test_fault_ends_in_the_expected_phase_without_release(tmp_path: Path, case: Case) -> None:
    summary = fly(tmp_path, case)
    phases = [name for name, _ in summary["phases"]]
    assert summary["outcome"] == case.outcome, (summary["failsafe_reason"], phases)
    assert case.phase_before_end in phases
    assert case.why in summary["failsafe_reason"] + summary["end_reason"], phases
    # no release once the fault began (one before it, with a fast controller, is legitimate)
    released_at = [t for name, t in summary["phases"] if name == "release"]
    assert all(t < FAULT_AT_S for t in released_at), released_at
    assert not summary["released"] or summary["release_time_s"] < FAULT_AT_S
    assert summary["sim_errors"] == []


def test_target_hidden_briefly_goes_back_to_search_then_tracks_again(tmp_path: Path) -> None:
    summary = fly(
        tmp_path,
        Case(
            f'[[faults]]\nt_s = {FAULT_AT_S}\nkind = "target_occluded"\nduration_s = 2.0\n',
            "landed",
            "search",
            "",
        ),
    )
    phases = [name for name, _ in summary["phases"]]
    first_track = phases.index("track")
    assert "search" in phases[first_track:]  # lost it ...
    assert "track" in phases[first_track + 1 :]  # ... and found it again
    assert summary["outcome"] == "landed"

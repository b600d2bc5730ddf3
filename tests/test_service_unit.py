"""The systemd unit's hardening: serial ports and cameras by group only, nothing else of /dev,
no capabilities; ``systemd-analyze security`` rates it (where systemd-analyze exists); the
real-time priorities the app asks for are within what the unit grants."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from uavdrop.config import load_config

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "uavdrop.service"


def settings() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_devices_by_group_only() -> None:
    s = settings()
    assert s["User"] == ["uavdrop"] and s["Group"] == ["uavdrop"]
    assert s["SupplementaryGroups"] == ["dialout video"]  # ttyACM/ttyUSB/ttyS: dialout; video
    assert s["DevicePolicy"] == ["closed"]
    allowed = [d.split()[0] for d in s["DeviceAllow"]]
    assert all(re.fullmatch(r"char-(ttyACM|ttyUSB|ttyS|ttyAMA|video4linux)", d) for d in allowed)


def test_no_privileges() -> None:
    s = settings()
    assert s["CapabilityBoundingSet"] == [""] and s["AmbientCapabilities"] == [""]
    assert s["NoNewPrivileges"] == ["yes"]
    assert s["ProtectSystem"] == ["strict"]
    assert "~@privileged @resources @mount @debug @cpu-emulation @obsolete" in s["SystemCallFilter"]


def test_real_time_priorities_are_granted_without_capabilities() -> None:
    s = settings()
    control = load_config().control
    assert control.sched_policy in ("fifo", "rr")
    assert int(s["LimitRTPRIO"][0]) >= control.sched_priority > control.image_priority
    assert s["RestrictRealtime"] == ["no"] and s["CPUSchedulingResetOnFork"] == ["yes"]
    assert "CPUSchedulingPolicy" not in s  # the app sets two levels itself, per thread
    assert -20 <= int(s["Nice"][0]) < 0
    # the deny list drops @resources; the scheduling calls come back after it, nothing else
    filters = s["SystemCallFilter"]
    allowed_again = filters[filters.index(next(f for f in filters if "@resources" in f)) + 1]
    calls = {"sched_setscheduler", "sched_getscheduler", "sched_getparam"}
    assert set(allowed_again.split()) == calls


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_rates_the_unit_ok() -> None:
    done = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(UNIT)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", done.stdout)
    assert found, done.stdout[-500:] + done.stderr[-500:]
    assert float(found.group(1)) <= 2.0 and found.group(2) == "OK"

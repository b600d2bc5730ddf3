"""The real-SITL harness (uavdrop.sim.sitl_process): start, readiness, the application's link,
stop, and the errors. Skipped, saying why, where the SITLs are absent (one SITL at a time: they
run in real time; ArduCopter's readiness takes ~45 s, PX4's ~5 s)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from uavdrop.sim.sitl_process import (
    ENV_VAR,
    SitlError,
    SitlKind,
    SitlProcess,
    claim_instance,
    instance_ports,
    sitl_dir,
    tcp_port_free,
    udp_port_free,
)

SITL = sitl_dir()
needs_sitl = pytest.mark.skipif(
    SITL is None, reason=f"no SITL folder (set ${ENV_VAR} or provide ../shared/sitl)"
)


def heartbeats(url: str, count: int, timeout_s: float) -> int:
    """How many autopilot heartbeats ``url`` gives within ``timeout_s`` (up to ``count``)."""
    conn = mavutil.mavlink_connection(url, source_system=246, dialect="ardupilotmega")
    try:
        n, deadline = 0, time.monotonic() + timeout_s
        while n < count and time.monotonic() < deadline:
            conn.mav.heartbeat_send(18, 8, 0, 0, 0)  # an onboard controller, as the app
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if msg is not None and msg.get_srcComponent() == 1:
                n += 1
        return n
    finally:
        conn.close()


def ports_free(kind: SitlKind, instance: int) -> bool:
    tcp, udp = instance_ports(kind, instance)
    return all(tcp_port_free(p) for p in tcp) and all(udp_port_free(p) for p in udp)


def wait_free(kind: SitlKind, instance: int, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not ports_free(kind, instance):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


@needs_sitl
@pytest.mark.parametrize(
    ("kind", "ready_s"), [("px4", 30.0), ("ardupilot", 90.0)], ids=["px4", "ardupilot"]
)
async def test_start_ready_answer_stop(kind: SitlKind, ready_s: float) -> None:
    sitl = SitlProcess(kind, ready_timeout_s=ready_s)
    async with sitl:
        assert sitl.readiness is not None and sitl.readiness.ready_s < ready_s
        assert sitl.readiness.autopilot_version.get("flight_sw_version")
        assert sitl.console_log.stat().st_size > 0
        # the application's link is free and answers (the check used the other one)
        assert heartbeats(sitl.url, 2, 6.0) == 2
        pgid, instance = sitl.pid, sitl.instance
    assert not sitl.group_alive(), f"process group {pgid} still has members"
    assert not sitl.running()
    assert wait_free(kind, instance), f"{kind} instance {instance}'s ports still bound"


@needs_sitl
def test_an_exception_inside_with_still_ends_the_group() -> None:
    sitl = SitlProcess("px4", ready_timeout_s=None)
    with pytest.raises(RuntimeError, match="boom"), sitl:
        assert sitl.running() and sitl.group_alive()
        raise RuntimeError("boom")
    assert not sitl.group_alive() and not sitl.running()


def test_claims_take_different_instances() -> None:
    """Two claims (as two processes would make) get different N; closing frees the first."""
    n1, fd1 = claim_instance("px4")
    try:
        n2, fd2 = claim_instance("px4")
        os.close(fd2)
        assert n2 > n1
    finally:
        os.close(fd1)
    n3, fd3 = claim_instance("px4")
    os.close(fd3)
    assert n3 == n1


def test_missing_binary_gives_a_useful_error(tmp_path: Path) -> None:
    src = SITL if SITL is not None else None
    if src is None or not (src / "start-arducopter").is_file():
        # a start script of the same shape, without its binary
        (tmp_path / "start-arducopter").write_text(
            '#!/usr/bin/env bash\nexec "$(dirname "$0")/ardupilot/arducopter" "$@"\n'
        )
    else:
        shutil.copy(src / "start-arducopter", tmp_path / "start-arducopter")
    (tmp_path / "start-arducopter").chmod(0o755)
    sitl = SitlProcess("ardupilot", sitl_path=tmp_path)
    with pytest.raises(SitlError, match="exited with code") as info:
        sitl.start(start_timeout_s=10.0)
    assert "arducopter" in str(info.value) and "console" in str(info.value)
    assert not sitl.running()


def test_no_start_script(tmp_path: Path) -> None:
    with pytest.raises(SitlError, match="no start-px4 in"):
        SitlProcess("px4", sitl_path=tmp_path).start()


def test_sitl_dir_from_env_and_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "start-px4").write_text("#!/bin/sh\n")
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert sitl_dir("/nonexistent") == tmp_path.resolve()
    monkeypatch.delenv(ENV_VAR)
    assert sitl_dir(str(tmp_path)) == tmp_path.resolve()
    assert sitl_dir(str(tmp_path / "missing")) is None
    assert sitl_dir() == SITL

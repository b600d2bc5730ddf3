"""--sitl: the application flies an external autopilot process (here the simulated ArduPilot
served by ``uavdrop sim autopilot --listen``), with load, target, camera and Arduino simulated
on the companion's side and driven by the motion the autopilot reports."""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from uavdrop.cli import main

ROOT = Path(__file__).resolve().parent.parent


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_fly_against_a_separate_autopilot_process(tmp_path: Path) -> None:
    port = free_udp_port()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uavdrop.cli",
            "--log-level",
            "warning",
            "sim",
            "autopilot",
            "--listen",
            f"udpin:127.0.0.1:{port}",
        ],
        cwd=ROOT,
    )
    try:
        time.sleep(1.5)  # let it bind
        scenario = tmp_path / "sitl.toml"
        scenario.write_text(
            '[config.estimation]\nsource = "truth"\n[config.sim]\nrender_camera = false\n'
        )
        out = tmp_path / "run"
        code = main(
            [
                "fly",
                "mission",
                "--sitl",
                f"udpout:127.0.0.1:{port}",
                "--scenario",
                str(scenario),
                "--no-log",
                "--out",
                str(out),
            ]
        )
    finally:
        server.terminate()
        server.wait(timeout=10)
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["outcome"] == "landed", summary["failsafe_reason"]
    assert summary["sitl_messages"] > 500  # the world was driven by the autopilot's telemetry
    names = [name for name, _ in summary["phases"]]
    assert names[:3] == ["preflight", "arm", "takeoff"] and names[-1] == "landed"


def test_sitl_is_real_time_only(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["fly", "mission", "--sitl", "udpout:127.0.0.1:9", "--fast"]) == 2
    assert "--sitl runs in real time" in capsys.readouterr().err

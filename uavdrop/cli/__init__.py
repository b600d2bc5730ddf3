"""The ``uavdrop`` command line: ``config check``, ``fly mission``, ``sim autopilot``.

Exit codes: 0 success, 1 a flight that did not end as planned, 2 bad configuration or
arguments (nothing flew).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uavdrop.cli import log as log_commands
from uavdrop.cli import tools as tool_commands
from uavdrop.config import Config, ConfigError, consistency, describe, load_config
from uavdrop.log.console import configure_logging

if TYPE_CHECKING:
    from uavdrop.sim.scenario import Scenario

EXIT_OK = 0
EXIT_FLIGHT_FAILED = 1
EXIT_BAD_INPUT = 2

SITL_KINDS = ("ardupilot", "px4")
"""the real autopilots ``--sitl`` starts (uavdrop/sim/sitl_process.py)"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavdrop", description=__doc__)
    p.add_argument("--log-level", default="info", help="debug, info, warning, error")
    sub = p.add_subparsers(dest="command", required=True)

    config = sub.add_parser("config", help="configuration tools")
    config_sub = config.add_subparsers(dest="config_command", required=True)
    check = config_sub.add_parser("check", help="validate a config file and print it resolved")
    check.add_argument("path", nargs="?", type=Path, help="config.toml (default: ./config.toml)")

    fly = sub.add_parser("fly", help="fly a mission")
    fly_sub = fly.add_subparsers(dest="fly_command", required=True)
    mission = fly_sub.add_parser("mission", help="arm, take off, fly the mission, land")
    mission.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    mission.add_argument("--sim", action="store_true", help="fly the simulated world")
    mission.add_argument(
        "--sitl",
        metavar="KIND|URL",
        help="fly a real SITL's vehicle with the simulated load, target, camera and Arduino "
        "(implies --sim, real time): 'ardupilot' or 'px4' starts a fresh one and ends it after "
        "the flight (docs/sitl.md), a URL (e.g. tcp:127.0.0.1:5760) flies one already running",
    )
    mission.add_argument("--fast", action="store_true", help="with --sim: virtual clock, no wait")
    mission.add_argument("--out", type=Path, help="folder for summary.json (default: [log] dir)")
    mission.add_argument(
        "--scenario", type=Path, help="with --sim: scenario TOML (docs/scenarios.md)"
    )
    mission.add_argument("--seed", type=int, help="with --sim: seed, overriding the scenario's")
    mission.add_argument(
        "--log", type=Path, help="MCAP flight log to write (default: OUT/flight.mcap)"
    )
    mission.add_argument("--no-log", action="store_true", help="write no flight log")
    mission.add_argument(
        "--dry-run",
        action="store_true",
        help="connect, estimate, predict and solve; send no setpoint, never open the gripper",
    )
    mission.add_argument(
        "--identify",
        action="store_true",
        help="fly the identification steps of `uavdrop identify --plan` instead, then land",
    )

    sim = sub.add_parser("sim", help="simulator components")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    ap = sim_sub.add_parser("autopilot", help="serve the simulated ArduPilot over MAVLink")
    ap.add_argument("--listen", default="udpin:127.0.0.1:14550", help="URL to serve on")
    ap.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")

    campaign = sub.add_parser(
        "campaign", help="Monte Carlo campaign of randomized simulated flights (fast mode)"
    )
    campaign.add_argument("--runs", type=int, help="number of randomized flights (default 20)")
    campaign.add_argument("--seed", type=int, help="campaign seed (runs' seeds derive; default 0)")
    campaign.add_argument("--controller", choices=("nmpc", "pid"), help="overrides [control] kind")
    campaign.add_argument("--scenario", type=Path, help="base scenario TOML (docs/scenarios.md)")
    campaign.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    campaign.add_argument("--jobs", type=int, help="worker processes (default: all cores)")
    campaign.add_argument(
        "--sitl",
        choices=SITL_KINDS,
        help="fly each run in real time against a fresh real SITL (docs/sitl.md)",
    )
    campaign.add_argument("--json", action="store_true", help="print campaign.json on stdout")
    campaign.add_argument(
        "--out", type=Path, help="result folder (default: [log] dir/campaign-<controller>-seed<S>)"
    )
    campaign.add_argument(
        "--logs",
        action="store_true",
        help="write each run's summary.json and MCAP flight log (flight.mcap) in DIR/runs/<seed>/",
    )
    campaign.add_argument(
        "--cluster",
        metavar="tcp://HOST:PORT",
        help="fly on the Dask scheduler there (default: [campaign] cluster; empty: this machine)",
    )
    campaign.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="finish the campaign in DIR (its --out): fly only the runs without a result there",
    )
    campaign.add_argument(
        "--faults", action="store_true", help="fly the fault catalogue (docs/reliability.md)"
    )
    campaign.add_argument(
        "--runs-per-fault",
        type=int,
        help="with --faults: seeded worlds per fault (default 10; with --sitl 3)",
    )
    campaign.add_argument(
        "--only",
        metavar="FAULT[,FAULT]",
        help="with --sitl and --faults: fly only these faults of the SITL catalogue",
    )

    bench = sub.add_parser("bench", help="benchmarks (wall time: run them on an idle machine)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    bench_est = bench_sub.add_parser(
        "estimation", help="camera pipeline vs the simulator's truth on a fast flight"
    )
    bench_est.add_argument("--scenario", type=Path, help="scenario TOML (default: config only)")
    bench_est.add_argument("--seed", type=int, help="seed, overriding the scenario's")
    bench_est.add_argument("--duration", type=float, default=40.0, help="tracking time [s]")
    bench_est.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_nmpc = bench_sub.add_parser(
        "nmpc", help="NMPC solve times and cost gap over a fast simulated flight, N = 20 and 40"
    )
    bench_nmpc.add_argument("--json", action="store_true", help="print JSON instead of a table")
    bench_nmpc.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    bench_nmpc.add_argument("--seed", type=int, help="seed of the default scenario (default 0)")
    bench_nmpc.add_argument("--duration", type=float, help="longest tracking time [s]")
    bench_nmpc.add_argument(
        "--gap-samples", type=int, default=20, help="states re-solved by ipopt for the cost gap"
    )
    bench_perc = bench_sub.add_parser(
        "perception", help="classical vs CNN detectors on held-out rendered frames, one core"
    )
    bench_perc.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_perc.add_argument("--sequences", type=int, default=12, help="held-out sequences")
    bench_perc.add_argument("--frames", type=int, default=30, help="frames per sequence (30 Hz)")
    bench_perc.add_argument("--seed", type=int, default=2024, help="seed of the held-out scenes")
    bench_pred = bench_sub.add_parser(
        "prediction", help="Bezier prediction of the simulated driver over fall times (no timing)"
    )
    bench_pred.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_pred.add_argument("--drives", type=int, default=60, help="random drives of 40 s")
    bench_pred.add_argument("--seed", type=int, default=0, help="seed of the drives and noise")
    bench_pred.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    bench_ap = bench_sub.add_parser(
        "autopilot", help="emulators' and the NMPC model's fit to the recorded SITL traces"
    )
    bench_ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    bench_ap.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    bench_fuzz = bench_sub.add_parser(
        "fuzz", help="fuzz the Arduino line parser and the MAVLink intake (hypothesis)"
    )
    bench_fuzz.add_argument("--inputs", type=int, default=1_000_000, help="inputs per target")
    bench_fuzz.add_argument(
        "--target", choices=("arduino", "mavlink", "both"), default="both", help="which intake"
    )
    bench_fuzz.add_argument(
        "--limit-ms", type=float, default=1000.0, help="per-input time limit: a hang beyond"
    )
    bench_fuzz.add_argument("--seed", type=int, default=0, help="hypothesis seed")
    bench_fuzz.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_sim = bench_sub.add_parser(
        "sim", help="simulated seconds per CPU second in fast mode, truth and camera pipelines"
    )
    bench_sim.add_argument("--scenario", type=Path, help="scenario TOML (default: config only)")
    bench_sim.add_argument("--seed", type=int, default=0, help="seed of the flights")
    bench_sim.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_rt = bench_sub.add_parser(
        "realtime", help="one real-time --sim flight: control jitter, frame latency, telemetry gaps"
    )
    bench_rt.add_argument("--hog", type=int, default=0, help="busy processes beside the flight")
    bench_rt.add_argument("--seed", type=int, default=0, help="seed of the simulated world")
    bench_rt.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    bench_rt.add_argument("--json", action="store_true", help="print JSON instead of lines")
    bench_kill = bench_sub.add_parser(
        "durability", help="SIGKILL simulated flights at random moments; what the log kept"
    )
    bench_kill.add_argument("--kills", type=int, default=20, help="flights to kill")
    bench_kill.add_argument("--seed", type=int, default=0, help="seed of the kill times")
    bench_kill.add_argument("--json", action="store_true", help="print JSON instead of lines")
    log_commands.add_parsers(sub)
    tool_commands.add_parsers(sub)
    return p


def _load(path: Path | None) -> Config:
    return load_config(path)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``uavdrop`` console script."""
    args = _parser().parse_args(argv)
    configure_logging(args.log_level)
    try:
        if args.command == "config":
            cfg = _load(args.path)
            print("\n".join(describe(cfg)))
            warned = consistency(cfg)[1]
            for message in warned:
                print(f"# warning: {message}", file=sys.stderr)
            verdict = f"OK, {len(warned)} warning(s)" if warned else "OK"
            print(f"# {args.path or 'config.toml'}: {verdict}", file=sys.stderr)
            return EXIT_OK
        if args.command == "fly":
            return _fly(args)
        if args.command == "sim":
            from uavdrop.sim.autopilot import serve_autopilot

            kind = args.listen.split(":", 1)[0]
            if kind not in ("udpin", "udp", "tcpin"):
                print(
                    f"uavdrop: sim autopilot --listen {args.listen}: {kind}: connects out instead "
                    "of serving; give a URL to listen on: udpin:HOST:PORT or tcpin:HOST:PORT",
                    file=sys.stderr,
                )
                return EXIT_BAD_INPUT
            asyncio.run(serve_autopilot(args.listen, _load(args.config)))
            return EXIT_OK
        if args.command in log_commands.COMMANDS:
            return log_commands.run(args)
        if args.command in tool_commands.COMMANDS:
            return tool_commands.run(args)
        if args.command == "campaign" and args.only and not (args.faults and args.sitl):
            print("uavdrop: --only needs --sitl and --faults", file=sys.stderr)
            return EXIT_BAD_INPUT
        if args.command == "campaign" and args.faults:
            if args.cluster is not None or args.resume is not None:
                print(
                    "uavdrop: --faults flies on this machine; drop --cluster and --resume "
                    "(an interrupted fault campaign resumes in its --out)",
                    file=sys.stderr,
                )
                return EXIT_BAD_INPUT
            if args.sitl:  # real time, one SITL at a time: fewer runs by default
                from uavdrop.lab.sitl_fault_campaign import main as sitl_fault_main

                args.runs_per_fault = 3 if args.runs_per_fault is None else args.runs_per_fault
                return sitl_fault_main(args)
            from uavdrop.lab.fault_campaign import main as fault_campaign_main

            args.runs_per_fault = 10 if args.runs_per_fault is None else args.runs_per_fault
            args.seed = 0 if args.seed is None else args.seed
            return fault_campaign_main(args)
        if args.command == "campaign" and args.sitl:
            from uavdrop.lab.sitl_campaign import main as sitl_campaign_main

            return sitl_campaign_main(args)
        if args.command == "campaign":
            from uavdrop.lab.campaign import main as campaign_main

            return campaign_main(args)
        if args.command == "bench":
            return _bench(args)
    except ConfigError as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_OK
    return EXIT_BAD_INPUT  # pragma: no cover - argparse requires a command


def _bench(args: argparse.Namespace) -> int:
    if args.bench_command == "estimation":
        from uavdrop.lab.estimation_bench import bench_estimation, print_report

        print_report(bench_estimation(args.scenario, args.seed, args.duration), args.json)
        return EXIT_OK
    if args.bench_command == "perception":
        from uavdrop.lab.perception_heldout import bench_perception
        from uavdrop.lab.perception_heldout import print_report as print_perception

        result = bench_perception(args.sequences, args.frames, args.seed)
        print_perception(result, args.json)
        return EXIT_OK
    if args.bench_command == "nmpc":
        from uavdrop.lab.nmpc_bench import main as bench_nmpc_main

        return bench_nmpc_main(
            as_json=args.json,
            config_path=args.config,
            seed=args.seed,
            duration_s=args.duration,
            gap_samples=args.gap_samples,
        )
    if args.bench_command == "prediction":
        from uavdrop.lab.driver_bench import main as bench_prediction_main

        if args.drives < 1:
            print(f"uavdrop: --drives = {args.drives}: give at least 1 drive", file=sys.stderr)
            return EXIT_BAD_INPUT
        return bench_prediction_main(
            as_json=args.json, drives=args.drives, seed=args.seed, config_path=args.config
        )
    if args.bench_command == "sim":
        from uavdrop.lab.sim_bench import bench_sim
        from uavdrop.lab.sim_bench import print_report as print_sim

        print_sim(bench_sim(args.scenario, args.seed), args.json)
        return EXIT_OK
    if args.bench_command == "realtime":
        from uavdrop.lab.realtime_bench import main as realtime_main

        return realtime_main(
            seed=args.seed, hog=args.hog, config_path=args.config, as_json=args.json
        )
    if args.bench_command == "autopilot":
        from uavdrop.lab.autopilot_bench import main as bench_autopilot_main

        return bench_autopilot_main(as_json=args.json, config_path=args.config)
    if args.bench_command == "durability":
        from uavdrop.lab.durability import main as durability_main

        return durability_main(args)
    if args.bench_command == "fuzz":
        from uavdrop.lab.fuzz import main as fuzz_main

        return fuzz_main(args)
    return EXIT_BAD_INPUT  # pragma: no cover - argparse requires a bench


def _fly(args: argparse.Namespace) -> int:
    from uavdrop.app.flight import fly_real
    from uavdrop.sim.flight import fly_sim
    from uavdrop.sim.scenario import load_scenario

    if args.sitl:
        if args.fast:
            print("uavdrop: --sitl runs in real time; drop --fast", file=sys.stderr)
            return EXIT_BAD_INPUT
        args.sim = True
    for flag in ("fast", "scenario", "seed"):
        if getattr(args, flag) not in (None, False) and not args.sim:
            print(
                f"uavdrop: --{flag} needs --sim (it describes the simulated world)", file=sys.stderr
            )
            return EXIT_BAD_INPUT
    if args.identify and args.dry_run:
        print("uavdrop: --identify flies steps; it cannot be a --dry-run", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.seed is not None and args.seed < 0:
        print(f"uavdrop: --seed {args.seed}: must be a non-negative integer", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.sim:
        from uavdrop.sim.firmware_drive import board_problem

        scenario = load_scenario(args.scenario, args.config, seed=args.seed)
        cfg = scenario.config
        problem = board_problem(cfg.sim, (f.kind for f in scenario.faults), fast=args.fast)
        if problem is not None:
            print(f"uavdrop: {problem}", file=sys.stderr)
            return EXIT_BAD_INPUT
    else:
        cfg = _load(args.config)
    out = args.out or Path(cfg.log.dir)
    log_path = None if args.no_log else (args.log or out / "flight.mcap")
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    if args.sim:
        from uavdrop.sim.sitl_process import SitlError

        # --sitl ardupilot|px4 starts a fresh SITL for the flight; a URL (or none) flies as given
        sitl: AbstractContextManager[tuple[Scenario, str | None]] = nullcontext(
            (scenario, args.sitl)
        )
        if args.sitl in SITL_KINDS:
            from uavdrop.lab.sitl_campaign import fresh_sitl

            sitl = fresh_sitl(args.sitl, scenario)
        try:
            with sitl as (world, url):
                summary = fly_sim(
                    world,
                    fast=args.fast,
                    dry_run=args.dry_run,
                    log_path=log_path,
                    identify=args.identify,
                    sitl_url=url,
                )
        except SitlError as exc:
            print(f"uavdrop: --sitl {args.sitl}: {exc}", file=sys.stderr)
            return EXIT_FLIGHT_FAILED
    else:
        summary = fly_real(cfg, dry_run=args.dry_run, log_path=log_path, identify=args.identify)
    out.mkdir(parents=True, exist_ok=True)
    data = summary.as_dict()
    (out / "summary.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    phases = " → ".join(f"{name}@{t:.1f}s" for name, t in summary.phases)
    print(f"outcome: {summary.outcome}")
    print(f"phases: {phases}")
    print(
        f"sim time {summary.sim_time_s:.1f} s, wall time {summary.wall_time_s:.1f} s, "
        f"setpoints sent {summary.setpoints_sent}, link errors {summary.link_errors}"
    )
    if summary.failsafe_reason:
        print(f"failsafe: {summary.failsafe_reason}")
    if "released" in data:
        print(_release_line(data))
    print(f"summary: {out / 'summary.json'}")
    if log_path is not None:
        print(f"flight log: {log_path}  (uavdrop plot {log_path})")
    if "dry_run" in data:
        print(f"dry run: {data['dry_run']}")
    return EXIT_OK if summary.outcome in ("landed", "dry_run") else EXIT_FLIGHT_FAILED


def _release_line(data: dict[str, Any]) -> str:
    """One line on the release, the touchdown and the swing, for the human summary."""
    if data["released"]:
        miss = data["miss_distance_m"]
        where = "in" if data["landed_in_box"] else "outside"
        touchdown = (
            "no touchdown recorded"
            if miss is None
            else f"landed {miss:.2f} m from the box centre ({where} the box)"
        )
        release = f"released at {data['release_time_s']} s, {touchdown}"
    else:
        release = "no release"
    return (
        f"{release}; max load angle {data['max_load_angle_deg']:.1f} deg, tracking RMS "
        f"{data['tracking_rms_m']} m, target peak {data['target_speed_max_mps']:.2f} m/s, "
        f"slack events {data['slack_events']}"
    )


if __name__ == "__main__":
    sys.exit(main())

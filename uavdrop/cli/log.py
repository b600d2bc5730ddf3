"""The ``uavdrop plot`` and ``uavdrop replay`` subcommands (registered by ``uavdrop.cli``).

Exit codes as the CLI's: 0 done, 2 an unreadable log or configuration (nothing was made).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from uavdrop.config import ConfigError, load_config

if TYPE_CHECKING:  # the log modules load NumPy, MCAP and Matplotlib: only when a command runs
    from uavdrop.log.reader import FlightLog

EXIT_OK = 0
EXIT_BAD_INPUT = 2
COMMANDS = ("plot", "replay")
"""the subcommands :func:`run` handles"""


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``plot`` and ``replay`` to the CLI's subcommands."""
    plot = sub.add_parser("plot", help="PNG figures of a flight log (cf. the paper's Fig. 4, 5)")
    plot.add_argument("log", type=Path, help="flight log (.mcap)")
    plot.add_argument("--out", type=Path, help="folder for the PNGs (default: LOG without .mcap)")
    replay = sub.add_parser(
        "replay",
        help="re-run perception (on recorded frames), prediction, release check and load UKF",
    )
    replay.add_argument("log", type=Path, help="flight log (.mcap)")
    replay.add_argument(
        "--config", type=Path, help="config.toml to replay with (default: the recorded one)"
    )
    replay.add_argument(
        "--detector",
        choices=("classical", "cnn"),
        help="detectors to run on the recorded frames (default: the configuration's)",
    )
    replay.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    """Run ``args.command`` (one of :data:`COMMANDS`)."""
    from uavdrop.log.reader import LogError, read_log

    try:
        log = read_log(args.log)
        if args.command == "plot":
            return _plot(args, log)
        return _replay(args, log)
    except (LogError, ConfigError) as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _warn_incomplete(log: FlightLog) -> None:
    if not log.complete:
        print(f"uavdrop: {log.path}: {log.problem}; using what was recorded", file=sys.stderr)
    if log.bad_chunks:
        print(f"uavdrop: {log.path}: {log.bad_chunks} corrupt chunks skipped", file=sys.stderr)


def _plot(args: argparse.Namespace, log: FlightLog) -> int:
    from uavdrop.tools.plots import plot_flight

    _warn_incomplete(log)
    out = args.out or args.log.with_suffix("")
    written = plot_flight(log, out)
    if not written:
        print(f"uavdrop: {args.log}: no topic to plot (no /vehicle, /load or /release_check)")
        return EXIT_BAD_INPUT
    for path in written:
        print(path)
    return EXIT_OK


def _replay(args: argparse.Namespace, log: FlightLog) -> int:
    from uavdrop.tools.replay import replay

    _warn_incomplete(log)
    cfg = load_config(args.config) if args.config else None
    report = replay(log, cfg, detector=args.detector)
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print("\n".join(report.lines()))
    return EXIT_OK

"""The ``uavdrop identify`` and ``uavdrop calibrate`` subcommands (registered by ``uavdrop.cli``).

Exit codes as the CLI's: 0 done, 1 a calibration the board did not store, 2 bad input (an
unreadable log or images, a bad configuration or argument).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uavdrop.config import ConfigError, load_config

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
COMMANDS = ("identify",)
"""the subcommands :func:`run` handles"""


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``identify`` to the CLI's subcommands."""
    ident = sub.add_parser(
        "identify", help="fit the inner loops of Eq. 7-8 (K, tau, dead time) from a flight log"
    )
    ident.add_argument("log", type=Path, nargs="?", help="flight log (.mcap) of the plan's steps")
    ident.add_argument("--plan", action="store_true", help="print the step plan and exit")
    ident.add_argument("--json", action="store_true", help="print the fits as JSON")
    ident.add_argument(
        "--out", type=Path, help="config fragment to write (default: LOG with .vehicle.toml)"
    )
    ident.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")


def run(args: argparse.Namespace) -> int:
    """Run ``args.command`` (one of :data:`COMMANDS`)."""
    try:
        return _identify(args)
    except ConfigError as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _identify(args: argparse.Namespace) -> int:
    from uavdrop.log.reader import LogError, read_log
    from uavdrop.tools.ident_mission import identification_plan, plan_lines
    from uavdrop.tools.identify import IdentifyError, config_fragment, identify, report_lines

    if args.plan:
        print("\n".join(plan_lines(identification_plan(load_config(args.config)))))
        print("fly it with: uavdrop fly mission --identify  (then: uavdrop identify LOG)")
        return EXIT_OK
    if args.log is None:
        print("uavdrop: identify needs a flight log (or --plan)", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        fits = identify(read_log(args.log))
    except (LogError, IdentifyError) as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = args.out or args.log.with_suffix(".vehicle.toml")
    out.write_text(config_fragment(fits, str(args.log)), encoding="utf-8")
    if args.json:
        data = {axis: fit.as_dict() for axis, fit in fits.items()}
        print(json.dumps({"fits": data, "fragment": str(out)}, indent=2))
    else:
        print("\n".join(report_lines(fits)))
        print(f"config fragment: {out}  (copy its [vehicle] keys into config.toml)")
    return EXIT_OK

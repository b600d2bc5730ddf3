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
COMMANDS = ("identify", "calibrate")
"""the subcommands :func:`run` handles"""


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``identify`` and ``calibrate`` to the CLI's subcommands."""
    ident = sub.add_parser(
        "identify",
        help="fit the autopilot's loops (the tilt loops, yaw and climb of Eq. 7-8) from a "
        "flight log or recorded SITL traces",
    )
    ident.add_argument(
        "log", type=Path, nargs="?", help="flight log (.mcap) of the plan's steps or chirps"
    )
    ident.add_argument(
        "--traces",
        type=Path,
        metavar="DIR",
        help="fit the tilt loops to the roll/pitch traces of DIR (e.g. tests/data/sitl/px4) "
        "instead of a log",
    )
    ident.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        help="the tilt loops' form (default: the name of --traces DIR, else [links] autopilot)",
    )
    ident.add_argument("--plan", action="store_true", help="print the step/chirp plan and exit")
    ident.add_argument(
        "--inputs",
        choices=("steps", "chirps", "both"),
        help="with --plan: the plan's inputs (default: [mission] identify_inputs, which "
        "`fly mission --identify` flies)",
    )
    ident.add_argument("--json", action="store_true", help="print the fits as JSON")
    ident.add_argument(
        "--out", type=Path, help="config fragment to write (default: LOG with .vehicle.toml)"
    )
    ident.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")

    cal = sub.add_parser("calibrate", help="camera, camera mount and load-cell calibration")
    cal_sub = cal.add_subparsers(dest="calibrate_command", required=True)
    camera = cal_sub.add_parser("camera", help="intrinsics and distortion from checkerboards")
    camera.add_argument("images", type=Path, nargs="+", help="checkerboard images")
    camera.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    camera.add_argument("--square", type=float, default=0.025, help="square side [m]")
    camera.add_argument("--out", type=Path, default=Path("camera.toml"), help="fragment to write")
    mount = cal_sub.add_parser(
        "mount", help="camera-to-body rotation from images of the load hanging at rest"
    )
    mount.add_argument("images", type=Path, nargs="+", help="images of the load at rest")
    mount.add_argument(
        "--attitude",
        type=Path,
        required=True,
        help="CSV: image,roll_deg,pitch_deg,yaw_deg (the autopilot's ENU/FLU attitude per image)",
    )
    mount.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    mount.add_argument("--out", type=Path, default=Path("mount.toml"), help="fragment to write")
    demo = cal_sub.add_parser(
        "mount-demo",
        help="write rendered views of the load at rest + attitude CSV to try `calibrate mount`",
    )
    demo.add_argument("dir", type=Path, help="folder to write rest_NN.png and attitude.csv into")
    demo.add_argument(
        "--mount-deg",
        type=float,
        nargs=3,
        default=(2.0, -3.0, 4.0),
        metavar=("ROLL", "PITCH", "YAW"),
        help="the camera mount the views are rendered with [deg] (default 2 -3 4)",
    )
    demo.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")
    cell = cal_sub.add_parser("loadcell", help="tare and scale, stored in the board's EEPROM")
    cell.add_argument("--port", required=True, help="the Arduino's serial port (or pty)")
    cell.add_argument("--known-mass", type=float, help="the calibration mass [kg]")
    cell.add_argument("--samples", type=int, default=80, help="samples per reading (80 Hz)")
    only = cell.add_mutually_exclusive_group()
    only.add_argument("--tare-only", action="store_true", help="set the zero, keep the scale")
    only.add_argument("--scale-only", action="store_true", help="set the scale, keep the zero")
    cell.add_argument(
        "--yes", action="store_true", help="no prompts: the cell is already as asked (scripts)"
    )
    cell.add_argument("--config", type=Path, help="config.toml (default: ./config.toml)")


def run(args: argparse.Namespace) -> int:
    """Run ``args.command`` (one of :data:`COMMANDS`)."""
    from uavdrop.tools.calibrate import CalibrationError
    from uavdrop.tools.loadcell import LoadcellError

    try:
        if args.command == "identify":
            return _identify(args)
        if args.calibrate_command == "camera":
            return _calibrate_camera(args)
        if args.calibrate_command == "mount":
            return _calibrate_mount(args)
        if args.calibrate_command == "mount-demo":
            return _mount_demo(args)
        return _calibrate_loadcell(args)
    except LoadcellError as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (ConfigError, CalibrationError) as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _identify(args: argparse.Namespace) -> int:
    from uavdrop.app.ident_mission import identification_plan, plan_lines
    from uavdrop.log.reader import LogError, read_log
    from uavdrop.tools.identify import (
        AxisFit,
        IdentifyError,
        config_fragment,
        extract_axes,
        identify,
        report_lines,
    )
    from uavdrop.tools.identify_tilt import FREE, fit_tilt, log_segments, trace_segments
    from uavdrop.tools.identify_tilt import fragment_lines as tilt_fragment_lines
    from uavdrop.tools.identify_tilt import report_lines as tilt_report_lines

    if args.plan:
        cfg = load_config(args.config)
        inputs = args.inputs or cfg.mission.identify_inputs
        print("\n".join(plan_lines(identification_plan(cfg, inputs=inputs))))
        if inputs != cfg.mission.identify_inputs:
            print(f'to fly it set [mission] identify_inputs = "{inputs}" in config.toml')
        print("fly it with: uavdrop fly mission --identify  (then: uavdrop identify LOG)")
        return EXIT_OK
    if (args.log is None) == (args.traces is None):
        print("uavdrop: identify needs a flight log or --traces DIR (or --plan)", file=sys.stderr)
        return EXIT_BAD_INPUT
    cfg = load_config(args.config)
    source = args.traces or args.log
    autopilot = args.autopilot or (
        args.traces.name if args.traces and args.traces.name in FREE else cfg.links.autopilot
    )
    try:
        if args.traces is not None:
            fits: dict[str, AxisFit] = {}
            tilt = fit_tilt(trace_segments(args.traces), autopilot)
        else:
            log = read_log(args.log)
            fits = identify(log)
            tilt = fit_tilt(log_segments(extract_axes(log)), autopilot)
    except (LogError, IdentifyError, FileNotFoundError) as exc:
        print(f"uavdrop: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = args.out or (
        args.log.with_suffix(".vehicle.toml") if args.log else Path(f"{autopilot}.vehicle.toml")
    )
    fragment = config_fragment(fits, str(source)) if fits else ""
    fragment += "\n".join(tilt_fragment_lines(tilt)) + "\n"
    out.write_text(fragment, encoding="utf-8")
    if args.json:
        data = {axis: fit.as_dict() for axis, fit in fits.items()}
        print(json.dumps({"fits": data, "tilt": tilt.as_dict(), "fragment": str(out)}, indent=2))
    else:
        if fits:
            print("\n".join(report_lines(fits)))
        print("\n".join(tilt_report_lines(tilt)))
        print(f"config fragment: {out}  (copy its tables' keys into config.toml)")
    return EXIT_OK


def _board(text: str) -> tuple[int, int]:
    from uavdrop.tools.calibrate import CalibrationError

    cols, _, rows = text.lower().partition("x")
    if not (cols.isdigit() and rows.isdigit()) or int(cols) < 3 or int(rows) < 3:
        raise CalibrationError(
            f"--board {text}: give the inner corners as COLSxROWS, each 3 or more (e.g. 9x6)"
        )
    return int(cols), int(rows)


def _calibrate_camera(args: argparse.Namespace) -> int:
    from uavdrop.tools.calibrate import calibrate_camera, read_images

    cols, rows = _board(args.board)
    cal = calibrate_camera(read_images(args.images), cols, rows, args.square)
    for name, err in cal.per_image_px.items():
        print(f"{name}: reprojection error {err:.3f} px")
    for name in cal.rejected:
        print(f"{name}: no {cols}x{rows} board found, not used")
    print(f"RMS reprojection error {cal.rms_px:.3f} px over {len(cal.per_image_px)} views")
    _write_fragment(args.out, cal.fragment(), "its keys into [camera]")
    return EXIT_OK


def _write_fragment(path: Path, fragment: str, what: str) -> None:
    """Write a config.toml fragment to ``path``, show it, and say what to copy where."""
    path.write_text(fragment, encoding="utf-8")
    print(fragment, end="")
    print(f"config fragment: {path}  (copy {what} of config.toml)")


def _calibrate_mount(args: argparse.Namespace) -> int:
    from uavdrop.perception.cnn import make_detectors
    from uavdrop.perception.geometry import CameraModel
    from uavdrop.perception.load_detector import LoadDetector
    from uavdrop.tools.calibrate import calibrate_mount, find_loads, read_attitudes, read_images

    cfg = load_config(args.config)
    attitudes = read_attitudes(args.attitude)
    camera = CameraModel.from_config(cfg.camera)
    flight_detector, _ = make_detectors(cfg, camera)  # the segmenter [perception] asks for
    detector = LoadDetector(
        camera,
        cfg.load.cable_length_m,
        cfg.perception,
        segmenter=flight_detector.segmenter,
        mount_known=False,
    )
    images = read_images(args.images)
    sightings = find_loads(detector, images, attitudes)
    for name, reason in sightings.skipped.items():
        print(f"{name}: load not found ({reason}), not used")
    sightings.require_views()
    cal = calibrate_mount(camera, sightings.load_px, sightings.R_I_B, cfg.load.cable_length_m)
    print(f"the load found in {len(sightings.used)} of {len(images)} images")
    _write_fragment(args.out, cal.fragment(), "mount_rpy_deg into [camera]")
    return EXIT_OK


def _mount_demo(args: argparse.Namespace) -> int:
    from uavdrop.lab.mount_demo import write_demo

    mount = (float(args.mount_deg[0]), float(args.mount_deg[1]), float(args.mount_deg[2]))
    paths, csv_path = write_demo(args.dir, load_config(args.config), mount)
    print(f"{len(paths)} views rendered with mount_rpy_deg = {list(mount)} in {args.dir}")
    print(f"try: uavdrop calibrate mount {args.dir}/rest_*.png --attitude {csv_path}")
    return EXIT_OK


def _calibrate_loadcell(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from uavdrop.links.arduino import ArduinoLink
    from uavdrop.state import SharedState
    from uavdrop.tools.loadcell import LoadcellError, calibrate_loadcell

    if args.yes and not (args.tare_only or args.scale_only):
        raise LoadcellError(
            "--yes needs --tare-only or --scale-only: the load must change between the readings"
        )
    cfg = load_config(args.config)
    links = dataclasses.replace(cfg.links, arduino_port=args.port)

    async def prompt(what: str) -> None:
        if args.yes:
            print(f"{what}: assumed done (--yes)")
            return
        await asyncio.to_thread(input, f"{what}, then press Enter: ")

    async def go() -> int:
        link = ArduinoLink(links, SharedState())
        task = asyncio.create_task(link.run())
        try:
            cal = await calibrate_loadcell(
                link,
                prompt,
                known_mass_kg=args.known_mass,
                tare=not args.scale_only,
                scale=not args.tare_only,
                samples=args.samples,
            )
        finally:
            task.cancel()
        print(
            f"stored: offset {cal.offset} counts (was {cal.previous[0]}), scale "
            f"{cal.scale_nn} nN/count (was {cal.previous[1]}); noise {cal.noise_n * 1e3:.1f} mN"
        )
        print(cal.fragment(args.port), end="")
        return EXIT_OK

    return asyncio.run(go())

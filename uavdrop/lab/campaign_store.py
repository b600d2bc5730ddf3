"""A campaign folder as the record of what was asked and what has flown, for ``--resume``.

``DIR/spec.json`` holds what the campaign flies (runs, seed, controller, base scenario, source
configuration, logs), written before the first flight; ``DIR/results/<seed>.json`` holds one
flight's outcome (its summary.json object, or its error and traceback, and its wall time),
written by the process that runs the campaign as each flight finishes, atomically (a temporary
file renamed over the name), so a folder never holds half a result, whenever the campaign stops.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from uavdrop.config import ConfigError

SPEC_FILE = "spec.json"
RESULTS_DIR = "results"
SPEC_KEYS = ("runs", "seed", "controller", "scenario", "config", "logs", "sitl")
"""what a campaign folder's spec.json records (paths absolute; ``sitl``: the real autopilot
the runs flew against, null for the emulator; folders from before it was recorded lack it)"""
CHOSEN_BY_ABSENCE = ("sitl",)
"""spec keys whose flag left out is a choice of its own (no ``--sitl``: the emulator), so a
resume compares them whether given or not"""


def write_json_atomically(path: Path, obj: object) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file in the same folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(obj, indent=2) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_spec(out: Path, spec: Mapping[str, Any]) -> None:
    """Record the campaign's ``spec`` (the keys of ``SPEC_KEYS``) in ``out``."""
    write_json_atomically(out / SPEC_FILE, {key: spec[key] for key in SPEC_KEYS})


def load_spec(out: Path) -> dict[str, Any]:
    """The spec recorded in campaign folder ``out``; :class:`ConfigError` when it has none."""
    path = out / SPEC_FILE
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(
            f"--resume {out}: no campaign to resume there (no {SPEC_FILE}); "
            f"give the --out folder of a campaign that was started"
        ) from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--resume {out}: {path} is not valid JSON: {exc}") from exc
    if isinstance(spec, dict):
        spec.setdefault("sitl", None)
    if not isinstance(spec, dict) or set(spec) != set(SPEC_KEYS):
        raise ConfigError(f"--resume {out}: {path} must hold the keys {', '.join(SPEC_KEYS)}")
    return spec


def check_resume_args(out: Path, recorded: Mapping[str, Any], given: Mapping[str, Any]) -> None:
    """Refuse arguments of ``uavdrop campaign --resume out`` that contradict the recorded spec:
    ``given`` maps a key of ``SPEC_KEYS`` to the value on the command line (None: not given)."""
    bad = []
    for key, value in given.items():
        want = recorded[key]
        if key in CHOSEN_BY_ABSENCE and value is None and want is not None:
            bad.append(f"no --{key}: the campaign in {out} was started with --{key} {want}")
            continue
        if value is None or value is False:
            continue
        if key in ("scenario", "config"):
            same = want is not None and Path(value).resolve() == Path(want)
        else:
            same = value == want
        if not same:
            bad.append(f"--{key} {value}: the campaign in {out} was started with {want!r}")
    if bad:
        raise ConfigError(
            "--resume flies the campaign as it was started; drop the arguments that differ:\n  "
            + "\n  ".join(bad)
        )


def result_path(out: Path, seed: int) -> Path:
    """Where the outcome of run ``seed`` is kept."""
    return out / RESULTS_DIR / f"{seed}.json"


def finished(out: Path) -> dict[int, dict[str, Any]]:
    """The outcomes already in ``out/results``, by seed."""
    found: dict[int, dict[str, Any]] = {}
    for path in (out / RESULTS_DIR).glob("*.json"):
        if path.stem.isdigit():
            found[int(path.stem)] = json.loads(path.read_text(encoding="utf-8"))
    return found

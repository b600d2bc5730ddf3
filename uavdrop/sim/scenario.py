"""Scenarios: a TOML file that sets up one simulated flight (see ``docs/scenarios.md``).

A scenario overrides any part of ``config.toml`` under its ``[config]`` table (target motion,
wind, sensor noise, latencies, start positions, ...), says how long to fly, and lists timed
faults to inject. It is validated completely before anything flies.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavdrop.config import Config, ConfigError, load_config, merge

FAULT_KINDS: dict[str, str] = {
    "mavlink_loss": "no MAVLink bytes either way for duration_s",
    "mavlink_packet_loss": "drop a share `rate` of MAVLink packets for duration_s",
    "serial_garbage": "inject corrupted and garbage bytes on the Arduino line for duration_s",
    "loadcell_unplug": "the Arduino's port disappears for duration_s",
    "camera_freeze": "the camera repeats its last frame for duration_s",
    "camera_loss": "no camera frames for duration_s",
    "target_occluded": "the target is hidden from the camera for duration_s",
    "nmpc_failure": "the NMPC solver fails for duration_s",
    "nmpc_overrun": "each NMPC step takes `extra_ms` more for duration_s",
    "telemetry_nan": "telemetry carries NaN/inf values for duration_s",
    "gust": "a wind gust of `speed_mps` along `direction_deg` (ENU) for duration_s",
    "position_jump": "the autopilot's position estimate jumps by `offset_m` (east, north)",
    "pilot_takeover": "the pilot switches the autopilot out of GUIDED (to `mode`)",
    "cpu_hog": "`processes` busy processes at normal priority share the CPU for duration_s "
    "(real time only; fast mode's measured charges emulate a slower CPU with cpu_scale)",
}
"""the fault catalogue: kind → what it does (parameters in backquotes)"""

_FAULT_KEYS = {
    "t_s",
    "kind",
    "duration_s",
    "rate",
    "extra_ms",
    "speed_mps",
    "direction_deg",
    "offset_m",
    "mode",
    "processes",
}
_TOP_KEYS = {"name", "description", "duration_s", "seed", "config", "faults"}


@dataclass(frozen=True)
class Fault:
    """One timed fault: ``kind`` from :data:`FAULT_KINDS`, starting ``t_s`` after take-off."""

    t_s: float
    """start, seconds after the mission starts [s]"""
    kind: str
    """a key of FAULT_KINDS"""
    duration_s: float = 0.0
    """how long it lasts [s] (0 for instantaneous faults)"""
    params: Mapping[str, Any] = field(default_factory=dict)
    """kind-specific parameters (rate, extra_ms, speed_mps, direction_deg, offset_m, mode,
    processes)"""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario."""

    name: str
    """short name, used in file names"""
    description: str
    """what it exercises"""
    duration_s: float
    """longest flight time after take-off before the mission gives up and lands [s]"""
    seed: int
    """seed of every random process (target, wind, noise); --seed overrides it"""
    config: Config
    """config.toml with the scenario's [config] overrides applied"""
    faults: tuple[Fault, ...] = ()
    """timed faults, sorted by start"""


def load_scenario(
    path: Path | None, base_config: Path | None = None, seed: int | None = None
) -> Scenario:
    """Read and validate scenario ``path`` (None: the plain configuration, no faults)."""
    raw: dict[str, Any] = {}
    source = "default"
    if path is not None:
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(f"{path}: no such scenario file") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
        source = str(path)
    errors = [
        f"{key}: unknown key; allowed keys are {', '.join(sorted(_TOP_KEYS))}"
        for key in raw
        if key not in _TOP_KEYS
    ]
    overrides = raw.get("config", {})
    if not isinstance(overrides, dict):
        errors.append("config: must be a table of config.toml overrides")
        overrides = {}
    chosen_seed = seed if seed is not None else raw.get("seed", 0)
    if isinstance(chosen_seed, bool) or not isinstance(chosen_seed, int) or chosen_seed < 0:
        errors.append(f"seed = {chosen_seed!r}: must be a non-negative integer")
        chosen_seed = 0
    duration = raw.get("duration_s", 60.0)
    if (
        isinstance(duration, bool)
        or not isinstance(duration, int | float)
        or not 0 < duration <= 3600
    ):
        errors.append(f"duration_s = {duration!r}: must be a number in (0, 3600] seconds")
        duration = 60.0
    faults = _parse_faults(raw.get("faults", []), errors)
    if errors:
        raise ConfigError(f"{source}: invalid scenario:\n  " + "\n  ".join(errors))
    try:
        cfg = load_config(base_config, overrides=merge(seed_overrides(int(chosen_seed)), overrides))
    except ConfigError as exc:
        raise ConfigError(f"{source}: [config] overrides: {exc}") from exc
    name = str(raw.get("name", path.stem if path else "default"))
    return Scenario(
        name=name,
        description=str(raw.get("description", "")),
        duration_s=float(duration),
        seed=int(chosen_seed),
        config=cfg,
        faults=tuple(sorted(faults, key=lambda f: f.t_s)),
    )


def seed_overrides(seed: int) -> dict[str, Any]:
    """Config overrides giving each random process of the world its own seed derived from ``seed``.

    The scenario's own ``[config]`` seeds, if any, are merged after these and win.
    """
    target, wind, camera = (int(s) for s in np.random.SeedSequence(seed).generate_state(3))
    return {"sim": {"target": {"seed": target}, "wind": {"seed": wind}, "camera": {"seed": camera}}}


def _parse_faults(raw: object, errors: list[str]) -> list[Fault]:
    if not isinstance(raw, list):
        errors.append("faults: must be an array of tables ([[faults]])")
        return []
    out: list[Fault] = []
    for i, item in enumerate(raw):
        where = f"faults[{i}]"
        if not isinstance(item, dict):
            errors.append(f"{where}: must be a table")
            continue
        kind = item.get("kind")
        if kind not in FAULT_KINDS:
            errors.append(f"{where} kind = {kind!r}: must be one of {', '.join(FAULT_KINDS)}")
            continue
        unknown = set(item) - _FAULT_KEYS
        if unknown:
            errors.append(f"{where}: unknown keys {sorted(unknown)}; allowed {sorted(_FAULT_KEYS)}")
        t_s = item.get("t_s")
        duration = item.get("duration_s", 0.0)
        if not isinstance(t_s, int | float) or isinstance(t_s, bool) or t_s < 0:
            errors.append(f"{where} t_s = {t_s!r}: must be a time >= 0 [s]")
            continue
        if not isinstance(duration, int | float) or isinstance(duration, bool) or duration < 0:
            errors.append(f"{where} duration_s = {duration!r}: must be >= 0 [s]")
            continue
        processes = item.get("processes", 1)
        whole = isinstance(processes, int) and not isinstance(processes, bool)
        if kind == "cpu_hog" and not (whole and 1 <= processes <= 64):
            errors.append(f"{where} processes = {processes!r}: must be an integer in [1, 64]")
            continue
        params = {k: v for k, v in item.items() if k not in {"t_s", "kind", "duration_s"}}
        out.append(Fault(float(t_s), str(kind), float(duration), params))
    return out

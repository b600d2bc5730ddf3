"""The loader: the whole :class:`Config`, read from ``config.toml``, merged, validated.

Typed, frozen configuration loaded from ``config.toml`` and validated before anything flies.

Every field carries a one-line doc with its unit and its allowed range in the dataclass field's
metadata (see :func:`spec`). Keys in the file carry their unit in the name (``mass_kg``,
``max_tilt_deg``); angles are given in degrees in the file only and read in radians through the
``*_rad`` properties. A bad file raises :class:`ConfigError` naming the key, the value and what
is allowed; the CLI turns that into exit code 2.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import os
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import structlog

from uavdrop.config.base import ConfigError, spec
from uavdrop.config.consistency import consistency
from uavdrop.config.control import ControlConfig, NmpcConfig, ReleaseConfig
from uavdrop.config.estimation import BezierConfig, EstimationConfig
from uavdrop.config.links import LinksConfig
from uavdrop.config.mission import LogConfig, MissionConfig, SafetyConfig
from uavdrop.config.perception import CameraConfig, PerceptionConfig, TargetConfig
from uavdrop.config.sim import (
    CampaignConfig,
    SimConfig,
)
from uavdrop.config.vehicle import LoadConfig, VehicleConfig

T = TypeVar("T")
_warned: set[str] = set()
"""consistency warnings already logged by this process (each is logged once)"""


@dataclass(frozen=True)
class Config:
    """The whole configuration: one section per table of ``config.toml``."""

    vehicle: VehicleConfig = spec("vehicle")
    load: LoadConfig = spec("load")
    camera: CameraConfig = spec("camera")
    target: TargetConfig = spec("target")
    bezier: BezierConfig = spec("bezier")
    nmpc: NmpcConfig = spec("nmpc")
    control: ControlConfig = spec("control")
    release: ReleaseConfig = spec("release")
    estimation: EstimationConfig = spec("estimation")
    perception: PerceptionConfig = spec("perception")
    links: LinksConfig = spec("links")
    safety: SafetyConfig = spec("safety")
    mission: MissionConfig = spec("mission")
    log: LogConfig = spec("log")
    campaign: CampaignConfig = spec("campaign")
    sim: SimConfig = spec("sim")


def default_config_path() -> Path:
    """``$UAVDROP_CONFIG``, else ``./config.toml``, else the repository's ``config.toml``."""
    env = os.environ.get("UAVDROP_CONFIG")
    if env:
        return Path(env)
    cwd = Path("config.toml")
    if cwd.is_file():
        return cwd
    return Path(__file__).resolve().parents[2] / "config.toml"


def load_config(path: Path | None = None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Read, merge ``overrides`` (nested tables, e.g. a scenario's) and validate a config file.

    Settings that contradict one another (``consistency.py``) are refused with the keys named,
    or logged as a warning (once per process per message).
    """
    path = path or default_config_path()
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file; pass an existing config.toml") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    if overrides:
        raw = merge(raw, overrides)
    cfg = from_dict(Config, raw, source=str(path))
    refused, warned = consistency(cfg)
    if refused:
        raise ConfigError(
            f"{path}: settings that contradict each other:\n  " + "\n  ".join(refused)
        )
    for message in warned:
        if message not in _warned:
            _warned.add(message)
            structlog.get_logger("uavdrop.config").warning("configuration", problem=message)
    return cfg


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` onto ``base`` (tables merge, other values replace)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def from_dict(cls: type[T], raw: Mapping[str, Any], source: str = "config") -> T:
    """Build dataclass ``cls`` from nested mappings; one :class:`ConfigError` lists all faults."""
    errors: list[str] = []
    obj = _build(cls, raw, "", errors)
    if errors:
        raise ConfigError(f"{source}: invalid configuration:\n  " + "\n  ".join(errors))
    return typing.cast(T, obj)


def describe(cfg: object, prefix: str = "") -> list[str]:
    """Lines ``[section] key = value  # doc`` for printing a resolved configuration."""
    lines: list[str] = []
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):  # type: ignore[arg-type]
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            name = f"{prefix}.{f.name}" if prefix else f.name
            lines.append(f"[{name}]")
            lines.extend(describe(value, name))
        else:
            shown = list(value) if isinstance(value, tuple) else value
            lines.append(f"{f.name} = {shown!r}  # {f.metadata.get('doc', '')}")
    return lines


def _build(cls: type[Any], raw: object, where: str, errors: list[str]) -> object | None:
    section = f"[{where}]" if where else "top level"
    if not isinstance(raw, Mapping):
        errors.append(f"{section}: expected a table, got {raw!r}")
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in fields:
            allowed = ", ".join(fields)
            errors.append(f"{section} {key}: unknown key; allowed keys are {allowed}")
    values: dict[str, object] = {}
    for name, f in fields.items():
        path = f"{where}.{name}" if where else name
        tp = hints[name]
        if name not in raw:
            kind = "section" if dataclasses.is_dataclass(tp) else "key"
            errors.append(f"[{path}]: missing {kind} ({f.metadata.get('doc', '')})")
            continue
        if dataclasses.is_dataclass(tp):
            values[name] = _build(typing.cast(type[Any], tp), raw[name], path, errors)
        else:
            values[name] = _check_value(tp, raw[name], f.metadata, path, errors)
    if any(v is None for v in values.values()) or len(values) != len(fields):
        return None
    built: object = cls(**values)
    return built


def _check_value(
    tp: Any, value: object, meta: Mapping[str, Any], path: str, errors: list[str]
) -> object | None:
    doc = meta.get("doc", "")
    where = f"{_key(path)} = {value!r}"
    origin = get_origin(tp)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            errors.append(f"{where}: must be one of {', '.join(map(repr, choices))} ({doc})")
            return None
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            errors.append(f"{where}: must be a list of {len(args)} numbers ({doc})")
            return None
        items = [
            _check_scalar(args[i], v, meta, f"{path}[{i}]", errors) for i, v in enumerate(value)
        ]
        return None if any(i is None for i in items) else tuple(items)
    return _check_scalar(tp, value, meta, path, errors)


def _check_scalar(
    tp: Any, value: object, meta: Mapping[str, Any], path: str, errors: list[str]
) -> object | None:
    doc = meta.get("doc", "")
    where = f"{_key(path)} = {value!r}"
    if tp is str:
        if not isinstance(value, str):
            errors.append(f"{where}: must be a string ({doc})")
            return None
        return value
    if tp is bool:
        if not isinstance(value, bool):
            errors.append(f"{where}: must be true or false ({doc})")
            return None
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{where}: must be an integer ({doc})")
            return None
        number: float = value
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            errors.append(f"{where}: must be a number ({doc})")
            return None
        number = float(value)
        if not math.isfinite(number):
            errors.append(f"{where}: must be finite ({doc})")
            return None
    else:  # pragma: no cover - a programming error in the dataclasses above
        raise TypeError(f"unsupported config type {tp!r} at {path}")
    checks = {"gt": operator.gt, "ge": operator.ge, "lt": operator.lt, "le": operator.le}
    signs = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    limits = {k: meta[k] for k in checks if meta.get(k) is not None}
    if not all(checks[k](number, b) for k, b in limits.items()):
        allowed = " and ".join(f"{signs[k]} {b}" for k, b in limits.items())
        errors.append(f"{where}: out of range, allowed {allowed} ({doc})")
        return None
    return int(number) if tp is int else number


def _key(path: str) -> str:
    section, _, key = path.rpartition(".")
    return f"[{section}] {key}" if section else key

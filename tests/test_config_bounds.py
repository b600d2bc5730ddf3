"""Every bounded number of config.toml, generated from the dataclasses' metadata: a value just
outside each bound is refused with a message naming the key."""

import dataclasses
import tomllib
import typing
from collections.abc import Iterator
from typing import Any

import pytest

from uavdrop.config import Config, ConfigError, default_config_path, from_dict, load_config, merge

BOUNDS = ("gt", "ge", "lt", "le")


def bounded_fields(
    cls: type, path: tuple[str, ...] = ()
) -> Iterator[tuple[tuple[str, ...], Any, str, float]]:
    """(key path, type, bound name, bound value) for each numeric bound below ``cls``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            yield from bounded_fields(tp, (*path, f.name))
            continue
        for bound in BOUNDS:
            value = f.metadata.get(bound)
            if value is not None:
                yield (*path, f.name), tp, bound, float(value)


def outside(tp: Any, bound: str, value: float) -> float | int:
    """The nearest value on the wrong side of ``bound`` for a field of type ``tp``."""
    scalar = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else tp
    step = 1 if scalar is int else max(1e-6, abs(value) * 1e-6)
    wrong = {"gt": value, "lt": value, "ge": value - step, "le": value + step}[bound]
    return int(wrong) if scalar is int else wrong


def nested(path: tuple[str, ...], leaf: object) -> dict[str, Any]:
    out: dict[str, Any] = {path[-1]: leaf}
    for key in reversed(path[:-1]):
        out = {key: out}
    return out


def current(cfg: Config, path: tuple[str, ...]) -> Any:
    node: Any = cfg
    for key in path:
        node = getattr(node, key)
    return node


CASES = list(bounded_fields(Config))
BASE = load_config()
RAW = tomllib.loads(default_config_path().read_text(encoding="utf-8"))


def test_there_are_bounds_in_every_section() -> None:
    sections = {path[0] for path, *_ in CASES}
    assert {"vehicle", "load", "nmpc", "release", "safety", "sim"} <= sections
    assert len(CASES) > 100


LOWER, UPPER = ("gt", "ge"), ("lt", "le")
GROUPS: dict[tuple[tuple[str, ...], str], list[tuple[tuple[str, ...], Any, str, float]]] = {}
for case in CASES:
    side = "lower" if case[2] in LOWER else "upper"
    GROUPS.setdefault((case[0][:-1], side), []).append(case)


@pytest.mark.parametrize(
    "cases", list(GROUPS.values()), ids=[f"{'.'.join(s)}-{side}" for s, side in GROUPS]
)
def test_values_just_outside_the_bounds_are_refused_naming_each_key(
    cases: list[tuple[tuple[str, ...], Any, str, float]],
) -> None:
    """All of a section's fields just beyond one side at once: one error lists every key."""
    overrides: dict[str, Any] = {}
    expected = []
    for path, tp, bound, value in cases:
        wrong = outside(tp, bound, value)
        section, key = ".".join(path[:-1]), path[-1]
        if typing.get_origin(tp) is tuple:
            leaf: object = [wrong, *list(current(BASE, path))[1:]]
            key += "[0]"
        else:
            leaf = wrong
        overrides = merge(overrides, nested(path, leaf))
        where = f"[{section}] {key} = {wrong!r}" if section else f"{key} = {wrong!r}"
        expected.append(f"{where}: out of range, allowed")
    with pytest.raises(ConfigError) as info:
        from_dict(Config, merge(RAW, overrides))
    missing = [e for e in expected if e not in str(info.value)]
    assert not missing, f"not named: {missing}"

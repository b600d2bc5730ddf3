"""What every configuration table is made of: :func:`spec` fields and :class:`ConfigError`."""

from __future__ import annotations

from dataclasses import field
from typing import Any, TypeVar

T = TypeVar("T")

Vec3 = tuple[float, float, float]


class ConfigError(ValueError):
    """A configuration file or override that cannot be flown; the message names every bad key."""


def spec(
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> Any:
    """A dataclass field with its doc (unit included) and numeric bounds, checked at load time."""
    return field(metadata={"doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le})

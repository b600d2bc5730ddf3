"""The scalar operations the model's formulas use, for CasADi symbols or for floats: one formula
serves the NMPC (CasADi) and the application's prediction (NumPy) alike."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca


@dataclass(frozen=True)
class Ops:
    """Scalar functions of one kind of number."""

    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    fabs: Callable[[Any], Any]
    sign: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    fmin: Callable[[Any, Any], Any]
    fmax: Callable[[Any, Any], Any]
    if_else: Callable[[Any, Any, Any], Any]


CASADI_OPS = Ops(ca.sin, ca.cos, ca.fabs, ca.sign, ca.sqrt, ca.fmin, ca.fmax, ca.if_else)
"""on CasADi symbols (``if_else`` evaluates both branches)"""
FLOAT_OPS = Ops(
    math.sin,
    math.cos,
    abs,
    lambda e: math.copysign(1.0, e),
    math.sqrt,
    min,
    max,
    lambda c, a, b: a if c else b,
)
"""on floats"""


CLIP_KNEE = 0.05
"""width of :func:`clip`'s rounded knee, as a fraction of its limit [-]"""


def clip(x: Any, limit: float, ops: Ops) -> Any:
    """``x`` within ``[-limit, limit]``, the corners rounded over ``CLIP_KNEE * limit``:
    ``(sqrt((x + L)^2 + e^2) - sqrt((x - L)^2 + e^2)) / 2``, smooth for the optimiser (a hard
    corner stalls ipopt), within ``e/2`` of the hard clip at the corner and ``e^2/4|x|`` away."""
    knee = CLIP_KNEE * limit
    return 0.5 * (ops.sqrt((x + limit) ** 2 + knee**2) - ops.sqrt((x - limit) ** 2 + knee**2))

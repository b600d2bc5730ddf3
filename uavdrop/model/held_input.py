"""A setpoint stream held between its ticks, delayed and averaged over the cells of a grid: the
input a model stepped on that grid sees (smooth in the delay, unlike sampling it)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def cell_average(t_u: Array, u: Array, delay_s: float, t_g: Array) -> Array:
    """``u`` held from each tick ``t_u`` [s] and delayed by ``delay_s`` [s], averaged over each
    cell of the grid ``t_g`` [s] (len(t_g) - 1 values): from the input's running integral, so
    the result moves smoothly with ``delay_s``. Before the first tick it is ``u[0]``."""
    knots = t_u + delay_s
    # running integral of u at each knot, with knots beyond the grid to extend it linearly
    lo = min(t_g[0], knots[0]) - 1.0
    hi = max(t_g[-1], knots[-1]) + 1.0
    widths = np.diff(np.concatenate([[lo], knots, [hi]]))
    values = np.concatenate([[u[0]], u])
    integral = np.concatenate([[0.0], np.cumsum(values * widths)])
    averaged: Array = np.diff(np.interp(t_g, np.concatenate([[lo], knots, [hi]]), integral))
    return averaged / np.diff(t_g)

"""The window of recent target positions and the constant-velocity prediction from it.

:class:`TargetWindow` holds the set D of Section V-B: the newest N timestamped horizontal target
positions (x, y in the ENU inertial frame I [m], time [s, monotonic]), oldest first. A sample
that is not newer than the newest one held (out of order or a duplicate timestamp) or that is not
finite is dropped and counted: the window only ever moves forward in time, so a late frame never
rewrites the past the regression has already used.

:func:`predict_const_velocity` is the baseline and the fallback of the Bezier predictor: a
least-squares line through the most recent samples, extrapolated at constant velocity.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavdrop.state import TargetPrediction

Vec = NDArray[np.float64]


class TargetWindow:
    """The newest ``capacity`` target samples (t [s], x and y in I [m]), oldest first."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"TargetWindow capacity = {capacity}: must be at least 1")
        self._t = np.zeros(capacity)
        self._xy = np.zeros((capacity, 2))
        self._count = 0
        self.dropped = 0
        """samples refused so far: not finite, or not newer than the newest held"""

    @property
    def capacity(self) -> int:
        """Largest number of samples held [-]."""
        return int(self._t.shape[0])

    def __len__(self) -> int:
        return self._count

    @property
    def times(self) -> Vec:
        """Sample times, oldest first, strictly increasing [s] (a read-only view)."""
        view = self._t[self.capacity - self._count :]
        view.flags.writeable = False
        return view

    @property
    def xy(self) -> Vec:
        """Sample positions x, y in I, shape (len, 2) [m] (a read-only view)."""
        view = self._xy[self.capacity - self._count :]
        view.flags.writeable = False
        return view

    @property
    def newest_t(self) -> float:
        """Time of the newest sample t_N [s]; -inf when empty."""
        return float(self._t[-1]) if self._count else -math.inf

    def add(self, t: float, p_T_I: ArrayLike) -> bool:
        """Append the sample at ``t`` [s] with position ``p_T_I`` in I [m] (x, y used; z ignored).

        Returns False, and counts it in :attr:`dropped`, when ``t`` or the position is not finite
        or ``t`` is not later than the newest sample held.
        """
        p = np.asarray(p_T_I, dtype=np.float64).reshape(-1)
        if p.shape[0] < 2:
            raise ValueError(f"TargetWindow.add: p_T_I = {p!r} needs at least x and y [m]")
        x, y = float(p[0]), float(p[1])
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)) or (
            self._count and t <= self._t[-1]
        ):
            self.dropped += 1
            return False
        self._t[:-1] = self._t[1:]
        self._xy[:-1] = self._xy[1:]
        self._t[-1] = t
        self._xy[-1, 0] = x
        self._xy[-1, 1] = y
        self._count = min(self._count + 1, self.capacity)
        return True

    def shift(self, offset_xy: ArrayLike) -> None:
        """Move every held sample by ``offset_xy`` (east, north) [m]: the frame they are in
        jumped (see :mod:`uavdrop.estimation.position_jump`)."""
        d = np.asarray(offset_xy, dtype=float)[:2]
        self._xy[self.capacity - self._count :] += d

    def clear(self) -> None:
        """Forget every sample (e.g. after the target was lost); :attr:`dropped` is kept."""
        self._count = 0


def predict_const_velocity(
    window: TargetWindow,
    times: ArrayLike,
    *,
    height_m: float,
    samples: int,
    v_max_mps: float,
) -> TargetPrediction:
    """Constant-velocity prediction at absolute ``times`` [s] from ``window``'s newest samples.

    Fits x(t), y(t) = a + b (t - t_N) by least squares over the newest ``samples`` samples (all
    of them if fewer; a single sample gives zero velocity), clips the velocity b to
    ``v_max_mps`` per axis (the box of Eq. 14) and returns positions a + b (t - t_N) with
    z = ``height_m`` and the constant velocity, method "const_vel". Raises ValueError when the
    window is empty.
    """
    if len(window) == 0:
        raise ValueError("predict_const_velocity: the target window is empty; add a sample first")
    grid = np.asarray(times, dtype=np.float64).reshape(-1)
    t_all, xy_all = window.times, window.xy
    k = max(1, min(samples, len(window)))
    t_rel = t_all[-k:] - t_all[-1]
    xy = xy_all[-k:]
    if k == 1:
        offset, vel = xy[0], np.zeros(2)
    else:
        t_mean = float(t_rel.mean())
        dt = t_rel - t_mean
        xy_mean = xy.mean(axis=0)
        vel = np.clip((dt @ (xy - xy_mean)) / float(dt @ dt), -v_max_mps, v_max_mps)
        offset = xy_mean - vel * t_mean
    n_t = grid.shape[0]
    p = np.empty((n_t, 3))
    p[:, :2] = offset + np.outer(grid - t_all[-1], vel)
    p[:, 2] = height_m
    v = np.zeros((n_t, 3))
    v[:, :2] = vel
    return TargetPrediction(t=float(t_all[-1]), times=grid, p_T_I=p, v_T_I=v, method="const_vel")

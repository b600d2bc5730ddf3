"""The position the application works in: the autopilot's velocity integrated, pulled to its
position over ``[links] position_pull_s``.

Why. The camera geo-references the target with the vehicle's position, the release predicts
the load's fall with the vehicle's velocity, and the controller steers the one towards the other:
what matters is that position and velocity agree, not where the frame sits. An autopilot whose
position estimate is corrected in steps its velocity does not follow (PX4 SIH's EKF2: 0.2-0.3 m
over 1 s at the median, docs/sitl.md) puts the target where its position says and the load where
its velocity takes it, and the release misses by the difference (0.68 m, measured). In a frame
that moves exactly with the autopilot's velocity, target and load share the velocity's error,
and the relative geometry the release rests on is free of it; the pull keeps the frame within
a few tenths of a metre of the estimate over minutes (geofence, home, the return). A frame
further than ``position_reset_m`` from the estimate (a GPS glitch, a reset of the autopilot's
own origin) jumps back to it: the target track follows such a jump (estimation/position_jump.py).
Both heights and horizontal positions are filtered, in flight: while the vehicle is disarmed
the estimate is used as it is (:meth:`NavFrame.restart`). ``position_pull_s = 0`` passes the
estimate through.
"""

from __future__ import annotations

import math

import numpy as np

from uavdrop.state import Vec


class NavFrame:
    """The velocity-consistent position [m, I] from a position and a velocity (the autopilot's;
    the SITL world's vehicle also moves so on the SITL's truth, whose positions are rounded)."""

    def __init__(self, pull_s: float, reset_m: float) -> None:
        self.pull_s = pull_s
        """time constant of the pull to the estimate [s] (0: the estimate as it is)"""
        self.reset_m = reset_m
        """distance to the estimate beyond which the frame jumps back to it [m]"""
        self.resets = 0
        """jumps back to the estimate (the first sample not counted)"""
        self._last: tuple[float, Vec, Vec] | None = None

    def restart(self, t: float, p_I: Vec, v_I: Vec) -> Vec:
        """Start the frame anew at the estimate's ``p_I`` [m] and ``v_I`` [m/s] at ``t`` [s] and
        return ``p_I``: on the ground, disarmed, the application uses the estimate as it is
        (heights from where it arms, the world laid around where it arms)."""
        p: Vec = np.asarray(p_I, dtype=float)
        self._last = (t, p, np.asarray(v_I, dtype=float))
        return p

    def update(self, t: float, p_I: Vec, v_I: Vec) -> Vec:
        """The frame's position at ``t`` [s] for the estimate's ``p_I`` [m] and ``v_I`` [m/s]."""
        p: Vec = np.asarray(p_I, dtype=float)
        v: Vec = np.asarray(v_I, dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(t)):
            return p
        if self.pull_s <= 0.0:
            return p
        if self._last is None:
            self._last = (t, p, v)
            return p
        t0, frame0, v0 = self._last
        if t <= t0:
            return frame0
        dt = t - t0
        moved: Vec = frame0 + 0.5 * (v + v0) * dt
        frame: Vec = moved + (p - moved) * min(1.0, dt / self.pull_s)
        if float(np.linalg.norm(p - frame)) > self.reset_m:
            frame = p
            self.resets += 1
        self._last = (t, frame, v)
        return frame

"""The simulated world's truth for the flight log: vehicle, load and target at the control rate,
the landing once (topics /truth/*), offered to :func:`uavdrop.app.recording.observe`."""

from __future__ import annotations

import math

from uavdrop.log import topics
from uavdrop.log.topics import LoadTruth, TargetTruth, VehicleTruth
from uavdrop.sim.world import World


def vehicle_truth(t: float, world: World) -> VehicleTruth:
    """The world's vehicle at loop time ``t`` [s]."""
    return VehicleTruth(t=t, p_I=world.p_I, v_I=world.v_I, a_I=world.a_I)


def load_truth(t: float, world: World) -> LoadTruth:
    """The world's load at loop time ``t`` [s]; n_I and the angles are NaN when the load sits at
    the vehicle's centre (no direction)."""
    p, p_L = world.p_I, world.p_L_I
    r = p_L - p
    norm = math.hypot(*r)
    n = r / norm if norm > 1e-6 else r * math.nan
    phi, theta = world.load_angles if norm > 1e-6 else (math.nan, math.nan)
    return LoadTruth(
        t=t,
        p_L_I=p_L,
        v_L_I=world.v_L_I,
        n_I=n,
        eta_L=(phi, theta),
        tension_n=world.tension_n,
        mode=world.mode.value,
    )


def target_truth(t: float, world: World) -> TargetTruth:
    """The world's target at loop time ``t`` [s]."""
    return TargetTruth(t=t, p_I=world.target.p_I, v_I=world.target.v_I)


class WorldTruthLog:
    """The truth records of ``world`` every ``1 / rate_hz`` seconds, and its landing once;
    stamped ``lag_s`` before the loop time they are logged at (the world runs that far behind
    the loop clock in SITL flights)."""

    def __init__(self, world: World, rate_hz: float, lag_s: float = 0.0) -> None:
        self.world = world
        self.lag_s = lag_s
        self.period = 1.0 / rate_hz
        """time between two truth samples [s]"""
        self._next = -math.inf
        self._landing_logged = False

    def records(self, t: float) -> list[tuple[str, object]]:
        """(topic, datum) pairs due at loop time ``t`` [s]."""
        if t < self._next:
            return []
        self._next = t + self.period
        world, t_world = self.world, t - self.lag_s
        out: list[tuple[str, object]] = [
            (topics.TRUTH_VEHICLE, vehicle_truth(t_world, world)),
            (topics.TRUTH_LOAD, load_truth(t_world, world)),
            (topics.TRUTH_TARGET, target_truth(t_world, world)),
        ]
        if world.landing is not None and not self._landing_logged:
            self._landing_logged = True
            out.append((topics.TRUTH_LANDING, world.landing))
        return out

"""The truth provider: the simulator's load and target states written where estimates go.

With ``[estimation] source = "truth"`` this task is the single writer of ``state.load``,
``state.target`` and ``state.prediction`` in place of perception, the UKF and the Bézier stage,
so controllers and the release rule can be flown and tested before (and apart from) the
estimators. The prediction is the target's true state extrapolated at constant velocity over the
Bézier horizon: the truth of the future does not exist, the target drives at random.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import numpy as np

from uavdrop.config import Config
from uavdrop.sim.world import World
from uavdrop.state import SharedState, TargetPrediction, TargetTrack, Vec

PREDICTION_SAMPLES = 31
"""samples of the constant-velocity prediction over the horizon"""


def truth_prediction(t: float, p_T_I: Vec, v_T_I: Vec, horizon_s: float) -> TargetPrediction:
    """Constant-velocity extrapolation of a target state at ``t`` over ``horizon_s`` [s]."""
    dts = np.linspace(0.0, horizon_s, PREDICTION_SAMPLES)
    v = np.array([v_T_I[0], v_T_I[1], 0.0])
    return TargetPrediction(
        t=t,
        times=t + dts,
        p_T_I=p_T_I[None, :] + dts[:, None] * v[None, :],
        v_T_I=np.repeat(v[None, :], PREDICTION_SAMPLES, axis=0),
        method="const_vel",
    )


async def provide_truth(
    world: World,
    state: SharedState,
    cfg: Config,
    target_visible: Callable[[float], bool],
    *,
    lag_s: float = 0.0,
) -> None:
    """Write the world's load and target truth into ``state`` at the control rate, forever.

    While ``target_visible(t)`` is False (camera faults) the target is not updated, as a camera
    pipeline would see nothing. ``lag_s``: the world shows the loop time minus this [s] (SITL
    flights), and the truth is stamped so.
    """
    loop = asyncio.get_running_loop()
    period = 1.0 / cfg.control.rate_hz
    cable_m = cfg.load.cable_length_m
    while True:
        t = loop.time() - lag_s
        if float(np.linalg.norm(world.p_L_I - world.p_I)) > 0.5 * cable_m:
            state.load = world.load_truth(
                t
            )  # n_I is undefined while the load lies under the vehicle
        if not target_visible(t):
            await asyncio.sleep(period)
            continue
        p_T_I = world.target.p_I
        state.target = TargetTrack(t=t, p_T_I=p_T_I, confidence=1.0)
        state.prediction = truth_prediction(t, p_T_I, world.target.v_I, cfg.bezier.horizon_s)
        await asyncio.sleep(period)

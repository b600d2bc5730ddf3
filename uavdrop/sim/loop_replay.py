"""The emulated autopilots' inner loops replayed open loop on a recorded trace: what the emulator
would have flown for the same setpoints (``tests/test_autopilot_fidelity.py``, ``uavdrop bench
autopilot``).

The loops are the emulators' own (:mod:`uavdrop.sim.attitude_loops`), stepped at ``physics_hz``
after their dead times; the climb drives a point mass (ArduCopter: the vertical-speed loop of
:class:`~uavdrop.sim.attitude_loops.ArduClimb`; PX4: the thrust acting directly, as
:class:`~uavdrop.sim.px4.SimPx4` applies it, on SIH's airframe, whose linear vertical drag and
hover thrust are the trace's).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from uavdrop.config import Config
from uavdrop.model.traces import AXES, Delay, Trace, Vec, fit_score, replay
from uavdrop.sim.airframe import G
from uavdrop.sim.attitude_loops import ArduAttitude, ArduClimb, Px4Attitude

SIH_VERTICAL_DRAG_PER_S = 1.0 / 1.22
"""PX4 SIH quad's vertical drag over mass: the 1.22 s time constant of its climb-rate response to
a thrust step (``tests/data/sitl/px4/meta.json``, ``climb_steps_fit_per_0p01_thrust``) [1/s]"""
HOVER_ROWS = 25
"""rows (0.5 s) of level hover that start each trace: PX4's hover thrust is their mean"""

Step = Callable[[float, float], float]


def _attitude(loop: ArduAttitude | Px4Attitude, axis: int, delay: Delay) -> Step:
    desired = [0.0, 0.0, 0.0]

    def step(sp: float, dt: float) -> float:
        desired[axis] = delay.step(sp, dt)
        return loop.step((desired[0], desired[1], desired[2]), dt)[axis]

    return step


def _ardupilot_climb(cfg: Config, v0: float) -> Step:
    ap = cfg.sim.autopilot
    climb, delay = ArduClimb(ap), Delay(ap.delay_climb_s, v0)
    climb.reset(0.0, v0, G)
    state = [0.0, v0]  # height [m], climb rate [m/s]

    def step(sp: float, dt: float) -> float:
        thrust = climb.step(delay.step(sp, dt), state[0], state[1], dt)
        state[1] += (thrust - G) * dt
        state[0] += state[1] * dt
        return state[1]

    return step


def _px4_climb(cfg: Config, trace: Trace, v0: float) -> Step:
    hover = float(np.mean(trace.setpoint()[:HOVER_ROWS]))
    delay = Delay(cfg.sim.px4.delay_s, hover)
    v = [v0]

    def step(sp: float, dt: float) -> float:
        accel = delay.step(sp, dt) / hover * G - G - SIH_VERTICAL_DRAG_PER_S * v[0]
        v[0] += accel * dt
        return v[0]

    return step


def emulate(trace: Trace, cfg: Config) -> Vec:
    """The emulator's response to ``trace``'s setpoints, at its measurement times (see
    :mod:`uavdrop.model.traces` for the units)."""
    px4 = trace.autopilot == "px4"
    y0 = float(trace.response()[0])
    if trace.axis == "climb":
        step = _px4_climb(cfg, trace, y0) if px4 else _ardupilot_climb(cfg, y0)
    else:
        axis = AXES.index(trace.axis)
        loop: ArduAttitude | Px4Attitude
        if px4:
            loop, delay_s = Px4Attitude(cfg.sim.px4), cfg.sim.px4.delay_s
        else:
            loop, delay_s = ArduAttitude(cfg.sim.autopilot), cfg.sim.autopilot.delay_tilt_s
        loop.reset((0.0, 0.0, 0.0))
        step = _attitude(loop, axis, Delay(delay_s, 0.0))
        y0 = 0.0
    return replay(trace, step, cfg.sim.physics_hz, initial=y0)


def emulator_fit(trace: Trace, cfg: Config) -> float:
    """1 - NRMSE of :func:`emulate` on ``trace`` [-]."""
    return fit_score(trace.response(), emulate(trace, cfg))

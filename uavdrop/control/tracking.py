"""The tracking controller the mission flies with, chosen by ``[control] kind``.

Adapts a controller's inputs to the shared state: the vehicle, the load estimate and the
target prediction (or, before one exists, the newest target measurement).
"""

from __future__ import annotations

import numpy as np

from uavdrop.config import Config
from uavdrop.control.nmpc import NmpcController, NmpcResult, sample_prediction
from uavdrop.control.pid import CascadedPid
from uavdrop.model.dynamics import NX
from uavdrop.state import Setpoint, SharedState, Vec


class PidTracker:
    """The cascaded PID baseline (``kind = "pid"``) reading the shared state."""

    def __init__(self, cfg: Config) -> None:
        self.pid = CascadedPid(cfg)

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Setpoint holding the load over the predicted (else measured) target."""
        target = state.prediction if state.prediction is not None else state.target
        if target is None:
            raise RuntimeError("tracking without any target estimate; the mission must wait")
        return self.pid.update(t, state.vehicle, state.load, target)


class NmpcTracker:
    """The NMPC of Eq. 15-16 (``kind = "nmpc"``) reading the shared state.

    Each step builds the 13-state x from the vehicle and load estimates, predicts it forward to
    the moment the setpoint takes effect (the measurements' age plus ``[nmpc]
    setpoint_latency_s``) under the setpoint already in force, samples the target prediction at
    the stage times from that moment, and sends the first input of the plan.
    """

    def __init__(self, cfg: Config, nmpc: NmpcController | None = None) -> None:
        self.cfg = cfg
        self.nmpc = nmpc or NmpcController(cfg)
        self.last: NmpcResult | None = None
        """the newest solve, for the flight log and the supervisor"""
        self._u_applied: Vec | None = None
        self._t_prev: float | None = None

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Setpoint from one real-time iteration."""
        v = state.vehicle
        prediction = state.prediction
        if prediction is None:
            raise RuntimeError("NMPC tracking without a target prediction; the mission must wait")
        x = np.zeros(NX)
        x[0:3], x[3:6], x[6:9] = v.p_I, v.v_I, v.rpy
        if state.load is not None:
            x[9:11], x[11:13] = state.load.eta_L, state.load.etadot_L
        t_effect = t + self.cfg.nmpc.setpoint_latency_s
        u_now = self._u_applied
        if u_now is None:
            u_now = np.array([0.0, 0.0, v.rpy[2], 0.0])
        ahead = t_effect - min(v.t_position, v.t_attitude)
        x0 = self.nmpc.predict_state(x, u_now, max(0.0, ahead))
        p_T, v_T = sample_prediction(prediction, t_effect, self.nmpc.dt_s, self.nmpc.stages)
        shift = None if self._t_prev is None else t - self._t_prev
        result = self.nmpc.solve(x0, p_T, v_T, shift_s=shift)
        self.last, self._t_prev, self._u_applied = result, t, result.u
        u = result.u
        return Setpoint(
            t=t, roll=float(u[0]), pitch=float(u[1]), yaw=float(u[2]), climb_mps=float(u[3])
        )


Tracker = PidTracker | NmpcTracker


def make_tracker(cfg: Config) -> Tracker:
    """The tracking controller of ``cfg.control.kind``."""
    return NmpcTracker(cfg) if cfg.control.kind == "nmpc" else PidTracker(cfg)

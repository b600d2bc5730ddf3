"""The tracking controller the mission flies with, chosen by ``[control] kind``.

Adapts a controller's inputs to the shared state: the vehicle, the load estimate and the
target prediction (or, before one exists, the newest target measurement).
"""

from __future__ import annotations

import math
import time

import numpy as np

from uavdrop.config import Config
from uavdrop.control.failure import ControllerError
from uavdrop.control.limits import limit_tilt
from uavdrop.control.nmpc import NmpcController, NmpcResult, sample_prediction
from uavdrop.control.nmpc_approach import ApproachReference
from uavdrop.control.nmpc_integral import TrackingIntegral
from uavdrop.control.pid import CascadedPid
from uavdrop.model import dynamics
from uavdrop.model.dynamics import NX
from uavdrop.state import Setpoint, SharedState, Vec

MAX_PREDICTION_S = 0.25
"""longest the state is predicted forward from the newest measurements [s]: twice what
telemetry, compute and the tilt loops' dead time take together; older measurements mean the
link is failing (the telemetry-loss failsafe acts at [safety] link_timeout_s), and predicting
them further only costs time (0.8 s of it overran the 10 ms budget)"""
_MAX_GAP_PERIODS = 5.0
"""a pause longer than this many control periods means another controller flew meanwhile"""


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

    Each step builds the state x from the vehicle and load estimates (the tilt loops' targets
    and rates from the attitude and its rates, :meth:`TiltLoop.target_at_rest`), predicts it
    forward to the moment the setpoint takes effect (the measurements' age plus ``[nmpc]
    setpoint_latency_s`` and the tilt loops' dead time ``[vehicle.<autopilot>]
    tilt_delay_s``) under the setpoint already in force, samples the target prediction at the
    stage times from that moment, offsets it by the approach reference
    (:mod:`uavdrop.control.nmpc_approach`) and by the integral action's bias
    (:mod:`uavdrop.control.nmpc_integral`, learnt on the load's offset from the predicted target
    at the first stage and turned with that target's heading) and sends the first input of the
    plan. After a pause (the mission flew another controller meanwhile) it starts afresh.

    Health goes to ``state.health`` (``nmpc_*``). A failed step flies the NMPC's fallback; more
    than ``[nmpc] max_consecutive_failures`` in a row raise :class:`ControllerError`, which the
    application turns into its failsafe.
    """

    def __init__(self, cfg: Config, nmpc: NmpcController | None = None) -> None:
        self.cfg = cfg
        self.nmpc = nmpc or NmpcController(cfg)
        self.approach = ApproachReference(cfg)
        self.integral = TrackingIntegral(cfg)
        self.last: NmpcResult | None = None
        """the newest solve, for the flight log and the supervisor"""
        self.max_failures = cfg.nmpc.max_consecutive_failures
        self.max_combined_tilt_rad = cfg.vehicle.max_combined_tilt_rad
        """the NMPC's roll and pitch are scaled down together beyond this combined tilt [rad]"""
        self._max_gap_s = _MAX_GAP_PERIODS / cfg.control.rate_hz
        tilt_delay_s = cfg.vehicle.tilt_loop(cfg.links.autopilot).tilt_delay_s
        self._horizon_delay_s = cfg.nmpc.setpoint_latency_s + tilt_delay_s
        self._u_applied: Vec | None = None
        self._t_prev: float | None = None
        self._shift_seen: Vec | None = None

    def reset(self) -> None:
        """Start afresh: no warm start, no approach offset or bias, no input in force."""
        self.nmpc.reset()
        self.approach.reset()
        self.integral.reset()
        self._u_applied = None
        self._t_prev = None

    def update(self, t: float, state: SharedState) -> Setpoint:
        """Setpoint from one real-time iteration; raises ControllerError (see the class doc)."""
        v = state.vehicle
        prediction = state.prediction
        if prediction is None:
            raise RuntimeError("NMPC tracking without a target prediction; the mission must wait")
        if self._t_prev is not None and not 0.0 <= t - self._t_prev <= self._max_gap_s:
            self.reset()
        if self._shift_seen is not None and not np.array_equal(
            state.position_shift_I, self._shift_seen
        ):
            self.approach.shift(state.position_shift_I - self._shift_seen)
        self._shift_seen = state.position_shift_I.copy()
        x = np.zeros(NX)
        x[0:3], x[3:6], x[6:9] = v.p_I, v.v_I, v.rpy
        if state.load is not None:
            x[9:11], x[11:13] = state.load.eta_L, state.load.etadot_L
        tilt = self.nmpc.spec.model.tilt
        x[dynamics.ITILTRATE] = v.rpy_rate[:2]
        x[dynamics.ITARGET] = [tilt.target_at_rest(v.rpy[i], v.rpy_rate[i]) for i in (0, 1)]
        t_effect = t + self._horizon_delay_s
        u_now = self._u_applied
        if u_now is None:
            u_now = np.array([0.0, 0.0, v.rpy[2], 0.0])
        ahead = min(MAX_PREDICTION_S, max(0.0, t_effect - min(v.t_position, v.t_attitude)))
        x0 = self.nmpc.predict_state(x, u_now, ahead)
        p_T, v_T = sample_prediction(prediction, t_effect, self.nmpc.dt_s, self.nmpc.stages)
        if np.all(np.isfinite(x0)):  # else the step fails below; keep the offset clean
            model = self.nmpc.spec.model
            p_L = dynamics.load_position(x0, model)
            target_p0, target_v0 = p_T[0].copy(), v_T[0].copy()
            p_T, v_T = self.approach.reference(
                t_effect, p_L, dynamics.load_velocity(x0, model), p_T, v_T
            )
            b = self.integral.update(
                t_effect, p_L, target_p0, self.approach.offset_m, v_T_I=target_v0
            )
            p_T[:, :2] -= b
        shift = None if self._t_prev is None else t - self._t_prev
        result = self.nmpc.solve(x0, p_T, v_T, shift_s=shift, u_prev=self._u_applied)
        self.last, self._t_prev, self._u_applied = result, t, result.u
        health = state.health
        health.nmpc_solve_ms = result.solve_ms
        health.nmpc_fallbacks += int(result.fallback)
        health.nmpc_consecutive_failures = result.consecutive_failures
        health.nmpc_limit_hits += int(result.limit_hit)
        if result.consecutive_failures > self.max_failures:
            raise ControllerError(
                f"NMPC failed {result.consecutive_failures} steps in a row "
                f"(limit {self.max_failures}; last: {result.reason})"
            )
        u = result.u
        roll, pitch = limit_tilt(float(u[0]), float(u[1]), self.max_combined_tilt_rad)
        if (roll, pitch) != (float(u[0]), float(u[1])):
            self._u_applied = np.array([roll, pitch, u[2], u[3]])
        return Setpoint(t=t, roll=roll, pitch=pitch, yaw=float(u[2]), climb_mps=float(u[3]))


Tracker = PidTracker | NmpcTracker


def make_tracker(cfg: Config, *, wall_clock_limits: bool = True) -> Tracker:
    """The tracking controller of ``cfg.control.kind``.

    Without ``wall_clock_limits`` (fast mode) the NMPC stops iterating on its iteration caps
    only, never on the machine's time, so a simulated flight is the same on any machine; with
    ``[sim] fast_charge = "measured"`` its time limit holds on the CPU time charged instead.
    """
    if cfg.control.kind != "nmpc":
        return PidTracker(cfg)
    tracker = NmpcTracker(cfg)
    if wall_clock_limits:
        return tracker
    if cfg.sim.fast_charge == "measured":  # the limit holds on the CPU time fast mode charges
        scale = cfg.sim.cpu_scale
        tracker.nmpc.compute_clock = lambda: time.thread_time() * scale
    else:
        tracker.nmpc.time_limit_ms = math.inf
    return tracker

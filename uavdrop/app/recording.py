"""Recording a flight without touching its code: observe the shared state, wrap the release rule.

:func:`attach_recorder` opens a :class:`~uavdrop.log.recorder.FlightRecorder`, activates it (so
:func:`uavdrop.log.recorder.record` calls anywhere reach it), wraps the mission's release rule
so that each check is logged with the estimates it was made on, and adds an observer task to the
application. The observer wakes at ``poll_hz`` and logs every shared-state snapshot that is new
since its last look (writers replace snapshots, never mutate them, so identity tells), each
phase transition with its reason, the failsafe, and, in simulation, the world's truth at the
control rate. A snapshot replaced twice between two looks is logged once (its newer value); gaps
show in the tension samples' ``seq``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import structlog

from uavdrop.app.application import Application
from uavdrop.control.release import ReleaseRule
from uavdrop.log import topics
from uavdrop.log.recorder import ClockMap, FlightRecorder
from uavdrop.log.topics import (
    FailsafeEvent,
    PhaseChange,
    ReleaseDecision,
    ReleaseInputs,
)
from uavdrop.state import LoadEstimate, ReleaseCheck, SharedState, TargetPrediction, VehicleState

log = structlog.get_logger("uavdrop.log")

POLL_HZ = 200.0
"""default rate at which the observer looks at the shared state [Hz] (above every writer's:
telemetry 50 Hz, tension 80 Hz, camera 30 Hz, control 50 Hz)"""

_STATE_TOPICS = (
    ("vehicle", topics.VEHICLE),
    ("tension", topics.TENSION),
    ("gripper", topics.GRIPPER),
    ("load", topics.LOAD),
    ("target", topics.TARGET),
    ("prediction", topics.PREDICTION),
    ("setpoint", topics.SETPOINT),
)


class RecordedReleaseRule:
    """A release rule that logs each check on /release_check with its inputs, then returns it."""

    def __init__(self, rule: ReleaseRule, recorder: FlightRecorder) -> None:
        self.rule = rule
        """the wrapped rule"""
        self.recorder = recorder

    @property
    def fired(self) -> bool:
        """Whether the wrapped rule has fired."""
        return self.rule.fired

    def check(
        self,
        t: float,
        vehicle: VehicleState,
        load: LoadEstimate | None,
        prediction: TargetPrediction | None,
    ) -> ReleaseCheck:
        """The wrapped rule's check at ``t`` [s], logged with the estimates it was given."""
        result = self.rule.check(t, vehicle, load, prediction)
        inputs = ReleaseInputs(
            vehicle_t_position=vehicle.t_position,
            vehicle_p_I=vehicle.p_I,
            vehicle_v_I=vehicle.v_I,
            load=load,
            prediction_t=None if prediction is None else prediction.t,
        )
        self.recorder.record(topics.RELEASE_CHECK, t, ReleaseDecision(t, result, inputs))
        return result

    def reset(self) -> None:
        """Re-arm the wrapped rule."""
        self.rule.reset()


class TruthSource(Protocol):
    """What a simulated world offers the flight log: its truth records for loop time ``t``."""

    def records(self, t: float) -> Iterable[tuple[str, object]]:
        """(topic, datum) pairs to log at ``t`` [s] (none when nothing is due)."""
        ...


async def observe(
    app: Application,
    recorder: FlightRecorder,
    *,
    truth: TruthSource | None = None,
    poll_hz: float = POLL_HZ,
    record_release: bool = True,
) -> None:
    """Log what changes in ``app.state`` (and ``truth``'s records) until cancelled.

    ``record_release``: also log ``state.release`` (outcome only) — off when the rule is a
    :class:`RecordedReleaseRule`, which logs each check with its inputs.
    """
    loop = asyncio.get_running_loop()
    period = 1.0 / poll_hz
    state: SharedState = app.state
    seen: dict[str, Any] = {}
    phases = 0
    failsafe = ""
    while True:
        t = loop.time()
        for attr, topic in _STATE_TOPICS:
            datum = getattr(state, attr)
            if datum is not None and datum is not seen.get(attr):
                seen[attr] = datum
                recorder.record(topic, t, datum)
        if record_release and state.release is not None and state.release is not seen.get("r"):
            seen["r"] = state.release
            recorder.record(
                topics.RELEASE_CHECK, t, ReleaseDecision(state.release.t, state.release, None)
            )
        for name, since, why in state.phase_log[phases:]:
            recorder.record(topics.PHASE, t, PhaseChange(app.t0 + since, name, why))
        phases = len(state.phase_log)
        if app.failsafe_reason and app.failsafe_reason != failsafe:
            failsafe = app.failsafe_reason
            recorder.record(topics.FAILSAFE, t, FailsafeEvent(t, failsafe))
        if truth is not None:
            for topic, datum in truth.records(t):
                recorder.record(topic, t, datum)
        recorder.tick(t)
        await asyncio.sleep(period)


def attach_recorder(
    app: Application,
    path: Path | str,
    *,
    truth: TruthSource | None = None,
    mission: object | None = None,
    poll_hz: float = POLL_HZ,
    flush_period_s: float = 0.05,
    clock: ClockMap | None = None,
    info: Mapping[str, str] | None = None,
) -> FlightRecorder:
    """Record the flight ``app`` is about to fly to the MCAP file ``path``; close it after.

    Call before ``app.run(mission)``, and ``recorder.close()`` after it returns (in a
    ``finally``). ``truth``: the simulated world's truth (``uavdrop.sim.truth_log``), logged on
    /truth/*;
    ``mission``: an object with a ``rule`` attribute (TrackAndReleaseMission), whose rule is
    wrapped in a :class:`RecordedReleaseRule`; ``info``: facts stored in the log's
    ``uavdrop.info`` metadata (scenario, seed, ...). The configuration is stored for replay.
    """
    recorder = FlightRecorder(
        path,
        flush_period_s=flush_period_s,
        clock=clock,
        config=app.cfg,
        metadata={"uavdrop.info": dict(info or {})},
    ).activate()
    wrapped = False
    if mission is not None and hasattr(mission, "rule"):
        mission.rule = RecordedReleaseRule(mission.rule, recorder)
        wrapped = True
    app.extra_tasks.append(
        (
            "recorder",
            lambda: observe(
                app, recorder, truth=truth, poll_hz=poll_hz, record_release=not wrapped
            ),
        )
    )
    log.info("recording the flight", path=str(recorder.path))
    return recorder

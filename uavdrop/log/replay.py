"""Replay: run estimation, prediction and the release check again on a recorded flight.

Each stage is fed what the log recorded and its output is compared with what the flight
recorded, so that a filter or a rule can be tuned on real flights without flying (pass a changed
configuration). Stages:

- **prediction**: a :class:`~uavdrop.prediction.bezier.BezierPredictor` fed every /target
  sample, asked at each recorded /prediction for the same times, once the samples up to that
  prediction's t_N are in; compared on p_T and v_T. A prediction whose t_N is not a recorded
  target time cannot be reproduced and is counted as skipped.
- **release**: the release rule (``make_release_rule``) run on the inputs each /release_check
  recorded (vehicle, load, and the /prediction it named), re-armed where the mission re-armed
  it (a return to the search phase); compared on t_h, the landing point, the miss and firing.
- **load UKF**: a :class:`~uavdrop.estimation.load_ukf.LoadUKF` fed /tension with the newest
  /vehicle acceleration and the camera's /load_measurement, evaluated at each /load message's
  log time; compared on n_I and the load angles. Approximate by construction: the log time is
  when the estimate was seen, a few ms after it was made.

Perception is not replayed: no detector runs on recorded /frames yet.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavdrop.config import Config
from uavdrop.control.release import make_release_rule
from uavdrop.estimation.load_ukf import LoadUKF
from uavdrop.log import topics
from uavdrop.log.reader import FlightLog
from uavdrop.prediction.bezier import BezierPredictor
from uavdrop.state import LoadEstimate, TargetPrediction, VehicleState

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class Difference:
    """How far the replayed values of one quantity lie from the recorded ones."""

    stage: str
    """prediction, release or load_ukf"""
    quantity: str
    """what is compared"""
    unit: str
    """unit of ``rms`` and ``max``"""
    samples: int
    """values compared"""
    rms: float
    """root mean square of the differences (vector norms for vectors)"""
    max: float
    """largest difference"""


@dataclass
class ReplayReport:
    """The differences per quantity, and what could not be replayed and why."""

    differences: list[Difference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """one line per stage skipped or partly replayed"""
    facts: dict[str, Any] = field(default_factory=dict)
    """other figures (firing times, counts)"""

    def add(self, stage: str, quantity: str, unit: str, diffs: list[float]) -> None:
        """Summarise the differences ``diffs`` of one quantity."""
        values = np.asarray([d for d in diffs if math.isfinite(d)], dtype=float)
        if values.size == 0:
            return
        self.differences.append(
            Difference(
                stage=stage,
                quantity=quantity,
                unit=unit,
                samples=int(values.size),
                rms=float(np.sqrt(np.mean(values**2))),
                max=float(np.max(np.abs(values))),
            )
        )

    def get(self, stage: str, quantity: str) -> Difference | None:
        """The difference of ``quantity`` in ``stage``, None when it was not compared."""
        return next(
            (d for d in self.differences if d.stage == stage and d.quantity == quantity), None
        )

    def as_dict(self) -> dict[str, Any]:
        """The JSON object of ``uavdrop replay --json``."""
        return {
            "differences": [asdict(d) for d in self.differences],
            "notes": list(self.notes),
            **self.facts,
        }

    def lines(self) -> list[str]:
        """The human-readable table."""
        out = [f"{'stage':<10} {'quantity':<28} {'samples':>7} {'rms':>12} {'max':>12}  unit"]
        for d in self.differences:
            out.append(
                f"{d.stage:<10} {d.quantity:<28} {d.samples:>7} {d.rms:>12.4g} {d.max:>12.4g}"
                f"  {d.unit}"
            )
        out += [f"{k}: {v}" for k, v in self.facts.items()]
        out += [f"note: {n}" for n in self.notes]
        return out


def _vec(value: Any) -> Arr:
    return np.asarray(value, dtype=float)


def _prediction(m: dict[str, Any]) -> TargetPrediction:
    return TargetPrediction(
        t=float(m["t"]),
        times=_vec(m["times"]),
        p_T_I=_vec(m["p_T_I"]),
        v_T_I=_vec(m["v_T_I"]),
        method=str(m.get("method", "bezier")),
    )


def _load(m: dict[str, Any]) -> LoadEstimate:
    return LoadEstimate(
        t=float(m["t"]),
        n_I=_vec(m["n_I"]),
        ndot_I=_vec(m["ndot_I"]),
        eta_L=(float(m["eta_L"][0]), float(m["eta_L"][1])),
        etadot_L=(float(m["etadot_L"][0]), float(m["etadot_L"][1])),
        tension_n=math.nan if m.get("tension_n") is None else float(m["tension_n"]),
    )


def _norms(a: Arr, b: Arr) -> list[float]:
    """Per-row Euclidean distances between two arrays of vectors."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return [float(x) for x in np.linalg.norm(d.reshape(d.shape[0], -1), axis=1)]


def _merged(log: FlightLog, *names: str) -> Iterator[tuple[float, str, dict[str, Any]]]:
    """(log time, topic, message) of the named topics in the order they were recorded."""
    rows = [
        (int(seq), float(t), topic, m)
        for topic in names
        if (s := log.get(topic)) is not None
        for seq, t, m in zip(s.seq, s.log_t, s.messages, strict=True)
    ]
    rows.sort(key=lambda r: (r[0], r[1]))  # sequence, then time (logs without sequences)
    for _, t, topic, m in rows:
        yield t, topic, m


def replay_prediction(log: FlightLog, cfg: Config, report: ReplayReport) -> None:
    """The Bezier stage on the recorded target samples, against the recorded predictions."""
    targets, preds = log.get(topics.TARGET), log.get(topics.PREDICTION)
    if targets is None or preds is None:
        report.notes.append("prediction: not replayed (the log needs /target and /prediction)")
        return
    predictor = BezierPredictor(cfg.bezier, cfg.target.height_m)
    samples = sorted(
        (float(m["t"]), _vec(m["p_T_I"])) for m in targets.messages if m.get("t") is not None
    )
    fed = 0
    dp: list[float] = []
    dv: list[float] = []
    skipped = methods = 0
    for m in preds.messages:
        recorded = _prediction(m)
        while fed < len(samples) and samples[fed][0] <= recorded.t:
            predictor.add(*samples[fed])
            fed += 1
        if fed == 0 or predictor.window.newest_t != recorded.t:
            skipped += 1
            continue
        replayed = predictor.predict(recorded.times)
        methods += replayed.method != recorded.method
        dp += _norms(replayed.p_T_I, recorded.p_T_I)
        dv += _norms(replayed.v_T_I, recorded.v_T_I)
    report.add("prediction", "p_T_I", "m", dp)
    report.add("prediction", "v_T_I", "m/s", dv)
    report.facts["prediction_method_mismatches"] = methods
    if skipped:
        report.notes.append(
            f"prediction: {skipped} of {len(preds)} predictions start from a t_N that is no "
            "recorded target time; not compared"
        )


def replay_release(log: FlightLog, cfg: Config, report: ReplayReport) -> None:
    """The release rule on each check's recorded inputs, against the recorded checks."""
    checks = log.get(topics.RELEASE_CHECK)
    if checks is None:
        report.notes.append("release: not replayed (no /release_check in the log)")
        return
    rule = make_release_rule(cfg)
    predictions: dict[float, TargetPrediction] = {}
    d_th: list[float] = []
    d_land: list[float] = []
    d_miss: list[float] = []
    fire_mismatch = without_inputs = 0
    fired: dict[str, float | None] = {"recorded": None, "replayed": None}
    last_phase = ""
    for _, topic, m in _merged(log, topics.PREDICTION, topics.PHASE, topics.RELEASE_CHECK):
        if topic == topics.PREDICTION:
            predictions[float(m["t"])] = _prediction(m)
            continue
        if topic == topics.PHASE:
            if m["phase"] == "search" and last_phase in ("approach", "track"):
                rule.reset()  # the mission re-arms the rule when the target is lost
            last_phase = str(m["phase"])
            continue
        inputs = m.get("inputs")
        if inputs is None:
            without_inputs += 1
            continue
        t = float(m["t"])
        vehicle = VehicleState(
            t=t,
            p_I=_vec(inputs["vehicle_p_I"]),
            v_I=_vec(inputs["vehicle_v_I"]),
            t_position=float(inputs["vehicle_t_position"]),
        )
        load = None if inputs["load"] is None else _load(inputs["load"])
        pt = inputs["prediction_t"]
        prediction = None if pt is None else predictions.get(float(pt))
        replayed = rule.check(t, vehicle, load, prediction)
        recorded = m["check"]
        if recorded["fire"] and fired["recorded"] is None:
            fired["recorded"] = t
        if replayed.fire and fired["replayed"] is None:
            fired["replayed"] = t
        fire_mismatch += bool(recorded["fire"]) != replayed.fire
        if replayed.t_h is not None and recorded["t_h"] is not None:
            d_th.append(replayed.t_h - float(recorded["t_h"]))
        if replayed.p_land_I is not None and recorded["p_land_I"] is not None:
            d_land += _norms(replayed.p_land_I[None, :], _vec(recorded["p_land_I"])[None, :])
        if replayed.miss_m is not None and recorded["miss_m"] is not None:
            d_miss.append(replayed.miss_m - float(recorded["miss_m"]))
    report.add("release", "t_h", "s", d_th)
    report.add("release", "p_land_I", "m", d_land)
    report.add("release", "miss_m", "m", d_miss)
    report.facts["release_fire_mismatches"] = fire_mismatch
    report.facts["release_fired_at_s"] = fired
    if without_inputs:
        report.notes.append(
            f"release: {without_inputs} checks were logged without their inputs (the rule was "
            "not wrapped by attach_recorder); not replayed"
        )


def replay_load_ukf(log: FlightLog, cfg: Config, report: ReplayReport) -> None:
    """The load UKF on the recorded tension, acceleration and camera n_I, against /load."""
    needed = (topics.TENSION, topics.LOAD_MEASUREMENT, topics.LOAD, topics.VEHICLE)
    missing = [name for name in needed if name not in log]
    if missing:
        report.notes.append(f"load_ukf: not replayed (the log has no {', '.join(missing)})")
        return
    ukf = LoadUKF(cfg.load, cfg.estimation.ukf)
    a_I = np.zeros(3)
    d_n: list[float] = []
    d_eta: list[float] = []
    for log_t, topic, m in _merged(log, *needed):
        if topic == topics.VEHICLE:
            a_I = _vec(m["a_I"])
        elif topic == topics.TENSION:
            ukf.add_input(float(m["t"]), float(m["tension_n"]), a_I)
        elif topic == topics.LOAD_MEASUREMENT:
            ukf.add_measurement(float(m["t"]), _vec(m["n_I"]))
        else:
            estimate = ukf.estimate(log_t)
            if estimate is None:
                continue
            recorded = _load(m)
            d_n += _norms(estimate.n_I[None, :], recorded.n_I[None, :])
            d_eta.append(math.degrees(math.hypot(*np.subtract(estimate.eta_L, recorded.eta_L))))
    report.add("load_ukf", "n_I", "-", d_n)
    report.add("load_ukf", "eta_L", "deg", d_eta)


def replay(log: FlightLog, cfg: Config | None = None) -> ReplayReport:
    """Replay every stage the log has the inputs for; ``cfg`` defaults to the recorded one."""
    cfg = cfg or log.config()
    report = ReplayReport()
    replay_prediction(log, cfg, report)
    replay_release(log, cfg, report)
    replay_load_ukf(log, cfg, report)
    report.notes.append("perception: not replayed (no detector runs on recorded frames yet)")
    return report

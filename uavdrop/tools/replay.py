"""Replay: run perception, estimation, prediction and the release check again on a recorded flight.

Each stage is fed what the log recorded and its output is compared with what the flight
recorded, so that a detector, a filter or a rule can be tuned on real flights without flying
(pass a changed configuration, or another detector). Stages:

- **perception** (when the log holds camera frames): the load detector and the target tracker
  on each recorded frame (:mod:`uavdrop.tools.replay_perception`); compared on the load pixel and
  n_I, the target pixel and p_T. Their detections replace the recorded ones of those frames in
  the prediction and load UKF stages.
- **prediction**: a :class:`~uavdrop.prediction.bezier.BezierPredictor` fed every target sample
  (/perception's p_T_I, or /target in a log without it), reset after a gap longer than
  ``[mission] target_lost_s`` as the pipeline does, asked at each recorded /prediction for the
  same times once the samples up to that prediction's t_N are in; compared on p_T and v_T. A
  prediction whose t_N is not a target time of the replay cannot be reproduced and is counted as
  skipped.
- **release**: the release rule (``make_release_rule``) run on the inputs each /release_check
  recorded (vehicle, load, and the /prediction it named), re-armed where the mission re-armed
  it (a return to the search phase); compared on t_h, the landing point, the miss and firing.
- **load UKF**: a :class:`~uavdrop.estimation.load_ukf.LoadUKF` fed /tension with the newest
  /vehicle acceleration and the camera's n_I (/perception, or /load_measurement in a log without
  it), evaluated at each /load message's log time; compared on n_I and the load angles.
  Approximate by construction: the log time is when the estimate was seen, a few ms after it was
  made.

The release stage always works on the recorded estimates.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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
from uavdrop.tools.replay_perception import (
    Detector,
    ReplayedPerception,
    replay_perception,
    with_detector,
)
from uavdrop.tools.replay_report import ReplayReport

Arr = NDArray[np.float64]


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
        # logs from before the drag state: no drag, as that code assumed
        d_I=_vec(m["d_I"]) if "d_I" in m else np.zeros(3),
        d_std_mps2=(
            0.0
            if "d_I" not in m
            else math.inf
            if m.get("d_std_mps2") is None
            else float(m["d_std_mps2"])
        ),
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


def _target_samples(
    log: FlightLog, replayed: ReplayedPerception | None
) -> list[tuple[float, Arr]] | None:
    """(t, p_T_I) of every target measurement, the replayed ones in place of the recorded ones
    of the replayed frames, in time order; None when the log has neither /perception nor
    /target."""
    records = log.get(topics.PERCEPTION)
    if records is None:
        targets = log.get(topics.TARGET)
        if targets is None:
            return None
        return sorted(
            (float(m["t"]), _vec(m["p_T_I"])) for m in targets.messages if m.get("t") is not None
        )
    samples: list[tuple[float, Arr]] = []
    for m in records.messages:
        t = float(m["t"])
        p = replayed.p_T_I[t] if replayed is not None and t in replayed.p_T_I else m["p_T_I"]
        if p is not None:
            samples.append((t, _vec(p)))
    return sorted(samples, key=lambda s: s[0])


def replay_prediction(
    log: FlightLog, cfg: Config, report: ReplayReport, replayed: ReplayedPerception | None = None
) -> None:
    """The Bezier stage on the target samples (``replayed``'s detections where it has them),
    against the recorded predictions."""
    samples = _target_samples(log, replayed)
    preds = log.get(topics.PREDICTION)
    if samples is None or preds is None:
        report.notes.append("prediction: not replayed (the log needs /target and /prediction)")
        return
    predictor = BezierPredictor(cfg.bezier, cfg.target.height_m)
    window = predictor.window
    fed = 0
    dp: list[float] = []
    dv: list[float] = []
    skipped = methods = 0
    for m in preds.messages:
        recorded = _prediction(m)
        while fed < len(samples) and samples[fed][0] <= recorded.t:
            t, p = samples[fed]
            if len(window) and t - window.newest_t > cfg.mission.target_lost_s:
                predictor.reset()  # as the pipeline: a lost target's old track predicts nothing
            predictor.add(t, p)
            fed += 1
        if fed == 0 or window.newest_t != recorded.t:
            skipped += 1
            continue
        replayed_prediction = predictor.predict(recorded.times)
        methods += replayed_prediction.method != recorded.method
        dp += _norms(replayed_prediction.p_T_I, recorded.p_T_I)
        dv += _norms(replayed_prediction.v_T_I, recorded.v_T_I)
    report.add("prediction", "p_T_I", "m", dp)
    report.add("prediction", "v_T_I", "m/s", dv)
    report.facts["prediction_method_mismatches"] = methods
    if skipped:
        report.notes.append(
            f"prediction: {skipped} of {len(preds)} predictions start from a t_N that is no "
            "target time of the replay; not compared"
        )


def replay_release(log: FlightLog, cfg: Config, report: ReplayReport) -> None:
    """The release rule on each check's recorded inputs, against the recorded checks."""
    checks = log.get(topics.RELEASE_CHECK)
    if checks is None:
        report.notes.append("release: not replayed (no /release_check in the log)")
        return
    rule = make_release_rule(cfg)
    # by t, all of them: a check can use a prediction the observer logs only on its next look
    preds = log.get(topics.PREDICTION)
    predictions = {float(m["t"]): _prediction(m) for m in (preds.messages if preds else [])}
    d_th: list[float] = []
    d_land: list[float] = []
    d_miss: list[float] = []
    fire_mismatch = without_inputs = 0
    fired: dict[str, float | None] = {"recorded": None, "replayed": None}
    last_phase = ""
    for _, topic, m in _merged(log, topics.PHASE, topics.RELEASE_CHECK):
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


def replay_load_ukf(
    log: FlightLog, cfg: Config, report: ReplayReport, replayed: ReplayedPerception | None = None
) -> None:
    """The load UKF on the recorded tension and acceleration and the camera's n_I
    (``replayed``'s where it has them), against /load."""
    measured = topics.PERCEPTION if topics.PERCEPTION in log else topics.LOAD_MEASUREMENT
    needed = (topics.TENSION, measured, topics.LOAD, topics.VEHICLE)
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
        elif topic == measured:
            t = float(m["t"])
            n = replayed.n_I[t] if replayed is not None and t in replayed.n_I else m["n_I"]
            if n is not None:
                ukf.add_measurement(t, _vec(n))
        else:
            estimate = ukf.estimate(log_t)
            if estimate is None:
                continue
            recorded = _load(m)
            d_n += _norms(estimate.n_I[None, :], recorded.n_I[None, :])
            d_eta.append(math.degrees(math.hypot(*np.subtract(estimate.eta_L, recorded.eta_L))))
    report.add("load_ukf", "n_I", "-", d_n)
    report.add("load_ukf", "eta_L", "deg", d_eta)


def replay(
    log: FlightLog, cfg: Config | None = None, *, detector: Detector | None = None
) -> ReplayReport:
    """Replay every stage the log has the inputs for; ``cfg`` defaults to the recorded one,
    ``detector`` to its ``[perception] detector``."""
    cfg = with_detector(cfg or log.config(), detector)
    report = ReplayReport()
    replayed = replay_perception(log, cfg, report)
    replay_prediction(log, cfg, report, replayed)
    replay_release(log, cfg, report)
    replay_load_ukf(log, cfg, report, replayed)
    if replayed:
        report.notes.append(
            f"prediction, load_ukf: fed the replayed detections of {len(replayed)} frames"
        )
    return report

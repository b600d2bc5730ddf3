"""``uavdrop bench autopilot``: how well the emulated autopilots and the controller's model
reproduce the recorded SITL traces (``tests/data/sitl``): for each trace, fit = 1 - NRMSE of the
emulator's loops (:func:`uavdrop.sim.loop_replay.emulator_fit`) and of the NMPC's model
(:func:`uavdrop.model.traces.model_response`, ``[vehicle]`` with each autopilot's tilt loops),
both open loop on the recorded setpoints. The model's fit is null where it takes no such input
(PX4's thrust steps)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from uavdrop.config import Config, load_config
from uavdrop.model.dynamics import ModelParams
from uavdrop.model.traces import fit_score, load_traces, model_response
from uavdrop.sim.loop_replay import emulator_fit

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "sitl"
AUTOPILOTS = ("ardupilot", "px4")


def bench_autopilot(cfg: Config, data: Path = DATA) -> dict[str, Any]:
    """``{autopilot: {"traces": [{name, large, emulator_fit, model_fit}]}}``, fits in [-]."""
    out: dict[str, Any] = {}
    for ap in AUTOPILOTS:
        prm = ModelParams.from_config(cfg, ap)
        tilt_delay_s = cfg.vehicle.tilt_loop(ap).tilt_delay_s
        rows = []
        for trace in load_traces(data / ap):
            predicted = model_response(trace, prm, tilt_delay_s)
            model = fit_score(trace.response(), predicted)
            rows.append(
                {
                    "name": trace.name,
                    "large": trace.large,
                    "emulator_fit": round(emulator_fit(trace, cfg), 4),
                    "model_fit": None if math.isnan(model) else round(model, 4),
                }
            )
        out[ap] = {"traces": rows}
    return out


def main(as_json: bool, config_path: Path | None = None) -> int:
    """Print the bench (a table, or JSON with ``as_json``); exit status 0."""
    result = bench_autopilot(load_config(config_path))
    if as_json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{'autopilot':10} {'trace':20} {'large':5} {'emulator':>9} {'model':>9}")
    for ap, body in result.items():
        for row in body["traces"]:
            model = "-" if row["model_fit"] is None else f"{100 * row['model_fit']:8.1f}%"
            print(
                f"{ap:10} {row['name']:20} {'yes' if row['large'] else '':5} "
                f"{100 * row['emulator_fit']:8.1f}% {model:>9}"
            )
    return 0

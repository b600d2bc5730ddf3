"""``uavdrop bench sim``: how fast the simulator flies, in simulated seconds per CPU second.

Flies the scenario (default: the plain configuration) in fast mode twice in this process: with
truth estimates and no rendering (``[estimation] source = "truth"``, ``[sim] render_camera =
false``: the world, the links, the autopilot, the estimator's inputs and the controller), and
with the full camera pipeline (the renderer, the detectors, the tracker, the UKF on them). Each
flight's cost is the CPU time of this process during the flight (``time.process_time``, all its
threads), so the figure is per core and holds on a loaded machine; imports are paid before the
first flight and not counted. ``realtime_factor`` is simulated seconds over CPU seconds: a
campaign on N cores flies about N times that many simulated seconds per second.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

from uavdrop.log.console import configure_logging
from uavdrop.sim.scenario import load_scenario

MODES: Mapping[str, tuple[Literal["truth", "camera"], bool]] = {
    "truth": ("truth", False),
    "camera": ("camera", True),
}
"""the benched pipelines: ``[estimation] source`` and ``[sim] render_camera``"""


@dataclass(frozen=True)
class SimSpeed:
    """One benched flight."""

    mode: str
    """a key of MODES"""
    sim_time_s: float
    """simulated flight time [s]"""
    cpu_s: float
    """CPU time of the flight, all threads of the process [s]"""
    wall_s: float
    """wall time of the flight [s]"""
    outcome: str
    """the flight's outcome (a bench of a flight that failed early says little)"""

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per CPU second [-]."""
        return self.sim_time_s / self.cpu_s

    def as_dict(self) -> dict[str, Any]:
        """The figures as a JSON object."""
        return {**asdict(self), "realtime_factor": round(self.realtime_factor, 3)}


def fly_mode(scenario_path: Path | None, seed: int, mode: str) -> SimSpeed:
    """Fly ``scenario_path`` with ``seed`` in fast mode with the pipeline ``mode``, timed."""
    from uavdrop.sim.flight import fly_sim

    base = load_scenario(scenario_path, seed=seed)
    source, render = MODES[mode]
    cfg = base.config
    cfg = replace(
        cfg,
        estimation=replace(cfg.estimation, source=source),
        sim=replace(cfg.sim, render_camera=render),
    )
    cpu0, wall0 = time.process_time(), time.perf_counter()
    summary = fly_sim(replace(base, config=cfg), fast=True)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return SimSpeed(mode, summary.sim_time_s, round(cpu, 3), round(wall, 3), summary.outcome)


def bench_sim(scenario: Path | None, seed: int) -> list[SimSpeed]:
    """Both modes of :data:`MODES`, after importing the simulator."""
    configure_logging("error")
    import uavdrop.sim.flight  # noqa: F401  (imports are not the flight's cost)

    return [fly_mode(scenario, seed, mode) for mode in MODES]


def print_report(speeds: list[SimSpeed], as_json: bool) -> None:
    """One line per mode, or the JSON list."""
    if as_json:
        print(json.dumps([s.as_dict() for s in speeds], indent=2))
        return
    for s in speeds:
        print(
            f"{s.mode:>6}: {s.realtime_factor:5.2f}x real time per CPU core  "
            f"({s.sim_time_s:.1f} s simulated in {s.cpu_s:.1f} s CPU, {s.wall_s:.1f} s wall; "
            f"{s.outcome})"
        )

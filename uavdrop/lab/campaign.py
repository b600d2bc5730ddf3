"""Monte Carlo campaigns: many randomized simulated flights, flown in parallel, summarized.

``uavdrop campaign --runs R --seed S`` derives R per-run seeds from S (NumPy ``SeedSequence``
children, so run i's seed depends on S and i only), draws each run's world from its seed within
the ``[campaign]`` ranges of ``config.toml`` (target speeds, turn rate, start; wind and gusts;
load-cell and camera noise; camera latency) and writes it as a scenario file
``DIR/scenarios/<seed>.toml``: the base scenario (``--scenario``, its faults and duration) with the
drawn values, the chosen controller and the run's seed. A value the base scenario sets itself
(its wind, say) is not drawn: the scenario's wins in every run (:func:`scenario_fixed`), and
campaign.json and the report list which. Each run flies that file in fast mode in a
worker process, exactly as ``uavdrop fly mission --sim --fast --scenario DIR/scenarios/<seed>.toml
--seed <seed>`` would, so any run can be re-flown alone and a seed's result does not depend on the
number of jobs. A run that raises is recorded with its error; the campaign goes on.

Runs with ``jobs`` > 1 fly on a Dask distributed cluster (:mod:`uavdrop.lab.cluster`): the one
at ``--cluster`` / ``[campaign] cluster``, or a local cluster of ``jobs`` worker processes; each
task carries its loaded scenario, so workers need neither the folder nor the configuration file.
As each flight finishes its outcome is written to ``DIR/results/<seed>.json``
(:mod:`uavdrop.lab.campaign_store`); ``--resume DIR`` flies only the runs without one.

Results land in ``DIR/campaign.json`` (see :func:`uavdrop.lab.campaign_report.summarize`),
``DIR/report.md`` with its histograms, and with ``logs`` each run's ``DIR/runs/<seed>/summary.json``
and its MCAP flight log ``DIR/runs/<seed>/flight.mcap`` (written by the worker as it flies, so a
run that raises leaves the log up to the error), which ``uavdrop plot`` and ``uavdrop replay``
open. Recording shifts the order in which the flight's tasks wake a little, so a run flown with a
log differs slightly from the same run flown without; each run's re-fly command in the report
records, or not, as the campaign did, and flies the same flight.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import shutil
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal, Protocol, TextIO

import numpy as np
import structlog

from uavdrop.config import (
    CampaignConfig,
    Config,
    ConfigError,
    consistency,
    default_config_path,
    merge,
)
from uavdrop.lab import campaign_store as store
from uavdrop.lab.campaign_report import (
    NO_RELEASE_CAUSES,
    UNSAFE_MISS_M,
    format_table,
    one_line,
    summarize,
    write_report,
)
from uavdrop.lab.cluster import check_address, open_client, run_all, worker_threads
from uavdrop.log.console import configure_logging
from uavdrop.sim.firmware_drive import board_problem
from uavdrop.sim.scenario import Scenario, load_scenario

Controller = Literal["nmpc", "pid"]
RUN_LOG = "flight.mcap"
"""name of a run's flight log in its folder ``DIR/runs/<seed>/``"""


class FlyFunction(Protocol):
    """Flies one scenario and returns its summary.json object."""

    def __call__(self, scenario: Scenario, log_path: Path | None = None) -> Mapping[str, Any]:
        """Fly ``scenario``, recording its MCAP flight log at ``log_path`` (None: no log)."""
        ...


RUN_LOG_LEVEL = "error"
"""log level of the flights themselves: their info lines would bury the progress bar"""
_RANDOMIZE_KEY = 0xCA3
"""spawn key of a run's randomization stream, apart from the world's own seeds of the same seed"""
BAR_WIDTH = 20
"""characters of the progress bar on a terminal"""
DEFAULT_RUNS = 20
"""runs of ``uavdrop campaign`` without ``--runs``"""


@dataclass(frozen=True)
class CampaignSpec:
    """What to fly: ``runs`` scenarios drawn from ``seed`` around a base scenario."""

    runs: int
    """number of randomized flights [-]"""
    seed: int
    """campaign seed; per-run seeds derive from it and the run index"""
    controller: Controller | None = None
    """overrides ``[control] kind`` (None: the configuration's)"""
    scenario: Path | None = None
    """base scenario TOML (None: the plain configuration); the drawn values override it"""
    base_config: Path | None = None
    """config.toml (None: the default lookup of :func:`uavdrop.config.load_config`)"""
    jobs: int | None = None
    """worker processes (None: all cores); 1 flies in this process"""
    cluster: str | None = None
    """Dask scheduler address tcp://HOST:PORT to fly on (None: ``[campaign] cluster``, and
    when that is empty a local cluster of ``jobs`` processes)"""
    out: Path | None = None
    """result folder (None: ``[log] dir``/campaign-<controller>-seed<seed>)"""
    logs: bool = False
    """write each run's summary.json and MCAP flight log under ``out/runs/<seed>/``"""
    sitl: str | None = None
    """the real autopilot (``ardupilot`` or ``px4``) the runs fly against in real time, as
    recorded in spec.json and campaign.json (None: the emulator); the ``fly`` function of
    :func:`run_campaign` flies them so (:mod:`uavdrop.lab.sitl_campaign`)"""

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            raise ConfigError(f"--runs {self.runs!r}: must be a whole number of runs >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed {self.seed!r}: must be a non-negative integer")
        if self.jobs is not None and (
            isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1
        ):
            raise ConfigError(
                f"--jobs {self.jobs!r}: must be a number of processes >= 1 (omit it for all cores)"
            )
        if self.controller not in (None, "nmpc", "pid"):
            raise ConfigError(f"--controller {self.controller!r}: must be 'nmpc' or 'pid'")
        if self.cluster is not None and self.jobs is not None:
            raise ConfigError(
                f"--jobs {self.jobs} with --cluster: the cluster's workers decide how many "
                "flights run at once; drop --jobs"
            )


@dataclass(frozen=True)
class RunParams:
    """One run's drawn world, in the units of config.toml (ENU, degrees at this edge)."""

    target_peak_speed_mps: float
    target_mean_speed_mps: float
    target_turn_rate_dps: float
    target_start_m: tuple[float, float]
    """east, north [m]"""
    target_start_heading_deg: float
    """ENU heading, 0 = east [deg]"""
    wind_mean_mps: tuple[float, float, float]
    """east, north, up [m/s]"""
    gust_intensity_mps: float
    tension_noise_n: float
    camera_noise_std_dn: float
    camera_latency_s: float

    def as_dict(self) -> dict[str, Any]:
        """The values as a JSON object (vectors as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def overrides(self) -> dict[str, Any]:
        """These values as config.toml overrides (a scenario's ``[config]`` table)."""
        return {
            "camera": {"latency_s": self.camera_latency_s},
            "sim": {
                "tension_noise_n": self.tension_noise_n,
                "target": {
                    "mean_speed_mps": self.target_mean_speed_mps,
                    "peak_speed_mps": self.target_peak_speed_mps,
                    "max_turn_rate_dps": self.target_turn_rate_dps,
                    "start_m": list(self.target_start_m),
                    "start_heading_deg": self.target_start_heading_deg,
                },
                "wind": {
                    "mean_mps": list(self.wind_mean_mps),
                    "gust_intensity_mps": self.gust_intensity_mps,
                },
                "camera": {"noise_std_dn": self.camera_noise_std_dn},
            },
        }


def flight_logs_from_command_line(description: str) -> list[Path]:
    """For scripts that read campaigns flown with ``--logs``: the command line's campaign
    folders (``--out``) and their runs' flight logs, ``DIR/runs/<seed>/flight.mcap``, sorted;
    exits with a usage error (status 2) when the folders hold none."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("campaigns", nargs="+", type=Path, help="campaign folders (--out)")
    args = parser.parse_args()
    logs = sorted(p for d in args.campaigns for p in Path(d).glob(f"runs/*/{RUN_LOG}"))
    if not logs:
        parser.error(f"no runs/*/{RUN_LOG} below the folders given: fly the campaign with --logs")
    return logs


def check_ranges(cfg: CampaignConfig) -> None:
    """Refuse a ``[campaign]`` range whose low end exceeds its high end (naming the key)."""
    bad = [
        f"[campaign] {name} = {list(value)}: the low end exceeds the high end; write [low, high]"
        for name, value in asdict(cfg).items()
        if isinstance(value, tuple) and value[0] > value[1]
    ]
    if bad:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(bad))


def run_seeds(seed: int, runs: int) -> list[int]:
    """The per-run seeds of campaign ``seed``: distinct 32-bit integers, run i's from (seed, i).

    A drawn seed equal to an earlier run's (rare) is replaced by one from that child's own child,
    so the list is the same whoever computes it.
    """
    seeds: list[int] = []
    used: set[int] = set()
    for child in np.random.SeedSequence(seed).spawn(runs):
        source = child
        candidate = int(source.generate_state(1)[0])
        while candidate in used:
            source = source.spawn(1)[0]
            candidate = int(source.generate_state(1)[0])
        used.add(candidate)
        seeds.append(candidate)
    return seeds


def draw_params(seed: int, cfg: Config) -> RunParams:
    """Run ``seed``'s world within ``cfg.campaign``'s ranges (the mean speed at most the peak).

    Values are rounded to the precision a scenario file shows, so the file holds what was flown.
    """
    c = cfg.campaign
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_RANDOMIZE_KEY,)))

    def uniform(bounds: tuple[float, float]) -> float:
        return float(rng.uniform(*bounds))

    peak = round(uniform(c.target_peak_speed_mps), 3)
    mean = min(round(uniform(c.target_mean_speed_mps), 3), peak)
    turn = round(uniform(c.target_turn_rate_dps), 1)
    distance = uniform(c.target_start_distance_m)
    bearing = rng.uniform(0.0, 2.0 * math.pi)
    heading = round(float(rng.uniform(0.0, 360.0)), 1)
    wind = uniform(c.wind_speed_mps)
    wind_dir = rng.uniform(0.0, 2.0 * math.pi)
    return RunParams(
        target_peak_speed_mps=peak,
        target_mean_speed_mps=mean,
        target_turn_rate_dps=turn,
        target_start_m=(
            round(distance * math.cos(bearing), 2),
            round(distance * math.sin(bearing), 2),
        ),
        target_start_heading_deg=heading,
        wind_mean_mps=(
            round(wind * math.cos(wind_dir), 3),
            round(wind * math.sin(wind_dir), 3),
            0.0,
        ),
        gust_intensity_mps=round(uniform(c.gust_intensity_mps), 3),
        tension_noise_n=round(uniform(c.tension_noise_n), 4),
        camera_noise_std_dn=round(uniform(c.camera_noise_std_dn), 2),
        camera_latency_s=round(uniform(c.camera_latency_s), 4),
    )


DRAWN_KEYS: dict[str, tuple[str, ...]] = {
    "target_mean_speed_mps": ("sim", "target", "mean_speed_mps"),
    "target_peak_speed_mps": ("sim", "target", "peak_speed_mps"),
    "target_turn_rate_dps": ("sim", "target", "max_turn_rate_dps"),
    "target_start_m": ("sim", "target", "start_m"),
    "target_start_heading_deg": ("sim", "target", "start_heading_deg"),
    "wind_mean_mps": ("sim", "wind", "mean_mps"),
    "gust_intensity_mps": ("sim", "wind", "gust_intensity_mps"),
    "tension_noise_n": ("sim", "tension_noise_n"),
    "camera_noise_std_dn": ("sim", "camera", "noise_std_dn"),
    "camera_latency_s": ("camera", "latency_s"),
}
"""each drawn value (a field of :class:`RunParams`) and the config.toml key it lands in"""


def config_key(path: Sequence[str]) -> str:
    """A config.toml key as the messages name it: ``[sim.target] peak_speed_mps``."""
    return f"[{'.'.join(path[:-1])}] {path[-1]}"


def scenario_fixed(base_raw: Mapping[str, Any]) -> dict[str, Any]:
    """The drawn values a base scenario sets itself (field of :class:`RunParams` → its value).

    These win over the campaign's draw: a scenario that sets its wind flies its wind in every
    run, and only what it leaves open is drawn.
    """
    overrides = base_raw.get("config", {})
    fixed: dict[str, Any] = {}
    for name, path in DRAWN_KEYS.items():
        node: Any = overrides
        for part in path:
            node = node.get(part) if isinstance(node, Mapping) else None
        if node is not None:
            fixed[name] = tuple(node) if isinstance(node, list) else node
    return fixed


def with_fixed(params: RunParams, fixed: Mapping[str, Any]) -> RunParams:
    """``params`` with the base scenario's own values (:func:`scenario_fixed`) in place of the
    drawn ones; a drawn mean speed above a fixed peak is cut to it, a drawn peak below a fixed
    mean raised to it."""
    values = {k: v for k, v in fixed.items() if k in DRAWN_KEYS}
    out = replace(params, **values)
    if out.target_mean_speed_mps > out.target_peak_speed_mps:
        if "target_mean_speed_mps" in values and "target_peak_speed_mps" not in values:
            out = replace(out, target_peak_speed_mps=out.target_mean_speed_mps)
        elif "target_mean_speed_mps" not in values:
            out = replace(out, target_mean_speed_mps=out.target_peak_speed_mps)
    return out


RANGE_KEYS: dict[str, str] = {
    "target_mean_speed_mps": "target_mean_speed_mps",
    "target_peak_speed_mps": "target_peak_speed_mps",
    "target_turn_rate_dps": "target_turn_rate_dps",
    "target_start_m": "target_start_distance_m",
    "wind_mean_mps": "wind_speed_mps",
    "gust_intensity_mps": "gust_intensity_mps",
    "tension_noise_n": "tension_noise_n",
    "camera_noise_std_dn": "camera_noise_std_dn",
    "camera_latency_s": "camera_latency_s",
}
"""each drawn value with a range (a field of :class:`RunParams`) and its ``[campaign]`` key"""


def drawn_figures(results: Sequence[Mapping[str, Any]], cfg: CampaignConfig) -> dict[str, Any]:
    """What the runs flew, per drawn value: its ``[campaign]`` key and range and the flown
    values' ``{min, mean, max}`` (the start as its distance from home, the wind as its speed)."""

    def flown(record: Mapping[str, Any], name: str) -> float:
        value = record["params"][name]
        return math.hypot(*value[:2]) if isinstance(value, list) else float(value)

    out: dict[str, Any] = {}
    for name, key in RANGE_KEYS.items():
        values = [flown(r, name) for r in results if r.get("params")]
        out[name] = {
            "key": f"[campaign] {key}",
            "range": list(getattr(cfg, key)),
            "min": round(min(values), 4) if values else None,
            "mean": round(float(np.mean(values)), 4) if values else None,
            "max": round(max(values), 4) if values else None,
        }
    return out


def run_scenario_table(
    base_raw: Mapping[str, Any],
    *,
    base_name: str,
    params: RunParams,
    seed: int,
    controller: Controller,
    where: str,
) -> dict[str, Any]:
    """The scenario file of one run: the base scenario's table with the drawn values on top."""
    table = dict(base_raw)
    description = f"{where}; drawn from {base_name}"
    if base_raw.get("description"):
        description += f": {base_raw['description']}"
    table.update(name=f"{base_name}-{seed}", description=description, seed=seed)
    overrides = merge(params.overrides(), {"control": {"kind": controller}})
    table["config"] = merge(base_raw.get("config", {}), overrides)
    return table


def to_toml(table: Mapping[str, Any]) -> str:
    """Write a scenario table as TOML (tables, arrays of tables, strings, numbers, booleans)."""
    lines: list[str] = []
    _emit_table(table, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _emit_table(table: Mapping[str, Any], path: tuple[str, ...], lines: list[str]) -> None:
    subtables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    arrays = {
        k: v
        for k, v in table.items()
        if isinstance(v, list) and v and all(isinstance(i, Mapping) for i in v)
    }
    scalars = {k: v for k, v in table.items() if k not in subtables and k not in arrays}
    if path and (scalars or not subtables):
        lines.append(f"\n[{'.'.join(path)}]")
    lines.extend(f"{key} = {_toml_value(value)}" for key, value in scalars.items())
    for key, sub in subtables.items():
        _emit_table(sub, (*path, key), lines)
    for key, items in arrays.items():
        for item in items:
            lines.append(f"\n[[{'.'.join((*path, key))}]]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in item.items())


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r}: a scenario file holds finite numbers only")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"{value!r}: no TOML form for {type(value).__name__}")


@dataclass(frozen=True)
class RunTask:
    """One run to fly: everything a worker process needs, picklable."""

    index: int
    seed: int
    scenario_path: Path
    base_config: Path
    fly: FlyFunction
    log_path: Path | None = None
    """where the run records its MCAP flight log (None: no log)"""
    scenario: Scenario | None = None
    """the scenario file loaded, travelling with the task so that the worker flying it reads
    no file (None: the worker loads ``scenario_path`` with ``base_config``)"""


@dataclass(frozen=True)
class RunOutcome:
    """What a worker brings back: the summary, or the error the run raised."""

    summary: Mapping[str, Any] | None
    error: str | None
    wall_time_s: float
    traceback: str | None = None
    """where ``error`` was raised (the formatted traceback), None without an error"""


def fly_fast(scenario: Scenario, log_path: Path | None = None) -> Mapping[str, Any]:
    """The campaign's flight: ``scenario`` in fast mode, its summary.json object; recorded to
    the MCAP file ``log_path`` when given."""
    from uavdrop.sim.flight import fly_sim

    return fly_sim(scenario, fast=True, log_path=log_path).as_dict()


def fly_task(task: RunTask) -> RunOutcome:
    """Fly one run from its scenario file; an exception becomes the recorded error."""
    start = time.perf_counter()
    try:
        scenario = task.scenario or load_scenario(
            task.scenario_path, task.base_config, seed=task.seed
        )
        summary: Mapping[str, Any] | None = task.fly(scenario, task.log_path)
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        structlog.get_logger("uavdrop.campaign").error(
            "run raised", seed=task.seed, error=error, where=f"{frame.filename}:{frame.lineno}"
        )
        return RunOutcome(None, error, time.perf_counter() - start, traceback.format_exc())
    return RunOutcome(summary, None, time.perf_counter() - start)


def fly_task_quietly(task: RunTask) -> RunOutcome:
    """:func:`fly_task` in a worker process: its flights log at RUN_LOG_LEVEL only."""
    configure_logging(RUN_LOG_LEVEL)
    return fly_task(task)


def make_record(
    task: RunTask, params: RunParams, outcome: RunOutcome, success_radius_m: float, d_m: float
) -> dict[str, Any]:
    """One run's entry of ``results``: its seed, scenario, drawn world, outcome class and figures.

    ``outcome_class`` is one of :data:`~uavdrop.lab.campaign_report.OUTCOME_CLASSES`:

    - ``unsafe_release``: the load was released and landed beyond
      :data:`~uavdrop.lab.campaign_report.UNSAFE_MISS_M` from the box centre (or no touchdown
      was measured), or the gripper opened without the mission's release, or after the
      autopilot took over (a ``failsafe`` phase began before the release); ``unsafe_why`` says
      which;
    - ``success``: released and landed within ``success_radius_m`` of the box centre;
    - ``missed_release``: released and landed outside it (but within the unsafe distance);
    - ``no_release``: the run flew and never released; ``no_release_cause`` says why (a key of
      :data:`~uavdrop.lab.campaign_report.NO_RELEASE_CAUSES`, from the summary's ``end_cause``,
      else its failsafe and phases);
    - ``error``: the run raised.

    ``miss_m`` is the touchdown's distance from the box centre, ``success`` whether the class is
    ``success``; ``time_to_release_s`` counts from the start of tracking; ``false_release``
    whether a release the rule fired (it predicted a hit: ``predicted_miss_m`` within d) missed
    the box (None without a release by the rule or without a touchdown); ``track_swing_deg`` is
    the largest swing in the track phase before the release (the summary's
    ``track_max_load_angle_deg``; None when the run never tracked), ``max_swing_deg`` over the
    whole flight; ``log`` is the run's flight log, None when it wrote none.

    A miss splits into two errors of the release's prediction (horizontal, [m]), both taken
    where the load crossed the box top's plane z = h (the plane the release predicts for; a load
    beside the box falls on to the ground and lands further on):
    ``load_error_m`` between the predicted and the measured crossing, and
    ``target_error_m`` between the box centre predicted for it and where it was. Summaries
    without the crossing (older flights) fall back on the touch-down.
    """
    s = outcome.summary or {}
    miss = _number(s.get("miss_distance_m"))
    released = bool(s.get("released", False))
    predicted = _number(s.get("release_predicted_miss_m"))
    release_t = _number(s.get("release_time_s"))
    phases = [(str(name), float(t)) for name, t in s.get("phases", [])]
    track_t = next((t for name, t in phases if name == "track"), None)
    in_box = bool(s.get("landed_in_box", False))
    by_rule = released and release_t is not None
    unsafe_why = None
    cause = None
    if outcome.error is not None:
        outcome_class = "error"
    elif released:
        unsafe_why = _unsafe_why(s, phases, miss, release_t)
        if unsafe_why is not None:
            outcome_class = "unsafe_release"
        elif miss is not None and miss <= success_radius_m:
            outcome_class = "success"
        else:
            outcome_class = "missed_release"
    else:
        outcome_class = "no_release"
        cause = no_release_cause(s, phases)
    return {
        "index": task.index,
        "seed": task.seed,
        "scenario": str(task.scenario_path),
        "error": outcome.error,
        "outcome": s.get("outcome"),
        "outcome_class": outcome_class,
        "no_release_cause": cause,
        "unsafe_why": unsafe_why,
        "end_reason": s.get("end_reason") or None,
        "end_cause": s.get("end_cause") or None,
        "failsafe_reason": s.get("failsafe_reason") or None,
        "link_errors": _link_errors(s),
        "released": released,
        "time_to_release_s": (
            None if release_t is None or track_t is None else round(release_t - track_t, 3)
        ),
        "miss_m": miss,
        "landed_in_box": in_box,
        "success": outcome_class == "success",
        "predicted_miss_m": predicted,
        "false_release": (
            None
            if not by_rule or miss is None or (predicted is not None and predicted > d_m)
            else not in_box
        ),
        "load_error_m": _distance(
            s.get("release_predicted_landing_xy_I"),
            s.get("top_crossing_xy_I", s.get("landing_xy_I")),
        ),
        "target_error_m": _distance(
            s.get("release_predicted_target_xy_I"),
            s.get("box_centre_at_top_crossing_xy_I", s.get("box_centre_at_landing_xy_I")),
        ),
        "track_swing_deg": _number(s.get("track_max_load_angle_deg")),
        "max_swing_deg": _number(s.get("max_load_angle_deg")),
        "tracking_rms_m": _number(s.get("tracking_rms_m")),
        "target_speed_max_mps": _number(s.get("target_speed_max_mps")),
        "sim_time_s": _number(s.get("sim_time_s")),
        "wall_time_s": round(outcome.wall_time_s, 3),
        "log": str(task.log_path) if task.log_path and task.log_path.is_file() else None,
        "params": params.as_dict(),
    }


def _unsafe_why(
    s: Mapping[str, Any],
    phases: Sequence[tuple[str, float]],
    miss: float | None,
    release_t: float | None,
) -> str | None:
    """Why a released run's release was unsafe, None when it was not."""
    if release_t is None:
        return "the gripper opened without the mission's release"
    failsafe_t = next((t for name, t in phases if name == "failsafe"), None)
    if failsafe_t is not None and failsafe_t <= release_t:
        reason = s.get("failsafe_reason") or "a failsafe"
        return f"released at {release_t:.1f} s, after the autopilot took over ({reason})"
    if miss is None:
        return "released, but no touchdown was measured"
    if miss > UNSAFE_MISS_M:
        return f"landed {miss:.2f} m from the box centre, beyond {UNSAFE_MISS_M:g} m"
    return None


def no_release_cause(s: Mapping[str, Any], phases: Sequence[tuple[str, float]]) -> str:
    """Why a run that flew never released, a key of
    :data:`~uavdrop.lab.campaign_report.NO_RELEASE_CAUSES`: the mission's ``end_cause`` where the
    summary has it (a safety limit's return counts as a failsafe), else from its outcome,
    failsafe and phases (older summaries)."""
    cause = s.get("end_cause") or ""
    if s.get("outcome") == "preflight_failed" or cause == "preflight_refused":
        return "preflight_refused"
    if cause in ("failsafe", "limit"):
        return "failsafe"
    if cause in NO_RELEASE_CAUSES:
        return str(cause)
    if s.get("failsafe_reason"):
        return "failsafe"
    names = [name for name, _ in phases]
    if "approach" not in names:
        return "target_never_found"
    last = [name for name in names if name in ("search", "approach", "track")][-1]
    return "target_lost" if last == "search" else "no_release_opportunity"


def _distance(a: object, b: object) -> float | None:
    """Horizontal distance [m] between two ``[x, y]`` lists of a summary; None if one is absent."""
    if not (isinstance(a, list) and isinstance(b, list) and len(a) == len(b) == 2):
        return None
    return round(math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1])), 4)


def _number(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


class Progress:
    """done/total, failed, running, the running success rate and an ETA on ``stream``.

    On a terminal one line is rewritten in place (also when only the running count changes);
    otherwise each finished run prints a line.
    """

    def __init__(self, total: int, stream: TextIO, tty: bool | None = None) -> None:
        self.total = total
        self.stream = stream
        self.tty = stream.isatty() if tty is None else tty
        self.done = 0
        self.failed = 0
        """finished runs that raised"""
        self.running = 0
        """runs being flown now"""
        self.successes = 0
        self._start = time.perf_counter()
        if self.tty:
            self.stream.write(f"\r[{'.' * BAR_WIDTH}] campaign 0/{total}")
            self.stream.flush()

    def update(self, record: Mapping[str, Any]) -> None:
        """Count one finished run and show the state."""
        self.done += 1
        self.failed += bool(record["error"])
        self.successes += bool(record["success"])
        self.running = min(self.running, self.total - self.done)
        if self.tty:
            self._redraw()
        else:
            self.stream.write(f"{self._head()}  (seed {record['seed']}: {_run_result(record)})\n")
            self.stream.flush()

    def set_running(self, running: int) -> None:
        """Show that ``running`` runs are being flown now."""
        if running != self.running:
            self.running = running
            if self.tty and self.done < self.total:
                self._redraw()

    def _head(self) -> str:
        width = len(str(self.total))
        success = f"{self.successes / self.done:6.1%}" if self.done else "   -  "
        eta = (
            _duration((time.perf_counter() - self._start) / self.done * (self.total - self.done))
            if self.done
            else "-"
        )
        return (
            f"campaign {self.done:>{width}}/{self.total}  failed {self.failed}  running "
            f"{self.running}  success {success}  ETA {eta}"
        )

    def _redraw(self) -> None:
        filled = round(BAR_WIDTH * self.done / self.total)
        bar = "#" * filled + "." * (BAR_WIDTH - filled)
        self.stream.write(f"\r[{bar}] {self._head()}")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def _duration(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def _run_result(record: Mapping[str, Any]) -> str:
    if record["error"]:
        return f"error {one_line(record['error'])}"
    kind = str(record.get("outcome_class") or "").replace("_", " ")
    if record["miss_m"] is not None:
        return f"miss {record['miss_m']:.2f} m" + (f", {kind}" if kind else "")
    if record["released"]:
        return "released, no touchdown"
    cause = record.get("no_release_cause")
    return f"no release ({cause.replace('_', ' ')})" if cause else "no release"


@contextlib.contextmanager
def _quiet_flights() -> Iterator[None]:
    """Log flights flown in this process at RUN_LOG_LEVEL, restoring the logging after."""
    saved = structlog.get_config()
    configure_logging(RUN_LOG_LEVEL)
    try:
        yield
    finally:
        structlog.configure(**saved)


def _fly_all(
    tasks: Sequence[RunTask],
    jobs: int,
    on_done: Callable[[RunTask, RunOutcome], None],
    *,
    cluster: str | None = None,
    cluster_source: str = "--cluster",
    on_running: Callable[[int], None] | None = None,
) -> int:
    """Fly ``tasks``, reporting each as it ends: on the Dask scheduler at ``cluster``, else on a
    local cluster of ``jobs`` processes, or with ``jobs`` 1 in this process. ``on_running``
    hears how many flights are being flown whenever that may have changed. Returns how many
    flights could fly at once (on a cluster: its worker threads when the flights were sent)."""
    if cluster is None and jobs == 1:
        with _quiet_flights():
            for task in tasks:
                if on_running is not None:
                    on_running(1)
                on_done(task, fly_task(task))
        return 1

    def done(task: RunTask, result: RunOutcome | BaseException) -> None:
        if isinstance(result, BaseException):  # the task never finished: its workers died
            error = f"worker failed: {type(result).__name__}: {result}"
            result = RunOutcome(None, error, 0.0)
        on_done(task, result)

    with open_client(cluster, jobs, source=cluster_source) as client:
        threads = worker_threads(client)
        run_all(client, fly_task_quietly, tasks, done, name="flight", on_tick=on_running)
    return threads


def default_jobs() -> int:
    """All cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_campaign(
    spec: CampaignSpec,
    *,
    progress: TextIO | None = None,
    fly: FlyFunction | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Fly the campaign of ``spec``; returns the campaign.json object, also written to its folder.

    Copies the configuration to ``out/config.toml`` (every run and re-fly command reads that
    snapshot), records the spec in ``out/spec.json``, writes ``out/scenarios/<seed>.toml`` for
    every run before flying any, each flight's outcome to ``out/results/<seed>.json`` as it
    finishes, ``out/campaign.json`` at the end and, with ``spec.logs``,
    ``out/runs/<seed>/summary.json`` and the run's flight log ``out/runs/<seed>/flight.mcap``.
    ``progress``: a stream for the progress bar (None: silent). ``fly`` flies one scenario
    (None: :func:`fly_fast`; a module-level function, so that worker processes can import it).
    ``resume``: ``out`` holds this campaign, begun before; fly only the runs without a result
    there (without it, results already in ``out`` are discarded).
    Raises :class:`ConfigError` on a bad scenario or range before anything flies.
    """
    source_config = spec.base_config or default_config_path()
    first = load_scenario(spec.scenario, source_config)
    problem = board_problem(first.config.sim, (f.kind for f in first.faults), fast=not spec.sitl)
    if problem is not None:  # a fast campaign on the firmware board: every run would fail
        raise ConfigError(problem)
    controller: Controller = spec.controller or first.config.control.kind
    out = spec.out or Path(first.config.log.dir) / f"campaign-{controller}-seed{spec.seed}"
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    # Every run reads this snapshot, so later edits of config.toml change neither the runs
    # still to fly nor the re-fly commands.
    config_path = out / "config.toml"
    if not (config_path.exists() and config_path.samefile(source_config)):
        config_path.write_bytes(source_config.read_bytes())
    base = load_scenario(spec.scenario, config_path)
    cfg = base.config
    check_ranges(cfg.campaign)
    base_raw: dict[str, Any] = (
        tomllib.loads(spec.scenario.read_text(encoding="utf-8")) if spec.scenario else {}
    )
    if not resume:
        shutil.rmtree(out / store.RESULTS_DIR, ignore_errors=True)
        store.save_spec(
            out,
            {
                "runs": spec.runs,
                "seed": spec.seed,
                "controller": controller,
                "scenario": str(spec.scenario.resolve()) if spec.scenario else None,
                "config": str(source_config.resolve()),
                "logs": spec.logs,
                "sitl": spec.sitl,
            },
        )
    cluster, cluster_source = spec.cluster, "--cluster"
    if cluster is None and cfg.campaign.cluster:
        cluster, cluster_source = cfg.campaign.cluster, "[campaign] cluster"
    if cluster is not None:
        check_address(cluster, cluster_source)
    seeds = run_seeds(spec.seed, spec.runs)
    fixed = scenario_fixed(base_raw)  # the base scenario's own values win over the draw
    tasks: list[RunTask] = []
    params: dict[int, RunParams] = {}
    for index, seed in enumerate(seeds):
        params[seed] = with_fixed(draw_params(seed, cfg), fixed)
        where = f"uavdrop campaign --seed {spec.seed}, run {index + 1} of {spec.runs}"
        table = run_scenario_table(
            base_raw,
            base_name=base.name,
            params=params[seed],
            seed=seed,
            controller=controller,
            where=where,
        )
        path = out / "scenarios" / f"{seed}.toml"
        text = to_toml(table)
        if resume and path.is_file() and path.read_text(encoding="utf-8") != text:
            raise ConfigError(
                f"--resume {out}: {path} is not the run the campaign's spec draws now; the base "
                "scenario or the configuration changed since it began: start a new campaign"
            )
        path.write_text(text, encoding="utf-8")
        scenario = load_scenario(path, config_path, seed=seed)  # refuse a bad draw before flying
        log_path = None
        if spec.logs:
            log_path = out / "runs" / str(seed) / RUN_LOG
            log_path.parent.mkdir(parents=True, exist_ok=True)
        tasks.append(RunTask(index, seed, path, config_path, fly or fly_fast, log_path, scenario))

    records: dict[int, dict[str, Any]] = {}
    bar: Progress | None = None

    def on_done(task: RunTask, outcome: RunOutcome, *, flown: bool = True) -> None:
        record = make_record(
            task, params[task.seed], outcome, cfg.campaign.success_radius_m, cfg.release.d_m
        )
        records[task.index] = record
        if flown and not (outcome.error or "").startswith("worker failed"):
            store.write_json_atomically(store.result_path(out, task.seed), _outcome_json(outcome))
        if task.log_path is not None and outcome.summary is not None:
            text = json.dumps(outcome.summary, indent=2) + "\n"
            (task.log_path.parent / "summary.json").write_text(text, encoding="utf-8")
        if bar is not None and flown:
            bar.update(record)

    done = store.finished(out) if resume else {}
    for task in tasks:
        if task.seed in done:
            on_done(task, _outcome_from_json(done[task.seed]), flown=False)
    to_fly = [t for t in tasks if t.index not in records]
    if progress is not None:
        if resume:
            progress.write(
                f"resuming {out}: {len(records)} of {spec.runs} runs done, "
                f"flying the other {len(to_fly)}\n"
            )
        bar = Progress(len(to_fly), progress) if to_fly else None
    start = time.perf_counter()
    jobs = min(spec.jobs or default_jobs(), spec.runs)
    if to_fly:
        at_once = _fly_all(
            to_fly,
            min(jobs, len(to_fly)),
            on_done,
            cluster=cluster,
            cluster_source=cluster_source,
            on_running=None if bar is None else bar.set_running,
        )
        jobs = jobs if cluster is None else at_once
    results = [records[i] for i in range(spec.runs)]
    campaign: dict[str, Any] = {
        "seed": spec.seed,
        "controller": controller,
        "scenario": str(spec.scenario) if spec.scenario else None,
        "config": str(config_path),
        "jobs": jobs,
        "cluster": cluster,
        "sitl": spec.sitl,
        "wall_time_s": round(time.perf_counter() - start, 3),
        **summarize(results, cfg.campaign.success_radius_m, cfg.release.d_m),
        "drawn": drawn_figures(results, cfg.campaign),
        "scenario_fixed": [config_key(DRAWN_KEYS[name]) for name in fixed],
        "config_warnings": consistency(cfg)[1],
        "worst_runs": cfg.campaign.worst_runs,
        "logs": spec.logs,
        "out": str(out),
        "results": results,
    }
    (out / "campaign.json").write_text(json.dumps(campaign, indent=2) + "\n", encoding="utf-8")
    return campaign


def _link_errors(summary: Mapping[str, Any]) -> int | None:
    """The flight's MAVLink and Arduino link errors (frames that failed their checks; foreign
    MAVLink messages and reconnects are counted apart in its summary); None without a count."""
    counts = summary.get("link_errors")
    if not isinstance(counts, Mapping):
        return None
    return int(counts.get("mavlink", 0)) + int(counts.get("arduino", 0))


def _outcome_json(outcome: RunOutcome) -> dict[str, Any]:
    return {
        "summary": outcome.summary,
        "error": outcome.error,
        "traceback": outcome.traceback,
        "wall_time_s": outcome.wall_time_s,
    }


def _outcome_from_json(data: Mapping[str, Any]) -> RunOutcome:
    return RunOutcome(data["summary"], data["error"], data["wall_time_s"], data["traceback"])


def main(
    args: argparse.Namespace, *, fly: FlyFunction | None = None, one_at_a_time: bool = False
) -> int:
    """``uavdrop campaign``: 0 when every run flew, 1 when some run raised (ConfigError: exit 2).

    ``fly``: how a run flies (None: :func:`fly_fast`); ``one_at_a_time``: one run at a time in
    this process whatever ``--jobs`` says (real-time flights against a SITL; no ``--cluster``).
    """
    if one_at_a_time and args.cluster is not None:
        raise ConfigError(
            f"--cluster {args.cluster}: SITL runs fly in real time, one at a time, on this "
            "machine; drop --cluster"
        )
    if args.resume is not None:
        out: Path = args.resume
        recorded = store.load_spec(out)
        given = {key: getattr(args, key) for key in store.SPEC_KEYS}
        store.check_resume_args(out, recorded, given)
        if args.out is not None and args.out.resolve() != out.resolve():
            raise ConfigError(f"--out {args.out} with --resume {out}: the campaign lives in {out}")
        scenario = recorded["scenario"]
        spec = CampaignSpec(
            runs=recorded["runs"],
            seed=recorded["seed"],
            controller=recorded["controller"],
            scenario=Path(scenario) if scenario else None,
            base_config=out / "config.toml",
            jobs=args.jobs,
            cluster=args.cluster,
            out=out,
            logs=recorded["logs"],
            sitl=recorded["sitl"],
        )
    else:
        spec = CampaignSpec(
            runs=DEFAULT_RUNS if args.runs is None else args.runs,
            seed=0 if args.seed is None else args.seed,
            controller=args.controller,
            scenario=args.scenario,
            base_config=args.config,
            jobs=args.jobs,
            cluster=args.cluster,
            out=args.out,
            logs=args.logs,
            sitl=args.sitl,
        )
    if one_at_a_time:
        spec = dataclasses.replace(spec, jobs=1)
    campaign = run_campaign(spec, progress=sys.stderr, fly=fly, resume=args.resume is not None)
    report = write_report(campaign, Path(campaign["out"]))
    if args.json:
        print(json.dumps(campaign, indent=2))
    else:
        print(format_table(campaign))
        print(f"\nresults: {Path(campaign['out']) / 'campaign.json'}\nreport: {report}")
        if spec.logs:
            runs = Path(campaign["out"]) / "runs"
            print(f"flight logs: {runs}/<seed>/{RUN_LOG}  (uavdrop plot LOG, uavdrop replay LOG)")
    return 1 if campaign["errors"] else 0

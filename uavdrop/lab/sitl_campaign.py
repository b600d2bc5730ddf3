"""Campaigns against the real autopilots: ``uavdrop campaign --sitl ardupilot|px4``.

The same campaign as :mod:`uavdrop.lab.campaign` (drawn worlds, ``campaign.json``, the report),
with each run flown in real time against a fresh SITL (:class:`~uavdrop.sim.sitl_process.
SitlProcess`, started for that run and always ended after it), the load, target, camera and
Arduino simulated around it (``uavdrop fly mission --sitl``). Runs fly one after the other:
each SITL runs in real time and wants the CPU. The SITL folder is ``[sim.sitl] dir``, else
``$UAVDROP_SITL_DIR``, else the repository's ``../shared/sitl`` (docs/sitl.md).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import structlog

from uavdrop.lab.campaign import FlyFunction
from uavdrop.lab.campaign import main as campaign_main
from uavdrop.sim.scenario import Scenario
from uavdrop.sim.sitl_process import SitlError, SitlKind, SitlProcess, sitl_dir

log = structlog.get_logger("uavdrop.campaign")

SITL_PARAMS: dict[SitlKind, dict[str, float | int | str]] = {
    "ardupilot": {},
    "px4": {"SIH_KDV": 0.1},
}
"""parameters each fresh SITL starts with, on top of its defaults (docs/sitl.md says why):
PX4's SIH drag SIH_KDV 1.0 N/(m/s) on a 1 kg quad brakes 1.5-2 m/s^2 at 2 m/s, 0.1 is closer to
a real multirotor; ArduCopter's defaults (GUID_TIMEOUT 3 s, fence off) serve as they are"""


def autopilot_system_id(kind: SitlKind, instance: int) -> int:
    """The MAVLink system id the SITL of ``instance`` answers as: PX4's is N+1 (measured: a
    command to system 1 is ignored without an ACK), ArduCopter's SYSID_THISMAV stays 1."""
    return instance + 1 if kind == "px4" else 1


def sitl_scenario(scenario: Scenario, kind: SitlKind, instance: int = 0) -> Scenario:
    """``scenario`` with ``[links] autopilot`` set to the SITL's firmware and the autopilot's
    system id of that SITL instance."""
    cfg = scenario.config
    links = dataclasses.replace(
        cfg.links, autopilot=kind, source_system=autopilot_system_id(kind, instance)
    )
    return dataclasses.replace(scenario, config=dataclasses.replace(cfg, links=links))


@contextmanager
def fresh_sitl(kind: SitlKind, scenario: Scenario) -> Iterator[tuple[Scenario, str]]:
    """Start a fresh ``kind`` SITL for ``scenario``; yields the scenario set up for that
    firmware and the SITL's MAVLink URL, and always ends the SITL on leaving.

    Raises :class:`SitlError` when the SITL folder is missing or the SITL does not become
    armable within ``[sim.sitl] ready_timeout_s``.
    """
    sitl = scenario.config.sim.sitl
    folder = sitl_dir(sitl.dir or None)
    if folder is None:
        raise SitlError(
            "no SITL folder: set [sim.sitl] dir or $UAVDROP_SITL_DIR to a folder holding "
            "start-arducopter / start-px4 (docs/sitl.md)"
        )
    with SitlProcess(
        kind, params=SITL_PARAMS[kind], sitl_path=folder, ready_timeout_s=sitl.ready_timeout_s
    ) as process:
        log.info("sitl ready", kind=kind, url=process.url, instance=process.instance)
        yield sitl_scenario(scenario, kind, process.instance), process.url


def fly_on_sitl(
    kind: SitlKind, scenario: Scenario, log_path: Path | None = None
) -> Mapping[str, Any]:
    """Fly ``scenario`` in real time against a fresh ``kind`` SITL; its summary.json object
    (with ``sitl``: the firmware and the URL it was flown on). Raises as :func:`fresh_sitl`."""
    from uavdrop.sim.flight import fly_sim

    with fresh_sitl(kind, scenario) as (on_sitl, url):
        out = fly_sim(on_sitl, log_path=log_path, sitl_url=url).as_dict()
        out["sitl"] = {"kind": kind, "url": url}
        return out


def fly_ardupilot(scenario: Scenario, log_path: Path | None = None) -> Mapping[str, Any]:
    """A campaign run against a fresh ArduCopter SITL (a module-level FlyFunction)."""
    return fly_on_sitl("ardupilot", scenario, log_path)


def fly_px4(scenario: Scenario, log_path: Path | None = None) -> Mapping[str, Any]:
    """A campaign run against a fresh PX4 SIH SITL (a module-level FlyFunction)."""
    return fly_on_sitl("px4", scenario, log_path)


FLY_ON: dict[str, FlyFunction] = {"ardupilot": fly_ardupilot, "px4": fly_px4}
"""the campaign's fly function for each ``--sitl`` choice"""


def main(args: argparse.Namespace) -> int:
    """``uavdrop campaign --sitl KIND``: the campaign, one real-time SITL flight at a time."""
    return campaign_main(args, fly=FLY_ON[args.sitl], one_at_a_time=True)

"""The SITL fault catalogue: what each fault does to the real autopilot, and how it is injected.

Each :class:`SitlFault` names, per firmware, the actions that inject it (:class:`Action`: a SITL
parameter set over the GCS link, a COMMAND_LONG such as PX4's MAV_CMD_INJECT_FAILURE, a cut of
the companion's wire, SIGKILL of the application) and the parameters the SITL starts with for
it (ArduCopter's battery failsafe, PX4's failure injection switch). A fault that does not apply
to a firmware says why (:meth:`SitlFault.not_applicable`). The parameter names and values are
the ones measured to work on these SITL builds (ArduCopter V4.7.0-dev 2598e9d4, PX4
v1.17.0-dev 752ecd3d; docs/reliability.md has what each autopilot then does).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.sim.sitl_process import SitlKind

MAV_CMD_INJECT_FAILURE = 420
"""common.xml's MAV_CMD_INJECT_FAILURE (not in pymavlink's ardupilotmega enum of every release)"""
FAILURE_UNIT_SYSTEM_BATTERY = 100
FAILURE_TYPE_OFF = 1
FORCE_REBOOT_ARMED = 20190226
"""ArduPilot's param6 that lets MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN reboot an armed vehicle"""
WIRE_CUT_S = 5.0
"""the MAVLink loss on the wire [s]: beyond [safety] link_timeout_s and ArduCopter's
GUID_TIMEOUT (3 s)"""


@dataclass(frozen=True)
class Action:
    """One step of an injection: exactly one field is set."""

    param: tuple[str, float, bool] | None = None
    """a SITL parameter, its value (its own units) and whether it is an integer parameter
    (PX4 carries those as the int32's bytes)"""
    command: tuple[int, tuple[float, ...]] | None = None
    """a COMMAND_LONG: the command number and up to 7 params"""
    cut_s: float | None = None
    """cut the companion's wire for this long [s]"""
    kill: bool = False
    """SIGKILL the application's process"""


def param(name: str, value: float, *, integer: bool = False) -> Action:
    """Set SITL parameter ``name`` to ``value`` (``integer``: an INT32 parameter)."""
    return Action(param=(name, value, integer))


def command(number: int, *params: float) -> Action:
    """Send COMMAND_LONG ``number`` with ``params``."""
    return Action(command=(number, tuple(float(p) for p in params)))


@dataclass(frozen=True)
class SitlFault:
    """One entry of the catalogue."""

    name: str
    """short name, used in file names and the JSON"""
    what: str
    """what happens, for the report"""
    inject: Mapping[SitlKind, tuple[Action, ...] | str]
    """per firmware the actions, or why the fault does not apply to it"""
    start: Mapping[SitlKind, Mapping[str, float | int | str]] = field(default_factory=dict)
    """per firmware the parameters the SITL starts with for this fault"""

    def applies_to(self, kind: SitlKind) -> bool:
        """Whether the fault can be injected into ``kind``."""
        return not isinstance(self.inject.get(kind, "not described"), str)

    def not_applicable(self, kind: SitlKind) -> str:
        """Why the fault does not apply to ``kind`` (empty when it does)."""
        why = self.inject.get(kind, "not described for this autopilot")
        return why if isinstance(why, str) else ""

    def actions(self, kind: SitlKind) -> tuple[Action, ...]:
        """The injection on ``kind`` (empty when it does not apply)."""
        actions = self.inject.get(kind, ())
        return () if isinstance(actions, str) else actions

    def start_params(self, kind: SitlKind) -> dict[str, float | int | str]:
        """The SITL's start parameters for this fault on ``kind``."""
        return dict(self.start.get(kind, {}))

    @property
    def kills_application(self) -> bool:
        """Whether the injection SIGKILLs the application."""
        return any(a.kill for kind in self.inject for a in self.actions(kind))


_INJECT = MAV_CMD_INJECT_FAILURE

CATALOGUE: tuple[SitlFault, ...] = (
    SitlFault(
        "gps_loss",
        "the GPS receiver stops (no fix)",
        {
            "ardupilot": (param("SIM_GPS1_ENABLE", 0),),
            # MAV_CMD_INJECT_FAILURE GPS OFF goes unanswered in this SIH build (measured)
            "px4": (param("SIM_GPS_USED", 0, integer=True),),
        },
    ),
    SitlFault(
        "gps_glitch",
        "the GPS position jumps about 33 m north and 27 m east and stays off",
        {
            "ardupilot": (param("SIM_GPS1_GLTCH_X", 0.0003), param("SIM_GPS1_GLTCH_Y", 0.0003)),
            "px4": "this SIH build has no run-time GPS glitch: MAV_CMD_INJECT_FAILURE GPS "
            "WRONG/STUCK goes unanswered and changes nothing (measured)",
        },
    ),
    SitlFault(
        "low_battery",
        "the battery fails or its voltage falls below the low-battery failsafe",
        {
            "ardupilot": (param("SIM_BATT_VOLTAGE", 10.0),),
            "px4": (command(_INJECT, FAILURE_UNIT_SYSTEM_BATTERY, FAILURE_TYPE_OFF, 0),),
        },
        start={
            # a vehicle set up for the mission has its battery failsafe on (the default is off)
            "ardupilot": {"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2, "BATT_LOW_TIMER": 2},
        },
    ),
    SitlFault(
        "rc_loss",
        "the RC receiver loses the transmitter (no pulses)",
        {
            "ardupilot": (param("SIM_RC_FAIL", 1),),
            "px4": "PX4 SIH flies without RC: there is no RC link to lose",
        },
    ),
    SitlFault(
        "motor_weak",
        "one motor gives 70 % of its thrust",
        {
            # the multiplier first: SIM_ENGINE_MUL defaults to 0, a failed motor (measured)
            "ardupilot": (param("SIM_ENGINE_MUL", 0.7), param("SIM_ENGINE_FAIL", 1)),
            "px4": "MAV_CMD_INJECT_FAILURE motor is acknowledged but changes nothing in this "
            "SIH build, even all motors off (measured)",
        },
    ),
    SitlFault(
        "strong_wind",
        "the SITL's own wind: 8 m/s with turbulence",
        {
            "ardupilot": (
                param("SIM_WIND_DIR", 90),
                param("SIM_WIND_TURB", 2),
                param("SIM_WIND_SPD", 8),
            ),
            "px4": "this SIH build simulates no wind (none of its 896 parameters sets one)",
        },
    ),
    SitlFault(
        "mavlink_loss",
        f"no MAVLink bytes between companion and autopilot for {WIRE_CUT_S:.0f} s, on the wire",
        {"ardupilot": (Action(cut_s=WIRE_CUT_S),), "px4": (Action(cut_s=WIRE_CUT_S),)},
    ),
    SitlFault(
        "companion_killed",
        "the application's process SIGKILLed mid-track",
        {"ardupilot": (Action(kill=True),), "px4": (Action(kill=True),)},
    ),
    SitlFault(
        "autopilot_reboot",
        "the autopilot reboots in the air (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, forced)",
        {
            "ardupilot": (
                command(
                    mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, FORCE_REBOOT_ARMED
                ),
            ),
            "px4": "PX4 refuses to reboot while armed (DENIED, measured)",
        },
    ),
)
"""the catalogue of issue 26"""


def by_name(names: str | None) -> tuple[SitlFault, ...]:
    """The catalogue, or the faults a comma-separated ``names`` lists; ValueError naming an
    unknown one."""
    if not names:
        return CATALOGUE
    known = {f.name: f for f in CATALOGUE}
    out = []
    for name in (n.strip() for n in names.split(",") if n.strip()):
        if name not in known:
            raise ValueError(f"fault {name!r}: unknown; known faults: {', '.join(known)}")
        out.append(known[name])
    return tuple(out)

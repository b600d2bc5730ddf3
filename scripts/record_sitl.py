#!/usr/bin/env python3
"""Record reference responses of the real autopilot SITLs to attitude setpoints.

    python scripts/record_sitl.py --autopilot ardupilot|px4 --out tests/data/sitl

Starts the SITL with :class:`uavdrop.sim.sitl_process.SitlProcess`, flies it with pymavlink
directly (no uavdrop application) on the application's link (:attr:`SitlProcess.url`), while
the readiness check runs on the other link, and writes ``<out>/<autopilot>/<trace>.csv`` (50 Hz
samples) and ``<out>/<autopilot>/meta.json`` (versions, the start command, the parameters
changed, the boot sequence, first-order fits). Columns and units: ``tests/data/sitl/README.md``.

ArduCopter: GUIDED, arm, NAV_TAKEOFF to 10 m; SET_ATTITUDE_TARGET (type_mask 7) with thrust as
a climb rate (0.5 = hold; a height-hold P loop adds to it, recorded as sent). PX4: attitude
setpoints streamed > 1 s, OFFBOARD, arm, climb with normalized thrust from a vertical-speed PI
loop around the hover thrust (0.49) to 8 m above its ground z; the same loop holds the height
during the attitude traces. Between traces: level for 2 s, then gentle tilts (<= 8 deg) bring
the vehicle back near the trace start point.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink import mavutil

from uavdrop.sim.sitl_process import SitlKind, SitlProcess, wait_ready_blocking

RATE_HZ = 50.0
DT = 1.0 / RATE_HZ
DEG = math.pi / 180.0
ARDU_GUIDED = 4
PX4_OFFBOARD_MAIN = 6
ARDU_ALT_M = 10.0
PX4_ALT_M = 8.0
HOVER_PX4 = 0.49
WPNAV_SPEED_UP = 2.5  # m/s, ArduCopter default
WPNAV_SPEED_DN = 1.5  # m/s

# a setpoint function: (t since trace start) -> (roll rad, pitch rad, yaw offset rad, vertical)
# vertical: ArduCopter a climb rate m/s (up +), PX4 a thrust offset (None: hold height)
Setpoint = tuple[float, float, float, float | None]


def steps(
    axis: int, amp: float, lead: float = 0.5, hold: float = 1.2
) -> Callable[[float], Setpoint]:
    """0 -> +amp -> 0 -> -amp -> 0 on roll (axis 0) or pitch (axis 1)."""

    def f(t: float) -> Setpoint:
        k = int((t - lead) // hold) if t >= lead else -1
        v = {0: amp, 2: -amp}.get(k, 0.0)
        return (v, 0.0, 0.0, None) if axis == 0 else (0.0, v, 0.0, None)

    return f


def chirp(
    amp: float, f0: float, f1: float, dur: float, lead: float = 0.5
) -> Callable[[float], Setpoint]:
    """A linear roll chirp f0 -> f1 Hz over dur s, amplitude amp rad."""

    def f(t: float) -> Setpoint:
        tt = t - lead
        if tt < 0 or tt > dur:
            return (0.0, 0.0, 0.0, None)
        phase = 2 * math.pi * (f0 * tt + (f1 - f0) * tt * tt / (2 * dur))
        return (amp * math.sin(phase), 0.0, 0.0, None)

    return f


def reversals(
    axis: int, amp: float, period: float, dur: float, lead: float = 0.5
) -> Callable[[float], Setpoint]:
    """+amp / -amp alternating every ``period`` s for ``dur`` s."""

    def f(t: float) -> Setpoint:
        tt = t - lead
        v = 0.0 if tt < 0 or tt >= dur else (amp if int(tt // period) % 2 == 0 else -amp)
        return (v, 0.0, 0.0, None) if axis == 0 else (0.0, v, 0.0, None)

    return f


def yaw_step(amp: float, lead: float = 0.5, hold: float = 3.0) -> Callable[[float], Setpoint]:
    def f(t: float) -> Setpoint:
        return (0.0, 0.0, amp if lead <= t < lead + hold else 0.0, None)

    return f


def vertical_steps(
    levels: list[float], lead: float = 0.5, hold: float = 2.5
) -> Callable[[float], Setpoint]:
    def f(t: float) -> Setpoint:
        k = int((t - lead) // hold) if t >= lead else -1
        return (0.0, 0.0, 0.0, levels[k] if 0 <= k < len(levels) else 0.0)

    return f


def traces(kind: SitlKind) -> dict[str, tuple[Callable[[float], Setpoint], float]]:
    """name -> (setpoint function, duration s)."""
    climb = [1.0, 0.0, -1.0, 0.0] if kind == "ardupilot" else [0.06, 0.0, -0.06, 0.0]
    return {
        "roll_step_5": (steps(0, 5 * DEG), 5.3),
        "roll_step_20": (steps(0, 20 * DEG, hold=1.0), 4.5),
        "pitch_step_5": (steps(1, 5 * DEG), 5.3),
        "pitch_step_20": (steps(1, 20 * DEG, hold=1.0), 4.5),
        "roll_chirp": (chirp(10 * DEG, 0.2, 2.0, 10.0), 10.8),
        "roll_reversals_25": (reversals(0, 25 * DEG, 0.25, 3.0), 4.5),
        "pitch_reversals_25": (reversals(1, 25 * DEG, 0.25, 3.0), 4.5),
        "yaw_step_30": (yaw_step(30 * DEG), 6.5),
        "climb_steps": (vertical_steps(climb, hold=2.0), 8.8),
    }


def quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """NED/FRD quaternion (w, x, y, z) from Euler angles (rad, ZYX)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def euler(q: Any) -> tuple[float, float, float]:
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def g(x: float, digits: int = 4) -> str:
    """x with ``digits`` decimals, trailing zeros dropped (0.0 -> "0")."""
    text = f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Vehicle:
    """The latest telemetry on the application's link."""

    t0: float
    kind: SitlKind
    att: Any = None
    att_rx: float = 0.0
    lpos: Any = None
    target: Any = None
    hb: Any = None
    armed: bool = False
    mode: int = -1
    events: list[dict[str, Any]] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)
    unknown_ids: Counter[int] = field(default_factory=Counter)
    acks: dict[int, int] = field(default_factory=dict)

    def event(self, kind: str, **fields: Any) -> None:
        self.events.append({"t": round(time.monotonic() - self.t0, 3), "event": kind, **fields})

    def feed(self, msg: Any) -> None:
        kind = msg.get_type()
        self.counts[kind] += 1
        if kind.startswith("UNKNOWN_"):  # ids the ardupilotmega dialect does not know
            self.unknown_ids[int(kind.removeprefix("UNKNOWN_"))] += 1
            return
        if kind == "BAD_DATA":
            return
        if kind == "ATTITUDE":
            self.att, self.att_rx = msg, time.monotonic()
        elif kind == "LOCAL_POSITION_NED":
            self.lpos = msg
        elif kind == "ATTITUDE_TARGET":
            self.target = msg
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != 6:
            armed = bool(msg.base_mode & 128)
            if msg.custom_mode != self.mode or armed != self.armed or self.hb is None:
                self.event(
                    "HEARTBEAT",
                    custom_mode=msg.custom_mode,
                    mode=self.mode_name(msg.custom_mode),
                    armed=armed,
                    system_status=msg.system_status,
                )
            self.hb, self.mode, self.armed = msg, msg.custom_mode, armed
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
            self.event("COMMAND_ACK", command=msg.command, result=msg.result)
        elif kind == "STATUSTEXT":
            self.event("STATUSTEXT", severity=msg.severity, text=str(msg.text).strip())

    def mode_name(self, custom_mode: int) -> str:
        if self.kind == "ardupilot":
            names = mavutil.mode_mapping_acm
            return str(names.get(custom_mode, custom_mode))
        main, sub = custom_mode >> 16 & 255, custom_mode >> 24 & 255
        return f"main {main} sub {sub}"


class Flyer:
    """Flies the SITL on the application's link at 50 Hz and logs traces."""

    def __init__(self, sitl: SitlProcess) -> None:
        self.sitl = sitl
        self.kind: SitlKind = sitl.kind
        self.conn = mavutil.mavlink_connection(
            sitl.url, source_system=245, source_component=191, dialect="ardupilotmega"
        )
        self.v = Vehicle(t0=sitl.started_at, kind=sitl.kind)
        self.sys = 1
        self.z_ground = 0.0
        self.alt_target = ARDU_ALT_M if self.kind == "ardupilot" else PX4_ALT_M
        self.hover = HOVER_PX4
        self.next_tick = time.monotonic()
        self.next_hb = 0.0
        self.yaw_hold = 0.0
        self.centre = (0.0, 0.0)

    # plumbing

    def pump(self, until: float | None = None) -> None:
        """Read all waiting messages (until ``until`` monotonic s, if given)."""
        while True:
            now = time.monotonic()
            if now >= self.next_hb:
                self.conn.mav.heartbeat_send(18, 8, 0, 0, 0)  # MAV_TYPE_ONBOARD_CONTROLLER
                self.next_hb = now + 1.0
            timeout = 0.0 if until is None else max(0.0, until - now)
            msg = self.conn.recv_match(blocking=timeout > 0, timeout=min(timeout, 0.05))
            if msg is not None:
                self.v.feed(msg)
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.sys = msg.get_srcSystem()
                continue
            if until is None or time.monotonic() >= until:
                return

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(self.sys, 1, cmd, 0, *p)
        self.v.event("COMMAND_LONG", command=cmd, params=[round(x, 3) for x in p])

    def wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out waiting for {what}")
            self.sitl.check_alive()
            self.pump(time.monotonic() + 0.05)

    def intervals(self) -> None:
        for msg_id in (30, 32, 83):  # ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET
            self.command(511, msg_id, 1e6 / RATE_HZ)

    # state

    def alt(self) -> float:
        return -(float(self.v.lpos.z) - self.z_ground) if self.v.lpos is not None else 0.0

    def vz_up(self) -> float:
        return -float(self.v.lpos.vz) if self.v.lpos is not None else 0.0

    def yaw(self) -> float:
        return float(self.v.att.yaw) if self.v.att is not None else 0.0

    # setpoints

    def vertical(self, vert: float | None, roll: float, pitch: float) -> float:
        """The thrust to send for a vertical command (None: hold alt_target)."""
        if self.kind == "ardupilot":
            climb = (
                max(-0.7, min(0.7, 0.6 * (self.alt_target - self.alt()))) if vert is None else vert
            )
            return (
                0.5 + climb / (2 * WPNAV_SPEED_UP)
                if climb >= 0
                else 0.5 + climb / (2 * WPNAV_SPEED_DN)
            )
        tilt = max(0.5, math.cos(roll) * math.cos(pitch))
        if vert is not None:
            return self.hover / tilt + vert
        vz_des = max(-1.0, min(1.5, 0.8 * (self.alt_target - self.alt())))
        err = vz_des - self.vz_up()
        self.hover = max(0.3, min(0.7, self.hover + 0.04 * err * DT))
        return max(0.1, min(0.9, (self.hover + 0.10 * err) / tilt))

    def send(self, roll: float, pitch: float, yaw: float, thrust: float) -> None:
        self.conn.mav.set_attitude_target_send(
            int((time.monotonic() - self.v.t0) * 1000) & 0xFFFFFFFF,
            self.sys,
            1,
            7,
            quat(roll, pitch, yaw),
            0.0,
            0.0,
            0.0,
            thrust,
        )

    def tick(self) -> float:
        """Sleep to the next 50 Hz tick, reading messages meanwhile; returns the tick time."""
        self.next_tick += DT
        now = time.monotonic()
        if self.next_tick < now - 0.1:
            self.next_tick = now
        self.pump(self.next_tick)
        self.sitl.check_alive()
        return self.next_tick

    def hold(self, dur: float, yaw: float | None = None) -> None:
        yaw = self.yaw_hold if yaw is None else yaw
        end = time.monotonic() + dur
        while time.monotonic() < end:
            self.tick()
            self.send(0.0, 0.0, yaw, self.vertical(None, 0.0, 0.0))

    def recentre(self, max_s: float = 25.0) -> None:
        """Level 2 s, then gentle tilts back to the centre point (|d| < 3 m, |v| < 0.5 m/s)."""
        self.hold(2.0)
        end = time.monotonic() + max_s
        while time.monotonic() < end:
            lp = self.v.lpos
            dx, dy = float(lp.x) - self.centre[0], float(lp.y) - self.centre[1]
            if (
                math.hypot(dx, dy) < 3.0
                and math.hypot(lp.vx, lp.vy) < 0.5
                and abs(self.alt() - self.alt_target) < 1.0
            ):
                break
            ax = -0.25 * dx - 0.9 * float(lp.vx)  # m/s^2 wanted, NED
            ay = -0.25 * dy - 0.9 * float(lp.vy)
            c, s = math.cos(self.yaw_hold), math.sin(self.yaw_hold)
            fwd, right = c * ax + s * ay, -s * ax + c * ay
            lim = 8 * DEG
            pitch = max(-lim, min(lim, -math.atan(fwd / 9.81)))
            roll = max(-lim, min(lim, math.atan(right / 9.81)))
            self.tick()
            self.send(roll, pitch, self.yaw_hold, self.vertical(None, roll, pitch))
        self.hold(1.0)

    def fly_trace(self, fn: Callable[[float], Setpoint], dur: float) -> list[list[Any]]:
        rows: list[list[Any]] = []
        yaw0 = self.yaw_hold
        t_start = time.monotonic() + DT
        while True:
            now = self.tick()
            t = now - t_start
            if t > dur:
                break
            roll, pitch, dyaw, vert = fn(max(0.0, t))
            yaw = wrap(yaw0 + dyaw)
            thrust = self.vertical(vert, roll, pitch)
            self.send(roll, pitch, yaw, thrust)
            a, lp, tg = self.v.att, self.v.lpos, self.v.target
            row: list[Any] = [
                f"{t:.2f}",
                g(roll),
                g(pitch),
                g(yaw),
                g(thrust),
                g(a.roll),
                g(a.pitch),
                g(a.yaw),
                g(a.rollspeed, 3),
                g(a.pitchspeed, 3),
                g(a.yawspeed, 3),
                g(lp.z, 3),
                g(lp.vz, 3),
                round((time.monotonic() - self.v.att_rx) * 1000),
            ]
            if tg is not None and self.kind == "ardupilot":
                tr, tp, ty = euler(tg.q)
                row += [g(tr), g(tp), g(ty), g(tg.thrust)]
            elif self.kind == "ardupilot":
                row += ["", "", "", ""]
            rows.append(row)
        return rows

    # boot, arm, take off

    def boot_and_takeoff(self) -> dict[str, Any]:
        info: dict[str, Any] = {}
        self.wait(lambda: self.v.hb is not None, 20, "a heartbeat")
        self.intervals()
        ready: dict[str, Any] = {}

        def check() -> None:
            try:
                ready["r"] = wait_ready_blocking(
                    self.sitl.ready_url, self.kind, 120.0, alive=self.sitl.check_alive
                )
            except Exception as e:  # reported below
                ready["error"] = e

        th = threading.Thread(target=check, daemon=True)
        th.start()
        while th.is_alive():
            self.pump(time.monotonic() + 0.1)
        if "error" in ready:
            raise ready["error"]
        r = ready["r"]
        self.v.event("READY", after_s=round(time.monotonic() - self.v.t0, 3))
        info["readiness"] = {
            k: (round(x, 3) if isinstance(x, float) else x)
            for k, x in vars(r).items()
            if k != "events"
        }
        info["readiness_events"] = r.events
        self.intervals()  # again: the first ones may have come before it listened
        self.pump(time.monotonic() + 1.0)
        self.yaw_hold = self.yaw()
        lp = self.v.lpos
        self.centre = (float(lp.x), float(lp.y))
        if self.kind == "ardupilot":
            self.takeoff_ardupilot()
        else:
            self.takeoff_px4(info)
        info["arm_after_ready_attempts"] = sum(
            1 for e in self.v.events if e["event"] == "COMMAND_LONG" and e["command"] == 400
        )
        return info

    def arm(self) -> None:
        deadline = time.monotonic() + 60
        while not self.v.armed:
            if time.monotonic() > deadline:
                raise RuntimeError("did not arm in 60 s")
            self.command(400, 1)
            end = time.monotonic() + 1.0
            while time.monotonic() < end and not self.v.armed:
                if self.kind == "px4":
                    self.tick()
                    self.send(0.0, 0.0, self.yaw_hold, 0.0)
                else:
                    self.pump(time.monotonic() + 0.05)
        self.v.event("ARMED")

    def takeoff_ardupilot(self) -> None:
        self.command(176, 1, ARDU_GUIDED)
        self.wait(lambda: self.v.mode == ARDU_GUIDED, 10, "GUIDED")
        self.pump(time.monotonic() + 0.5)
        self.z_ground = float(self.v.lpos.z)
        self.arm()
        self.command(22, 0, 0, 0, 0, 0, 0, ARDU_ALT_M)
        self.wait(lambda: self.alt() > ARDU_ALT_M - 0.5, 30, "take-off to 10 m")
        self.v.event("AT_ALTITUDE", alt=round(self.alt(), 2))
        self.pump(time.monotonic() + 2.0)
        self.yaw_hold = self.yaw()

    def takeoff_px4(self, info: dict[str, Any]) -> None:
        zs = []
        for _ in range(int(1.5 * RATE_HZ)):  # > 1 s of setpoints before OFFBOARD
            self.tick()
            self.send(0.0, 0.0, self.yaw_hold, 0.0)
            zs.append(float(self.v.lpos.z))
        self.z_ground = float(np.mean(zs))
        info["ground_z_m"] = round(self.z_ground, 3)
        self.command(176, 1, PX4_OFFBOARD_MAIN, 0)
        end = time.monotonic() + 5
        while (self.v.mode >> 16 & 255) != PX4_OFFBOARD_MAIN:
            if time.monotonic() > end:
                raise RuntimeError("PX4 did not enter OFFBOARD")
            self.tick()
            self.send(0.0, 0.0, self.yaw_hold, 0.0)
        self.v.event("OFFBOARD")
        self.arm()
        self.hover = HOVER_PX4
        end = time.monotonic() + 30
        while self.alt() < PX4_ALT_M - 0.3 or abs(self.vz_up()) > 0.2:
            if time.monotonic() > end:
                raise RuntimeError("PX4 did not climb to 8 m")
            self.tick()
            self.send(0.0, 0.0, self.yaw_hold, self.vertical(None, 0.0, 0.0))
        self.v.event("AT_ALTITUDE", alt=round(self.alt(), 2), hover=round(self.hover, 4))
        self.hold(2.0)


COLUMNS = [
    "t",
    "roll_sp",
    "pitch_sp",
    "yaw_sp",
    "thrust_sp",
    "roll",
    "pitch",
    "yaw",
    "rollspeed",
    "pitchspeed",
    "yawspeed",
    "z",
    "vz",
    "att_age_ms",
    "tgt_roll",
    "tgt_pitch",
    "tgt_yaw",
    "tgt_thrust",
]
PX4_COLUMNS = COLUMNS[:-4]  # PX4's ATTITUDE_TARGET echoes the setpoint: not recorded


def record(kind: SitlKind, out: Path, only: list[str] | None) -> None:
    folder = out / kind
    folder.mkdir(parents=True, exist_ok=True)
    params: dict[str, float] = {}
    with SitlProcess(kind, params=params, ready_timeout_s=None) as sitl:
        print(
            f"{kind}: instance {sitl.instance}, app link {sitl.url}, console {sitl.console_log}",
            flush=True,
        )
        fly = Flyer(sitl)
        info = fly.boot_and_takeoff()
        print(
            f"{kind}: airborne at {fly.alt():.1f} m, "
            f"{time.monotonic() - sitl.started_at:.1f} s after start",
            flush=True,
        )
        hover_log: dict[str, float] = {}
        for name, (fn, dur) in traces(kind).items():
            if only and name not in only:
                continue
            fly.recentre()
            fly.yaw_hold = fly.yaw()
            rows = fly.fly_trace(fn, dur)
            hover_log[name] = round(fly.hover, 4)
            with open(folder / f"{name}.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(COLUMNS if kind == "ardupilot" else PX4_COLUMNS)
                w.writerows(rows)
            print(f"{kind}: {name}: {len(rows)} samples, alt {fly.alt():.1f} m", flush=True)
        fly.hold(1.0)
        fly.command(176, 1, 9 if kind == "ardupilot" else 4, 0 if kind == "ardupilot" else 6)
        fly.pump(time.monotonic() + 1.0)
        git = subprocess.run(
            ["git", "rev-parse", "HEAD"],  # noqa: S607 - git from PATH
            capture_output=True,
            text=True,
            check=False,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
        meta = {
            "autopilot": kind,
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "uavdrop_git": git,
            "autopilot_version": info["readiness"].get("autopilot_version"),
            "sitl_readme": "ArduPilot master 2598e9d4 (2025-10-24), V4.7.0-dev"
            if kind == "ardupilot"
            else "PX4-Autopilot main 752ecd3d (2025-07-24), v1.17.0-dev",
            "start_command": sitl.command,
            "params_changed": params,
            "rate_hz": RATE_HZ,
            "type_mask": 7,
            "thrust": "climb rate: 0.5 hold, (t-0.5)*2*2.5 m/s up, (0.5-t)*2*1.5 m/s down"
            if kind == "ardupilot"
            else "normalized thrust (0..1), PI vertical-speed loop, hover ~0.49",
            "altitude_m": fly.alt_target,
            "ground_z_m": info.get("ground_z_m", round(fly.z_ground, 3)),
            "hover_thrust_at_trace_end": hover_log if kind == "px4" else None,
            "boot": {k: x for k, x in info.items() if k not in ("ground_z_m",)},
            "app_link_events": fly.v.events,
            "app_link_message_counts": dict(fly.v.counts.most_common()),
            "unknown_message_ids": dict(fly.v.unknown_ids),
        }
        (folder / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"{kind}: done, SITL stopped", flush=True)


# --- fits of the recordings ---------------------------------------------------------------------


def load(path: Path) -> dict[str, np.ndarray]:
    """A trace CSV as float columns (empty cells NaN); adds ``t_resp`` = t - att_age_ms / 1000."""
    with open(path) as f:
        rows = list(csv.reader(f))
    cols = {
        name: np.array([float(r[i]) if i < len(r) and r[i] != "" else np.nan for r in rows[1:]])
        for i, name in enumerate(rows[0])
    }
    cols["t_resp"] = cols["t"] - cols["att_age_ms"] / 1000.0
    return cols


def simulate_fo(t: np.ndarray, u: np.ndarray, k: float, tau: float, td: float) -> np.ndarray:
    """First order with dead time: y' = (k u(t - td) - y) / tau, y(0) = k u(0); t in s."""
    ud = np.interp(t - td, t, u, left=u[0])
    y = np.empty_like(t)
    y[0] = k * ud[0]
    for i in range(1, len(t)):
        dt = t[i] - t[i - 1]
        y[i] = y[i - 1] + (1 - math.exp(-dt / tau)) * (k * ud[i - 1] - y[i - 1])
    return y


def fit_fo(t: np.ndarray, u: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Least-squares K, tau (s), dead time (s) of a first-order model; R^2 of the fit."""
    from scipy.optimize import least_squares

    def res(p: np.ndarray) -> np.ndarray:
        return np.asarray(simulate_fo(t, u, p[0], p[1], p[2]) - y)

    best = None
    for td0 in (0.02, 0.08, 0.15):
        sol = least_squares(res, [1.0, 0.15, td0], bounds=([0.2, 0.01, 0.0], [3.0, 3.0, 0.6]))
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    k, tau, td = (float(x) for x in best.x)
    var = float(np.var(y))
    r2 = 1 - float(np.mean(best.fun**2)) / var if var > 0 else float("nan")
    return {"K": round(k, 3), "tau_s": round(tau, 3), "dead_s": round(td, 3), "r2": round(r2, 3)}


def step_fits(
    d: dict[str, np.ndarray], sp: str, resp: str, window_s: float
) -> list[dict[str, Any]]:
    """A first-order fit for each change of setpoint ``sp`` (window_s after it)."""
    t, u = d["t"], d[sp]
    y = np.unwrap(d[resp]) if resp == "yaw" else d[resp]
    out = []
    for i in np.nonzero(np.abs(np.diff(u)) > 1e-6)[0] + 1:
        m = (t >= t[i] - 0.2) & (t <= t[i] + window_s)
        tt = d["t_resp"][m]
        uu, yy = u[m] - u[i - 1], y[m] - float(np.mean(y[(t >= t[i] - 0.2) & (t < t[i])]))
        fit = fit_fo(tt - tt[0], uu, yy)
        fit["t0_s"], fit["step"] = round(float(t[i]), 2), round(float(u[i] - u[i - 1]), 4)
        out.append(fit)
    return out


def fits(folder: Path, kind: str) -> dict[str, Any]:
    """The fits reported in meta.json ``fits``: angles rad, rates m/s, times s."""
    r: dict[str, Any] = {}
    for axis in ("roll", "pitch"):
        for amp in (5, 20):
            d = load(folder / f"{axis}_step_{amp}.csv")
            r[f"{axis}_step_{amp}"] = step_fits(d, f"{axis}_sp", axis, 1.0)
        small = r[f"{axis}_step_5"]
        k, tau, td = (float(np.median([f[x] for f in small])) for x in ("K", "tau_s", "dead_s"))
        d = load(folder / f"{axis}_reversals_25.csv")
        t, u, y = d["t_resp"], d[f"{axis}_sp"], d[axis]
        on = (d["t"] >= 0.5) & (d["t"] < 3.5)
        lags = np.arange(0, 26)
        yi = np.interp(d["t"], t, y)
        xc = [float(np.dot(u[on], np.roll(yi, -lag)[on])) for lag in lags]
        model = simulate_fo(t, u, k, tau, td)
        err = y[on] - model[on]
        tgt = d.get("tgt_" + axis)
        entry = {
            "peak_deg": round(float(np.max(np.abs(y[on]))) / DEG, 1),
            "peak_after_deg": round(float(np.max(np.abs(y[d["t"] >= 0.5]))) / DEG, 1),
            "mean_abs_deg": round(float(np.mean(np.abs(y[on]))) / DEG, 1),
            "lag_s": round(float(lags[int(np.argmax(xc))]) * DT, 3),
            "small_step_model_r2": round(1 - float(np.var(err)) / float(np.var(y[on])), 3),
            "small_step_model": {"K": k, "tau_s": tau, "dead_s": td},
        }
        if tgt is not None and np.isfinite(tgt).any():
            entry["target_peak_deg"] = round(float(np.nanmax(np.abs(tgt[on]))) / DEG, 1)
        r[f"{axis}_reversals_25"] = entry
        if axis == "roll":
            d = load(folder / "roll_chirp.csv")
            full = fit_fo(d["t_resp"], d["roll_sp"], d["roll"])
            model = simulate_fo(d["t_resp"], d["roll_sp"], k, tau, td)
            full["small_step_model_r2"] = round(
                1 - float(np.var(d["roll"] - model)) / float(np.var(d["roll"])), 3
            )
            r["roll_chirp"] = full
    d = load(folder / "yaw_step_30.csv")
    r["yaw_step_30"] = step_fits(d, "yaw_sp", "yaw", 2.5)
    d = load(folder / "climb_steps.csv")
    if kind == "ardupilot":
        th = d["thrust_sp"]
        d["climb_sp"] = np.where(
            th >= 0.5, (th - 0.5) * 2 * WPNAV_SPEED_UP, (th - 0.5) * 2 * WPNAV_SPEED_DN
        )
        d["climb"] = -d["vz"]
        r["climb_steps"] = step_fits(d, "climb_sp", "climb", 1.9)
    else:
        d["climb"] = -d["vz"]
        d["dthrust"] = np.round(d["thrust_sp"] - np.median(d["thrust_sp"][d["t"] < 0.5]), 2)
        out = []
        for t0 in (0.5, 2.5, 4.5, 6.5):
            m = (d["t"] >= t0) & (d["t"] < t0 + 2.0)
            vz = d["climb"][m]
            out.append(
                {
                    "t0_s": t0,
                    "dthrust": float(np.median(d["dthrust"][m])),
                    "climb_start_mps": round(float(vz[0]), 3),
                    "climb_end_mps": round(float(vz[-1]), 3),
                    "accel_first_0p5s_mps2": round(float(vz[25] - vz[0]) / 0.5, 2),
                }
            )
        r["climb_steps"] = out
        d["dthrust_pct"] = 100 * d["dthrust"]  # K in m/s per 0.01 of thrust
        r["climb_steps_fit_per_0p01_thrust"] = step_fits(d, "dthrust_pct", "climb", 1.9)
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    ap.add_argument("--out", type=Path, default=Path("tests/data/sitl"))
    ap.add_argument("--only", nargs="*", help="trace names to fly (default: all)")
    ap.add_argument("--fit-only", action="store_true", help="refit the recorded CSVs")
    args = ap.parse_args(argv)
    if not args.fit_only:
        record(args.autopilot, args.out, args.only)
    folder = args.out / args.autopilot
    meta = json.loads((folder / "meta.json").read_text())
    meta["fits"] = fits(folder, args.autopilot)
    (folder / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(json.dumps(meta["fits"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

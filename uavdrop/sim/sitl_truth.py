"""The SITL's physical truth: where its simulated airframe is, not where the autopilot thinks.

Why. The autopilot's estimate (LOCAL_POSITION_NED) carries its filter's corrections: on these
SITLs its d(p)/dt differs from its own velocity by 0.15-0.3 m/s (std, PX4 SIH; docs/sitl.md). A
world pinned to the estimate moves the cable's suspension point by motions the airframe never
made and its IMU (the load filter's input) never felt, so the simulated load swings in a way no
real flight shows, and after a GPS fault the touchdown follows the estimate. Both SITLs send
their simulation's own state when asked: ArduCopter SIM_STATE (ardupilotmega), PX4 SIH
HIL_STATE_QUATERNION (its ground truth). The world's vehicle translates with that truth.

Frame. The truth is geodetic (latitude, longitude, altitude above sea level). It is laid into I
at arming: the truth of that moment is put where the estimate puts the vehicle then (the world is
laid around the estimate: ``sitl.py``), and every later truth position is its offset from there
on the local tangent plane (a sphere of radius EARTH_RADIUS_M: over a flight's 100 m, the
projections differ by less than 1 mm), heights from where it armed, as the estimate's are.
A constant offset between truth and estimate (the EKF origin, the projection) cancels in flight:
the camera sees the target from where the airframe truly is, and the application steers its
estimate to where that view puts the target. What does not cancel is the estimate's error as it
changes, which is what a real flight has.

Time. Neither message carries a usable stamp (SIM_STATE has no time field; SIH sends time_usec
0): the coupler stamps each with the newest stamped message of the same stream plus the
receive time since (the autopilots send one loop's messages together).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.model.frames import ned_to_enu
from uavdrop.sim.faults import GCS_COMPONENT, GCS_SYSTEM
from uavdrop.sim.timed_track import TimedTrack
from uavdrop.state import Vec

EARTH_RADIUS_M = 6378137.0
"""radius of the local tangent sphere [m] (WGS84's equatorial radius)"""
TRUTH_MESSAGES = {
    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: mavlink2.MAVLINK_MSG_ID_SIM_STATE,
    mavlink2.MAV_AUTOPILOT_PX4: mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
}
"""the message each autopilot family sends its simulation's state in"""
TRUTH_KINDS = ("SIM_STATE", "HIL_STATE_QUATERNION")
"""their type names"""
TRUTH_RATE_HZ = 50.0
"""rate the truth is asked at [Hz]"""
REQUEST_EVERY_S = 1.0
"""while no truth arrives, the request is repeated this often [s] (a reboot forgets it)"""
STALE_S = 1.0
"""truth older than this is asked for again [s]"""


class SitlTruth:
    """The SITL airframe's position and velocity in I (ENU) [m, m/s], from its truth messages."""

    def __init__(self) -> None:
        self.position = TimedTrack()
        """positions in I, from arming on [m]"""
        self.velocity = TimedTrack()
        """velocities in I [m/s]"""
        self.received = 0
        """truth messages taken"""
        self._newest: tuple[float, float, float] | None = None
        self._anchor: tuple[float, float, float, Vec] | None = None
        self._t_newest_rx = -math.inf
        self._t_request = -math.inf
        self._mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)

    @property
    def anchored(self) -> bool:
        """Whether the truth has been laid into I (at arming)."""
        return self._anchor is not None

    def request(self, autopilot: int, now: float) -> bytes | None:
        """SET_MESSAGE_INTERVAL asking an autopilot of family ``autopilot`` (HEARTBEAT's field)
        for its truth at TRUTH_RATE_HZ, when it is due at loop time ``now`` [s]; None when it is
        not, or the family sends none. Sent as the simulator's ground station (system 255)."""
        msg_id = TRUTH_MESSAGES.get(autopilot)
        if msg_id is None or now - self._t_newest_rx < STALE_S:
            return None
        if now - self._t_request < REQUEST_EVERY_S:
            return None
        self._t_request = now
        interval_us = 1e6 / TRUTH_RATE_HZ
        msg = self._mav.command_long_encode(
            1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
        )
        return bytes(msg.pack(self._mav))

    def take(self, msg: mavlink2.MAVLink_message, t: float, t_receive: float) -> bool:
        """Take a truth message stamped ``t`` [s, loop clock]; False for any other message."""
        kind = msg.get_type()
        if kind == "SIM_STATE":
            # the degE7 extension fields; without them, the float fields in degrees
            extension = bool(msg.lat_int or msg.lon_int)
            lat = msg.lat_int * 1e-7 if extension else float(msg.lat)
            lon = msg.lon_int * 1e-7 if extension else float(msg.lon)
            alt = float(msg.alt)
            v_ned = (msg.vn, msg.ve, msg.vd)
        elif kind == "HIL_STATE_QUATERNION":
            lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
            v_ned = (msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2)
        else:
            return False
        self.received += 1
        self._t_newest_rx = t_receive
        self._newest = (lat, lon, alt)
        self.velocity.add(t, ned_to_enu(np.array(v_ned, dtype=float)))
        if self._anchor is not None:
            self.position.add(t, self._to_I(lat, lon, alt))
        return True

    def anchor(self, p_I: Vec) -> bool:
        """Lay the truth into I: the newest truth is at ``p_I`` [m] (the estimate's position at
        arming). False, and nothing laid, when no truth has arrived."""
        if self._newest is None:
            return False
        lat, lon, alt = self._newest
        self._anchor = (lat, lon, alt, np.array(p_I, dtype=float))
        return True

    def _to_I(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec:
        assert self._anchor is not None
        lat0, lon0, alt0, p0_I = self._anchor
        north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        p_I: Vec = p0_I + np.array([east, north, alt_m - alt0])
        return p_I

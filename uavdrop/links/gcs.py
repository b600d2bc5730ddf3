"""Telling the ground station what the companion does: STATUSTEXT events, NAMED_VALUE_FLOAT figures.

Sent through the autopilot link (the autopilot forwards messages without a target to its other
links, the GCS's among them), from our own component id:

- phase changes (MAV_SEVERITY_INFO), the release (NOTICE) and failsafes (CRITICAL) as
  STATUSTEXT. A text is ASCII (other characters become ``?``, control characters spaces); one
  of more than 50 characters goes as MAVLink 2 chunks (same non-zero id, chunk_seq 0, 1, ...,
  every chunk 50 characters but the last), at most :data:`MAX_CHUNKS` of them, the end cut to
  ``...``. GCSs that do not join chunks show the parts as separate lines. The same text
  repeated within :data:`REPEAT_S` is sent once.
- key figures as NAMED_VALUE_FLOAT at ``[links] gcs_figures_hz``, each only while its source is
  fresh and finite, names of at most 10 characters with the unit in the name (degrees here, at
  the edge): ``miss_m`` (predicted miss of Eq. 18), ``swing_deg`` (cable angle from the
  vertical), ``solve_ms`` (the controller's last solve time).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Protocol

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config
from uavdrop.links.mavlink import STATUSTEXT_CHARS
from uavdrop.links.transport import StreamClosedError
from uavdrop.state import SharedState, Vec

log = structlog.get_logger(__name__)

MAX_CHUNKS = 4
"""most STATUSTEXT chunks one event may take (200 characters)"""
REPEAT_S = 5.0
"""an identical text within this long of the last one is not sent again [s]"""
FIGURE_STALE_S = 1.0
"""a figure whose source is older than this is not sent [s]"""
PHASE_SEVERITY: int = mavlink2.MAV_SEVERITY_INFO
RELEASE_SEVERITY: int = mavlink2.MAV_SEVERITY_NOTICE
FAILSAFE_SEVERITY: int = mavlink2.MAV_SEVERITY_CRITICAL


class GcsSender(Protocol):
    """What the reporter needs from the autopilot link (MavlinkLink and Px4Link have it)."""

    def send_statustext(
        self, severity: int, text: str, chunk_id: int = 0, chunk_seq: int = 0
    ) -> None:
        """One STATUSTEXT of at most 50 ASCII characters."""

    def send_named_value(self, name: str, value: float) -> None:
        """One NAMED_VALUE_FLOAT."""


def sanitize(text: str) -> str:
    """``text`` as printable ASCII: control characters to spaces, other non-ASCII to ``?``."""
    return "".join(
        " " if (ord(c) < 32 or ord(c) == 127) else c if ord(c) < 128 else "?" for c in text
    ).strip()


def statustext_chunks(text: str, max_chunks: int = MAX_CHUNKS) -> list[str]:
    """The STATUSTEXT texts carrying ``text``: one if it fits, else 50-character chunks.

    A chunk shorter than 50 characters (NUL-padded on the wire) is how a receiver knows the
    text ended, so a last chunk of exactly 50 is followed by an empty one, and a text is cut
    (ending in ``...``) to at most ``max_chunks`` * 50 - 1 characters: never more than
    ``max_chunks`` messages.
    """
    if max_chunks < 1:
        raise ValueError(f"max_chunks = {max_chunks}: must be at least 1")
    clean = sanitize(text)
    n = STATUSTEXT_CHARS
    if len(clean) <= n:
        return [clean]
    limit = max_chunks * n - 1
    if len(clean) > limit:
        clean = clean[: limit - 3] + "..."
    chunks = [clean[i : i + n] for i in range(0, len(clean), n)]
    if len(chunks[-1]) == n:
        chunks.append("")
    return chunks


def cable_angle_rad(n_I: Vec) -> float:
    """Angle of the cable unit vector ``n_I`` (vehicle to load) from straight down [rad]."""
    return math.acos(max(-1.0, min(1.0, -float(n_I[2]))))


def figures(state: SharedState, now: float, solve_ms: float | None = None) -> dict[str, float]:
    """The NAMED_VALUE_FLOAT figures to send at loop time ``now`` [s]: fresh and finite only."""
    out: dict[str, float] = {}
    check = state.release
    if check is not None and check.miss_m is not None and now - check.t <= FIGURE_STALE_S:
        out["miss_m"] = float(check.miss_m)
    load = state.load
    if load is not None and now - load.t <= FIGURE_STALE_S:
        out["swing_deg"] = math.degrees(cable_angle_rad(load.n_I))
    if solve_ms is not None:
        out["solve_ms"] = float(solve_ms)
    return {name: value for name, value in out.items() if math.isfinite(value)}


class GcsReporter:
    """Reports phases, the release and failsafes as STATUSTEXT, and streams the key figures."""

    def __init__(self, link: GcsSender, cfg: Config) -> None:
        self.link = link
        self.period_s = 1.0 / cfg.links.gcs_figures_hz
        """time between two rounds of figures [s]"""
        self._chunk_id = 0
        self._last_text = ""
        self._last_t = -math.inf
        self.sent_texts = 0
        """STATUSTEXT messages sent"""

    def phase(self, name: str, why: str) -> None:
        """A phase change: ``phase <name>: <why>`` at MAV_SEVERITY_INFO."""
        self.text(PHASE_SEVERITY, f"phase {name}: {why}")

    def release(self, miss_m: float | None = None, height_m: float | None = None) -> None:
        """The gripper was commanded open, with the predicted miss [m] and height [m] if known."""
        parts = ["RELEASE"]
        if miss_m is not None and math.isfinite(miss_m):
            parts.append(f"pred. miss {miss_m:.2f} m")
        if height_m is not None and math.isfinite(height_m):
            parts.append(f"at {height_m:.1f} m")
        self.text(RELEASE_SEVERITY, " ".join(parts))

    def failsafe(self, reason: str) -> None:
        """A failsafe: ``FAILSAFE: <reason>`` at MAV_SEVERITY_CRITICAL."""
        self.text(FAILSAFE_SEVERITY, f"FAILSAFE: {reason}")

    def text(self, severity: int, text: str) -> None:
        """Send ``text`` at MAV_SEVERITY ``severity``, chunked as the module doc says.

        Never raises on a closed link (the event is logged instead).
        """
        now = asyncio.get_running_loop().time()
        if text == self._last_text and now - self._last_t < REPEAT_S:
            return
        self._last_text, self._last_t = text, now
        chunks = statustext_chunks(text)
        chunk_id = 0
        if len(chunks) > 1:
            self._chunk_id = self._chunk_id % 0xFFFF + 1
            chunk_id = self._chunk_id
        try:
            for seq, chunk in enumerate(chunks):
                self.link.send_statustext(severity, chunk, chunk_id, seq)
                self.sent_texts += 1
        except StreamClosedError:
            log.warning("gcs report not sent: link closed", text=text)

    async def run(
        self, state: SharedState, solve_ms: Callable[[], float | None] | None = None
    ) -> None:
        """Send :func:`figures` every ``period_s`` forever; ``solve_ms`` gives the solve time."""
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            values = figures(state, loop.time(), None if solve_ms is None else solve_ms())
            try:
                for name, value in values.items():
                    self.link.send_named_value(name, value)
            except StreamClosedError:
                log.debug("gcs figures not sent: link closed")
            next_t += self.period_s
            await asyncio.sleep(max(0.0, next_t - loop.time()))

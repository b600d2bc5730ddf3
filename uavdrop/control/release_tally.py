"""Why a tracked target got no release: each check counted by the first condition it failed."""

from __future__ import annotations

from collections import Counter

from uavdrop.state import ReleaseCheck

BLOCKERS = (
    ("not_fresh", "the estimates were stale or the autopilot's position in doubt"),
    ("too_low", "the vehicle was below [release] min_height_m"),
    ("long_fall", "the fall was longer than [release] max_fall_s"),
    ("drag", "the load's drag was beyond [release] max_drag_mps2"),
    ("miss", "the predicted landing was not within the rule's distance of the target"),
)
"""the release conditions in the order they are judged, each with what it means"""


class ReleaseTally:
    """Counts of release checks, by the first condition each failed (``satisfied`` for none)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def add(self, check: ReleaseCheck) -> None:
        """Count one check."""
        unmet = [
            not check.fresh,
            not check.high_enough,
            not check.short_fall,
            not check.calm,
            not check.satisfied,
        ]
        for (name, _), failed in zip(BLOCKERS, unmet, strict=True):
            if failed:
                self.counts[name] += 1
                return
        self.counts["satisfied"] += 1

    def as_dict(self) -> dict[str, int]:
        """Every blocker's count (0 included) and ``satisfied``, for ``summary.json``."""
        return {name: self.counts[name] for name, _ in BLOCKERS} | {
            "satisfied": self.counts["satisfied"]
        }

    def most_often(self) -> str:
        """What blocked the release most often, in words ("" before any blocked check)."""
        blocked = [(self.counts[name], text) for name, text in BLOCKERS if self.counts[name]]
        if not blocked:
            return ""
        count, text = max(blocked)
        total = sum(self.counts.values())
        return f"{text} in {100 * count / total:.0f} % of the checks"

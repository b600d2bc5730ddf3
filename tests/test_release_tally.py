"""Why a tracked target got no release: checks counted by the first condition they failed."""

from __future__ import annotations

import dataclasses

import pytest
from release_rig import waiting_check

from uavdrop.control.release_tally import ReleaseTally

PASSING = dataclasses.replace(waiting_check(0.0, 0.01), satisfied=True)


@pytest.mark.parametrize(
    ("failed", "blocker"),
    [
        ({"fresh": False, "calm": False, "satisfied": False}, "not_fresh"),  # the first counts
        ({"high_enough": False, "satisfied": False}, "too_low"),
        ({"short_fall": False, "satisfied": False}, "long_fall"),
        ({"calm": False, "satisfied": False}, "drag"),
        ({"satisfied": False}, "miss"),
        ({}, "satisfied"),
    ],
    ids=["stale-before-drag", "low", "long-fall", "drag", "miss", "satisfied"],
)
def test_a_check_counts_under_its_first_unmet_condition(
    failed: dict[str, bool], blocker: str
) -> None:
    tally = ReleaseTally()
    tally.add(dataclasses.replace(PASSING, **failed))
    counts = tally.as_dict()
    assert counts[blocker] == 1 and sum(counts.values()) == 1


def test_the_most_frequent_blocker_in_words() -> None:
    tally = ReleaseTally()
    assert tally.most_often() == ""
    for _ in range(3):
        tally.add(dataclasses.replace(PASSING, fresh=False, satisfied=False))
    tally.add(dataclasses.replace(PASSING, satisfied=False))
    tally.add(PASSING)
    assert tally.most_often() == (
        "the estimates were stale or the autopilot's position in doubt in 60 % of the checks"
    )

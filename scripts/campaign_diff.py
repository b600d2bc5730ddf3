#!/usr/bin/env python3
"""Compare two campaigns' per-seed results: are they the same flights?

Usage: ``scripts/campaign_diff.py A B`` where A and B are campaign.json files, campaign folders
(``--out``) or the output of ``uavdrop campaign --json``. Matches the runs by seed and compares
every key of their records except what differs between two folders or two runs of one flight:
wall times and paths (``wall_time_s``, ``scenario``, ``log``). Prints the differing keys per
seed (with both values) and the seeds only one side has; exits 1 on any difference, 0 when the
two are the same flights, 2 on unreadable input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

IGNORED = frozenset({"wall_time_s", "scenario", "log"})
"""record keys that differ between identical flights flown in two folders or at two speeds"""


def load_results(where: Path) -> dict[int, dict[str, Any]]:
    """The records of campaign ``where`` (a campaign.json or its folder), by seed."""
    path = where / "campaign.json" if where.is_dir() else where
    text = path.read_text(encoding="utf-8")
    campaign = json.loads(text[text.index("{") :])  # --json output may follow progress lines
    return {int(r["seed"]): r for r in campaign["results"]}


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """``key: a-value != b-value`` for every compared key whose values differ."""
    keys = sorted((set(a) | set(b)) - IGNORED)
    return [f"{k}: {a.get(k)!r} != {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    try:
        left, right = (load_results(Path(p)) for p in argv)
    except (OSError, ValueError, KeyError) as exc:
        print(f"campaign_diff: {exc}", file=sys.stderr)
        return 2
    differing = 0
    for seed in sorted(set(left) | set(right)):
        if seed not in left or seed not in right:
            print(f"seed {seed}: only in {argv[0] if seed in left else argv[1]}")
            differing += 1
            continue
        diff = differences(left[seed], right[seed])
        if diff:
            differing += 1
            print(f"seed {seed}:")
            print("\n".join(f"  {line}" for line in diff))
    print(f"{differing} of {len(set(left) | set(right))} seeds differ")
    return 1 if differing else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

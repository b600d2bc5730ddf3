"""The child of ``uavdrop bench durability`` (:mod:`uavdrop.lab.durability`): the uavdrop CLI with a
beacon task on the flight's own event loop that writes the loop time to a pipe every
``BEACON_PERIOD_S`` of flight time. Run as ``python -m uavdrop.cli.beacon --child-fd FD -- ARGS``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from collections.abc import Coroutine, Sequence
from typing import Any, TypeVar

from uavdrop import cli, clock
from uavdrop.lab.durability import BEACON_PERIOD_S

T = TypeVar("T")


def child(fd: int, argv: Sequence[str]) -> int:
    """The child: the uavdrop CLI, with a beacon on the flight's loop writing to ``fd``."""
    real_run = clock.run

    def run_with_beacon(main: Coroutine[Any, Any, T], *, virtual: bool = False) -> T:
        async def beaconed() -> T:
            loop = asyncio.get_running_loop()

            async def beacon() -> None:
                while True:
                    os.write(fd, f"{loop.time():.6f}\n".encode())
                    await asyncio.sleep(BEACON_PERIOD_S)

            task = loop.create_task(beacon())
            try:
                return await main
            finally:
                task.cancel()

        return real_run(beaconed(), virtual=virtual)

    clock.run = run_with_beacon
    return cli.main(list(argv))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="child of uavdrop bench durability")
    parser.add_argument("--child-fd", type=int, required=True)
    parser.add_argument("argv", nargs=argparse.REMAINDER)
    ns = parser.parse_args()
    sys.exit(child(ns.child_fd, [a for a in ns.argv if a != "--"]))

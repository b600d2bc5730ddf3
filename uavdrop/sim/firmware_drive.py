"""The real firmware (:class:`~uavdrop.sim.firmware_board.FirmwareBoard`) as the simulated
world's Arduino: the world's cable tension on its load cell, its servo on the world's gripper.

:func:`drive_firmware_board` runs beside the world in real time: each HX711 period it sets the
emulated cell's force to the world's tension [N] plus the configured bias and Gaussian noise
(``[sim] tension_bias_n`` / ``tension_noise_n``, as the Python model adds them), and the first
time the servo pulse turns open it calls ``on_release`` (the jaws then free the load, as with
the model).
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable, Iterable

from uavdrop.config.sim import SimConfig
from uavdrop.sim.firmware_board import FirmwareBoard, ensure_built

MODEL_ONLY_FAULTS = frozenset({"loadcell_unplug", "serial_garbage"})
"""scenario faults that act on the Python model's pty, not on the firmware's"""


def board_problem(config: SimConfig, fault_kinds: Iterable[str], *, fast: bool) -> str | None:
    """Why ``[sim] board`` cannot fly this flight (None: it can): the firmware board in fast
    mode, with a fault only the model has, or not built and not buildable here. Builds the
    firmware when it is stale."""
    if config.board != "firmware":
        return None
    if fast:
        return (
            '[sim] board = "firmware" runs in real time only (simavr paces the board to the wall '
            'clock): fly without --fast, or set board = "model"'
        )
    model_only = sorted(MODEL_ONLY_FAULTS.intersection(fault_kinds))
    if model_only:
        return (
            f'[sim] board = "firmware": the faults {", ".join(model_only)} act on the Python '
            'model\'s pty only; set board = "model" for them'
        )
    reason = ensure_built()
    return None if reason is None else f'[sim] board = "firmware": {reason}'


async def drive_firmware_board(
    board: FirmwareBoard,
    tension_source: Callable[[], float],
    config: SimConfig,
    *,
    seed: int,
    on_release: Callable[[], None],
) -> None:
    """Drive ``board`` from the world until cancelled (module doc); ``tension_source() -> float``
    is the true cable tension [N]."""
    rng = random.Random(seed)
    period_s = 1.0 / config.tension_rate_hz
    released = False
    while True:
        noise_n = rng.gauss(0.0, config.tension_noise_n) if config.tension_noise_n > 0 else 0.0
        await board.set_tension(tension_source() + config.tension_bias_n + noise_n)
        if board.gripper_open and not released:
            released = True
            on_release()
        await asyncio.sleep(period_s)

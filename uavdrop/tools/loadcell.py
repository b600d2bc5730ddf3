"""Load-cell calibration: tare and scale from raw HX711 counts, stored in the board's EEPROM.

The board computes tension_mN = (raw - offset) * scale_nN / 10^6 (docs/arduino-protocol.md).
The tare is the mean raw count with nothing on the cable (offset); the scale follows from the
mean raw count with a known mass m hanging at rest: scale_nN = m g 10^9 / (raw_m - offset).
The result is sent with the protocol's ``C`` command (:meth:`ArduinoLink.set_calibration`) and
read back with ``R`` to check that the EEPROM holds it.
"""

from __future__ import annotations

import asyncio
import statistics
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from uavdrop.links.arduino import ArduinoLink

G_MPS2 = 9.80665
MIN_SPAN_COUNTS = 5000
"""the known mass must move the reading by at least this much (0.12 N on a 25 000 nN/count
cell: more than the tare drift of an HX711) [counts]"""
SAMPLE_TIMEOUT_S = 10.0
"""longest wait for the samples of one reading [s]"""

Prompt = Callable[[str], Awaitable[None]]
"""tells the operator what to do and returns once it is done"""


class LoadcellError(RuntimeError):
    """A calibration that could not be made or stored; the message says why."""


@dataclass(frozen=True)
class LoadcellCalibration:
    """The new calibration and the readings it came from."""

    offset: int
    """raw count at zero tension [counts]"""
    scale_nn: int
    """slope [nN/count]"""
    zero_counts: float
    """mean raw count without load [counts] (nan with a scale-only calibration)"""
    loaded_counts: float
    """mean raw count with the known mass [counts] (nan with a tare-only calibration)"""
    noise_counts: float
    """standard deviation of the raw counts in the readings [counts]"""
    previous: tuple[int, int]
    """the board's (offset, scale_nn) before"""

    @property
    def noise_n(self) -> float:
        """The raw noise as tension [N]."""
        return abs(self.noise_counts * self.scale_nn) / 1e9

    def fragment(self, port: str) -> str:
        """The calibration as a commented config fragment (it lives in the board's EEPROM)."""
        return (
            f"# load cell on {port}: stored in the board's EEPROM (protocol C), not read from\n"
            f"# config.toml; kept here for the record. Noise {self.noise_n * 1e3:.1f} mN RMS.\n"
            f"# offset = {self.offset}        # counts at zero tension\n"
            f"# scale_nn = {self.scale_nn}     # nN per count\n"
        )


async def read_counts(link: ArduinoLink, samples: int) -> list[int]:
    """The next ``samples`` raw counts the board sends; LoadcellError if they do not come."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + SAMPLE_TIMEOUT_S
    counts: list[int] = []
    last_seq: int | None = None
    while len(counts) < samples:
        if loop.time() > deadline:
            raise LoadcellError(
                f"{len(counts)} of {samples} load-cell samples in {SAMPLE_TIMEOUT_S} s: is the "
                "board connected and its HX711 wired (firmware/README.md)?"
            )
        sample = link.last_sample
        if sample is not None and sample.seq != last_seq:
            last_seq = sample.seq
            counts.append(sample.raw)
        await asyncio.sleep(0.002)
    return counts


async def calibrate_loadcell(
    link: ArduinoLink,
    prompt: Prompt,
    *,
    known_mass_kg: float | None,
    tare: bool = True,
    scale: bool = True,
    samples: int = 80,
    settle_s: float = 1.0,
) -> LoadcellCalibration:
    """Tare and/or scale the cell behind ``link`` (running) and store the result on the board;
    each reading starts ``settle_s`` [s] after the operator is done (the cell settles)."""
    if scale and not (known_mass_kg is not None and known_mass_kg > 0):
        raise LoadcellError("--known-mass KG: a mass > 0 kg is needed to set the scale")
    stored = await link.read_config()
    if stored is None:
        raise LoadcellError("the board did not answer R (read config): is it the uavdrop firmware?")
    offset, scale_nn = stored.offset, stored.scale_nn
    zero = loaded = float("nan")
    spreads: list[float] = []
    if tare:
        await prompt("Take every load off the cable and let it hang still")
        await asyncio.sleep(settle_s)
        counts = await read_counts(link, samples)
        zero = statistics.fmean(counts)
        spreads.append(statistics.pstdev(counts))
        offset = round(zero)
    if scale:
        assert known_mass_kg is not None
        await prompt(f"Hang the known mass of {known_mass_kg} kg and let it come to rest")
        await asyncio.sleep(settle_s)
        counts = await read_counts(link, samples)
        loaded = statistics.fmean(counts)
        spreads.append(statistics.pstdev(counts))
        span = loaded - offset
        if abs(span) < MIN_SPAN_COUNTS:
            raise LoadcellError(
                f"the known mass moved the reading by {span:.0f} counts only (< "
                f"{MIN_SPAN_COUNTS}): is it hanging from the cell, and the tare right?"
            )
        scale_nn = round(known_mass_kg * G_MPS2 * 1e9 / span)
    if not await link.set_calibration(offset, scale_nn):
        raise LoadcellError("the board did not acknowledge the calibration (EEPROM write?)")
    check = await link.read_config()
    if check is None or (check.offset, check.scale_nn) != (offset, scale_nn):
        raise LoadcellError(f"the board reads back {check}, not offset {offset}, scale {scale_nn}")
    return LoadcellCalibration(
        offset=offset,
        scale_nn=scale_nn,
        zero_counts=zero,
        loaded_counts=loaded,
        noise_counts=max(spreads) if spreads else float("nan"),
        previous=(stored.offset, stored.scale_nn),
    )

"""Load-cell calibration against the simulated board (a pty) and the real firmware in simavr."""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import pytest

from uavdrop.cli import main
from uavdrop.config import load_config
from uavdrop.links.arduino import ArduinoLink
from uavdrop.sim.arduino import DEFAULT_OFFSET, DEFAULT_SCALE_NN, SimArduino
from uavdrop.sim.firmware_board import FirmwareBoard, ensure_built
from uavdrop.state import SharedState
from uavdrop.tools.loadcell import G_MPS2, LoadcellError, calibrate_loadcell

MASS_KG = 1.2


def _link(port: str) -> ArduinoLink:
    cfg = load_config()
    return ArduinoLink(dataclasses.replace(cfg.links, arduino_port=port), SharedState())


async def test_sim_board_tare_and_scale(tmp_path: Path) -> None:
    cfg = load_config()
    force = [0.0]
    sim = SimArduino(cfg.sim, lambda: force[0], seed=3)
    link = _link(sim.open_pty(tmp_path))
    tasks = [asyncio.create_task(sim.run()), asyncio.create_task(link.run())]
    asked: list[str] = []

    async def operator(what: str) -> None:  # does what it is told: unload, then hang the mass
        asked.append(what)
        force[0] = MASS_KG * G_MPS2 if "known mass" in what else 0.0

    try:
        cal = await calibrate_loadcell(
            link, operator, known_mass_kg=MASS_KG, samples=60, settle_s=0.1
        )
    finally:
        for task in tasks:
            task.cancel()
    assert len(asked) == 2
    # the simulated HX711 reads the true force plus a bias: the tare takes the bias in
    bias_counts = cfg.sim.tension_bias_n * 1e9 / DEFAULT_SCALE_NN
    noise_counts = cfg.sim.tension_noise_n * 1e9 / DEFAULT_SCALE_NN
    assert cal.offset == pytest.approx(DEFAULT_OFFSET + bias_counts, abs=noise_counts)
    assert cal.scale_nn == pytest.approx(DEFAULT_SCALE_NN, rel=0.003)
    assert cal.noise_n == pytest.approx(cfg.sim.tension_noise_n, rel=0.4)
    assert cal.previous == (DEFAULT_OFFSET, DEFAULT_SCALE_NN)
    assert (sim.board.offset, sim.board.scale_nn) == (cal.offset, cal.scale_nn)  # in EEPROM


async def test_scale_only_refuses_a_mass_that_is_not_hanging(tmp_path: Path) -> None:
    cfg = load_config()
    sim = SimArduino(cfg.sim, lambda: 0.0, seed=3)
    link = _link(sim.open_pty(tmp_path))
    tasks = [asyncio.create_task(sim.run()), asyncio.create_task(link.run())]

    async def nobody(what: str) -> None:
        return None

    try:
        with pytest.raises(LoadcellError, match="moved the reading by"):
            await calibrate_loadcell(link, nobody, known_mass_kg=MASS_KG, tare=False, samples=20)
    finally:
        for task in tasks:
            task.cancel()
    assert (sim.board.offset, sim.board.scale_nn) == (DEFAULT_OFFSET, DEFAULT_SCALE_NN)


async def test_firmware_recovers_the_cells_true_calibration(tmp_path: Path) -> None:
    reason = ensure_built()
    if reason is not None:
        pytest.skip(reason)
    true_offset, true_scale = -31000, 21500  # the emulated cell, unlike the firmware's defaults
    async with FirmwareBoard(
        eeprom=tmp_path / "eeprom.bin", cell_offset=true_offset, cell_scale_nn=true_scale
    ) as fw:
        link = _link(fw.port_path)
        task = asyncio.create_task(link.run())

        async def operator(what: str) -> None:
            await fw.set_tension(MASS_KG * G_MPS2 if "known mass" in what else 0.0)

        try:
            cal = await calibrate_loadcell(
                link, operator, known_mass_kg=MASS_KG, samples=16, settle_s=0.3
            )
            await fw.set_tension(5.0)
            await asyncio.sleep(0.2)
            samples = [s.tension_mn for s in [link.last_sample] if s is not None]
        finally:
            task.cancel()
    assert cal.offset == pytest.approx(true_offset, abs=2)
    assert cal.scale_nn == pytest.approx(true_scale, rel=0.001)
    assert samples and samples[0] == pytest.approx(5000, abs=10)  # 5 N now reads 5 N


def test_cli_yes_needs_one_step(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "loadcell", "--port", "/dev/null", "--yes"]) == 1
    assert "--tare-only or --scale-only" in capsys.readouterr().err

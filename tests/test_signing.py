"""MAVLink 2 signing: the key file, the simulated ArduPilot refusing unsigned commands, the link
signing its own traffic. Real frames over a memory pipe on the virtual-time loop."""

from __future__ import annotations

import base64
import dataclasses
import hashlib
from pathlib import Path

import pytest
from link_rig import start, until, virtual
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from uavdrop.config import Config, load_config
from uavdrop.links.autopilot import CommandError
from uavdrop.links.signing import (
    SigningKeyError,
    enable_signing,
    initial_timestamp,
    key_for_links,
    load_key,
    parse_key,
)
from uavdrop.sim.airframe import PointMassAirframe
from uavdrop.sim.autopilot import SimAutopilot

KEY = hashlib.sha256(b"uavdrop test passphrase").digest()
OTHER_KEY = hashlib.sha256(b"somebody else").digest()
SIGNED_FLAG = 0x01
"""MAVLINK_IFLAG_SIGNED in a MAVLink 2 header's incompat_flags (byte 2)"""


def config() -> Config:
    return load_config(overrides={"sim": {"autopilot": {"ekf_ready_s": 0.2}}})


@pytest.mark.parametrize(
    "text",
    [KEY.hex(), KEY.hex().upper() + "\n", base64.b64encode(KEY).decode() + "\n"],
    ids=["hex", "hex-upper-newline", "base64"],
)
def test_key_text_forms(text: str) -> None:
    assert parse_key(text) == KEY


@pytest.mark.parametrize(
    "text",
    ["", KEY.hex()[:-2], "zz" * 32, base64.b64encode(KEY[:16]).decode()],
    ids=["empty", "31-bytes-hex", "not-hex", "16-bytes-base64"],
)
def test_bad_key_text_is_refused(text: str) -> None:
    with pytest.raises(SigningKeyError, match="64 hex digits"):
        parse_key(text)


def test_world_readable_key_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "mavlink.key"
    path.write_text(KEY.hex())
    path.chmod(0o644)
    with pytest.raises(SigningKeyError, match="chmod 600"):
        load_key(path)
    path.chmod(0o640)
    assert load_key(path) == KEY


def test_key_file_setting(tmp_path: Path) -> None:
    links = config().links
    assert key_for_links(dataclasses.replace(links, signing_key_file="")) is None
    missing = dataclasses.replace(links, signing_key_file=str(tmp_path / "none.key"))
    assert key_for_links(dataclasses.replace(missing, signing_required=False)) is None
    with pytest.raises(SigningKeyError, match="signing_required is true"):
        key_for_links(dataclasses.replace(missing, signing_required=True))
    path = tmp_path / "k.key"
    path.write_text(KEY.hex())
    path.chmod(0o600)
    assert key_for_links(dataclasses.replace(links, signing_key_file=str(path))) == KEY


def test_timestamp_epoch_is_2015() -> None:
    # 2015-01-01T00:00:00Z = Unix 1420070400 s; one day later = 86400 s = 8.64e9 ticks of 10 us.
    assert initial_timestamp(1420070400.0) == 0
    assert initial_timestamp(1420070400.0 + 86400.0) == 8_640_000_000


class Recorder:
    """A ByteStream end keeping the simulated autopilot's raw frames."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))

    async def read(self) -> bytes:  # pragma: no cover - lockstep: never read
        raise NotImplementedError

    def close(self) -> None:
        pass

    def acks(self, key: bytes) -> list[mavlink2.MAVLink_message]:
        parser = mavlink2.MAVLink(None)
        parser.signing.secret_key = key
        msgs = [m for f in self.frames for m in parser.parse_buffer(f) or []]
        return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def signed_mode_sim() -> tuple[SimAutopilot, Recorder]:
    cfg = config()
    rec = Recorder()
    body = PointMassAirframe(cfg.vehicle.mass_kg, cfg.sim.drag_vehicle_nspm)
    return SimAutopilot(rec, cfg, body, signing_key=KEY), rec


def set_guided(mav: mavlink2.MAVLink) -> bytes:
    msg = mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    frame: bytes = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return frame


def test_signed_mode_ignores_unsigned_and_accepts_signed_commands() -> None:
    sim, rec = signed_mode_sim()
    unsigned = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    sim.handle_bytes(set_guided(unsigned))
    assert sim.mode == "STABILIZE" and sim.rejected_unsigned == 1
    assert rec.acks(KEY) == []
    wrong = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    enable_signing(wrong, OTHER_KEY)
    sim.handle_bytes(set_guided(wrong))
    assert sim.mode == "STABILIZE" and sim.rejected_unsigned == 2
    signed = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    enable_signing(signed, KEY)
    frame = set_guided(signed)
    sim.handle_bytes(frame)
    assert sim.mode == "GUIDED"
    acks = rec.acks(KEY)
    assert [(a.command, a.result) for a in acks] == [
        (mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_ACCEPTED)
    ]
    assert all(f[0] == 0xFD and f[2] & SIGNED_FLAG for f in rec.frames)
    # The very same signed frame again is a replay: its timestamp is not newer.
    sim.handle_bytes(frame)
    assert sim.rejected_unsigned == 3 and len(rec.acks(KEY)) == 1


def test_link_signs_its_traffic_and_flies_a_signed_autopilot() -> None:
    async def main() -> None:
        rig = await start(config(), link_key=KEY, sim_key=KEY)
        try:
            await rig.link.wait_heartbeat(3.0)
            await rig.link.set_mode("GUIDED")
            await until(lambda: rig.state.vehicle.mode == "GUIDED", 2.0, "GUIDED")
            assert rig.sim.rejected_unsigned == 0
            assert rig.link_tap.written
            assert all(f[0] == 0xFD and f[2] & SIGNED_FLAG for f in rig.link_tap.written)
            decoded = rig.link_tap.decoded(KEY)
            assert decoded and all(m.get_type() != "BAD_DATA" for m in decoded)
        finally:
            await rig.close()

    virtual(main())


def test_unsigned_link_gets_no_answer_from_a_signed_autopilot() -> None:
    async def main() -> None:
        rig = await start(config(), link_key=None, sim_key=KEY)
        try:
            with pytest.raises(CommandError, match="no COMMAND_ACK"):
                await rig.link.set_mode("GUIDED")
            assert rig.sim.mode == "STABILIZE" and rig.sim.rejected_unsigned >= 3
        finally:
            await rig.close()

    virtual(main())


def test_signed_link_ignores_an_unsigned_autopilot() -> None:
    async def main() -> None:
        rig = await start(config(), link_key=KEY, sim_key=None)
        try:
            with pytest.raises(TimeoutError, match="no HEARTBEAT"):
                await rig.link.wait_heartbeat(2.5)
            assert rig.state.vehicle.mode == "UNKNOWN"
            assert rig.state.health.mavlink_errors >= 2
        finally:
            await rig.close()

    virtual(main())

"""What the simulated vehicle answers at connection (simlink/endpoint/identity.py), in memory as
tests/test_sim_protocol.py:
AUTOPILOT_VERSION, HOME_POSITION, PROTOCOL_VERSION, by REQUEST_MESSAGE and by the legacy commands, as PX4."""

from __future__ import annotations

import struct
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import pytest
from harness import ACCEPTED, REQUEST
from pymavlink.dialects.v20 import common as mav

from companion.link import frame as wire
from companion.link.codec import Codec
from simlink.autopilot import px4
from simlink.endpoint.identity import MSG_ID_PROTOCOL_VERSION, Identity
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

if TYPE_CHECKING:
    from conftest import Gcs

UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
ME = ("127.0.0.1", 6001)


def replies(v: VehicleCore, gcs: Gcs, data: bytes) -> list[tuple[int, bytes, Any]]:
    """Send one command from ME; (message id, frame, destination) of everything queued in reply, in order."""
    v.receive(data, ME, v.time_s)
    return [(wire.msg_id(f), f, addr) for data, addr in v.take_outbox() for f in wire.split(data)]


def ack_of(gcs: Gcs, out: list[tuple[int, bytes, Any]]) -> Any:
    acks = [gcs.parse(f)[0] for mid, f, _ in out if mid == mav.MAVLINK_MSG_ID_COMMAND_ACK]
    assert len(acks) == 1, out
    return acks[0]


def protocol_version(frame: bytes) -> tuple[int, int, int]:
    """(version, min, max) of a PROTOCOL_VERSION frame, whose CRC (extra 217) must hold."""
    assert wire.msg_id(frame) == MSG_ID_PROTOCOL_VERSION
    assert wire.crc_ok(frame, 217)
    payload = wire.payload(frame) + bytes(22)
    return struct.unpack("<HHH", payload[:6])


@pytest.mark.parametrize("command, params", [
    (mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,)),
    (REQUEST, (MSG_ID_PROTOCOL_VERSION,)),
])
def test_protocol_version_then_the_ack_to_the_requester(gcs: Gcs, command: int, params: tuple) -> None:
    """519 and REQUEST_MESSAGE(300): PROTOCOL_VERSION 2.0 (min 1.0, max 2.0), then ACK ACCEPTED with our command,
    both to the requester only (PX4 order: the stream sends, then the uORB ACK)."""
    v = VehicleCore(VehicleConfig())
    out = replies(v, gcs, gcs.command(command, *params))
    assert [mid for mid, _, _ in out] == [MSG_ID_PROTOCOL_VERSION, mav.MAVLINK_MSG_ID_COMMAND_ACK]
    assert {addr for _, _, addr in out} == {ME}
    assert protocol_version(out[0][1]) == (200, 100, 200)
    assert wire.sender(out[0][1]) == (1, 1)
    a = ack_of(gcs, out)
    assert (a.command, a.result, a.target_system, a.target_component) == (command, ACCEPTED, 245, 190)


def test_protocol_version_can_be_nacked_by_a_personality_without_it(gcs: Gcs) -> None:
    v = VehicleCore(VehicleConfig(identity=replace(px4.IDENTITY, protocol_version=None)))
    for command, params in ((mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, (1,)), (REQUEST, (MSG_ID_PROTOCOL_VERSION,))):
        out = replies(v, gcs, gcs.command(command, *params))
        assert [mid for mid, _, _ in out] == [mav.MAVLINK_MSG_ID_COMMAND_ACK]
        assert ack_of(gcs, out).result == UNSUPPORTED


def test_protocol_version_is_signed_on_a_signed_link(gcs: Gcs) -> None:
    key = bytes(range(32))
    v = VehicleCore(VehicleConfig(signing_key=key), clock_utc=lambda: 1.8e9)
    requester = Codec(245, 190, key, clock=lambda: 1.8e9)  # signed too: an unsigned command would be dropped
    cmd = requester.mav.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)
    out = replies(v, gcs, requester.pack(cmd))
    frame = next(f for mid, f, _ in out if mid == MSG_ID_PROTOCOL_VERSION)
    assert wire.signature(frame) is not None
    assert protocol_version(frame) == (200, 100, 200)


@pytest.mark.parametrize("command, params", [
    (REQUEST, (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
    (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)),
])
def test_autopilot_version_as_px4_with_a_uid_per_vehicle(gcs: Gcs, command: int, params: tuple) -> None:
    """148 and the legacy 520: AUTOPILOT_VERSION then ACK. Capabilities: MAVLINK2, PARAM_FLOAT, COMMAND_INT and
    SET_ATTITUDE_TARGET, all of them bits PX4 itself sets, none we do not serve (FTP is NAKed, no missions);
    PX4 1.14.0 official; uid and uid2 (MAVSDK's hardware_uid) differ between vehicles and are never zero."""
    uids, uid2s = set(), set()
    for instance in range(3):
        v = VehicleCore(VehicleConfig(instance=instance))
        out = replies(v, gcs, gcs.command(command, *params, target=instance + 1))
        assert [mid for mid, _, _ in out] == [mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mav.MAVLINK_MSG_ID_COMMAND_ACK]
        ver = gcs.parse(out[0][1])[0]
        caps = ver.capabilities
        for bit in (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                    mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT, mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET):
            assert caps & bit
        assert caps & ~px4.PX4_CAPABILITIES == 0  # nothing PX4 would not claim
        for bit in (mav.MAV_PROTOCOL_CAPABILITY_FTP, mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                    mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT):
            assert not caps & bit
        assert ver.flight_sw_version >> 8 == 0x010E00 and ver.flight_sw_version & 0xFF == 255  # 1.14.0, official
        assert (ver.vendor_id, ver.product_id) == (px4.VENDOR_ID, px4.PRODUCT_ID)
        assert ver.uid != 0 and any(ver.uid2)
        uids.add(ver.uid)
        uid2s.add(bytes(ver.uid2))
        assert (ack_of(gcs, out).command, ack_of(gcs, out).result) == (command, ACCEPTED)
    assert len(uids) == 3 and len(uid2s) == 3


def test_a_personality_passes_its_own_identity(gcs: Gcs) -> None:
    """The values are a parameter (VehicleConfig.identity): another autopilot's numbers come out unchanged."""
    other = Identity(capabilities=mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, flight_sw_version=(4 << 24) | (5 << 16),
                     vendor_id=0x1209, product_id=0x5740, uid_base=0x4150000000000000, protocol_version=None)
    v = VehicleCore(VehicleConfig(instance=4, identity=other))
    out = replies(v, gcs, gcs.command(REQUEST, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=5))
    ver = gcs.parse(out[0][1])[0]
    assert (ver.capabilities, ver.flight_sw_version, ver.vendor_id, ver.product_id, ver.uid) == (
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 0x04050000, 0x1209, 0x5740, 0x4150000000000005)


@pytest.mark.parametrize("command, params", [
    (REQUEST, (mav.MAVLINK_MSG_ID_HOME_POSITION,)),
    (mav.MAV_CMD_GET_HOME_POSITION, ()),
])
def test_home_position_on_request_is_the_spawn_point(gcs: Gcs, command: int, params: tuple) -> None:
    """Before arming home is where the vehicle booted (spawn (3, -4, 0) in the paper frame = NED (3, 4, 0)),
    lat/lon by the same flat-earth offset as GLOBAL_POSITION_INT."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(3.0, -4.0, 0.0), home_lat_deg=47.0, home_lon_deg=8.5,
                                  home_alt_m=500.0))
    out = replies(v, gcs, gcs.command(command, *params))
    assert [mid for mid, _, _ in out] == [mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_COMMAND_ACK]
    home = gcs.parse(out[0][1])[0]
    assert (home.x, home.y, home.z) == (3.0, 4.0, 0.0)
    gp = next(m for f in v.telemetry_frames() for m in gcs.parse(f) if m.get_type() == "GLOBAL_POSITION_INT")
    assert (home.latitude, home.longitude, home.altitude) == (gp.lat, gp.lon, gp.alt)
    assert ack_of(gcs, out).result == ACCEPTED


def test_home_is_set_and_announced_to_everyone_at_arming(gcs: Gcs) -> None:
    """Armed 1.5 m up after drifting north: HOME_POSITION goes to every peer (destination None) at the arming,
    carrying the arming position; a later request returns the same home."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(1.0, 2.0, 1.5)))
    v.receive(gcs.setpoint(thrust=0.5), ME, v.time_s)
    v.take_outbox()
    v.receive(gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0), ME, v.time_s)
    out = [(gcs.parse(d)[0], addr) for d, addr in v.take_outbox()]
    homes = [(m, addr) for m, addr in out if m.get_type() == "HOME_POSITION"]
    assert len(homes) == 1 and homes[0][1] is None
    h = homes[0][0]
    assert (h.x, h.y, h.z) == pytest.approx((1.0, -2.0, -1.5), abs=1e-6)
    again = gcs.parse(replies(v, gcs, gcs.command(REQUEST, mav.MAVLINK_MSG_ID_HOME_POSITION))[0][1])[0]
    assert (again.x, again.y, again.z) == (h.x, h.y, h.z)

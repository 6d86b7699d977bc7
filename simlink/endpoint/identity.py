"""What a vehicle says about itself when a ground station or an SDK connects. Pure.

QGroundControl and MAVSDK ask every new vehicle who it is: AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE 148, or the
legacy MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES 520), HOME_POSITION (REQUEST_MESSAGE 242, legacy
MAV_CMD_GET_HOME_POSITION 410; MAVSDK re-asks every 2 s until it has one, and `health_all_ok` needs it) and
PROTOCOL_VERSION (MAV_CMD_REQUEST_PROTOCOL_VERSION 519, or REQUEST_MESSAGE 300). As PX4 does
(PX4-Autopilot src/modules/mavlink/mavlink_receiver.cpp, `handle_message_command_both`):
- every one of these is answered with the message first, then COMMAND_ACK ACCEPTED, both to the requester
  (PX4 publishes the ACK on uORB after the stream has sent the message);
- the legacy commands are the same requests under their old numbers;
- HOME_POSITION is also sent to everyone when home is set, i.e. at arming (PX4's commander sets home at arming
  and the HOME_POSITION stream sends on change); home is the vehicle's position then (before arming, its
  spawn position: where PX4 would have set it at its first GPS fix).

What the answers carry is an `Identity` (`VehicleConfig.identity`, the value type in simlink/config.py; by default
the personality's `default_identity`: PX4's in simlink/autopilot/px4.py, for the ArduCopter personality the same
with its flight_sw_version until it passes its own): the capability bits, versions, vendor/product ids and a uid
that is unique per vehicle (the 8-byte `uid`, repeated in the 18-byte `uid2` that MAVSDK reports as
`hardware_uid`). PROTOCOL_VERSION is not in pymavlink's common dialect; its frame is built here from the MAVLink
definition (id 300, CRC extra 217, 22-byte payload) through pymavlink's framing, so it is signed like every other
frame; `protocol_version = None` answers 519/300 with MAV_RESULT_UNSUPPORTED instead (the NACK a GCS falls back
from).

Functions of values, not of the vehicle: they take what they read and return the fields or frames to send; the
vehicle (simlink/endpoint/vehicle.py) queues them, so this module imports no behaviour above it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from companion.frames import nwu_to_ned
from companion.link.claims import SystemClaims
from companion.link.codec import MAV, MAVLinkMessage
from simlink.config import UID_BASE as UID_BASE  # the value types live with the config (re-exported here)
from simlink.config import Identity as Identity
from simlink.physics.dynamics import position_m

if TYPE_CHECKING:
    from simlink.config import VehicleConfig
    from simlink.physics.dynamics import State

MSG_ID_PROTOCOL_VERSION = 300
CLAIM_LIVE_S = 3.0  # simulation s: a sender silent this long gives its system id up (MAVSDK's link timeout)
EARTH_RADIUS_M = 6378137.0
LEGACY_REQUESTS = {  # legacy command -> the message it requests (PX4 answers them as REQUEST_MESSAGE)
    MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    MAV.MAV_CMD_REQUEST_PROTOCOL_VERSION: MSG_ID_PROTOCOL_VERSION,
    MAV.MAV_CMD_GET_HOME_POSITION: MAV.MAVLINK_MSG_ID_HOME_POSITION,
}


class ProtocolVersionMessage(MAV.MAVLink_message):
    """PROTOCOL_VERSION (#300), absent from pymavlink's common dialect: version, min_version, max_version
    (x 100), spec_version_hash and library_version_hash (8 bytes each)."""

    id = MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int, min_version: int, max_version: int, spec_hash: bytes = bytes(8),
                 library_hash: bytes = bytes(8)) -> None:
        MAV.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = spec_hash, library_hash

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, self.spec_version_hash,
                                     self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def autopilot_version_fields(ident: Identity, sid: int) -> tuple:
    """AUTOPILOT_VERSION in wire order: capabilities, uid, versions, vendor and product ids, custom versions, uid2."""
    return (ident.capabilities, ident.uid(sid), ident.flight_sw_version, ident.middleware_sw_version,
            ident.os_sw_version, ident.board_version, ident.vendor_id, ident.product_id,
            *bytes(8), *bytes(8), *bytes(8), *ident.uid2(sid))


@dataclass
class Home:
    """Where home is, in the local NED frame [m] (the origin is the mission's home lat/lon/alt)."""

    n_m: float = 0.0
    e_m: float = 0.0
    d_m: float = 0.0

    @classmethod
    def at_spawn(cls, spawn_pos_nwu_m: tuple[float, float, float]) -> Home:
        return cls(*nwu_to_ned(*spawn_pos_nwu_m))

    @classmethod
    def here(cls, s: State) -> Home:
        """Home where the vehicle is (at arming, as PX4; the vehicle then announces it: HOME_POSITION)."""
        return cls(*nwu_to_ned(*position_m(s)))


def home_position_fields(c: VehicleConfig, h: Home, east_radius_m: float, time_s: float,
                         boot_offset_ms: int) -> tuple:
    """HOME_POSITION in wire order: lat, lon [degE7], alt [mm], local x, y, z, q, approach x, y, z, time_usec;
    lat/lon from the local position by the flat-earth offset GLOBAL_POSITION_INT uses (`east_radius_m`: metres per
    radian east at home), time_usec on the boot clock: simulation time + `boot_offset_ms` (docs/clock.md)."""
    lat = round((c.home_lat_deg + math.degrees(h.n_m / EARTH_RADIUS_M)) * 1e7)
    lon = round((c.home_lon_deg + math.degrees(h.e_m / east_radius_m)) * 1e7)
    return (lat, lon, round((c.home_alt_m - h.d_m) * 1000), h.n_m, h.e_m, h.d_m, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, int(time_s * 1e6) + boot_offset_ms * 1000)


def request(command: int, p1: float, ident: Identity, pack: Callable[[MAVLinkMessage], bytes],
            message: Callable[[int], bytes | int]) -> tuple[int, bytes | None] | None:
    """The identity requests among the commands: (MAV_RESULT, the reply frame or None), or None when `command`
    is not one of them (the vehicle's other handlers take it). `pack` frames a message on the vehicle's link,
    `message(msg_id)` is the telemetry's REQUEST_MESSAGE (the frame, or the MAV_RESULT refusing it)."""
    if command in LEGACY_REQUESTS:
        msg_id = LEGACY_REQUESTS[command]
    elif command == MAV.MAV_CMD_REQUEST_MESSAGE and math.isfinite(p1) and round(p1) == MSG_ID_PROTOCOL_VERSION:
        msg_id = MSG_ID_PROTOCOL_VERSION
    else:
        return None
    if msg_id == MSG_ID_PROTOCOL_VERSION:
        pv = ident.protocol_version
        if pv is None:
            return MAV.MAV_RESULT_UNSUPPORTED, None
        return MAV.MAV_RESULT_ACCEPTED, pack(ProtocolVersionMessage(*pv))
    reply = message(msg_id)
    return (reply, None) if isinstance(reply, int) else (MAV.MAV_RESULT_ACCEPTED, reply)


def link_claims(system_id: int) -> SystemClaims:
    """Who speaks for which system id on vehicle `system_id`'s link (companion.link.claims)."""
    return SystemClaims(f"vehicle {system_id}", CLAIM_LIVE_S)


def claim(claims: SystemClaims, msg: MAVLinkMessage, addr: Any, now_s: float) -> tuple[bool, list[str]]:
    """(False for a frame to drop: its system id is held by another address (companion.link.claims); the conflict
    lines this frame revealed). The vehicle records each new live duplicate as an event and announces it to
    everyone (`duplicate_text`, STATUSTEXT WARNING); the shell refuses to start on one before the first arming. A
    transient sender (a forged burst) is not a conflict: nothing is sent, so nothing changes."""
    known = len(claims.conflicts)
    ok = claims.observe(msg.get_srcSystem(), addr, now_s)
    return ok, claims.conflicts[known:]


def duplicate_text(system_id: int) -> bytes:
    """The STATUSTEXT announcing a live duplicate of `system_id`."""
    return f"duplicate id {system_id}: refused".encode()

"""Fast MAVLink 2 framing for the simulator's fixed telemetry messages (the per-tick hot path).

Builds the same bytes as pymavlink's `msg.pack(mav)` for unsigned frames (header, payload with trailing zeros
stripped, CRC-16/MCRF4XX with the message's CRC extra) without creating message or header objects, and
advances the same sequence counter as `Codec.pack`. Signed links (`mav.signing.sign_outgoing`) are not
handled here: callers fall back to pymavlink. tests/test_perf.py checks byte identity against pymavlink.
"""

from __future__ import annotations

import struct
from typing import Any

from companion.link.codec import MAV

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC16 = getattr(MAV, "mcrf4xx", None)


def _crc(buf: bytes) -> int:
    if _CRC16 is not None:
        return _CRC16(buf, 0xFFFF)
    return MAV.x25crc(buf).crc


class Packer:
    """One message type: its id, payload layout and CRC extra, taken from pymavlink's generated class."""

    __slots__ = ("msgid", "lo", "hi", "extra", "payload")

    def __init__(self, cls: Any) -> None:
        self.msgid = cls.id
        self.lo, self.hi = cls.id & 0xFFFF, cls.id >> 16
        self.extra = bytes([cls.crc_extra])
        self.payload = cls.unpacker.pack  # fields in wire order (pymavlink's ordered_fieldnames)

    def frame(self, mav: Any, *fields: Any) -> bytes:
        """One unsigned MAVLink 2 frame from `fields` in wire order; uses and advances mav.seq."""
        payload = self.payload(*fields)
        p = payload.rstrip(b"\x00") or payload[:1]
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        hdr = _HEADER.pack(253, len(p), 0, 0, seq, mav.srcSystem, mav.srcComponent, self.lo, self.hi)
        body = hdr + p
        return body + _crc(body[1:] + self.extra).to_bytes(2, "little")


ATTITUDE = Packer(MAV.MAVLink_attitude_message)
ATTITUDE_QUATERNION = Packer(MAV.MAVLink_attitude_quaternion_message)
GLOBAL_POSITION_INT = Packer(MAV.MAVLink_global_position_int_message)
ATTITUDE_TARGET = Packer(MAV.MAVLink_attitude_target_message)
LOCAL_POSITION_NED = Packer(MAV.MAVLink_local_position_ned_message)
EXTENDED_SYS_STATE = Packer(MAV.MAVLink_extended_sys_state_message)

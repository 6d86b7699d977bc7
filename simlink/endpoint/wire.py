"""Fast MAVLink 2 framing for the simulator's fixed telemetry messages (the per-tick hot path).

Builds the same bytes as pymavlink's `msg.pack(mav)` for unsigned frames (header, payload with trailing zeros
stripped, CRC-16/MCRF4XX with the message's CRC extra) without creating message or header objects, and
advances the same sequence counter as `Codec.pack`. Signed links (`mav.signing.sign_outgoing`) are not
handled here: callers fall back to pymavlink. tests/test_perf.py checks byte identity against pymavlink.
"""

from __future__ import annotations

from typing import Any

from companion.link import frame as mavframe
from companion.link.codec import MAV


class Packer:
    """One message type: its id, payload layout and CRC extra, taken from pymavlink's generated class."""

    __slots__ = ("msgid", "extra", "payload")

    def __init__(self, cls: Any) -> None:
        self.msgid = cls.id
        self.extra = cls.crc_extra
        self.payload = cls.unpacker.pack  # fields in wire order (pymavlink's ordered_fieldnames)

    def frame(self, mav: Any, *fields: Any) -> bytes:
        """One unsigned MAVLink 2 frame from `fields` in wire order; uses and advances mav.seq."""
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        return mavframe.build_v2(seq, mav.srcSystem, mav.srcComponent, self.msgid, self.payload(*fields), self.extra)


ATTITUDE = Packer(MAV.MAVLink_attitude_message)
ATTITUDE_QUATERNION = Packer(MAV.MAVLink_attitude_quaternion_message)
GLOBAL_POSITION_INT = Packer(MAV.MAVLink_global_position_int_message)
ATTITUDE_TARGET = Packer(MAV.MAVLink_attitude_target_message)
LOCAL_POSITION_NED = Packer(MAV.MAVLink_local_position_ned_message)
EXTENDED_SYS_STATE = Packer(MAV.MAVLink_extended_sys_state_message)

"""Sans-IO MAVLink 2 codec: one datagram in -> valid messages out, everything else dropped and counted.

Built on `pymavlink.dialects.v20.common` (nearly I/O-free) rather than `mavutil` (which rewrites the environment
and keeps globals). Each UDP datagram is parsed on its own: a truncated frame never swallows the next datagram.
"""

from __future__ import annotations

import struct
from collections import Counter
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from companion.link import frame as wire
from companion.link.signing import Signer, UtcClock, Verifier

MAV = mavlink2
MAVLinkMessage = mavlink2.MAVLink_message


class _FastDecoder:
    """Decodes one fixed per-tick message type without pymavlink's byte-wise parser (~5x cheaper), into the very
    same message object pymavlink would build (same class, fields, header, buffers); tests check equality."""

    __slots__ = ("cls", "extra", "size", "reorder", "template", "names", "chars", "plain")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        # what the generated __init__ leaves in an instance besides the fields (copied, not re-run per message)
        self.chars = [t == "char" for t in cls.fieldtypes]  # __init__ turns these into str
        proto = cls(*[b"" if ch else [0] * cls.lengths[o] if cls.lengths[o] > 1 else 0
                      for ch, o in zip(self.chars, cls.orders)])
        self.names = list(cls.fieldnames)
        self.template = {k: v for k, v in proto.__dict__.items() if k not in self.names}
        self.extra = bytes([cls.crc_extra])
        self.size = cls.unpacker.size
        lengths, orders = cls.lengths, cls.orders
        # no arrays, no strings: the unpacked tuple is the fields in wire order (ordered_fieldnames), as they are
        self.plain = tuple(cls.ordered_fieldnames) if not any(self.chars) and all(n == 1 for n in lengths) else None
        # (start, length) in the unpacked tuple of each field in declaration order
        self.reorder = [(sum(lengths[:o]), lengths[o]) for o in orders]

    def decode(self, frame: bytes, mid: int, raw: tuple[int, ...]) -> Any:
        """The message of one complete MAVLink 2 frame (`raw`: its header fields from frame.strict_v2), or None
        if its CRC fails."""
        mlen = raw[wire.RAW_LEN]
        end = wire.HEADER_LEN_V2 + mlen
        crc = frame[end] | frame[end + 1] << 8
        if wire.crc16(frame[1:end] + self.extra) != crc:
            return None
        payload = frame[wire.HEADER_LEN_V2:end]
        if mlen < self.size:
            payload = payload + bytes(self.size - mlen)
        t = self.cls.unpacker.unpack(payload[: self.size])
        m = object.__new__(self.cls)
        d = m.__dict__
        d.update(self.template)
        if self.plain is not None:
            d.update(zip(self.plain, t))
        else:
            for name, (start, n), ch in zip(self.names, self.reorder, self.chars):
                v = t[start]
                if ch:  # as the generated __init__: raw bytes (NULs stripped) kept, the str decoded
                    v = v.rstrip(b"\x00")
                    d["_" + name + "_raw"] = v
                    v = v.split(b"\x00", 1)[0].decode("ascii", errors="replace")
                elif n > 1:
                    v = list(t[start:start + n])
                d[name] = v
        d["_signed"] = False
        d["_msgbuf"] = bytearray(frame)
        d["_payload"] = bytearray(frame[6:end])  # pymavlink keeps the header tail with it
        d["_crc"] = crc
        h = object.__new__(_Header)  # what MAVLink_header.__init__ sets, without running it
        h.__dict__.update(mlen=mlen, seq=raw[wire.RAW_SEQ], srcSystem=raw[wire.RAW_SYSID],
                          srcComponent=raw[wire.RAW_COMPID], msgId=mid, incompat_flags=raw[wire.RAW_INCOMPAT],
                          compat_flags=raw[wire.RAW_COMPAT])
        d["_header"] = h
        return m


_Header = mavlink2.MAVLink_header


def _payload_only(_mav: Any, _crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    """Stands in for a message's `_pack` so that its generated `pack` returns the payload it would frame."""
    return payload


# the messages of every control tick: telemetry, setpoint, distance
_FAST = {cls.id: _FastDecoder(cls) for cls in (
    mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_local_position_ned_message, mavlink2.MAVLink_global_position_int_message,
    mavlink2.MAVLink_attitude_target_message, mavlink2.MAVLink_set_attitude_target_message,
    mavlink2.MAVLink_named_value_float_message, mavlink2.MAVLink_heartbeat_message,
    mavlink2.MAVLink_extended_sys_state_message, mavlink2.MAVLink_command_ack_message,
)}


# the vehicle's per-tick telemetry: what `telemetry_frames` reads straight from the bytes (None: CRC check only)
_TELEMETRY: dict[int, tuple[bytes, struct.Struct | None]] = {
    cls.id: (bytes([cls.crc_extra]), cls.unpacker if read else None) for cls, read in (
        (mavlink2.MAVLink_attitude_message, True),
        (mavlink2.MAVLink_local_position_ned_message, True),
        (mavlink2.MAVLink_attitude_quaternion_message, False),
        (mavlink2.MAVLink_global_position_int_message, False),
        (mavlink2.MAVLink_attitude_target_message, False),
    )}
TELEMETRY_IDS = frozenset(_TELEMETRY)


def telemetry_frames(datagram: bytes, system_id: int, component_id: int = 1
                     ) -> list[tuple[int, int, bytes, tuple[Any, ...]]] | None:
    """(msg id, sequence number, frame, fields in wire order) of every frame of an unsigned telemetry datagram
    when each is a telemetry message (`TELEMETRY_IDS`) from `system_id`:`component_id` with a good CRC: the
    vehicle's datagram of every tick, read from the bytes without building messages (fields only for ATTITUDE
    and LOCAL_POSITION_NED, the ones the companion reads; () for the others). None for anything else, which then
    takes `Codec.parse` and its counters: the values are those pymavlink's messages hold (tests check it)."""
    frames = wire.strict_v2(datagram)
    if not frames:
        return None
    out = []
    crc16, header_len = wire.crc16, wire.HEADER_LEN_V2
    for mid, f, raw in frames:
        known = _TELEMETRY.get(mid)
        if known is None or raw[wire.RAW_INCOMPAT] or raw[wire.RAW_SYSID] != system_id \
                or raw[wire.RAW_COMPID] != component_id:
            return None
        extra, unpacker = known
        mlen = raw[wire.RAW_LEN]
        end = header_len + mlen
        if crc16(f[1:end] + extra) != f[end] | f[end + 1] << 8:
            return None
        fields: tuple[Any, ...] = ()
        if unpacker is not None:
            payload = f[header_len:end]
            if mlen < unpacker.size:  # MAVLink 2 strips trailing zeros: restore them
                payload += bytes(unpacker.size - mlen)
            fields = unpacker.unpack_from(payload)
        out.append((mid, raw[wire.RAW_SEQ], f, fields))
    return out


class Codec:
    """Packs outgoing messages with a rolling sequence number and parses incoming datagrams robustly.

    With a signing `key`, every packed frame is signed and every parsed one verified; `clock` (UTC seconds,
    injected: the shell's wall clock, a simulated one in batch and verify) drives the signing clock, which
    the shell restores and persists (`signer.last_stamp`, see keys.StampStore). A signed link accepts no unsigned
    frame at all, not even the HEARTBEAT PX4 lets through: an unsigned frame could otherwise claim a system id,
    register an address or count as a peer's heartbeat (`first_stamp`, `fleet_ids`: see signing.Verifier)."""

    def __init__(self, system_id: int, component_id: int, key: bytes | None = None, *,
                 clock: UtcClock | None = None, first_stamp: int = 0,
                 fleet_ids: frozenset[int] = frozenset()) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        if key is not None and clock is None:
            raise ValueError("a signing codec needs a UTC clock")
        self.signer = Signer(key, clock) if key is not None and clock is not None else None
        self.verifier = (Verifier(key, clock, frozenset(), first_stamp=first_stamp, fleet_ids=fleet_ids)
                         if key is not None and clock is not None else None)
        if self.signer is not None:
            self._mav.signing.secret_key = key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = self.signer.link_id
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self.dropped: Counter[str] = Counter()

    @property
    def mav(self) -> Any:
        """The pymavlink encoder object, for its `*_encode` message constructors."""
        return self._mav

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise one message as a MAVLink 2 frame (signed when a key is set), advance the sequence number."""
        mav = self._mav
        if self.signer is not None or type(msg) not in _PACK_FAST:
            if self.signer is not None:
                mav.signing.timestamp = self.signer.next_stamp()
            frame = bytes(msg.pack(mav))
        else:  # unsigned: the message's own payload bytes, framed by frame.build_v2 (pymavlink's bytes, cheaper)
            msg._pack = _payload_only  # type: ignore[method-assign]
            try:
                payload = msg.pack(mav)
            finally:
                del msg._pack
            frame = wire.build_v2(mav.seq, mav.srcSystem, mav.srcComponent, msg.get_msgId(), payload,
                                  type(msg).crc_extra)  # (STATUSTEXT has a field named `id`)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def _reset_rx(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink2.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def parse(self, datagram: bytes) -> list[MAVLinkMessage]:
        """All valid MAVLink 2 messages in one datagram, in order; bad bytes are counted in `dropped`."""
        self._reset_rx()
        out: list[MAVLinkMessage] = []
        if self.verifier is not None:
            datagram = self._verified(datagram)
            if not datagram:
                return out
        fast = self._parse_fast(datagram)
        if fast is not None:
            return fast
        try:
            msgs = self._rx.parse_buffer(datagram) or []
        except Exception:  # pymavlink raises on some malformed headers even in robust mode
            self.dropped["malformed"] += 1
            self._reset_rx()
            return out
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_bad_data):
                reason = str(getattr(m, "reason", "bad data")).lower()
                self.dropped["bad_crc" if "crc" in reason else "bad_data"] += 1
            elif isinstance(m, mavlink2.MAVLink_unknown):
                self.dropped["unknown_message"] += 1
            elif m.get_header().mlen is None:
                self.dropped["bad_data"] += 1
            else:
                out.append(m)
        if self._rx.buf_len() > 0:
            self.dropped["truncated"] += 1
        return out


    @staticmethod
    def _parse_fast(datagram: bytes) -> list[MAVLinkMessage] | None:
        """The datagram's messages if every frame is a well-formed per-tick message; None = use pymavlink
        (anything unusual, including every error path, goes through the robust parser and its counters)."""
        frames = wire.strict_v2(datagram)
        if frames is None:
            return None
        out = []
        for mid, f, raw in frames:
            dec = _FAST.get(mid)
            m = None if dec is None else dec.decode(f, mid, raw)
            if m is None:
                return None
            out.append(m)
        return out

    def _verified(self, datagram: bytes) -> bytes:
        """Only the frames that pass the signing policy; every other frame is counted by reason."""
        assert self.verifier is not None
        frames = wire.split(datagram)
        rest = len(datagram) - sum(len(f) for f in frames)
        if rest:
            self.dropped["bad_data"] += 1
        keep = []
        for f in frames:
            reason = self.verifier.check(f)
            if reason is None:
                keep.append(f)
            else:
                self.dropped[reason] += 1
        return b"".join(keep)



class TimesyncV2(mavlink2.MAVLink_timesync_message):
    """TIMESYNC (#111) as MAVLink's common.xml defines it today: tc1, ts1 [ns] and the extension fields
    target_system, target_component (v2: an answer names the requester). pymavlink 2.4.50's generated dialect
    predates the extensions; extension fields are outside CRC_EXTRA (34 still), so this class reads and writes
    both: a v1 frame decodes with targets 0, and MAVLink 2 trims the trailing zeros of a v2 frame as usual."""

    fieldnames = ["tc1", "ts1", "target_system", "target_component"]
    ordered_fieldnames = ["tc1", "ts1", "target_system", "target_component"]
    fieldtypes = ["int64_t", "int64_t", "uint8_t", "uint8_t"]
    native_format = bytearray(b"<qqBB")
    orders = [0, 1, 2, 3]
    lengths = [1, 1, 1, 1]
    array_lengths = [0, 0, 0, 0]
    unpacker = struct.Struct("<qqBB")

    def __init__(self, tc1: int, ts1: int, target_system: int = 0, target_component: int = 0) -> None:
        mavlink2.MAVLink_message.__init__(self, TimesyncV2.id, TimesyncV2.msgname)
        self._fieldnames = TimesyncV2.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.tc1, self.ts1 = tc1, ts1
        self.target_system, self.target_component = target_system, target_component

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.tc1, self.ts1, self.target_system,
                                                                  self.target_component),
                          force_mavlink1=force_mavlink1)


mavlink2.mavlink_map[mavlink2.MAVLINK_MSG_ID_TIMESYNC] = TimesyncV2  # parse every TIMESYNC with its targets

# the dialect's generated message classes (and TimesyncV2), whose `pack` hands `_pack` the payload: unsigned, they
# are framed by Codec.pack itself; any other class (a hand-written message) goes through its own `pack`
_PACK_FAST = frozenset(mavlink2.mavlink_map.values())


_NVF = struct.Struct("<If10s")  # NAMED_VALUE_FLOAT payload: time_boot_ms, value, name


def named_value_float(frame: bytes) -> tuple[str, int, float] | None:
    """(name, time_boot_ms, value) of one NAMED_VALUE_FLOAT frame we built ourselves (no CRC check: for
    recording our own monitor stream cheaply), or None for any other message."""
    if not wire.is_v2(frame) or wire.msg_id(frame) != mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
        return None
    p = wire.payload(frame).ljust(_NVF.size, b"\x00")
    stamp, value, name = _NVF.unpack_from(p)
    return name.split(b"\x00", 1)[0].decode("ascii", "replace"), stamp, value


def split_frames(data: bytes) -> list[bytes]:
    """Split a datagram of concatenated MAVLink 2 frames (no CRC check: for logging); see `frame.split`."""
    return wire.split(data)

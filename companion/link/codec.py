"""Sans-IO MAVLink 2 codec: one datagram in -> valid messages out, everything else dropped and counted.

Built on `pymavlink.dialects.v20.common` (nearly I/O-free) rather than `mavutil` (which rewrites the environment
and keeps globals). Each UDP datagram is parsed on its own: a truncated frame never swallows the next datagram.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from .signing import Signer, Verifier

MAV = mavlink2
MAVLinkMessage = mavlink2.MAVLink_message
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's compiled CRC when pymavlink found it


class _FastDecoder:
    """Decodes one fixed per-tick message type without pymavlink's byte-wise parser (~5x cheaper), into the very
    same message object pymavlink would build (same class, fields, header, buffers); tests check equality."""

    __slots__ = ("cls", "extra", "size", "reorder", "arrays", "template", "names", "chars")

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
        self.arrays = any(n > 1 for n in lengths)
        # (start, length) in the unpacked tuple of each field in declaration order
        self.reorder = [(sum(lengths[:o]), lengths[o]) for o in orders]

    def decode(self, frame: bytes, sig_len: int) -> Any:
        mlen = frame[1]
        end = 10 + mlen
        crc = frame[end] | frame[end + 1] << 8
        if _MCRF4XX(frame[1:end] + self.extra, 0xFFFF) != crc:
            return None
        payload = frame[10:end]
        if mlen < self.size:
            payload = payload + bytes(self.size - mlen)
        t = self.cls.unpacker.unpack(payload[: self.size])
        m = object.__new__(self.cls)
        d = m.__dict__
        d.update(self.template)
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
        d["_payload"] = bytearray(frame[6:end])
        d["_crc"] = crc
        d["_header"] = mavlink2.MAVLink_header(frame[7] | frame[8] << 8 | frame[9] << 16, frame[2], frame[3], mlen,
                                               frame[4], frame[5], frame[6])
        return m


# the messages of every control tick: telemetry, setpoint, distance
_FAST = {cls.id: _FastDecoder(cls) for cls in (
    mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_local_position_ned_message, mavlink2.MAVLink_global_position_int_message,
    mavlink2.MAVLink_attitude_target_message, mavlink2.MAVLink_set_attitude_target_message,
    mavlink2.MAVLink_named_value_float_message, mavlink2.MAVLink_heartbeat_message,
    mavlink2.MAVLink_extended_sys_state_message, mavlink2.MAVLink_command_ack_message,
)} if _MCRF4XX is not None else {}


class Codec:
    """Packs outgoing messages with a rolling sequence number and parses incoming datagrams robustly."""

    def __init__(self, system_id: int, component_id: int, key: bytes | None = None,
                 stamp_file: Path | None = None) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.signer = Signer(key, state_file=stamp_file) if key is not None else None
        self.verifier = Verifier(key) if key is not None else None
        if self.signer is not None:
            self._mav.signing.secret_key = key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = self.signer.link_id
        self._rx = mavlink2.MAVLink(None)
        self._rx.robust_parsing = True
        self.dropped: Counter[str] = Counter()
        self.received = 0

    @property
    def mav(self) -> Any:
        """The pymavlink encoder object, for its `*_encode` message constructors."""
        return self._mav

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise one message as a MAVLink 2 frame (signed when a key is set), advance the sequence number."""
        if self.signer is not None:
            self._mav.signing.timestamp = self.signer.next_stamp()
        frame = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(frame)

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
        fast = self._parse_fast(datagram) if _FAST else None
        if fast is not None:
            self.received += len(fast)
            return fast
        try:
            msgs = self._rx.parse_buffer(datagram) or []
        except Exception as exc:  # pymavlink raises on some malformed headers even in robust mode
            self.dropped["malformed"] += 1
            self.dropped["exception:" + type(exc).__name__] += 0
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
        self.received += len(out)
        return out


    @staticmethod
    def _parse_fast(datagram: bytes) -> list[MAVLinkMessage] | None:
        """The datagram's messages if every frame is a well-formed per-tick message; None = use pymavlink
        (anything unusual, including every error path, goes through the robust parser and its counters)."""
        out = []
        i, n = 0, len(datagram)
        while i < n:
            if n - i < 12 or datagram[i] != 0xFD:
                return None
            sig_len = 13 if datagram[i + 2] & 0x01 else 0
            length = 12 + datagram[i + 1] + sig_len
            dec = _FAST.get(datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16)
            if dec is None or datagram[i + 2] & ~0x01 or i + length > n:
                return None
            m = dec.decode(datagram[i:i + length], sig_len)
            if m is None:
                return None
            out.append(m)
            i += length
        return out

    def _verified(self, datagram: bytes) -> bytes:
        """Only the frames that pass the signing policy; every other frame is counted by reason."""
        assert self.verifier is not None
        frames = split_frames(datagram)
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

    def close(self) -> None:
        """Persist the signing clock (so a restart never reuses a time stamp)."""
        if self.signer is not None:
            self.signer.save()


def frames_of(msgs: list[MAVLinkMessage]) -> list[bytes]:
    """The raw frames of parsed messages (as received), e.g. for a tlog."""
    return [bytes(m.get_msgbuf()) for m in msgs]


def split_frames(data: bytes) -> list[bytes]:
    """Split a datagram of concatenated MAVLink 2 frames by their length fields (no CRC check: for logging)."""
    out, i, n = [], 0, len(data)
    while i + 12 <= n and data[i] == 0xFD:
        length = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        if i + length > n:
            break
        out.append(data[i:i + length])
        i += length
    return out

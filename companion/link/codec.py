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

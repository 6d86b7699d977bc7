"""The MAVLink wire format in one place: start bytes, header layout, frame lengths, CRC, the signature block.

Every other module that needs to look inside a frame's bytes (split a datagram, resynchronise a log, read a
stamp, check a signature, build a telemetry frame fast) calls this one; none of them knows an offset or a
magic byte. Pure: bytes in, values out.

MAVLink 2 frame: STX(0xFD) len incompat compat seq sysid compid msgid(3, little endian) payload[len] crc(2)
[signature(13): link_id timestamp(6) signature(6)]. MAVLink 1: STX(0xFE) len seq sysid compid msgid payload crc.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator
from typing import NamedTuple

from pymavlink.dialects.v20 import common as _dialect

STX_V2 = 0xFD
STX_V1 = 0xFE
HEADER_LEN_V2 = 10
HEADER_LEN_V1 = 6
CRC_LEN = 2
SIGNATURE_LEN = 13  # link id (1) + time stamp (6) + signature (6)
MIN_LEN_V2 = HEADER_LEN_V2 + CRC_LEN
MIN_LEN_V1 = HEADER_LEN_V1 + CRC_LEN
INCOMPAT_SIGNED = 0x01
START_BYTES = bytes([STX_V2, STX_V1])
START_RE = re.compile(b"[\xfd\xfe]")  # where a frame may begin (resynchronisation)

_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_MCRF4XX = getattr(_dialect, "mcrf4xx", None)  # fastcrc's compiled CRC-16/MCRF4XX when pymavlink found it


class Header(NamedTuple):
    """The fields of a frame's header."""

    version: int  # 1 or 2
    payload_len: int
    incompat_flags: int
    compat_flags: int
    seq: int
    system_id: int
    component_id: int
    msg_id: int

    @property
    def signed(self) -> bool:
        return bool(self.incompat_flags & INCOMPAT_SIGNED)


class Signature(NamedTuple):
    """A MAVLink 2 signature block."""

    link_id: int
    stamp: int  # 10 us units since 2015-01-01 UTC
    signature: bytes  # 6 bytes


def is_v2(frame: bytes) -> bool:
    """Does the frame start as MAVLink 2 (and hold at least a header and CRC)?"""
    return len(frame) >= MIN_LEN_V2 and frame[0] == STX_V2


def length_at(data: bytes, i: int = 0) -> int | None:
    """Total length of the frame that starts at data[i] (by its header), or None: no start byte there, or too
    few bytes to read the length fields."""
    if i >= len(data):
        return None
    stx = data[i]
    if stx == STX_V2:
        if i + 3 > len(data):
            return None
        return MIN_LEN_V2 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & INCOMPAT_SIGNED else 0)
    if stx == STX_V1:
        if i + 2 > len(data):
            return None
        return MIN_LEN_V1 + data[i + 1]
    return None


def header(frame: bytes) -> Header:
    """The header of a MAVLink 1 or 2 frame (the caller knows it starts with a start byte)."""
    if frame[0] == STX_V2:
        _, n, incompat, compat, seq, sysid, compid, lo, hi = _HEADER_V2.unpack_from(frame)
        return Header(2, n, incompat, compat, seq, sysid, compid, lo | hi << 16)
    return Header(1, frame[1], 0, 0, frame[2], frame[3], frame[4], frame[5])


def msg_id(frame: bytes) -> int:
    """The message id of a MAVLink 1 or 2 frame."""
    if frame[0] == STX_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def sender(frame: bytes) -> tuple[int, int]:
    """(system id, component id) of a frame's sender."""
    return (frame[5], frame[6]) if frame[0] == STX_V2 else (frame[3], frame[4])


def payload(frame: bytes) -> bytes:
    """The payload as on the wire (MAVLink 2 strips trailing zeros: see `first_u32`)."""
    start = HEADER_LEN_V2 if frame[0] == STX_V2 else HEADER_LEN_V1
    return frame[start:start + frame[1]]


def first_u32(frame: bytes) -> int:
    """The payload's first 4 bytes as a little-endian unsigned int, zero-extended as a receiver must: the
    `time_boot_ms` of the messages that start with it (NAMED_VALUE_FLOAT, LOCAL_POSITION_NED, ATTITUDE, ...)."""
    p = payload(frame)[:4]
    return int.from_bytes(p + bytes(4 - len(p)), "little")


def split(data: bytes) -> list[bytes]:
    """The complete MAVLink 2 frames at the start of `data`, concatenated as in one datagram, by their length
    fields (no CRC check: for logging and signature checks); stops at the first byte that is not one."""
    return list(iter_v2(data))


def iter_v2(data: bytes) -> Iterator[bytes]:
    """Iterate the MAVLink 2 frames of a datagram (see `split`)."""
    i, n = 0, len(data)
    while i + MIN_LEN_V2 <= n and data[i] == STX_V2:
        length = MIN_LEN_V2 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & INCOMPAT_SIGNED else 0)
        if i + length > n:
            return
        yield data[i:i + length]
        i += length


MAX_DATAGRAM = 65507  # the largest UDP payload over IPv4


def bundle(frames: list[bytes], max_len: int = MAX_DATAGRAM) -> list[bytes]:
    """Complete frames packed, intact and in order, into as few datagrams as fit `max_len` each (a receiver
    reads them back with `split` / `strict_v2`; a frame longer than `max_len` goes alone)."""
    out: list[bytes] = []
    run: list[bytes] = []
    size = 0
    for f in frames:
        if run and size + len(f) > max_len:
            out.append(b"".join(run))
            run, size = [], 0
        run.append(f)
        size += len(f)
    if run:
        out.append(b"".join(run))
    return out


def strict_v2(data: bytes) -> list[tuple[int, bytes, tuple[int, ...]]] | None:
    """Every frame of a datagram as (msg_id, frame, raw header fields) when the datagram is exactly a run of
    complete MAVLink 2 frames with no unknown incompatibility flag; None for anything unusual (the caller then
    takes the robust path that counts what is wrong). The per-tick hot path of the codec: the raw fields are the
    `RAW_*` positions of the header as unpacked (a plain tuple, no object built per frame)."""
    out = []
    i, n = 0, len(data)
    unpack = _HEADER_V2.unpack_from
    while i < n:
        if n - i < MIN_LEN_V2 or data[i] != STX_V2:
            return None
        raw = unpack(data, i)
        incompat = raw[RAW_INCOMPAT]
        if incompat & ~INCOMPAT_SIGNED:
            return None
        length = MIN_LEN_V2 + raw[RAW_LEN] + (SIGNATURE_LEN if incompat else 0)
        if i + length > n:
            return None
        out.append((raw[RAW_MSGID_LO] | raw[RAW_MSGID_HI] << 16, data[i:i + length], raw))
        i += length
    return out


# positions in the raw MAVLink 2 header tuple of `strict_v2`
RAW_LEN, RAW_INCOMPAT, RAW_COMPAT, RAW_SEQ, RAW_SYSID, RAW_COMPID, RAW_MSGID_LO, RAW_MSGID_HI = range(1, 9)


def _crc16_py(data: bytes) -> int:
    return _dialect.x25crc(data).crc


def _crc16_fast(data: bytes) -> int:
    return _MCRF4XX(data, 0xFFFF)  # type: ignore[misc]


crc16 = _crc16_fast if _MCRF4XX is not None else _crc16_py
crc16.__doc__ = "CRC-16/MCRF4XX (MAVLink's X.25 CRC) of `data`."


def crc_extra(message_id: int) -> int | None:
    """The common dialect's CRC extra byte of a message id, or None when the dialect does not know it."""
    cls = _dialect.mavlink_map.get(message_id)
    return None if cls is None else cls.crc_extra


def payload_len(message_id: int) -> int | None:
    """The common dialect's full payload length of a message id (extensions included; MAVLink 2 may send fewer
    bytes, its trailing zeros trimmed), or None when the dialect does not know it."""
    cls = _dialect.mavlink_map.get(message_id)
    return None if cls is None else cls.unpacker.size


def crc_of(frame: bytes) -> int:
    """The CRC carried by a frame."""
    end = (HEADER_LEN_V2 if frame[0] == STX_V2 else HEADER_LEN_V1) + frame[1]
    return frame[end] | frame[end + 1] << 8


def crc_ok(frame: bytes, extra: int | None = None) -> bool | None:
    """True/False: the frame's CRC checks or not; None: a message the dialect does not know (cannot check).
    `extra` skips the dialect lookup when the caller knows the message."""
    if extra is None:
        extra = crc_extra(msg_id(frame))
        if extra is None:
            return None
    end = (HEADER_LEN_V2 if frame[0] == STX_V2 else HEADER_LEN_V1) + frame[1]
    if len(frame) < end + CRC_LEN:
        return False
    return crc16(frame[1:end] + bytes([extra])) == (frame[end] | frame[end + 1] << 8)


def signature(frame: bytes) -> Signature | None:
    """The signature block of a signed MAVLink 2 frame, or None if the frame is unsigned or too short for it."""
    if not (frame[2] & INCOMPAT_SIGNED) or len(frame) < MIN_LEN_V2 + frame[1] + SIGNATURE_LEN:
        return None
    block = frame[-SIGNATURE_LEN:]
    return Signature(block[0], int.from_bytes(block[1:7], "little"), bytes(block[7:]))


def signed_part(frame: bytes) -> bytes:
    """The bytes a MAVLink 2 signature covers: the whole frame up to and including the time stamp."""
    return frame[:-6]


def build_v2(seq: int, system_id: int, component_id: int, message_id: int, payload_bytes: bytes,
             extra: int) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what pymavlink packs (trailing zeros of the payload stripped,
    at least one byte kept)."""
    p = payload_bytes.rstrip(b"\x00") or payload_bytes[:1]
    body = _HEADER_V2.pack(STX_V2, len(p), 0, 0, seq, system_id, component_id, message_id & 0xFFFF,
                           message_id >> 16) + p
    return body + crc16(body[1:] + bytes([extra])).to_bytes(2, "little")

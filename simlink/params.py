"""The vehicle's parameters (PARAM_* protocol) and its refusal of MAVLink FTP, the other way to fetch them.

Three REAL32 parameters: COM_OF_LOSS_T (PX4's offboard-loss timeout), SIM_MASS and SIM_THRUST_MAX (the
airframe). MAVProxy asks over FTP first and falls back to PARAM_REQUEST_LIST once FTP is NAKed. Pure: values in,
new configs and message fields out.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from typing import Any

from companion.link.codec import MAV, MAVLinkMessage

from .config import VehicleConfig

NAMES = ("COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX")
FTP_NAK = 129
FTP_PAYLOAD_LEN = 251
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
FTP_FILE_OPCODES = (4, 5, 6, 7, 8)  # OpenFileRO, ReadFile, CreateFile, WriteFile, RemoveFile


def param_id(raw: Any) -> str:
    """A PARAM_* message's param_id as text (bytes or str, NUL padded)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00").strip()


def index_of(msg: MAVLinkMessage) -> int:
    """The parameter a PARAM_REQUEST_READ asks for (by index, or by name when the index is -1); -1 if unknown."""
    if msg.param_index >= 0:
        return msg.param_index if msg.param_index < len(NAMES) else -1
    pid = param_id(msg.param_id)
    return NAMES.index(pid) if pid in NAMES else -1


def value(cfg: VehicleConfig, idx: int) -> float:
    """The current value of parameter `idx`."""
    name = NAMES[idx]
    if name == "COM_OF_LOSS_T":
        return cfg.offboard_loss_timeout_s
    if name == "SIM_MASS":
        return cfg.airframe.mass_kg
    return cfg.airframe.max_thrust_n


def with_value(cfg: VehicleConfig, name: str, v: float) -> VehicleConfig | None:
    """The config with parameter `name` set to `v`, or None when the name is unknown or the value not positive."""
    if name not in NAMES or not math.isfinite(v) or v <= 0:
        return None
    if name == "COM_OF_LOSS_T":
        return replace(cfg, offboard_loss_timeout_s=float(v))
    af = cfg.airframe
    af = replace(af, mass_kg=float(v)) if name == "SIM_MASS" else replace(af, max_thrust_n=float(v))
    return replace(cfg, airframe=af)


def param_value(mav: Any, cfg: VehicleConfig, idx: int) -> MAVLinkMessage:
    """PARAM_VALUE of parameter `idx`."""
    return mav.param_value_encode(NAMES[idx].encode(), value(cfg, idx), MAV.MAV_PARAM_TYPE_REAL32, len(NAMES), idx)


def ftp_nak(mav: Any, request: MAVLinkMessage) -> MAVLinkMessage:
    """FILE_TRANSFER_PROTOCOL NAK of a request: FileNotFound for file operations, UnknownCommand otherwise."""
    req = bytes(request.payload)
    seq = struct.unpack_from("<H", req, 0)[0] if len(req) >= 2 else 0
    session = req[2] if len(req) > 2 else 0
    opcode = req[3] if len(req) > 3 else 0
    payload = bytearray(FTP_PAYLOAD_LEN)
    struct.pack_into("<HBBBBB", payload, 0, (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0)
    payload[12] = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPCODES else FTP_ERR_UNKNOWN_COMMAND
    return mav.file_transfer_protocol_encode(0, request.get_srcSystem(), request.get_srcComponent(), payload)

"""The vehicle's parameters (PARAM_* protocol) and its refusal of MAVLink FTP, the other way to fetch them.

The PX4 personality has three REAL32 parameters: COM_OF_LOSS_T (PX4's offboard-loss timeout), SIM_MASS and
SIM_THRUST_MAX (the airframe); the ArduCopter one has GUID_OPTIONS (INT32), GUID_TIMEOUT, MOT_THST_HOVER (read
only: the airframe's hover thrust), WPNAV_SPEED_UP/DN (cm/s, the climb-rate scale), the two SIM_ ones and, on the
ideal loop, ATC_ANGLE_BOOST 0 (read only: that loop boosts nothing; ArduCopter's own loop serves its own).
MAVProxy asks over FTP first and falls back to PARAM_REQUEST_LIST once FTP is NAKed. Pure: values in, new configs
and message fields out. Which parameters a vehicle has, in which index order, is its personality's
(`Personality.param_names`: simlink/autopilot/px4.py's and ardupilot.py's PARAM_NAMES); this module knows what
each name means (its value, its range) and how the PARAM protocol carries it. With the autopilot's own inner loop
(`VehicleConfig.inner_loop` "px4" or "ardupilot") the vehicle also has that loop's parameters by the autopilot's
names (MC_ROLL_P, MPC_THR_HOVER, ...; ATC_ANG_RLL_P, MOT_THST_EXPO, ...), typed as the autopilot types them:
VehicleConfig.inner_param / with_inner_param.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace
from typing import Any

from companion.link.codec import MAV, MAVLinkMessage
from simlink.config import VehicleConfig

POSITIVE_PARAMS = ("COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX")  # PX4's and the SIM_ ones: any positive value
INT32_PARAMS = ("GUID_OPTIONS",)  # sent as MAV_PARAM_TYPE_INT32 with the value C-cast to float, as ArduPilot
INT8_PARAMS = ("ATC_ANGLE_BOOST",)  # the ideal loop's read-only 0 (ArduCopter's own loop serves its own)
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


def index_of(msg: MAVLinkMessage, table: tuple[str, ...]) -> int:
    """The parameter of `table` a PARAM_REQUEST_READ asks for (by index, or by name when the index is -1); -1 if
    unknown."""
    if msg.param_index >= 0:
        return msg.param_index if msg.param_index < len(table) else -1
    pid = param_id(msg.param_id)
    return table.index(pid) if pid in table else -1


def hover_thrust(cfg: VehicleConfig) -> float:
    """MOT_THST_HOVER: the normalized thrust that holds the airframe's weight (derived; the thrust is linear), or
    with ArduCopter's own inner loop the plant's true hover throttle (VehicleConfig.ap_params)."""
    if cfg.inner_loop == "ardupilot":
        return cfg.ap_params.MOT_THST_HOVER
    af = cfg.airframe
    return af.mass_kg * af.g_mps2 / af.max_thrust_n


def value(cfg: VehicleConfig, name: str) -> float:
    """The current value of parameter `name`."""
    inner = cfg.inner_param(name)  # the autopilot's own inner loop's (MC_ROLL_P, ATC_ANG_RLL_P, ...)
    if inner is not None:
        return inner[0]
    ap = cfg.ardupilot
    values = {"COM_OF_LOSS_T": lambda: cfg.offboard_loss_timeout_s, "SIM_MASS": lambda: cfg.airframe.mass_kg,
              "SIM_THRUST_MAX": lambda: cfg.airframe.max_thrust_n, "GUID_OPTIONS": lambda: float(ap.guid_options),
              "GUID_TIMEOUT": lambda: ap.guid_timeout_s, "MOT_THST_HOVER": lambda: hover_thrust(cfg),
              "WPNAV_SPEED_UP": lambda: ap.wpnav_speed_up_cms, "WPNAV_SPEED_DN": lambda: ap.wpnav_speed_dn_cms,
              "ATC_ANGLE_BOOST": lambda: 0.0}  # the ideal loop boosts nothing (ArduCopter's own loop: its value)
    return values[name]()


def _ardupilot_value(cfg: VehicleConfig, name: str, v: float) -> VehicleConfig | None:
    """An ArduCopter parameter set within its range (GUID_OPTIONS an integer bitmask, GUID_TIMEOUT 0.1..5 s,
    WPNAV speeds 10..1000 cm/s); None when refused. MOT_THST_HOVER is the airframe's (derived, not settable)."""
    ap = cfg.ardupilot
    if name == "GUID_OPTIONS" and v == int(v) and 0 <= v <= 0xFFFF:
        return replace(cfg, ardupilot=replace(ap, guid_options=int(v)))
    if name == "GUID_TIMEOUT" and 0.1 <= v <= 5.0:
        return replace(cfg, ardupilot=replace(ap, guid_timeout_s=float(v)))
    if name in ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN") and 10.0 <= v <= 1000.0:
        field_name = "wpnav_speed_up_cms" if name == "WPNAV_SPEED_UP" else "wpnav_speed_dn_cms"
        return replace(cfg, ardupilot=replace(ap, **{field_name: float(v)}))
    return None


def with_value(cfg: VehicleConfig, table: tuple[str, ...], name: str, v: float) -> VehicleConfig | None:
    """The config with parameter `name` set to `v`, or None when the name is not in `table` (the vehicle's) or the
    value out of range (PX4's and the SIM_ parameters: positive)."""
    if name not in table or not math.isfinite(v):
        return None
    if name in cfg.inner_param_names:  # the inner loop's: its autopilot's own ranges (VehicleConfig)
        return cfg.with_inner_param(name, v)
    if name not in POSITIVE_PARAMS:  # ArduCopter's, each with its range
        return _ardupilot_value(cfg, name, v)
    if v <= 0:
        return None
    if name == "COM_OF_LOSS_T":
        return replace(cfg, offboard_loss_timeout_s=float(v))
    af = cfg.airframe
    af = replace(af, mass_kg=float(v)) if name == "SIM_MASS" else replace(af, max_thrust_n=float(v))
    try:
        return replace(cfg, airframe=af)
    except ValueError:
        return None  # e.g. a mass the rotors of an inner loop cannot hover


def param_value(mav: Any, cfg: VehicleConfig, table: tuple[str, ...], idx: int) -> MAVLinkMessage:
    """PARAM_VALUE of parameter `idx` of `table`."""
    name = table[idx]
    inner = cfg.inner_param(name)
    ptype = inner[1] if inner is not None else MAV.MAV_PARAM_TYPE_INT32 if name in INT32_PARAMS \
        else MAV.MAV_PARAM_TYPE_INT8 if name in INT8_PARAMS else MAV.MAV_PARAM_TYPE_REAL32
    return mav.param_value_encode(name.encode(), value(cfg, name), ptype, len(table), idx)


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

"""PX4's numbers as the simulator speaks them: custom modes, version, capabilities. The one place that knows them.

PX4 packs its mode in HEARTBEAT.custom_mode as main << 16 | sub << 24 (px4_custom_mode.h); DO_SET_MODE carries
main and sub as small integers in param2 and param3 (MAVSDK `offboard.start()`: 1 | 128, 6, 0). Values only: the
behaviour is commander.py's.
"""

from __future__ import annotations

from typing import NamedTuple

from companion.link.codec import MAV
from simlink.config import Identity

MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_OFFBOARD = 6
SUB_AUTO_LOITER = 3  # "Hold"
SUB_AUTO_LAND = 6


class Mode(NamedTuple):
    """A PX4 mode: main mode and sub mode (0 for main modes without sub modes)."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT custom_mode word."""
        return (self.main << 16) | (self.sub << 24)

    @property
    def name(self) -> str:  # type: ignore[override]
        """The name QGroundControl and MAVSDK show (the tuple itself for a mode we do not fly)."""
        return MODE_NAMES.get(self, str(tuple(self)))


MODE_HOLD = Mode(MAIN_AUTO, SUB_AUTO_LOITER)
MODE_LAND = Mode(MAIN_AUTO, SUB_AUTO_LAND)
MODE_OFFBOARD = Mode(MAIN_OFFBOARD)
MODE_POSCTL = Mode(MAIN_POSCTL)
MODE_NAMES = {MODE_HOLD: "HOLD", MODE_LAND: "LAND", MODE_OFFBOARD: "OFFBOARD", MODE_POSCTL: "POSCTL"}

VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # flight_sw_version of PX4 1.14.0, official release
VENDOR_ID = 0x26AC
PRODUCT_ID = 0x0011
# what PX4 itself advertises (mavlink_main.cpp, Mavlink::send_autopilot_capabilities; RESERVED3 was SET_ACTUATOR_TARGET)
PX4_CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | MAV.MAV_PROTOCOL_CAPABILITY_FTP
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | MAV.MAV_PROTOCOL_CAPABILITY_RESERVED3 | MAV.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
# the part of it the simulator serves (no missions, FTP is NAKed, no position or actuator setpoints): a ground
# station must not be told of services that are not there
CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
IDENTITY = Identity(CAPABILITIES, VERSION, middleware_sw_version=VERSION, vendor_id=VENDOR_ID,
                    product_id=PRODUCT_ID)
FORCE_DISARM_MAGIC = 21196  # ARM_DISARM param2: disarm even in the air
# the PX4 personality's parameters, in PARAM index order (their values and ranges: simlink/endpoint/params.py)
PARAM_NAMES = ("COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX")

"""PX4's numbers as the simulator speaks them: custom modes, version, capabilities. The one place that knows them.

PX4 packs its mode in HEARTBEAT.custom_mode as main << 16 | sub << 24 (px4_custom_mode.h); DO_SET_MODE carries
main and sub as small integers in param2 and param3 (MAVSDK `offboard.start()`: 1 | 128, 6, 0).
"""

from __future__ import annotations

from typing import NamedTuple

from companion.link.codec import MAV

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
CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
FORCE_DISARM_MAGIC = 21196  # ARM_DISARM param2: disarm even in the air

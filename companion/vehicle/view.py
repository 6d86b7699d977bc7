"""The vehicle as the companion sees it, pure: `VehicleView`, its latest state in the paper frame, and one reader
per vehicle message that changes it.

The companion decodes its vehicle's frames on two paths: the per-tick telemetry datagram straight from its bytes
(`codec.telemetry_frames`, unsigned links), everything else through pymavlink (`Codec.parse`). Both hand a
message's fields in wire order (`wire_fields` for a pymavlink message) to the same reader here, so a message means
one thing whichever path it took. Frames change only through `companion.frames` (NED -> the paper's NWU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.control import flight
from companion.frames import euler_ned_to_nwu, ned_to_nwu
from companion.link.claims import SystemClaims, addr_text
from companion.link.codec import MAV, MAVLinkMessage
from companion.vehicle.dialect import PX4_MAIN_OFFBOARD

READ_TELEMETRY = (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MAV.MAVLINK_MSG_ID_ATTITUDE,
                  MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET)  # the telemetry the companion reads (the last: the gate's)
RESTART_BACK_MS = 1000  # a position stamped this much before the newest: the vehicle's boot clock began again


def from_autopilot(m: MAVLinkMessage, vehicle_id: int, claims: SystemClaims, addr: object, now_wall: float) -> bool:
    """A message (pymavlink's path) from our vehicle's autopilot, component 1? Other systems' are not ours; another
    component with our system id, from elsewhere, means someone else uses it: an intruder on the vehicle link."""
    if m.get_srcSystem() != vehicle_id:
        return False
    if m.get_srcComponent() != 1:
        owner = claims.owner(vehicle_id)
        claims.intruder(vehicle_id, addr, now_wall, f"a system at {addr_text(addr)} (component "
                        f"{m.get_srcComponent()}) uses system id {vehicle_id}, this companion's "
                        f"(the vehicle is at {addr_text(owner)})")
        return False
    return True


def wire_fields(m: MAVLinkMessage) -> tuple[Any, ...]:
    """A pymavlink message's fields in wire order: what `codec.telemetry_frames` gives for the same frame."""
    return tuple(getattr(m, name) for name in m.ordered_fieldnames)


@dataclass
class VehicleView:
    """The vehicle's latest state as the companion sees it, converted to the paper frame (NWU): its newest
    telemetry stamp, pose and velocity, its mode from the HEARTBEAT, and when the link last spoke. (Not the
    simulator's `Telemetry`, which is what a simulated vehicle sends.)"""

    stamp_ms: int = -1
    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phi_rad: float = 0.0
    theta_rad: float = 0.0
    psi_rad: float = 0.0
    armed: bool = False
    main_mode: int = 0
    sub_mode: int = 0
    failsafe: bool = False  # HEARTBEAT system_status CRITICAL: the vehicle's own failsafe is active
    in_control: bool = False  # the vehicle's mode flies our setpoints (PX4 OFFBOARD, ArduCopter GUIDED_NOGPS)
    landed_state: int = MAV.MAV_LANDED_STATE_UNDEFINED  # EXTENDED_SYS_STATE's, as last reported
    heartbeat_wall: float = -math.inf
    rx_wall: float = -math.inf

    def vehicle_state(self) -> flight.VehicleState:
        return flight.VehicleState(self.pos_m, self.vel_mps, self.phi_rad, self.theta_rad, self.psi_rad)

    @property
    def actuated(self) -> bool:
        """The vehicle flies our setpoints (armed, OFFBOARD): the disturbance observer's model holds."""
        return self.armed and self.in_control

    @property
    def airborne(self) -> bool:
        """Not on the ground nor landing, as far as the vehicle says (EXTENDED_SYS_STATE; never said: airborne)."""
        return self.landed_state not in (MAV.MAV_LANDED_STATE_ON_GROUND, MAV.MAV_LANDED_STATE_LANDING)

    @property
    def on_ground(self) -> bool:
        """The vehicle says it is on the ground (EXTENDED_SYS_STATE MAV_LANDED_STATE_ON_GROUND): not taken off,
        or touched down; the setpoint's tilt is limited then (core.py `_control_tick`)."""
        return self.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND

    # ------------------------------------------------------ one reader per message (fields in wire order)
    def restarted(self, local_position: tuple[Any, ...]) -> bool:
        """LOCAL_POSITION_NED stamped well before the newest: the vehicle went back in time, it restarted."""
        return self.stamp_ms >= 0 and local_position[0] + RESTART_BACK_MS < self.stamp_ms

    def read_local_position(self, fields: tuple[Any, ...]) -> None:
        """LOCAL_POSITION_NED (time_boot_ms, x, y, z, vx, vy, vz): the new position, velocity and stamp."""
        time_boot_ms, x, y, z, vx, vy, vz = fields
        self.pos_m = ned_to_nwu(x, y, z)
        self.vel_mps = ned_to_nwu(vx, vy, vz)
        self.stamp_ms = int(time_boot_ms)

    def read_attitude(self, fields: tuple[Any, ...]) -> None:
        """ATTITUDE (time_boot_ms, roll, pitch, yaw, ...): the Euler angles."""
        self.phi_rad, self.theta_rad, self.psi_rad = euler_ned_to_nwu(fields[1], fields[2], fields[3])

    def read_heartbeat(self, m: MAVLinkMessage) -> None:
        """HEARTBEAT: armed, PX4's main and sub mode, the vehicle's own failsafe (the dialect reads the rest)."""
        self.armed = bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        self.main_mode = (m.custom_mode >> 16) & 0xFF
        self.sub_mode = (m.custom_mode >> 24) & 0xFF
        self.failsafe = m.system_status == MAV.MAV_STATE_CRITICAL

    def read_extended_sys_state(self, m: MAVLinkMessage) -> None:
        """EXTENDED_SYS_STATE: the landed state (the vehicle's land detector)."""
        self.landed_state = int(m.landed_state)

    def read_accepted(self, command: int) -> None:
        """COMMAND_ACK accepted our DO_SET_MODE (in control) or arming (armed), before a heartbeat says so."""
        if command == MAV.MAV_CMD_DO_SET_MODE:
            self.main_mode, self.sub_mode = PX4_MAIN_OFFBOARD, 0
            self.in_control = True
        elif command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = True

    def forget(self) -> None:
        """The vehicle restarted: its clock, mode and arming start over (pose and link times stand)."""
        self.stamp_ms = -1
        self.main_mode = 0
        self.in_control = False
        self.armed = False
        self.landed_state = MAV.MAV_LANDED_STATE_UNDEFINED

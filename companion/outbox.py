"""What the companion sends, encoded in one place. Pure: the codec's signing clock is injected.

Every encoder of what the companion says lives here: the attitude setpoint (NED->FRD quaternion + normalized
thrust), our HEARTBEAT, COMMAND_LONG and SET_MESSAGE_INTERVAL, STATUSTEXT and NAMED_VALUE_FLOAT for the monitor
link. Peer and monitor frames are packed at once, in the order they arise. Vehicle-bound messages are queued and
packed by `take` (the companion's poll), commands first: in lockstep the setpoint releases the simulator's tick,
so a command must land before it; packed only then, in sending order, so signed time stamps never go backwards on
the link. One codec packs all three links, so the order of the calls here is the order of the sequence numbers.
"""

from __future__ import annotations

import math
from typing import Literal

from companion.clock import wire_ms
from companion.control.translation import AttitudeThrust
from companion.frames import euler_nwu_to_ned, quat_from_euler
from companion.link.codec import MAV, Codec, MAVLinkMessage
from companion.link.texts import PEER_WAIT_TIMEOUT_TEXT

Destination = Literal["vehicle", "peers", "monitor"]
SETPOINT_TYPE_MASK = (MAV.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # attitude + thrust
                      | MAV.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                      | MAV.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
STATUS_INFO = 6  # MAV_SEVERITY_INFO: a phase change


class Outbox:
    """The companion's outgoing frames toward its vehicle (id `vehicle_id`), its peers and the monitor link."""

    def __init__(self, codec: Codec, vehicle_id: int, session_id: int) -> None:
        self.codec = codec
        self.vehicle_id = vehicle_id
        self.session_id = session_id  # our HEARTBEAT's custom_mode (see Companion)
        self.frames: list[tuple[Destination, bytes]] = []  # peer and monitor frames, packed
        self.to_vehicle: list[MAVLinkMessage] = []  # vehicle-bound messages, packed by `take` in sending order

    # ---------------------------------------------------------- peers and monitor: packed now
    def frame(self, dest: Destination, frame: bytes) -> None:
        self.frames.append((dest, frame))

    def send(self, dest: Destination, *msgs: MAVLinkMessage) -> None:
        self.frames += [(dest, self.codec.pack(m)) for m in msgs]

    def status(self, severity: int, text: str) -> None:
        """STATUSTEXT to the monitor link (at most 50 bytes)."""
        self.send("monitor", self.codec.mav.statustext_encode(severity, text.encode()[:50]))

    def phase(self, phase: str) -> None:
        """A phase change ("v1 FLYING"): what the launcher and the logs follow."""
        self.status(STATUS_INFO, f"v{self.vehicle_id} {phase}")

    def peer_wait_timeout(self, late: list[int]) -> None:
        """The bounded lockstep wait for the peers `late` expired: DEBUG severity, not a phase change;
        mission.metrics counts these (a run whose wait fired is not the deterministic lockstep run)."""
        self.status(MAV.MAV_SEVERITY_DEBUG, f"v{self.vehicle_id} {PEER_WAIT_TIMEOUT_TEXT} {','.join(map(str, late))}")

    def value(self, name: bytes, utc_ms: int, value: float) -> None:
        """NAMED_VALUE_FLOAT to the monitor link, stamped in UTC as every frame the peers and the launcher read."""
        self.send("monitor", self.codec.mav.named_value_float_encode(wire_ms(utc_ms), name, value))

    def peer_heartbeat(self) -> None:
        """The HEARTBEAT every peer (and a ground station watching the peer link) sees, signed with a key."""
        self.send("peers", self.heartbeat())

    # ---------------------------------------------------------- the vehicle: queued, packed by take
    def vehicle(self, *msgs: MAVLinkMessage) -> None:
        self.to_vehicle += msgs

    def heartbeat(self) -> MAVLinkMessage:
        """Our HEARTBEAT: an onboard controller, no autopilot; custom_mode = the session nonce."""
        return self.codec.mav.heartbeat_encode(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0,
                                               self.session_id, MAV.MAV_STATE_ACTIVE, 3)

    def command(self, command: int, params: tuple[float, ...]) -> None:
        """COMMAND_LONG to the vehicle's autopilot, with its 7 params."""
        self.vehicle(self.codec.mav.command_long_encode(self.vehicle_id, 1, command, 0, *params))

    def intervals(self, intervals_us: dict[int, int]) -> None:
        """SET_MESSAGE_INTERVAL for each message id -> interval [us]."""
        for mid, us in intervals_us.items():
            self.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), float(us), 0, 0, 0, 0, 0))

    def setpoint(self, stamp_ms: int, att: AttitudeThrust) -> bool:
        """SET_ATTITUDE_TARGET stamped with the tick (NED->FRD quaternion + normalized thrust); never NaN/inf:
        False (nothing queued) for a non-finite one."""
        q = quat_from_euler(*euler_nwu_to_ned(att.phi_rad, att.theta_rad, att.psi_rad))
        if not (all(math.isfinite(v) for v in q) and math.isfinite(att.thrust_norm)):
            return False
        self.vehicle(self.codec.mav.set_attitude_target_encode(
            stamp_ms & 0xFFFFFFFF, self.vehicle_id, 1, SETPOINT_TYPE_MASK, q, 0.0, 0.0, 0.0, att.thrust_norm))
        return True

    def take(self) -> list[tuple[Destination, bytes]]:
        """Everything to send now: the peer and monitor frames, then the vehicle's, commands first."""
        msgs = sorted(self.to_vehicle, key=lambda m: m.get_msgId() != MAV.MAVLINK_MSG_ID_COMMAND_LONG)
        self.to_vehicle = []
        out = self.frames + [("vehicle", self.codec.pack(m)) for m in msgs]
        self.frames = []
        return out

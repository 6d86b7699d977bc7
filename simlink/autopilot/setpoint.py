"""The OFFBOARD attitude setpoint: what a SET_ATTITUDE_TARGET must satisfy to be accepted, and what is kept of it.

PX4 semantics (docs/mavlink.md): type_mask bits mean "ignore"; attitude + thrust (0x07) is flown,
body-rate mode (attitude ignored) is not; the quaternion rotates NED into body FRD; thrust is normalized along
body -z and clamped to [0, 1] here (MAVSDK passes anything through). Every accepted setpoint is proof of life.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.frames import euler_from_quat, euler_ned_to_nwu, quat_norm
from companion.link.codec import MAVLinkMessage

ATTITUDE_MODE_MASK = 0x07  # ignore body rates: attitude + thrust
IGNORE_THRUST = 0x40
IGNORE_ATTITUDE = 0x80


@dataclass
class Setpoint:
    """The latest accepted attitude setpoint, in the paper frame."""

    phi_rad: float = 0.0
    theta_rad: float = 0.0
    psi_rad: float = 0.0
    thrust_norm: float = 0.0
    q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    type_mask: int = ATTITUDE_MODE_MASK
    stamp_ms: int = 0

    def accept(self, msg: MAVLinkMessage) -> str | None:
        """Take a SET_ATTITUDE_TARGET into this setpoint; returns None, or the reason it was refused (unchanged)."""
        q = tuple(float(v) for v in msg.q)
        thrust = float(msg.thrust)
        mask = int(msg.type_mask)
        if mask & IGNORE_ATTITUDE:
            return "setpoint_rate_mode_unsupported"
        if not all(math.isfinite(v) for v in q) or abs(quat_norm(q) - 1.0) > 1e-3:  # type: ignore[arg-type]
            return "setpoint_bad_quaternion"
        if not (mask & IGNORE_THRUST) and not math.isfinite(thrust):
            return "setpoint_bad_thrust"
        roll, pitch, yaw = euler_from_quat(q)  # type: ignore[arg-type]
        self.phi_rad, self.theta_rad, self.psi_rad = euler_ned_to_nwu(roll, pitch, yaw)
        self.q_wxyz = q  # type: ignore[assignment]
        if not mask & IGNORE_THRUST:
            self.thrust_norm = min(1.0, max(0.0, thrust))
        self.type_mask = mask
        self.stamp_ms = int(msg.time_boot_ms)
        return None

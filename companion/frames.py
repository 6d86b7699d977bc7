"""The single place where frames change.

Two world frames meet here:
- the paper's frame (x north, y west, z up; body x forward, y left, z up), used by the control laws and the
  vehicle model, and by mission files;
- MAVLink's NED world frame with FRD body frame, used on the wire.

NWU -> NED is a 180 deg rotation about x, applied to world and body alike, so for ZYX Euler angles roll keeps its
sign while pitch and yaw flip theirs. Quaternions are w, x, y, z and rotate the world frame into the body frame
(i.e. they map body vectors to world vectors, as PX4 and MAVLink use them).
"""

from __future__ import annotations

import math


def nwu_to_ned(x_n: float, y_w: float, z_u: float) -> tuple[float, float, float]:
    """Position or velocity vector from the paper frame (north, west, up) to NED."""
    return x_n, -y_w, -z_u


def ned_to_nwu(n: float, e: float, d: float) -> tuple[float, float, float]:
    """Position or velocity vector from NED to the paper frame (north, west, up)."""
    return n, -e, -d


def euler_nwu_to_ned(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """ZYX Euler angles of the paper frame to roll, pitch, yaw of the NED/FRD frames."""
    return phi, -theta, -psi


def euler_ned_to_nwu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (NED/FRD) to the paper frame's ZYX Euler angles (the map is its own inverse)."""
    return roll, -pitch, -yaw


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion w, x, y, z of the ZYX (yaw, pitch, roll) rotation."""
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q_wxyz: tuple[float, float, float, float] | list[float]) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a unit quaternion w, x, y, z."""
    w, x, y, z = q_wxyz
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_norm(q_wxyz: tuple[float, float, float, float] | list[float]) -> float:
    """Euclidean norm of a quaternion (1 for a rotation)."""
    w, x, y, z = q_wxyz
    return math.sqrt(w * w + x * x + y * y + z * z)


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi

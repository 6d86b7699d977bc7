"""The configuration of one simulated vehicle (what `mission.build` and `rendezvous sitl` fill in)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .attitude import AttitudeGains
from .dynamics import Airframe


@dataclass(frozen=True)
class VehicleConfig:
    """Everything that defines one simulated vehicle; all fields overridable."""

    instance: int = 0
    airframe: Airframe = field(default_factory=Airframe)
    attitude_gains: AttitudeGains = field(default_factory=AttitudeGains)
    spawn_pos_nwu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spawn_yaw_rad: float = 0.0  # paper frame (z up)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    physics_rate_hz: float = 1000.0
    attitude_rate_hz: float = 500.0
    telemetry_rate_hz: float = 50.0
    offboard_loss_timeout_s: float = 1.0
    signing_key: bytes | None = None  # MAVLink 2 signing: sign everything, accept unsigned HEARTBEAT only
    signing_stamp_file: str | None = None
    failsafe_hold_s: float = 2.0
    land_speed_mps: float = 0.7
    max_tilt_internal_rad: float = math.radians(20.0)

    @property
    def system_id(self) -> int:
        return self.instance + 1

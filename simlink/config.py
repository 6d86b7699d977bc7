"""The configuration of one simulated vehicle (what `mission.build` and `rendezvous sitl` fill in)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from simlink.autopilot.ardupilot import ArduParams
from simlink.endpoint.identity import Identity
from simlink.environment.sensors import SensorSpec
from simlink.environment.weather import WindSpec
from simlink.physics.attitude import AttitudeGains
from simlink.physics.drag import Drag
from simlink.physics.dynamics import Airframe

# UTC of simulation time 0 in lockstep (2026-01-01T00:00:00Z): SYSTEM_TIME's time_unix_usec is this plus simulation
# time; the companion's companion.clock.SIM_EPOCH_UTC_MS says the same (tests/test_clock.py keeps them equal)
LOCKSTEP_EPOCH_UTC_US = 1_767_225_600_000_000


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
    signing_key: bytes | None = None  # MAVLink 2 signing: sign everything, accept nothing unsigned
    signing_stamp_file: str | None = None
    signing_first_stamp: int = 0  # a fleet stream signed before this stamp is a replay (the launcher's run start)
    signing_fleet_ids: frozenset[int] = frozenset()  # the run's own system ids (vehicles and companions)
    failsafe_hold_s: float = 2.0
    land_speed_mps: float = 0.7
    max_tilt_internal_rad: float = math.radians(20.0)
    # weather (the issue's; all off by default: the paper's still air, no drag, telemetry = the exact state)
    wind: WindSpec = field(default_factory=WindSpec)
    drag: Drag = field(default_factory=Drag.none)  # the plant uses the airframe's mass, not drag.mass_kg
    sensors: SensorSpec = field(default_factory=SensorSpec)  # what LOCAL_POSITION_NED / ATTITUDE carry
    weather_seed: int = 0  # with `instance`, seeds this vehicle's turbulence and sensor streams
    weather_from_s: float = 0.0  # wind and sensor errors begin at this simulation time (a mission: its start)
    # the personality: "px4" (simlink/autopilot/commander.py) or "ardupilot" (simlink/autopilot/ardupilot.py)
    autopilot: str = "px4"
    ardupilot: ArduParams = field(default_factory=ArduParams)  # its parameters (the ArduCopter personality only)
    identity: Identity | None = None  # what AUTOPILOT_VERSION / PROTOCOL_VERSION say; None: the personality's
    # time (the clock issue): this vehicle's boot clock runs `boot_offset_s` ahead of simulation time (its
    # time_boot_ms = simulation time + offset, whole ms), its UTC is `utc_epoch_us` + simulation time
    boot_offset_s: float = 0.0
    utc_epoch_us: int = LOCKSTEP_EPOCH_UTC_US

    @property
    def boot_offset_ms(self) -> int:
        return int(round(self.boot_offset_s * 1000.0))

    @property
    def weather(self) -> bool:
        """Any wind, drag or sensor error: the plant has an `Air`, or the telemetry a sensor model."""
        return not self.wind.still or self.drag.active or not self.sensors.perfect

    @property
    def system_id(self) -> int:
        return self.instance + 1

"""The configuration of one simulated vehicle (what `mission.build` and `rendezvous sitl` fill in). Values only.

`VehicleConfig` and the value types of simlink's own that it holds (`ArduParams`, `Identity`) live here, in a
module that imports no behaviour of the autopilot or the endpoint: those import this one, never the other way
(tests/test_architecture.py: no import circles). The physics' and environment's value types (airframe, gains,
drag, wind, sensors) come from their leaf modules, which import nothing of simlink above them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from simlink.environment.sensors import SensorSpec
from simlink.environment.weather import WindSpec
from simlink.physics.attitude import AttitudeGains
from simlink.physics.drag import Drag
from simlink.physics.dynamics import Airframe

# UTC of simulation time 0 in lockstep (2026-01-01T00:00:00Z): SYSTEM_TIME's time_unix_usec is this plus simulation
# time; the companion's companion.clock.SIM_EPOCH_UTC_MS says the same (tests/test_clock.py keeps them equal)
LOCKSTEP_EPOCH_UTC_US = 1_767_225_600_000_000
GUID_OPTIONS_THRUST = 8  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is a throttle, not a climb rate
UID_BASE = 0x5253494D00000000  # "RSIM" << 32; + system id: unique per simulated vehicle


@dataclass(frozen=True)
class ArduParams:
    """ArduCopter's parameters that change how it flies here (PARAM protocol: simlink/endpoint/params.py; the
    personality that flies them: simlink/autopilot/ardupilot.py)."""

    guid_options: int = 0  # GUID_OPTIONS bitmask; bit 3 = thrust
    guid_timeout_s: float = 3.0  # GUID_TIMEOUT (0.1..5)
    wpnav_speed_up_cms: float = 250.0  # WPNAV_SPEED_UP: climb rate at thrust 1 (climb-rate mode)
    wpnav_speed_dn_cms: float = 150.0  # WPNAV_SPEED_DN: descent rate at thrust 0

    @property
    def thrust_mode(self) -> bool:
        return bool(self.guid_options & GUID_OPTIONS_THRUST)


@dataclass(frozen=True)
class Identity:
    """The values a vehicle reports about itself (AUTOPILOT_VERSION, PROTOCOL_VERSION; simlink/endpoint/identity.py
    answers with them, each personality has its own: simlink/autopilot/px4.py's IDENTITY)."""

    capabilities: int
    flight_sw_version: int
    middleware_sw_version: int = 0
    os_sw_version: int = 0
    board_version: int = 0
    vendor_id: int = 0
    product_id: int = 0
    uid_base: int = UID_BASE
    protocol_version: tuple[int, int, int] | None = (200, 100, 200)  # (current, min, max) x 100; None: NACK

    def uid(self, system_id: int) -> int:
        """The vehicle's 64-bit uid: unique per system id within one simulator."""
        return (self.uid_base + system_id) & 0xFFFFFFFFFFFFFFFF

    def uid2(self, system_id: int) -> bytes:
        """The 18-byte uid2 (MAVSDK's `hardware_uid`): the uid, big-endian, zero-padded."""
        return self.uid(system_id).to_bytes(8, "big") + bytes(10)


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
    # weather (all off by default: the paper's still air, no drag, telemetry = the exact state)
    wind: WindSpec = field(default_factory=WindSpec)
    drag: Drag = field(default_factory=Drag.none)  # the plant uses the airframe's mass, not drag.mass_kg
    sensors: SensorSpec = field(default_factory=SensorSpec)  # what LOCAL_POSITION_NED / ATTITUDE carry
    weather_seed: int = 0  # with `instance`, seeds this vehicle's turbulence and sensor streams
    weather_from_s: float = 0.0  # wind and sensor errors begin at this simulation time (a mission: its start)
    # the personality: "px4" (simlink/autopilot/commander.py) or "ardupilot" (simlink/autopilot/ardupilot.py)
    autopilot: str = "px4"
    ardupilot: ArduParams = field(default_factory=ArduParams)  # its parameters (the ArduCopter personality only)
    identity: Identity | None = None  # what AUTOPILOT_VERSION / PROTOCOL_VERSION say; None: the personality's
    # time base (docs/clock.md): this vehicle's boot clock runs `boot_offset_s` ahead of simulation time (its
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

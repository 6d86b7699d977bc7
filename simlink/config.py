"""The configuration of one simulated vehicle (what `mission.build` and `rendezvous sitl` fill in). Values only.

`VehicleConfig` and the value types of simlink's own that it holds (`ArduParams`, `Identity`) live here, in a
module that imports no behaviour of the autopilot or the endpoint: those import this one, never the other way
(tests/test_architecture.py: no import circles). The physics' and environment's value types (airframe, gains,
drag, wind, sensors, rotors) come from their leaf modules, which import nothing of simlink above them; so do
the parameter types of the autopilots' own inner loops (simlink/autopilot/px4_loops.py, ardupilot_loops.py).

Inner loops (`inner_loop`): "ideal" flies the paper's attitude feedback linearization on U1..U4 (the default, the
paper's model bit for bit); "px4" and "ardupilot" fly that autopilot's own attitude and rate loops, mixer and thrust
curve in front of `rotors` (simlink/physics/rotorcraft.py), each with its own personality only (`autopilot` the
same name). Their parameters are set by name (`px4_set`, `ap_set`: a mission's [inner_loop.px4] and
[inner_loop.ardupilot], or PARAM_SET) over the autopilot's defaults; MPC_THR_HOVER defaults to the plant's true hover
command (the value an airframe file sets it to), MOT_THST_HOVER is always the plant's true hover throttle (ArduCopter
learns it in flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from simlink.autopilot.ardupilot_loops import ApParams, ap_hover_thrust, ap_param_table
from simlink.autopilot.px4_loops import Px4Params, px4_param_table
from simlink.environment.sensors import SensorSpec
from simlink.environment.weather import WindSpec
from simlink.physics.attitude import AttitudeGains
from simlink.physics.drag import Drag
from simlink.physics.dynamics import Airframe
from simlink.physics.motors import Rotors, command_for_omega, hover_command, hover_omega_radps

# UTC of simulation time 0 in lockstep (2026-01-01T00:00:00Z): SYSTEM_TIME's time_unix_usec is this plus simulation
# time; the companion's companion.clock.SIM_EPOCH_UTC_MS says the same (tests/test_clock.py keeps them equal)
LOCKSTEP_EPOCH_UTC_US = 1_767_225_600_000_000
GUID_OPTIONS_THRUST = 8  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is a throttle, not a climb rate
UID_BASE = 0x5253494D00000000  # "RSIM" << 32; + system id: unique per simulated vehicle
INNER_LOOPS = ("ideal", "px4", "ardupilot")  # ideal: the plant's attitude loop; else the autopilot's own
# each inner loop's parameter names, settable by name (MOT_THST_HOVER is ArduCopter's learned hover: not settable)
PX4_INNER_PARAMS = tuple(px4_param_table(Px4Params()))
AP_INNER_PARAMS = tuple(n for n in ap_param_table(ApParams()) if n != "MOT_THST_HOVER")
_INT_PARAMS = {name for name, (_, kind) in (*px4_param_table(Px4Params()).items(), *ap_param_table(ApParams()).items())
               if kind != 9}  # MAV_PARAM_TYPE_REAL32 = 9: the rest are integers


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
    # the inner loop (module docstring): "ideal" (the paper's), or the autopilot's own loops and rotors
    inner_loop: str = "ideal"
    rotors: Rotors = field(default_factory=Rotors)  # the rotors behind "px4" / "ardupilot" (unused by "ideal")
    px4_set: tuple[tuple[str, float], ...] = ()  # PX4 parameters set by name, over PX4's defaults
    ap_set: tuple[tuple[str, float], ...] = ()  # ArduCopter's, over its defaults

    def __post_init__(self) -> None:
        if self.inner_loop not in INNER_LOOPS:
            raise ValueError(f"inner_loop must be one of {', '.join(INNER_LOOPS)}, got {self.inner_loop!r}")
        if self.inner_loop != "ideal" and self.autopilot != self.inner_loop:
            raise ValueError(f"inner_loop {self.inner_loop!r} flies {_NAMES[self.inner_loop]}'s loops: the vehicle's "
                             f"autopilot must be {self.inner_loop!r}, got {self.autopilot!r} (or inner_loop 'ideal')")
        _check_names(self.px4_set, PX4_INNER_PARAMS, "PX4")
        _check_names(self.ap_set, AP_INNER_PARAMS, "ArduCopter")
        if self.inner_loop == "px4":
            self.px4_params  # noqa: B018 (the values checked: a ValueError names the parameter)
        elif self.inner_loop == "ardupilot":
            self.ap_params  # noqa: B018

    @property
    def boot_offset_ms(self) -> int:
        return int(round(self.boot_offset_s * 1000.0))

    @property
    def weather(self) -> bool:
        """Any wind, drag or sensor error (the plant has an `Air`, or the telemetry a sensor model), or an
        autopilot's own inner loop: what the simulator's shell keeps a truth log for (sitl_v{id}_truth.tlog; an
        inner loop's record, DEBUG_VECT "motors", is in it: simlink/endpoint/vehicle.py `take_truth`)."""
        return not self.wind.still or self.drag.active or not self.sensors.perfect or self.inner_loop != "ideal"

    @property
    def plant_input_rate_hz(self) -> float:
        """How often the plant's U1..U4 are recomputed: the ideal attitude loop's rate, or every physics tick with
        rotors (their speeds change every tick; the autopilot's loops keep their own schedule)."""
        return self.attitude_rate_hz if self.inner_loop == "ideal" else self.physics_rate_hz

    @property
    def px4_params(self) -> Px4Params:
        """PX4's inner-loop parameters: PX4's defaults, MPC_THR_HOVER the plant's true hover command (through
        THR_MDL_FAC), then the ones set by name."""
        values: dict[str, float | int] = {name: _typed(name, v) for name, v in self.px4_set}
        if "MPC_THR_HOVER" not in values:
            af = self.airframe
            try:
                values["MPC_THR_HOVER"] = hover_command(self.rotors, af.mass_kg, af.g_mps2,
                                                        float(values.get("THR_MDL_FAC", 0.0)))
            except ValueError:
                if self.inner_loop == "px4":
                    raise
        return Px4Params(**values)  # type: ignore[arg-type]

    @property
    def ap_params(self) -> ApParams:
        """ArduCopter's inner-loop parameters: its defaults, the ones set by name, MOT_THST_HOVER the plant's true
        hover throttle (what ArduCopter's hover learning converges to)."""
        p = ApParams(**{name: _typed(name, v) for name, v in self.ap_set})  # type: ignore[arg-type]
        af = self.airframe
        s_h = command_for_omega(self.rotors, hover_omega_radps(self.rotors, af.mass_kg, af.g_mps2))
        if not 0.0 <= s_h <= 1.0:
            if self.inner_loop == "ardupilot":
                raise ValueError(f"the rotors cannot hover {af.mass_kg} kg (hover command {s_h:.3f})")
            return p
        return replace(p, MOT_THST_HOVER=ap_hover_thrust(s_h, p))

    @property
    def inner_param_names(self) -> tuple[str, ...]:
        """The inner loop's parameters this vehicle has (its personality's PARAM table adds them)."""
        return {"px4": PX4_INNER_PARAMS, "ardupilot": AP_INNER_PARAMS}.get(self.inner_loop, ())

    def inner_param(self, name: str) -> tuple[float, int] | None:
        """(value, MAV_PARAM_TYPE) of one of the inner loop's parameters (None: not one of this vehicle's)."""
        if name not in self.inner_param_names:
            return None
        table = px4_param_table(self.px4_params) if self.inner_loop == "px4" else ap_param_table(self.ap_params)
        return table[name]

    def with_inner_param(self, name: str, value: float) -> VehicleConfig | None:
        """This config with one of the inner loop's parameters set (None: not one, or a value the autopilot
        refuses: not finite, not an integer for an integer parameter, out of its range)."""
        if name not in self.inner_param_names or not math.isfinite(value):
            return None
        if name in _INT_PARAMS and value != int(value):
            return None
        key = "px4_set" if self.inner_loop == "px4" else "ap_set"
        kept = tuple((n, v) for n, v in getattr(self, key) if n != name)
        try:
            return replace(self, **{key: (*kept, (name, float(value)))})
        except ValueError:
            return None

    @property
    def system_id(self) -> int:
        return self.instance + 1


_NAMES = {"px4": "PX4", "ardupilot": "ArduCopter"}


def _check_names(values: tuple[tuple[str, float], ...], known: tuple[str, ...], who: str) -> None:
    """Every name a known parameter of that inner loop (a ValueError names the first that is not)."""
    for name, _ in values:
        if name not in known:
            raise ValueError(f"{name}: not a {who} inner-loop parameter")


def _typed(name: str, v: float) -> float | int:
    """A parameter's value as its type: an integer parameter must be a whole number."""
    if name in _INT_PARAMS:
        if v != int(v):
            raise ValueError(f"{name} must be an integer, got {v!r}")
        return int(v)
    return float(v)

"""The autopilot personality: everything the vehicle's endpoint asks of the autopilot it simulates. Pure.

`VehicleCore` (simlink/endpoint/vehicle.py) keeps one object that satisfies `Personality`, chosen once by
`VehicleConfig.autopilot`, and never asks which one it has: PX4's `Commander` (commander.py; PX4's numbers in
px4.py) or ArduCopter's `ArduCopter` (ardupilot.py). A personality decides
- arming and disarming (COMPONENT_ARM_DISARM), mode transitions (DO_SET_MODE, NAV_LAND, and its own messages such
  as ArduCopter's SET_MODE and REQUEST_DATA_STREAM), its supervision in simulation time (PX4's offboard-loss
  failsafe, the disarm after touchdown), reported as `Transition`s the vehicle drains and acts on;
- what HEARTBEAT says (autopilot, custom_mode, base_mode, system_status), its parameter table, its identity;
- its control law: how the accepted setpoint (or its own HOLD/LAND loops) becomes the plant's command.

`ModeMachine` is what both personalities do the same way, written once: the arming state and its idempotent
ARM_DISARM (force magic, refusal in the air), entering a mode and announcing it, the disarm after touchdown in a
landing mode, the transition queue, HEARTBEAT's armed flag, flying a setpoint on the fused path. A personality
supplies the differences through small hooks (`_arming_refused`, `_disarmed`, `_entering`, `_holds`).

The seam for the autopilots' own controllers: `control` (every inner-loop step of the generic path) and `fly`
(the fused OFFBOARD/GUIDED hot path, when `offboard_flying`) are the only places where a setpoint becomes U1..U4.
With the "ideal" inner loop (`VehicleConfig.inner_loop`) both end in the plant's attitude loop
(`PlantView.attitude_inputs`, `PlantView.fly`: the paper's attitude feedback linearisation). With the autopilot's
own loops ("px4", "ardupilot") the personality keeps a rotorcraft (simlink/physics/rotorcraft.py: its attitude and
rate controllers, mixer, thrust curve and rotors) and `control` runs one tick of it: the plant then recomputes
U1..U4 every physics tick (`VehicleConfig.plant_input_rate_hz`), since the rotor speeds change every tick. PX4's
`fly` runs the rotorcraft's own fused loop (`Px4Rotorcraft.fly`, the same arithmetic as its ticks); ArduCopter's
answers False from `offboard_flying` and flies the generic path. `motor_record` is what the rotorcraft counts for
the metrics (None with the ideal loop).

The views (`PlantView`, `StreamRates`, `FlightMode`) list exactly what a personality reads or calls of the rest, so
this package imports nothing of the endpoint (tests/test_architecture.py: no import circles).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Generic, NamedTuple, Protocol, TypeVar

from companion.link.codec import MAV

if TYPE_CHECKING:
    from companion.link.codec import MAVLinkMessage
    from simlink.autopilot.holdland import HoldLand
    from simlink.autopilot.setpoint import Setpoint
    from simlink.config import Identity, VehicleConfig
    from simlink.physics.dynamics import Airframe, State
    from simlink.physics.plant import Inputs


class Transition(NamedTuple):
    """One state change: when, what (the text announced in STATUSTEXT and kept in the vehicle's events)."""

    t_s: float
    text: str
    armed: bool = False  # this is the arming
    hold: bool = False  # a HOLD or POSCTL mode was entered: the hold controller takes the current altitude


class FlightMode(Protocol):
    """A personality's mode as the endpoint reports it (PX4's `Mode`, ArduCopter's `CopterMode`)."""

    @property
    def custom_mode(self) -> int: ...  # the HEARTBEAT custom_mode word

    @property
    def name(self) -> str: ...  # what QGroundControl, MAVProxy and MAVSDK show


class StreamRates(Protocol):
    """What a personality may change of the telemetry schedule (simlink.endpoint.telemetry.Telemetry)."""

    @property
    def intervals_us(self) -> dict[int, int]: ...

    def set_interval(self, msg_id: float, interval_us: float) -> int: ...


class PlantView(Protocol):
    """What a control law reads of the plant and how it commands it (simlink.physics.plant.Plant)."""

    @property
    def state(self) -> State: ...

    @property
    def time_s(self) -> float: ...

    @property
    def pinned(self) -> bool: ...

    @property
    def landed(self) -> bool: ...

    def attitude_inputs(self, u1: float, phi_d: float, theta_d: float, psi_d: float) -> Inputs: ...

    def fly(self, u1: float, phi_d: float, theta_d: float, psi_d: float, steps: int, last_setpoint_s: float,
            loss_timeout_s: float) -> int: ...

    # what a rotorcraft (simlink/physics/rotorcraft.py) reads and, in its fused loop, advances of the plant
    tick: int
    dt: float
    inputs: Inputs
    landed_since_s: float


class Personality(Protocol):
    """What `VehicleCore` calls of its autopilot: its whole dialogue with the PX4 or ArduCopter personality."""

    # ------------------------------------------------ who it is (HEARTBEAT, AUTOPILOT_VERSION, PARAM_*)
    @property
    def autopilot(self) -> int: ...  # HEARTBEAT.autopilot (MAV_AUTOPILOT_*)

    @property
    def default_identity(self) -> Identity: ...  # AUTOPILOT_VERSION's values when the config names none

    @property
    def param_names(self) -> tuple[str, ...]: ...  # its parameters, in PARAM index order

    # ------------------------------------------------ its state, as HEARTBEAT and the facade report it
    @property
    def armed(self) -> bool: ...

    @property
    def mode(self) -> FlightMode: ...

    @property
    def failsafe(self) -> bool: ...

    @property
    def custom_mode(self) -> int: ...

    @property
    def base_mode(self) -> int: ...

    @property
    def system_status(self) -> int: ...

    @property
    def is_landing(self) -> bool: ...  # EXTENDED_SYS_STATE reports LANDING

    # ------------------------------------------------ what it decides (queued as transitions)
    def command(self, command: int, p: tuple[float, ...], now_s: float, last_setpoint_s: float,
                landed: bool) -> int | None:
        """The MAV_RESULT of a command it owns (arming, modes, land), None for any other command."""
        ...

    def on_message(self, msg: MAVLinkMessage, system_id: int, streams: StreamRates, now_s: float) -> bool:
        """Handle a message only this personality knows (ArduCopter: SET_MODE, REQUEST_DATA_STREAM); False: not
        one of them (the endpoint counts it unhandled)."""
        ...

    def supervise(self, now_s: float, last_setpoint_s: float, landed: bool, landed_since_s: float) -> None:
        """Every generic physics step, in simulation time: failsafes, the disarm after touchdown."""
        ...

    def take_transitions(self) -> list[Transition]:
        """What changed since the last call, in order."""
        ...

    def configure(self, cfg: VehicleConfig) -> None:
        """Take a changed config (a PARAM_SET) into the values the personality keeps."""
        ...

    # ------------------------------------------------ its control law (the seam: setpoint -> plant command)
    def offboard_flying(self, pinned: bool, landed: bool, now_s: float, last_setpoint_s: float) -> bool:
        """The setpoint alone decides the next steps: `fly` may take them (the fused hot path)."""
        ...

    def fly(self, plant: PlantView, sp: Setpoint, steps: int, last_setpoint_s: float, airframe: Airframe) -> int:
        """Up to `steps` fused physics steps flying `sp`; returns the steps done (the rest: the generic path)."""
        ...

    def control(self, plant: PlantView, sp: Setpoint, last_setpoint_s: float, holdland: HoldLand,
                airframe: Airframe) -> Inputs:
        """U1..U4 of the generic path's inner-loop step for the current mode."""
        ...

    @property
    def motor_record(self) -> tuple[int, int, float] | None:
        """The autopilot's own inner loop, for the truth log and the metrics: (rate-loop steps with a motor at 0
        or 1, rate-loop steps, the plant's true hover command), counted since the vehicle was made; None with the
        ideal loop."""
        ...


M = TypeVar("M", bound=FlightMode)


class ModeMachine(Generic[M]):
    """The arming state, the mode (of type M: the personality's) and the transition queue: what every personality
    does the same way.

    A subclass sets `autopilot`, `force_disarm_magic` (ARM_DISARM param2 that disarms in the air) and
    `air_disarm_refusal` (the MAV_RESULT of an unforced disarm in the air), and may refine the hooks."""

    autopilot: int
    force_disarm_magic: int
    air_disarm_refusal: int
    offboard_loss_timeout_s: float  # the fused path stops at a setpoint this old (PX4 COM_OF_LOSS_T, GUID_TIMEOUT)

    def __init__(self, mode: M, disarm_after_landing_s: float) -> None:
        self.disarm_after_landing_s = disarm_after_landing_s
        self.armed = False
        self.mode = mode
        self._transitions: list[Transition] = []

    def take_transitions(self) -> list[Transition]:
        """What changed since the last call, in order."""
        out, self._transitions = self._transitions, []
        return out

    # ------------------------------------------------------------------ arming
    def _arm_command(self, p: tuple[float, ...], now_s: float, landed: bool) -> int:
        """COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms (anything else DENIED), param2 the force magic."""
        if p[0] not in (0.0, 1.0):
            return MAV.MAV_RESULT_DENIED  # NaN or junk is neither arm nor disarm
        return self._arm(p[0] == 1.0, p[1] == self.force_disarm_magic, now_s, landed)

    def _arm(self, arm: bool, force: bool, now_s: float, landed: bool) -> int:
        if arm == self.armed:
            return MAV.MAV_RESULT_ACCEPTED  # idempotent: a retry of an accepted command
        if arm:
            refused = self._arming_refused()
            if refused is not None:
                return refused
            self.armed = True
            self._transitions.append(Transition(now_s, "armed", armed=True))
            return MAV.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return self.air_disarm_refusal  # no disarming in the air unless forced
        self._disarm(now_s)
        return MAV.MAV_RESULT_ACCEPTED

    def _arming_refused(self) -> int | None:
        """The MAV_RESULT refusing to arm now, or None (arming allowed)."""
        return None

    def _disarm(self, now_s: float) -> None:
        self.armed = False
        self._disarmed()
        self._transitions.append(Transition(now_s, "disarmed"))

    def _disarmed(self) -> None:
        """What else disarming resets (before it is announced)."""

    def _disarm_after_touchdown(self, now_s: float, landed: bool, landed_since_s: float) -> None:
        """Landing modes disarm `disarm_after_landing_s` after touchdown."""
        if self.is_landing and landed and now_s - landed_since_s >= self.disarm_after_landing_s:
            self._disarm(now_s)

    # ------------------------------------------------------------------- modes
    def _enter(self, mode: M, now_s: float) -> None:
        changed = mode != self.mode
        self.mode = mode
        self._entering(mode, changed, now_s)
        if changed:
            self._transitions.append(Transition(now_s, "mode " + mode.name, hold=self._holds(mode)))

    def _entering(self, mode: M, changed: bool, now_s: float) -> None:
        """What entering `mode` sets (also when it is the mode already: `changed` False)."""

    def _holds(self, mode: M) -> bool:
        """Entering `mode` makes the vehicle hold the altitude it has (Transition.hold)."""
        raise NotImplementedError

    @property
    def is_landing(self) -> bool:
        raise NotImplementedError

    # ---------------------------------------------------------------- HEARTBEAT
    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    def _armed_flag(self) -> int:
        return MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0

    # ----------------------------------------------------------------- messages
    def on_message(self, msg: MAVLinkMessage, system_id: int, streams: StreamRates, now_s: float) -> bool:
        """No message of its own unless the personality says so."""
        return False

    # ------------------------------------------------------------ control law
    @property
    def motor_record(self) -> tuple[int, int, float] | None:
        """None: the ideal inner loop (a personality with a rotorcraft says what it counted)."""
        return None

    def fly(self, plant: PlantView, sp: Setpoint, steps: int, last_setpoint_s: float, airframe: Airframe) -> int:
        """The fused hot path: the setpoint's attitude and normalized thrust through the plant's attitude loop,
        until the setpoint is `offboard_loss_timeout_s` old (the failsafe's instant: the generic path takes it)."""
        return plant.fly(sp.thrust_norm * airframe.max_thrust_n, sp.phi_rad, sp.theta_rad, sp.psi_rad, steps,
                         last_setpoint_s, self.offboard_loss_timeout_s)

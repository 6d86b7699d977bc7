"""The PX4 personality of one vehicle: the commander's arming, modes, offboard-loss failsafe, and PX4's control law.

A pure state machine (simlink/autopilot/personality.py's `Personality`; the arming and mode bookkeeping it shares
with ArduCopter is `ModeMachine`). Time and the facts it needs from the rest of the vehicle (when the last setpoint
arrived, whether it is on the ground, since when) are arguments; it answers commands with a MAV_RESULT and queues
what changed as `Transition`s, which the vehicle drains (`take_transitions`) to announce them and to act on them
(release the spawn crane, capture the hold altitude). Semantics as PX4's (docs/mavlink.md): every
command is idempotent (MAVSDK retries with confirmation 0), OFFBOARD needs a live setpoint stream, disarming in
the air needs the force magic, the offboard-loss failsafe holds, then lands, then disarms on the ground.
Control: OFFBOARD flies the attitude setpoint with its normalized thrust; HOLD/POSCTL and LAND fly the vehicle's
own position loops (holdland.py); on the ground, disarmed or on the crane, nothing. With the "ideal" inner loop the
plant's attitude feedback linearization turns those into U1..U4; with "px4" (`VehicleConfig.inner_loop`) PX4's own
attitude and rate loops, allocator and thrust model drive the rotors (simlink/physics/rotorcraft.py): the setpoint's
quaternion and thrust (a collective, as PX4 passes it on), and for the vehicle's own loops their thrust scaled as
PX4's position controller scales it, hover = MPC_THR_HOVER.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.link.codec import MAV
from simlink.autopilot import px4
from simlink.autopilot.personality import ModeMachine, Transition
from simlink.autopilot.px4 import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, MODE_POSCTL, Mode
from simlink.physics.plant import NO_INPUTS
from simlink.physics.rotorcraft import Px4Rotorcraft, attitude_of

if TYPE_CHECKING:
    from simlink.autopilot.holdland import HoldLand
    from simlink.autopilot.personality import PlantView
    from simlink.autopilot.setpoint import Setpoint
    from simlink.config import Identity, VehicleConfig
    from simlink.physics.dynamics import Airframe
    from simlink.physics.plant import Inputs

FAILSAFE_TEXT = "failsafe: offboard setpoints lost"


class Commander(ModeMachine[Mode]):
    """Arming state, mode and failsafe of one vehicle flying PX4's semantics."""

    autopilot = MAV.MAV_AUTOPILOT_PX4  # HEARTBEAT.autopilot (simlink/autopilot/ardupilot.py is the other personality)
    flight_sw_version = px4.VERSION
    force_disarm_magic = px4.FORCE_DISARM_MAGIC
    air_disarm_refusal = MAV.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air unless forced

    def __init__(self, offboard_loss_timeout_s: float, failsafe_hold_s: float,
                 disarm_after_landing_s: float = 1.0, rotorcraft: Px4Rotorcraft | None = None) -> None:
        super().__init__(MODE_HOLD, disarm_after_landing_s)
        self.offboard_loss_timeout_s = offboard_loss_timeout_s  # COM_OF_LOSS_T
        self.failsafe_hold_s = failsafe_hold_s
        self.failsafe = False
        self.failsafe_since_s = 0.0
        self.rotorcraft = rotorcraft  # PX4's own inner loops and the rotors (inner_loop "px4"), else None: ideal
        self._inner_params: tuple[str, ...] = ()

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> Commander:
        rc = None
        if cfg.inner_loop == "px4":
            rc = Px4Rotorcraft(cfg.px4_params, cfg.rotors, cfg.airframe, cfg.physics_rate_hz)
        c = cls(cfg.offboard_loss_timeout_s, cfg.failsafe_hold_s, rotorcraft=rc)
        c._inner_params = cfg.inner_param_names
        return c

    @property
    def default_identity(self) -> Identity:
        return px4.IDENTITY

    @property
    def param_names(self) -> tuple[str, ...]:
        return px4.PARAM_NAMES + self._inner_params  # the inner loop's by PX4's names (inner_loop "px4")

    def configure(self, cfg: VehicleConfig) -> None:
        self.offboard_loss_timeout_s = cfg.offboard_loss_timeout_s
        if self.rotorcraft is not None:
            self.rotorcraft.configure(cfg.px4_params, cfg.rotors, cfg.airframe)

    @property
    def motor_record(self) -> tuple[int, int, float] | None:
        """(rate-loop steps with a motor at 0 or 1, rate-loop steps, the true hover command) of PX4's own inner
        loop, None with the ideal one."""
        rc = self.rotorcraft
        return None if rc is None else (*rc.counters, rc.hover)

    # ------------------------------------------------------------------ commands
    def command(self, command: int, p: tuple[float, ...], now_s: float, last_setpoint_s: float,
                landed: bool) -> int | None:
        """MAV_RESULT of a commander command (ARM_DISARM, DO_SET_MODE, NAV_LAND), None for any other command."""
        if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_command(p, now_s, landed)
        if command == MAV.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p, now_s, last_setpoint_s)
        if command == MAV.MAV_CMD_NAV_LAND:
            if not self.armed:
                return MAV.MAV_RESULT_DENIED
            self._enter(MODE_LAND, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        return None

    def _disarmed(self) -> None:
        self.failsafe = False
        if self.rotorcraft is not None:
            self.rotorcraft.active = False  # motors stop; arming resets the loops
        if self.mode == MODE_OFFBOARD or self.mode == MODE_LAND:
            self.mode = MODE_HOLD  # silently: disarmed, the mode only says what arming would fly

    def _set_mode(self, p: tuple[float, ...], now_s: float, last_setpoint_s: float) -> int:
        if not all(math.isfinite(v) for v in p[:2]):
            return MAV.MAV_RESULT_DENIED
        base, main = int(p[0]), int(p[1])
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if not base & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV.MAV_RESULT_UNSUPPORTED
        if main == px4.MAIN_OFFBOARD:
            if now_s - last_setpoint_s >= self.offboard_loss_timeout_s:
                return MAV.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: no setpoint stream, no OFFBOARD
            self._enter(MODE_OFFBOARD, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        if main == px4.MAIN_AUTO and sub in (px4.SUB_AUTO_LOITER, px4.SUB_AUTO_LAND):
            self._enter(Mode(main, sub), now_s)
            return MAV.MAV_RESULT_ACCEPTED
        if main == px4.MAIN_POSCTL:
            self._enter(MODE_POSCTL, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        return MAV.MAV_RESULT_UNSUPPORTED

    def _entering(self, mode: Mode, changed: bool, now_s: float) -> None:
        if mode == MODE_OFFBOARD:
            self.failsafe = False

    def _holds(self, mode: Mode) -> bool:
        return mode in (MODE_HOLD, MODE_POSCTL)

    # -------------------------------------------------------------- supervision
    def supervise(self, now_s: float, last_setpoint_s: float, landed: bool, landed_since_s: float) -> None:
        """What runs every physics step in simulation time: offboard-loss failsafe, failsafe land, auto-disarm."""
        if not self.armed:
            return
        if self.mode == MODE_OFFBOARD and now_s - last_setpoint_s > self.offboard_loss_timeout_s:
            self.failsafe = True
            self.failsafe_since_s = now_s
            self._enter(MODE_HOLD, now_s)
            self._transitions.append(Transition(now_s, FAILSAFE_TEXT))
        if self.failsafe and self.mode == MODE_HOLD and now_s - self.failsafe_since_s >= self.failsafe_hold_s:
            self._enter(MODE_LAND, now_s)
        self._disarm_after_touchdown(now_s, landed, landed_since_s)

    def offboard_flying(self, pinned: bool, landed: bool, now_s: float = 0.0, last_setpoint_s: float = 0.0) -> bool:
        """Armed in OFFBOARD and in the air: the setpoint alone decides the step (the fused hot path)."""
        return self.armed and self.mode == MODE_OFFBOARD and not pinned and not landed

    @property
    def is_landing(self) -> bool:
        """Armed in LAND (EXTENDED_SYS_STATE reports LANDING)."""
        return self.armed and self.mode == MODE_LAND

    @property
    def system_status(self) -> int:
        """HEARTBEAT system_status: CRITICAL while a failsafe is active, else ACTIVE armed, STANDBY disarmed."""
        if self.failsafe:
            return MAV.MAV_STATE_CRITICAL
        return MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY

    @property
    def base_mode(self) -> int:
        """HEARTBEAT base_mode: custom modes, and the armed flag."""
        return MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | self._armed_flag()

    # ---------------------------------------------------------------- control
    def fly(self, plant: PlantView, sp: Setpoint, steps: int, last_setpoint_s: float, airframe: Airframe) -> int:
        """The fused OFFBOARD path: the plant's attitude loop (ideal), or PX4's loops and rotors fused
        (Px4Rotorcraft.fly), until the setpoint is COM_OF_LOSS_T old."""
        rc = self.rotorcraft
        if rc is None:
            return super().fly(plant, sp, steps, last_setpoint_s, airframe)
        if not rc.active:
            rc.arm(plant)  # type: ignore[arg-type]
        return rc.fly(plant, sp.q_wxyz, sp.thrust_norm, steps, last_setpoint_s,  # type: ignore[arg-type]
                      self.offboard_loss_timeout_s)

    def control(self, plant: PlantView, sp: Setpoint, last_setpoint_s: float, holdland: HoldLand,
                airframe: Airframe) -> Inputs:
        """U1..U4 for the current mode: OFFBOARD tracks the setpoint, HOLD/POSCTL/LAND the vehicle's own loops."""
        if not self.armed or plant.pinned:
            return NO_INPUTS
        if self.rotorcraft is not None:
            return self._control_rotors(self.rotorcraft, plant, sp, holdland, airframe)
        max_thrust_n = airframe.max_thrust_n
        if self.mode == MODE_OFFBOARD:
            return plant.attitude_inputs(sp.thrust_norm * max_thrust_n, sp.phi_rad, sp.theta_rad, sp.psi_rad)
        if plant.landed:
            return NO_INPUTS  # idle on the ground
        s = plant.state
        cmd = holdland.land(s) if self.mode == MODE_LAND else holdland.hold(s)
        return plant.attitude_inputs(cmd.thrust_norm * max_thrust_n, cmd.phi_rad, cmd.theta_rad, cmd.psi_rad)

    def _control_rotors(self, rc: Px4Rotorcraft, plant: PlantView, sp: Setpoint, holdland: HoldLand,
                        airframe: Airframe) -> Inputs:
        """`control` with PX4's own loops: one tick of the chain (every tick: the rotors' wrench changes)."""
        if not rc.active:
            rc.arm(plant)  # type: ignore[arg-type]
        if self.mode == MODE_OFFBOARD:
            return rc.step(plant, sp.q_wxyz, sp.thrust_norm)  # type: ignore[arg-type]
        if plant.landed:
            rc.active = False  # idle on the ground (the next flight starts from a reset)
            return NO_INPUTS
        s = plant.state
        cmd = holdland.land(s) if self.mode == MODE_LAND else holdland.hold(s)
        # PX4's position controller: the thrust that holds the weight is MPC_THR_HOVER
        thrust = cmd.thrust_norm * airframe.max_thrust_n / (airframe.mass_kg * airframe.g_mps2) * rc.p.MPC_THR_HOVER
        return rc.step(plant, attitude_of(cmd.phi_rad, cmd.theta_rad, cmd.psi_rad), thrust)  # type: ignore[arg-type]

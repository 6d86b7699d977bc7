"""The PX4 commander of one vehicle: arming, modes, the offboard-loss failsafe. A pure state machine.

Time and the facts it needs from the rest of the vehicle (when the last setpoint arrived, whether it is on the
ground, since when) are arguments; it answers commands with a MAV_RESULT and queues what changed as
`Transition`s, which the vehicle drains (`take_transitions`) to announce them and to act on them (release the
spawn crane, capture the hold altitude). Semantics as PX4's (../shared/mavlink-notes.md): every command is
idempotent (MAVSDK retries with confirmation 0), OFFBOARD needs a live setpoint stream, disarming in the air
needs the force magic, the offboard-loss failsafe holds, then lands, then disarms on the ground.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from companion.link.codec import MAV
from simlink.autopilot import px4
from simlink.autopilot.px4 import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, MODE_POSCTL, Mode

FAILSAFE_TEXT = "failsafe: offboard setpoints lost"


class Transition(NamedTuple):
    """One state change: when, what (the text announced in STATUSTEXT and kept in the vehicle's events)."""

    t_s: float
    text: str
    armed: bool = False  # this is the arming
    hold: bool = False  # a HOLD or POSCTL mode was entered: the hold controller takes the current altitude


class Commander:
    """Arming state, mode and failsafe of one vehicle."""

    autopilot = MAV.MAV_AUTOPILOT_PX4  # HEARTBEAT.autopilot (simlink/autopilot/ardupilot.py is the other personality)
    flight_sw_version = px4.VERSION

    def __init__(self, offboard_loss_timeout_s: float, failsafe_hold_s: float,
                 disarm_after_landing_s: float = 1.0) -> None:
        self.offboard_loss_timeout_s = offboard_loss_timeout_s  # COM_OF_LOSS_T
        self.failsafe_hold_s = failsafe_hold_s
        self.disarm_after_landing_s = disarm_after_landing_s
        self.armed = False
        self.mode: Mode = MODE_HOLD
        self.failsafe = False
        self.failsafe_since_s = 0.0
        self._transitions: list[Transition] = []

    def take_transitions(self) -> list[Transition]:
        """What changed since the last call, in order."""
        out, self._transitions = self._transitions, []
        return out

    # ------------------------------------------------------------------ commands
    def command(self, command: int, p: tuple[float, ...], now_s: float, last_setpoint_s: float,
                landed: bool) -> int | None:
        """MAV_RESULT of a commander command (ARM_DISARM, DO_SET_MODE, NAV_LAND), None for any other command."""
        if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return MAV.MAV_RESULT_DENIED  # NaN or junk is neither arm nor disarm
            return self._arm(p[0] == 1.0, p[1] == px4.FORCE_DISARM_MAGIC, now_s, landed)
        if command == MAV.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p, now_s, last_setpoint_s)
        if command == MAV.MAV_CMD_NAV_LAND:
            if not self.armed:
                return MAV.MAV_RESULT_DENIED
            self._enter(MODE_LAND, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        return None

    def _arm(self, arm: bool, force: bool, now_s: float, landed: bool) -> int:
        if arm == self.armed:
            return MAV.MAV_RESULT_ACCEPTED  # idempotent: a retry of an accepted command
        if arm:
            self.armed = True
            self._transitions.append(Transition(now_s, "armed", armed=True))
            return MAV.MAV_RESULT_ACCEPTED
        if not landed and not force:
            return MAV.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air unless forced
        self._disarm(now_s)
        return MAV.MAV_RESULT_ACCEPTED

    def _disarm(self, now_s: float) -> None:
        self.armed = False
        self.failsafe = False
        if self.mode == MODE_OFFBOARD or self.mode == MODE_LAND:
            self.mode = MODE_HOLD  # silently: disarmed, the mode only says what arming would fly
        self._transitions.append(Transition(now_s, "disarmed"))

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

    def _enter(self, mode: Mode, now_s: float) -> None:
        changed = mode != self.mode
        self.mode = mode
        if mode == MODE_OFFBOARD:
            self.failsafe = False
        if changed:
            self._transitions.append(Transition(now_s, "mode " + mode.name,
                                                hold=mode in (MODE_HOLD, MODE_POSCTL)))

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
        if self.mode == MODE_LAND and landed and now_s - landed_since_s >= self.disarm_after_landing_s:
            self._disarm(now_s)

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
        return MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

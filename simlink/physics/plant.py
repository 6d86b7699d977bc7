"""The plant of one vehicle: 12-state dynamics on a physics-tick clock, the attitude inner loop, ground contact.

Simulation time is `tick * dt` (the physics rate), so every schedule derived from it is exact. A vehicle spawned
in the air hangs from a crane (`pinned`) until it is armed; on the ground it rests (no sinking, no sliding,
level) until the thrust lifts it. The OFFBOARD hot path runs `attitude.fly_attitude`, a fused loop on local
floats; `step` is the generic one-step path; both do the same operations in the same order.

Weather (`Air`, only when the vehicle has wind or drag; None otherwise, and the still-air path is untouched): the
wind is advanced once per physics tick, at the tick's start time and state, before the RK4 step that holds it
(also while pinned or landed, so the air's clock is the simulation clock); drag acts in flight only (the ground
holds a landed vehicle, the crane a pinned one).
"""

from __future__ import annotations

from typing import Any

from companion.control.arrays import SCALAR
from simlink.environment.weather import Vec3, Wind
from simlink.physics import dynamics
from simlink.physics.attitude import AttitudeGains, attitude_control, fly_attitude
from simlink.physics.drag import Drag
from simlink.physics.dynamics import Airframe, Model, State

Inputs = tuple[float, float, float, float]  # U1 [N], U2..U4
NO_INPUTS: Inputs = (0.0, 0.0, 0.0, 0.0)


def rests(u1_n: Any, phi_rad: Any, theta_rad: Any, weight_n: Any, xp: Any = SCALAR) -> Any:
    """Does a landed vehicle stay on the ground: the thrust's vertical part U1 cos(phi) cos(theta) at most its
    weight m g (floats, or arrays of vehicles)."""
    return u1_n * xp.cos(phi_rad) * xp.cos(theta_rad) <= weight_n


class Air:
    """The air around one vehicle: its wind (NED, `simlink.weather`) and its airframe's drag coefficients per
    unit mass (`simlink.drag`'s model with the airframe's mass); `wind_nwu_mps` is the wind of the current step
    in the plant's frame. The air is calm until `onset_s` (simulation time; the mission start): the wind model
    starts there, from its stationary state, so what happened before it (in lockstep the arming round trip may
    land one tick either way) cannot change the weather a run meets. Drag acts from t = 0 (a vehicle at rest in
    calm air has none)."""

    def __init__(self, wind: Wind, drag: Drag, mass_kg: float, onset_s: float = 0.0) -> None:
        self.wind = wind
        self.drag = drag
        self.set_mass(mass_kg)
        self.onset_s = onset_s
        self.calm = onset_s > 0.0  # before the onset: no wind
        n, e, d = (0.0, 0.0, 0.0) if self.calm else wind.velocity_ned_mps
        self.wind_nwu_mps: Vec3 = (n, -e, -d)

    def set_mass(self, mass_kg: float) -> None:
        """The drag coefficients per unit mass for the airframe's mass (k_lin is per unit mass already)."""
        self.k_lin_per_s = self.drag.k_lin_per_s
        self.c_xy_per_m = self.drag.quad_xy_n_per_mps2 / mass_kg
        self.c_dz_per_m = (self.drag.quad_z_n_per_mps2 - self.drag.quad_xy_n_per_mps2) / mass_kg

    @property
    def stepping(self) -> bool:
        """Does `advance` change the wind (turbulence, gusts, or the onset still to come)?"""
        return self.calm or self.wind.varying

    @property
    def wind_ned_mps(self) -> Vec3:
        """The wind of the current step, NED [m/s] (what the truth log records)."""
        x, y, z = self.wind_nwu_mps
        return x, -y, -z

    def advance(self, time_s: float, dt_s: float, s: State) -> None:
        """The wind for the step [time_s, time_s + dt_s), from the state at its start (paper frame)."""
        w = self.wind
        if self.calm:
            if time_s < self.onset_s - 0.5 * dt_s:
                return
            self.calm = False
            n, e, d = w.velocity_ned_mps
            self.wind_nwu_mps = (n, -e, -d)
        if not w.varying:
            return
        w.time_s = time_s  # the simulation clock (tick * dt), not a running sum of dt
        x, y, z = dynamics.position_m(s)
        vx, vy, vz = dynamics.velocity_mps(s)
        w.step(dt_s, (x, -y, -z), (vx, -vy, -vz))
        n, e, d = w.velocity_ned_mps
        self.wind_nwu_mps = (n, -e, -d)


class Plant:
    """The quadrotor's physics: state, inputs held between inner-loop updates, ground contact, its clock."""

    def __init__(self, airframe: Airframe, gains: AttitudeGains, spawn_pos_nwu_m: tuple[float, float, float],
                 spawn_yaw_rad: float, physics_rate_hz: float, attitude_rate_hz: float,
                 air: Air | None = None) -> None:
        self.model = Model(airframe)
        self.air = air
        self.gains = gains
        self.state: State = dynamics.at_rest(spawn_pos_nwu_m, spawn_yaw_rad)
        self.pinned = dynamics.altitude_m(self.state) > 0.0  # spawned in the air: a crane, not physics
        self.landed = not self.pinned
        self.landed_since_s = 0.0
        self.inputs: Inputs = NO_INPUTS
        self.tick = 0
        self.physics_rate_hz = physics_rate_hz
        self.dt = 1.0 / physics_rate_hz
        self.inner_every = max(1, round(physics_rate_hz / attitude_rate_hz))

    @property
    def time_s(self) -> float:
        """Simulation time: physics ticks times the physics step."""
        return self.tick * self.dt

    def set_airframe(self, airframe: Airframe) -> None:
        """New physical parameters (a parameter was set); the state is kept."""
        self.model = Model(airframe)
        if self.air is not None:
            self.air.set_mass(airframe.mass_kg)

    def steps_in(self, period_s: float) -> int:
        """Physics steps in a period (at least one)."""
        return max(1, round(period_s * self.physics_rate_hz))

    def release(self, now_s: float) -> None:
        """Armed: the crane lets go, and a vehicle on the ground counts as landed from now."""
        self.pinned = False
        self.landed_since_s = now_s

    def inner_loop_due(self) -> bool:
        """Does the attitude loop run at this tick? (by the global tick: 500 Hz survives any period)"""
        return self.tick % self.inner_every == 0

    def attitude_inputs(self, u1: float, phi_d: float, theta_d: float, psi_d: float) -> Inputs:
        """U1..U4 tracking desired angles (paper frame) with total thrust `u1` (eqs 25-27)."""
        u2, u3, u4 = attitude_control(self.model, self.state, phi_d, theta_d, psi_d, self.gains)
        return u1, u2, u3, u4

    def fly(self, u1: float, phi_d: float, theta_d: float, psi_d: float, steps: int, last_setpoint_s: float,
            loss_timeout_s: float) -> int:
        """Up to `steps` fused OFFBOARD steps tracking one setpoint; returns the steps done.

        Stops before a step at which the offboard-loss failsafe would act and after touching the ground, so the
        caller's generic path handles both (the touchdown is booked at that step's start time, as in `step`)."""
        tick0 = self.tick
        s, self.inputs, tick, touched = fly_attitude(
            self.model, self.gains, self.state, self.inputs, u1, phi_d, theta_d, psi_d,
            tick0, steps, self.inner_every, self.dt, last_setpoint_s, loss_timeout_s, self.air,
        )
        if touched:
            self.landed = True
            self.landed_since_s = (tick - 1) * self.dt
            s = dynamics.on_ground(s)
        self.state = s
        self.tick = tick
        return tick - tick0

    def step(self) -> None:
        """One generic physics step with the held inputs, then the clock advances."""
        if self.air is not None:
            self.air.advance(self.time_s, self.dt, self.state)
        if not self.pinned:
            self._integrate()
        self.tick += 1

    def _integrate(self) -> None:
        u1, u2, u3, u4 = self.inputs
        s = self.state
        af = self.model.airframe
        if self.landed:
            phi, theta, _ = dynamics.euler_rad(s)
            if rests(u1, phi, theta, af.mass_kg * af.g_mps2):
                self.state = dynamics.on_ground(s)  # resting on the ground: yaw may still turn
                return
            self.landed = False
        air = self.air
        if air is None or not air.drag.active:
            s = self.model.rk4(s, u1, u2, u3, u4, self.dt)
        else:
            s = self.model.rk4_air(s, u1, u2, u3, u4, self.dt, air.wind_nwu_mps, air.k_lin_per_s, air.c_xy_per_m,
                                   air.c_dz_per_m)
        if dynamics.altitude_m(s) <= 0.0:
            self.landed = True
            self.landed_since_s = self.time_s
            s = dynamics.on_ground(s)
        self.state = s

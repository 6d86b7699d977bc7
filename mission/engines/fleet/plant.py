"""The fleet's plant: every vehicle's 12-state model and 500 Hz attitude loop stepped together as numpy arrays,
one column per vehicle, in the simulator's state layout (simlink.physics.dynamics: phi, p, theta, q, psi, r, z,
vz, x, vx, y, vy; its row names are this module's).

The formulas are the simulator's general forms called with numpy: eq 2 with drag (simlink.physics.dynamics
`derivative`), eqs 25-27 (simlink.physics.attitude `attitude_inputs`), ground contact (simlink.physics.plant
`rests`, simlink.physics.dynamics `on_ground`). The integrator is the simulator's: classical RK4 at the physics
rate, the inputs and the wind held over the step, drag from each stage's air-relative velocity and thrust
axis; the inner loop on ticks divisible by `inner_every`; a landed vehicle rests until its thrust lifts it,
touching z <= 0 puts it on the ground. numpy's sin/cos may differ from libm by an ulp, so the fleet agrees with
the simulator to rounding, not bitwise (tests/test_fleet.py).

An autopilot's own inner loop (`Px4Loops`, `ApLoops`): every physics tick the chain's tick functions of
simlink/physics/rotorcraft.py (`px4_rate_tick`, `rotor_tick`, `ap_loop_tick`, `ap_rotor_tick`, with px4_attitude),
the very functions `Px4Rotorcraft.step` / `ApRotorcraft.step` call on floats, called here with numpy on one
column per vehicle; the vehicles are armed by the simulator's own `arm` (one scalar rotorcraft per vehicle at
the start, its state stacked into arrays). The inputs U1..U4 of the rotors' speeds are recomputed every tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from simlink.autopilot.px4_loops import px4_attitude, px4_attitude_setpoint
from simlink.physics import dynamics
from simlink.physics import rotorcraft as rc
from simlink.physics.attitude import attitude_inputs
from simlink.physics.dynamics import PHI, PSI, THETA, VX, VY, VZ, X, Y, Z, derivative
from simlink.physics.motors import omega_command
from simlink.physics.plant import rests

__all__ = ["PHI", "PSI", "THETA", "VX", "VY", "VZ", "X", "Y", "Z", "ApLoops", "Param", "Plant", "PlantParams",
           "Px4Loops", "at_rest", "uniform"]

Param = float | np.ndarray  # one value for the whole fleet, or one per vehicle


def uniform(values: np.ndarray) -> Param:
    """A per-vehicle parameter as one float when every vehicle has the same value (cheaper, and zero terms can
    be skipped exactly), else the array."""
    v = np.asarray(values, dtype=float)
    return float(v[0]) if v.size and bool(np.all(v == v[0])) else v


def _nonzero(c: Param) -> bool:
    return bool(np.any(np.asarray(c) != 0.0))


@dataclass
class PlantParams:
    """Model coefficients (eq 3, simlink.physics.dynamics.Model's names), attitude gains and the drag per unit
    mass, per vehicle or shared; `gyro` / `yaw_coupling` False where those terms of eq 2 are zero everywhere."""

    a1: Param
    a2: Param
    a3: Param
    a4: Param
    a5: Param
    b1: Param
    b2: Param
    b3: Param
    omega_r: Param  # rotor inertia speed Omega_r
    inv_m: Param
    mass_g: Param  # m g: the thrust that lifts a landed vehicle
    g: Param
    k1: Param  # attitude loop K1 = d1 d2
    k2: Param  # K2 = d1 + d2
    max_thrust_n: Param
    k_lin: Param  # drag per unit mass (simlink/physics/plant.py Air): linear, quadratic xy, quadratic z - xy
    c_xy: Param
    c_dz: Param
    gyro: bool = field(init=False)
    yaw_coupling: bool = field(init=False)

    def __post_init__(self) -> None:
        self.gyro = _nonzero(self.omega_r) and (_nonzero(self.a2) or _nonzero(self.a4))
        self.yaw_coupling = _nonzero(self.a5)

    @property
    def drag(self) -> bool:
        return any(_nonzero(c) for c in (self.k_lin, self.c_xy, self.c_dz))


def _column3(prm: PlantParams) -> np.ndarray:
    """(b1, b2, b3) as a (3, 1) column (one value for the fleet) or a (3, N) array: b U2..U4 in one product."""
    b = np.array(np.broadcast_arrays(prm.b1, prm.b2, prm.b3), dtype=float)
    return b.reshape(3, 1) if b.ndim == 1 else b


def _rows(values: tuple, n: int) -> np.ndarray:
    """A (12, n) state from a state tuple of rows and scalars (simlink.physics.dynamics's constructors)."""
    out = np.empty((12, n))
    for i, v in enumerate(values):
        out[i] = v
    return out


def at_rest(pos_m: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """The (12, N) state of vehicles at rest, level, at `pos_m` (3, N) with heading `yaw_rad`."""
    return _rows(dynamics.at_rest((pos_m[0], pos_m[1], pos_m[2]), yaw_rad), pos_m.shape[1])


def _on_ground(s: np.ndarray) -> np.ndarray:
    """simlink.physics.dynamics.on_ground of every column."""
    return _rows(dynamics.on_ground(s), s.shape[1])  # type: ignore[arg-type]


# ------------------------------------------------------------------ the autopilots' own inner loops
def _stack(values: list[Any]) -> Any:
    """One vehicle's values (floats, bools, tuples and frozen dataclasses of them) stacked into one array per leaf."""
    v0 = values[0]
    if is_dataclass(v0):
        return replace(v0, **{f.name: _stack([getattr(v, f.name) for v in values]) for f in fields(v0)})
    if isinstance(v0, tuple):
        return tuple(_stack([v[i] for v in values]) for i in range(len(v0)))
    return np.array(values)


def _pick(v: Any, keep: np.ndarray) -> Any:
    """The columns `keep` (vehicles: the last axis) of every array leaf."""
    if is_dataclass(v):
        return replace(v, **{f.name: _pick(getattr(v, f.name), keep) for f in fields(v)})
    if isinstance(v, tuple):
        return tuple(_pick(x, keep) for x in v)
    return v[..., keep] if isinstance(v, np.ndarray) else v


def _armed(loop: Any, state: np.ndarray, landed: np.ndarray) -> list[Any]:
    """Per vehicle, `loop(i)` (a scalar rotorcraft) armed by its own `arm` at column i of the state."""
    out = []
    for i in range(state.shape[1]):
        r = loop(i)
        r.arm(SimpleNamespace(state=tuple(float(x) for x in state[:, i]), landed=bool(landed[i])))
        out.append(r)
    return out


class Px4Loops:
    """PX4's attitude and rate loops, allocator, thrust model and rotors of every vehicle (parameters shared by
    the fleet: `Px4Rotorcraft`'s schedule and constants; arm length and hover per vehicle). The four rotors' speeds
    and commands are (4, N) arrays, the gyro filters' and the integrators' states per axis (3, 2, N) and (3, N)
    arrays: the loops compute on them so (simlink.physics.motors `per_motor`, one call for the rotors or the
    axes) and return them so."""

    STATE = ("omega", "cmd", "rate_sp", "sat_pos", "sat_neg", "gyro", "rates")

    def __init__(self, make: Any, state: np.ndarray, landed: np.ndarray) -> None:
        rs = _armed(make, state, landed)
        r0 = rs[0]
        self.p, self.rotors, self.dt, self.rate_dt = r0.p, r0.rotors, r0.dt, r0.rate_dt
        self.att_every, self.rate_every = r0.att_every, r0.rate_every
        self.arm_m = uniform(np.array([r.airframe.arm_m for r in rs]))
        self.hover = np.array([r.hover for r in rs])
        for name in self.STATE:
            setattr(self, name, _stack([getattr(r, name) for r in rs]))
        # stacked: the rotors' (4, N), the gyro filters' (3, 2, N) and the axes' (3, N) rows, as the loops return them
        self.omega, self.cmd = np.array(self.omega), np.array(self.cmd)
        g = self.gyro
        self.gyro = replace(g, rate_lpf=np.array(g.rate_lpf), accel_lpf=np.array(g.accel_lpf), prev=np.array(g.prev))
        self.rates = replace(self.rates, integral=np.array(self.rates.integral))
        self.w_cmd = omega_command(self.rotors, self.cmd, np)  # the held commands' speeds (rotor_tick's w_cmd)
        self._setpoint: tuple = (None, None)  # (q_sp, px4_attitude_setpoint of it): one per control period
        self.rate_steps = 0
        self.saturated_steps = np.zeros(len(rs), dtype=np.int64)

    def select(self, keep: np.ndarray) -> None:
        for name in (*self.STATE, "w_cmd", "hover", "saturated_steps", "arm_m"):
            setattr(self, name, _pick(getattr(self, name), keep))
        self._setpoint = (None, None)

    def tick(self, tick: int, s: np.ndarray, landed: np.ndarray, q_sp: tuple, thrust: np.ndarray) -> tuple:
        """`Px4Rotorcraft.step` of every vehicle: the loops due at `tick`, U1..U4 of the speeds at the start. What
        depends on the held setpoint or commands alone is kept while they are held (the setpoint's part of the
        attitude controller, the commands' speeds), the same numbers."""
        if tick % self.att_every == 0:
            if self._setpoint[0] is not q_sp:
                self._setpoint = (q_sp, px4_attitude_setpoint(q_sp, np))
            self.rate_sp = px4_attitude(self.p, rc.attitude_ned(s, np), q_sp, xp=np, setpoint=self._setpoint[1])
        if tick % self.rate_every == 0:
            self.gyro, self.rates, self.cmd, self.sat_pos, self.sat_neg, sat = rc.px4_rate_tick(
                self.p, self.gyro, self.rates, self.rate_sp, s, thrust, self.sat_pos, self.sat_neg, landed,
                self.rate_dt, np)
            self.w_cmd = omega_command(self.rotors, self.cmd, np)
            self.rate_steps += 1
            self.saturated_steps += sat
        inputs, self.omega = rc.rotor_tick(self.rotors, self.arm_m, self.omega, self.cmd, self.dt, np, self.w_cmd)
        return inputs


class ApLoops:
    """ArduCopter's input shaping, angle and rate loops, mixer, thrust linearization and SITL rotors of every
    vehicle, flying a GUIDED thrust setpoint (angle boost on); parameters shared, hover per vehicle."""

    STATE = ("slewed", "omega", "cmd", "target", "limit", "thrust_angle", "pid", "gyro", "att")

    def __init__(self, make: Any, state: np.ndarray, landed: np.ndarray) -> None:
        rs = _armed(make, state, landed)
        r0 = rs[0]
        self.p, self.rotors, self.dt, self.loop_dt, self.every = r0.p, r0.rotors, r0.dt, r0.loop_dt, r0.every
        self.arm_m = uniform(np.array([r.airframe.arm_m for r in rs]))
        self.hover = np.array([r.hover for r in rs])
        for name in self.STATE:
            setattr(self, name, _stack([getattr(r, name) for r in rs]))
        self.pid = replace(self.pid, fresh=True)  # every vehicle fresh after arming (one flag for the fleet)
        self.rate_steps = 0
        self.saturated_steps = np.zeros(len(rs), dtype=np.int64)

    def select(self, keep: np.ndarray) -> None:
        for name in (*self.STATE, "hover", "saturated_steps", "arm_m"):
            setattr(self, name, _pick(getattr(self, name), keep))

    def tick(self, tick: int, s: np.ndarray, landed: np.ndarray, q_sp: tuple, thrust: np.ndarray) -> tuple:
        """`ApRotorcraft.step` of every vehicle (boost on: a GUIDED thrust setpoint)."""
        if tick % self.every == 0:
            self.gyro, self.pid, self.cmd, self.limit, sat, self.att, self.target, self.thrust_angle = \
                rc.ap_loop_tick(self.p, self.gyro, self.pid, self.target, self.limit, self.att, s, q_sp, thrust,
                                True, self.hover, self.thrust_angle, self.loop_dt, np)
            self.rate_steps += 1
            self.saturated_steps += sat
        inputs, self.slewed, self.omega = rc.ap_rotor_tick(self.rotors, self.arm_m, self.omega, self.slewed,
                                                           self.cmd, self.dt, np)
        return inputs


InnerLoops = Px4Loops | ApLoops


class Plant:
    """The state (12, N) and held inputs of every vehicle; `fly` advances one control period. `loops`: an
    autopilot's own inner loop for every vehicle (None: the paper's attitude loop, eqs 25-27)."""

    def __init__(self, prm: PlantParams, state: np.ndarray, landed: np.ndarray, dt: float, inner_every: int,
                 loops: InnerLoops | None = None) -> None:
        self.prm = prm
        self.s = state
        self.landed = landed
        self.dt = dt
        self.inner_every = inner_every
        self.loops = loops
        n = state.shape[1]
        self.f = np.zeros(n)  # U1 / m
        self.bu = np.zeros((3, n))  # b1 U2, b2 U3, b3 U4
        self.u1 = np.zeros(n)
        self._drag = prm.drag
        self._b = _column3(prm)

    def select(self, keep: np.ndarray) -> None:
        """Keep only the vehicles `keep` (index array), in that order."""
        self.s = self.s[:, keep]
        self.landed = self.landed[keep]
        self.f, self.bu, self.u1 = self.f[keep], self.bu[:, keep], self.u1[keep]
        if self.loops is not None:
            self.loops.select(keep)
        for name in ("a1", "a2", "a3", "a4", "a5", "b1", "b2", "b3", "omega_r", "inv_m", "mass_g", "g", "k1", "k2",
                     "max_thrust_n", "k_lin", "c_xy", "c_dz"):
            v = getattr(self.prm, name)
            if isinstance(v, np.ndarray):
                setattr(self.prm, name, v[keep])
        self._b = _column3(self.prm)

    def _inner(self, u1: np.ndarray, phi_d: np.ndarray, th_d: np.ndarray, psi_d: np.ndarray) -> None:
        """Eqs 25-27 on the current state: the inputs held until the next inner-loop tick."""
        p_ = self.prm
        u2, u3, u4 = attitude_inputs(self.s, phi_d, th_d, psi_d, p_, p_.k1, p_.k2, np)
        self.bu = np.array((p_.b1 * u2, p_.b2 * u3, p_.b3 * u4))
        self.u1 = u1
        self.f = u1 * p_.inv_m

    def _deriv(self, s: np.ndarray, air: tuple | None) -> np.ndarray:
        """dX/dt of eq 2 (plus drag from the air-relative velocity when `air` is given)."""
        bu = self.bu
        dx = derivative(s, bu[0], bu[1], bu[2], self.f, self.prm, air, np)
        d = np.empty_like(s)
        d[0::2] = s[1::2]  # the kinematic rows: each coordinate's rate is the next row
        d[1], d[3], d[5], d[7], d[9], d[11] = dx[1], dx[3], dx[5], dx[7], dx[9], dx[11]
        return d

    def _rk4(self, air: tuple | None) -> None:
        s, dt = self.s, self.dt
        h = 0.5 * dt
        k1 = self._deriv(s, air)
        k2 = self._deriv(s + h * k1, air)
        k3 = self._deriv(s + h * k2, air)
        k4 = self._deriv(s + dt * k3, air)
        self.s = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def fly(self, tick: int, steps: int, thrust_norm: np.ndarray, phi_d: np.ndarray, th_d: np.ndarray,
            psi_d: np.ndarray, air: object | None = None, q_sp: Any = None) -> int:
        """`steps` physics steps from physics tick `tick` tracking one setpoint per vehicle; returns the tick
        after. `air` (fleet.weather.FleetAir): the wind advanced at each step's start, drag in the RK4. `q_sp`:
        the setpoint as a quaternion (rotorcraft.quat_ned of the angles) if the caller has it."""
        p_ = self.prm
        loops = self.loops
        if loops is None:
            u1 = np.clip(thrust_norm, 0.0, 1.0) * p_.max_thrust_n
        elif q_sp is None:
            q_sp = rc.quat_ned(phi_d, th_d, psi_d, np)  # the setpoint as the companion sends it
        drag = self._drag and air is not None
        for _ in range(steps):
            if loops is not None:
                u = loops.tick(tick, self.s, self.landed, q_sp, thrust_norm)  # U1..U4
                self.bu = self._b * u[1:]  # b1 U2, b2 U3, b3 U4 in one call
                self.u1 = u[0]
                self.f = u[0] * p_.inv_m
            elif tick % self.inner_every == 0:
                self._inner(u1, phi_d, th_d, psi_d)
            wind = None
            if air is not None:
                air.advance(tick * self.dt, self.dt, self.s)  # type: ignore[attr-defined]
                if drag:
                    w = air.wind_nwu  # type: ignore[attr-defined]
                    wind = (w[0], w[1], w[2], p_.k_lin, p_.c_xy, p_.c_dz)
            if self.landed.any():
                self._step_with_ground(wind)
            else:
                self._rk4(wind)
                touched = self.s[Z] <= 0.0
                if touched.any():
                    self._ground(touched)
            tick += 1
        return tick

    def _step_with_ground(self, wind: tuple | None) -> None:
        """A step where some vehicle rests on the ground: it stays (level, at rest) while its thrust's vertical
        part is at most m g; the others integrate (simlink/physics/plant.py `_integrate`)."""
        s0 = self.s
        resting = self.landed & rests(self.u1, s0[PHI], s0[THETA], self.prm.mass_g, np)
        self.landed = resting.copy()
        self._rk4(wind)
        if resting.any():
            self.s[:, resting] = _on_ground(s0[:, resting])
        touched = (self.s[Z] <= 0.0) & ~resting
        if touched.any():
            self._ground(touched)

    def _ground(self, touched: np.ndarray) -> None:
        self.landed = self.landed | touched
        self.s[:, touched] = _on_ground(self.s[:, touched])

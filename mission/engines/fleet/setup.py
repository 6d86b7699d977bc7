"""What the fleet flies, built from the same builders as batch and the full stack (mission/spec/build.py's companion
configs, mission/spec/simbuild.py's vehicle configs), so a parameter cannot mean one thing here and another there:
every per-vehicle number as an array over the fleet (one float when every vehicle shares it).

Inner loops: a fleet flies one inner loop ("ideal", "px4" or "ardupilot") with one set of the autopilot's
parameters and rotors (the loops' functions take them as scalars; `loop_key` groups a sweep's jobs so); PX4's
loop on PX4 vehicles, ArduCopter's on ArduCopter vehicles. The companion flies the thrust model its dialect gives
it: through the hover parameter the vehicle reports (MPC_THR_HOVER, MOT_THST_HOVER: float32 on the wire) with an
autopilot's own loop, the mission's model with the ideal loop (no such parameter), or the hover thrust its
estimator learns in flight (fleet/hover.py). The fleet begins at the start at rest, so it refuses a hover
parameter that would move a vehicle in batch's hold before the start (away from the plant's true hover in the air,
not below it on the ground, where the hold would lift it a hair), and ground spawns on ArduCopter's loop."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from companion.control.rendezvous import LognParams, UnicycleGains
from companion.control.translation import TranslationGains, VehicleModel
from companion.core import CompanionConfig
from mission.engines.fleet.plant import ApLoops, InnerLoops, PlantParams, Px4Loops, uniform
from mission.spec.build import companion_config
from mission.spec.schema import Mission, MissionError, inner_loop_of
from mission.spec.simbuild import vehicle_configs
from simlink.endpoint.vehicle import VehicleConfig
from simlink.physics.motors import hover_command
from simlink.physics.rotorcraft import ApRotorcraft, Px4Rotorcraft

MIN_START_S = 0.5  # the fleet begins at the mission start with every vehicle armed and holding (batch: ~0.12 s)


@dataclass
class FleetSetup:
    """The fleet's missions and every vehicle's configuration, missions contiguous."""

    missions: list[Mission]
    protocols: list[bool]
    companions: list[CompanionConfig]
    vehicles: list[VehicleConfig]
    sizes: np.ndarray  # vehicles per mission
    period_s: float
    steps_per_tick: int
    inner_every: int
    dt: float
    start_s: float
    inner_loop: str = "ideal"  # every vehicle's ("ideal", "px4", "ardupilot")

    def per_vehicle(self, f) -> np.ndarray:  # noqa: ANN001 - f: CompanionConfig | VehicleConfig -> float
        return np.array([f(c) for c in self.companions], dtype=float)


def check(m: Mission) -> None:
    """What the fleet does not model; a MissionError naming the field."""
    if m.land_after_s is not None:
        raise MissionError("mission.land_after_s: the fleet engine does not land (use --engine batch)")
    for v in m.vehicles:
        if v.autopilot != "px4" and inner_loop_of(m, v) != v.autopilot:
            raise MissionError(f"vehicles: the fleet engine flies PX4 vehicles only, or ArduCopter vehicles on its "
                               f"own inner loop (UAV {v.id}: {v.autopilot} on inner loop {inner_loop_of(m, v)!r}; "
                               f"use --engine batch)")
    loops = {inner_loop_of(m, v) for v in m.vehicles}
    if len(loops) > 1:
        raise MissionError(f"vehicles: the fleet engine flies one inner loop for every vehicle, got "
                           f"{', '.join(sorted(loops))} (use --engine batch)")
    ground = [v.id for v in m.vehicles if v.start_m[2] <= 0.0]
    if ground and "ardupilot" in loops:
        raise MissionError(f"vehicles: the fleet engine does not fly ArduCopter's loop from the ground (UAVs "
                           f"{', '.join(map(str, ground))} spawn at z = 0: batch's rotors spin up in the hold "
                           f"before the start, the fleet's arm at the start; use --engine batch)")
    if ground and "px4" in loops and dict(m.px4_params).get("MPC_THR_HOVER") is None:
        raise MissionError(f"vehicles: the fleet engine flies PX4's loop from the ground only with "
                           f"inner_loop.px4.MPC_THR_HOVER below the plant's true hover (UAVs "
                           f"{', '.join(map(str, ground))} spawn at z = 0; at the true hover batch's hold lifts "
                           f"them a hair off the ground before the start, which the fleet, beginning at the start "
                           f"at rest, does not fly; use --engine batch)")
    if "px4" in loops and "MPC_THR_HOVER" in dict(m.px4_params):
        cfg = vehicle_configs(m)[0]
        true = hover_command(cfg.rotors, cfg.airframe.mass_kg, cfg.airframe.g_mps2, cfg.px4_params.THR_MDL_FAC)
        told = dict(m.px4_params)["MPC_THR_HOVER"]
        for v in m.vehicles:  # the fleet begins at the start at rest: batch's hold before it must be at rest too
            if (v.start_m[2] > 0.0 and abs(told - true) > 1e-6) or (v.start_m[2] <= 0.0 and told > true - 1e-6):
                raise MissionError(f"inner_loop.px4.MPC_THR_HOVER: {told:g} away from the plant's true hover "
                                   f"({true:.4f}) moves UAV {v.id} in the hold before the start, "
                                   f"{'in the air' if v.start_m[2] > 0.0 else 'off the ground'}, which the fleet "
                                   f"engine does not fly (it begins at the start at rest; use --engine batch, or "
                                   f"start on the ground with a hover parameter below the true hover)")
    if m.start_after_ready_s is not None:  # the start_after_ready_s rule: batch flies the agreement
        raise MissionError("mission.start_after_ready_s: the fleet engine starts at start_s (use --engine batch)")
    if m.start_s < MIN_START_S:
        raise MissionError(f"mission.start_s: the fleet engine needs >= {MIN_START_S} s (arming), got {m.start_s}")


def build(missions: list[Mission], protocols: list[bool]) -> FleetSetup:
    """The fleet of `missions` (each flown with its protocol flag); rates and start time must agree."""
    if not missions:
        raise ValueError("a fleet needs at least one mission")
    m0 = missions[0]
    for m in missions:
        check(m)
        if m.rates != m0.rates or m.start_s != m0.start_s:
            raise ValueError("one fleet flies missions of one clock: same [rates] and start_s")
        if loop_key(m) != loop_key(m0):
            raise ValueError("one fleet flies one inner loop with one set of its parameters and rotors")
    companions, vehicles = [], []
    for m, protocol in zip(missions, protocols):
        companions += [companion_config(m, v.id, protocol=protocol, lockstep=True) for v in m.vehicles]
        vehicles += vehicle_configs(m)
    r = m0.rates
    steps = max(1, round(r.physics_hz / r.control_hz))
    return FleetSetup(missions, protocols, companions, vehicles, np.array([len(m.vehicles) for m in missions]),
                      1.0 / r.control_hz, steps, max(1, round(r.physics_hz / r.attitude_hz)), 1.0 / r.physics_hz,
                      m0.start_s, vehicles[0].inner_loop)


def loop_key(m: Mission) -> tuple:
    """What the missions of one fleet must share of their inner loop: the loop, and with an autopilot's own loop
    its parameters set by name and the rotors."""
    loops = tuple(sorted({inner_loop_of(m, v) for v in m.vehicles}))
    return loops if loops == ("ideal",) else (loops, m.px4_params, m.ap_params, m.rotors)


def inner_loops(fs: FleetSetup, state: np.ndarray, landed: np.ndarray) -> InnerLoops | None:
    """The autopilots' own inner loops of every vehicle, armed at `state` (None: the ideal loop)."""
    vs = fs.vehicles
    rate = 1.0 / fs.dt
    if fs.inner_loop == "px4":
        return Px4Loops(lambda i: Px4Rotorcraft(vs[i].px4_params, vs[i].rotors, vs[i].airframe, rate), state, landed)
    if fs.inner_loop == "ardupilot":
        return ApLoops(lambda i: ApRotorcraft(vs[i].ap_params, vs[i].rotors, vs[i].airframe, rate), state, landed)
    return None


def hover_parameter(v: VehicleConfig) -> float | None:
    """The hover command the vehicle reports to the companion (as its PARAM_VALUE carries it: float32), None with
    the ideal loop (the companion flies the mission's model)."""
    if v.inner_loop == "px4":
        return float(np.float32(v.px4_params.MPC_THR_HOVER))
    if v.inner_loop == "ardupilot":
        return float(np.float32(v.ap_params.MOT_THST_HOVER))
    return None


def plant_params(fs: FleetSetup) -> PlantParams:
    """The simulator's model of every vehicle (simlink.dynamics.Model, simlink/physics/plant.py Air)."""
    vs = fs.vehicles
    coef = np.array([v.airframe.coefficients for v in vs])  # a1..a5, b1..b3
    mass = np.array([v.airframe.mass_kg for v in vs])
    g = np.array([v.airframe.g_mps2 for v in vs])
    k_lin = np.array([v.drag.k_lin_per_s for v in vs])
    c_xy = np.array([v.drag.quad_xy_n_per_mps2 for v in vs]) / mass
    c_dz = np.array([v.drag.quad_z_n_per_mps2 - v.drag.quad_xy_n_per_mps2 for v in vs]) / mass
    return PlantParams(
        *(uniform(coef[:, i]) for i in range(8)), omega_r=uniform([v.airframe.omega_r_radps for v in vs]),
        inv_m=uniform(1.0 / mass), mass_g=uniform(mass * g), g=uniform(g),
        k1=uniform([v.attitude_gains.k1 for v in vs]), k2=uniform([v.attitude_gains.k2 for v in vs]),
        max_thrust_n=uniform([v.airframe.max_thrust_n for v in vs]), k_lin=uniform(k_lin), c_xy=uniform(c_xy),
        c_dz=uniform(c_dz))


def translation(fs: FleetSetup) -> tuple[TranslationGains, VehicleModel]:
    """Every companion's translational gains and model (companion.translation's types, one value or one per
    vehicle in each field)."""
    cs = fs.companions
    u = lambda f: uniform([f(c) for c in cs])  # noqa: E731
    t = lambda c: c.translation  # noqa: E731
    gains = TranslationGains(altitude_poles=(u(lambda c: t(c).altitude_poles[0]), u(lambda c: t(c).altitude_poles[1])),
                             xy_poles=(u(lambda c: t(c).xy_poles[0]), u(lambda c: t(c).xy_poles[1])),
                             max_tilt_rad=u(lambda c: t(c).max_tilt_rad),
                             observer_pole_radps=u(lambda c: t(c).observer_pole_radps),
                             thrust_max=u(lambda c: t(c).thrust_max), tilt_mode=u(lambda c: t(c).tilt_mode))
    hovers = [hover_parameter(v) for v in fs.vehicles]  # the dialects' thrust model (companion/vehicle/dialect.py)
    max_thrust = [c.model.max_thrust_n if h is None else c.model.mass_kg * c.model.g_mps2 / h
                  for c, h in zip(cs, hovers)]
    model = VehicleModel(u(lambda c: c.model.mass_kg), u(lambda c: c.model.g_mps2), uniform(max_thrust))
    return gains, model


def unicycle(fs: FleetSetup) -> UnicycleGains:
    cs = fs.companions
    return UnicycleGains(uniform([c.unicycle.k1 for c in cs]), uniform([c.unicycle.k2 for c in cs]),
                         uniform([c.unicycle.k3 for c in cs]))


def logn(fs: FleetSetup) -> LognParams:
    cs = fs.companions
    return LognParams(uniform([c.logn.c for c in cs]), uniform([c.logn.k_min for c in cs]),
                      uniform([c.logn.k_max for c in cs]), uniform([c.logn.cos2_min for c in cs]),
                      uniform([c.logn.rho_min_m for c in cs]), aging=False)


def select(params: Any, keep: np.ndarray) -> Any:
    """Frozen parameters (one value or one per vehicle in each field, tuples of them too) of the vehicles `keep`."""
    def pick(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v[keep]
        return tuple(pick(x) for x in v) if isinstance(v, tuple) else v

    return replace(params, **{f.name: pick(getattr(params, f.name)) for f in fields(params)})


def heading(c: CompanionConfig) -> float:
    """The initial heading, nan for "at the goal"."""
    return math.nan if c.heading_rad is None else c.heading_rad

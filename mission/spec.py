"""Mission files: TOML read into validated, frozen dataclasses. The paper scenario is embedded as the default.

Every problem is reported as one `MissionError` line naming the field (`vehicles[1].altitude_m: ...`).
Frames: the paper's (x north, y west, z up), as in the article.
"""

from __future__ import annotations

import math
import random
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from simlink.dynamics import Airframe  # one airframe type for the mission and the simulator

DEFAULT_MISSION = "paper.toml"


class MissionError(ValueError):
    """A mission file problem, phrased as one line: `field: problem` (control characters that came from the
    user's file are escaped, so the message never spans lines)."""

    def __init__(self, message: str) -> None:
        super().__init__("".join(c if c.isprintable() else repr(c)[1:-1] for c in message))


def _quoted(key: object) -> str:
    """A user-given key as it appears in an error: bare if it is a plain name, else its repr."""
    return key if isinstance(key, str) and key.isidentifier() else repr(key)


@dataclass(frozen=True)
class VehicleSpec:
    id: int
    start_m: tuple[float, float, float]
    altitude_m: float
    heading_deg: float | None  # None: pointing at the goal


@dataclass(frozen=True)
class Gains:
    attitude_poles: tuple[float, float] = (10.0, 15.0)
    altitude_poles: tuple[float, float] = (2.0, 3.0)
    xy_poles: tuple[float, float] = (2.0, 2.0)
    max_tilt_deg: float = 30.0
    k1: float = 0.2
    k2: float = 1.0
    k3: float = 1.0


@dataclass(frozen=True)
class Rates:
    physics_hz: float = 1000.0
    attitude_hz: float = 500.0
    control_hz: float = 50.0


@dataclass(frozen=True)
class Mission:
    name: str
    vehicles: tuple[VehicleSpec, ...]
    goal_xy_m: tuple[float, float] = (0.0, 0.0)
    start_s: float = 2.0
    time_limit_s: float = 90.0
    radii_m: tuple[float, ...] = (1.0, 0.5, 0.1)
    land_after_s: float | None = None
    out_dir: str = "runs/latest"
    clock: str = "lockstep"
    speedup: float = 1.0
    rates: Rates = field(default_factory=Rates)
    airframe: Airframe = field(default_factory=Airframe)
    gains: Gains = field(default_factory=Gains)
    protocol: bool = True
    law: str = "logn"
    logn_c: float = 5.0
    logn_k_min: float = 0.5
    logn_k_max: float = 1.6
    logn_aging: bool = True
    peer_timeout_s: float = 1.0
    vehicle_base_port: int = 0
    peer_base_port: int = 0
    key_file: str | None = None  # MAVLink 2 signing on every link when set

    @property
    def ids(self) -> list[int]:
        return [v.id for v in self.vehicles]


# ------------------------------------------------------------------ checking helpers
def _table(d: Any, path: str, allowed: set[str]) -> dict:
    if not isinstance(d, dict):
        raise MissionError(f"{path}: must be a table, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed, key=str)
    if unknown:
        raise MissionError(f"{path}.{_quoted(unknown[0])}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return d


def _num(d: dict, key: str, path: str, default: Any, lo: float | None = None, hi: float | None = None,
         strict_lo: bool = False) -> float:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MissionError(f"{path}.{key}: must be a finite number, got {v!r}")
    if lo is not None and (v < lo or (strict_lo and v == lo)):
        raise MissionError(f"{path}.{key}: must be {'>' if strict_lo else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise MissionError(f"{path}.{key}: must be <= {hi}, got {v!r}")
    return float(v)


def _int(d: dict, key: str, path: str, default: int, lo: int, hi: int) -> int:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise MissionError(f"{path}.{key}: must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _vec(d: dict, key: str, path: str, n: int, default: Any = None, positive: bool = False) -> tuple:
    if key not in d:
        if default is None:
            raise MissionError(f"{path}.{key}: missing (a list of {n} numbers)")
        return default
    v = d[key]
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise MissionError(f"{path}.{key}: must be a list of {n} finite numbers, got {v!r}")
    if positive and not all(x > 0 for x in v):
        raise MissionError(f"{path}.{key}: every value must be > 0, got {v!r}")
    return tuple(float(x) for x in v)


def _bool(d: dict, key: str, path: str, default: bool) -> bool:
    if key not in d:
        return default
    if not isinstance(d[key], bool):
        raise MissionError(f"{path}.{key}: must be true or false, got {d[key]!r}")
    return d[key]


def _str(d: dict, key: str, path: str, default: str, choices: tuple[str, ...] | None = None) -> str:
    if key not in d:
        return default
    v = d[key]
    if not isinstance(v, str) or (choices and v not in choices):
        want = f"one of {', '.join(choices)}" if choices else "a string"
        raise MissionError(f"{path}.{key}: must be {want}, got {v!r}")
    return v


# ----------------------------------------------------------------------- parsing
def parse(doc: dict, source: str = "mission") -> Mission:
    """Validate a TOML document and build the Mission."""
    _table(doc, source, {"mission", "clock", "rates", "airframe", "gains", "rendezvous", "ports", "vehicles",
                         "security"})
    sec = _table(doc.get("security", {}), "security", {"key_file"})
    m = _table(doc.get("mission", {}), "mission",
               {"name", "goal_xy_m", "start_s", "time_limit_s", "radii_m", "land_after_s", "out_dir"})
    c = _table(doc.get("clock", {}), "clock", {"mode", "speedup"})
    r = _table(doc.get("rates", {}), "rates", {"physics_hz", "attitude_hz", "control_hz"})
    a = _table(doc.get("airframe", {}), "airframe", set(Airframe.__dataclass_fields__))
    g = _table(doc.get("gains", {}), "gains", set(Gains.__dataclass_fields__))
    z = _table(doc.get("rendezvous", {}), "rendezvous", {"protocol", "law", "peer_timeout_s", "logn_c", "logn_k_min",
                                                             "logn_k_max", "logn_aging"})
    p = _table(doc.get("ports", {}), "ports", {"vehicle_base", "peer_base"})

    radii = m.get("radii_m", [1.0, 0.5, 0.1])
    if (not isinstance(radii, list) or not radii
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0
                       for x in radii)):
        raise MissionError(f"mission.radii_m: must be a non-empty list of positive numbers, got {radii!r}")
    land = _num(m, "land_after_s", "mission", -1.0)
    rates = Rates(
        physics_hz=_num(r, "physics_hz", "rates", 1000.0, 1.0, 100000.0, strict_lo=True),
        attitude_hz=_num(r, "attitude_hz", "rates", 500.0, 1.0, 100000.0),
        control_hz=_num(r, "control_hz", "rates", 50.0, 1.0, 1000.0),
    )
    if rates.attitude_hz > rates.physics_hz:
        raise MissionError(f"rates.attitude_hz: must be <= rates.physics_hz ({rates.physics_hz}), "
                           f"got {rates.attitude_hz}")
    if rates.control_hz > rates.attitude_hz:
        raise MissionError(f"rates.control_hz: must be <= rates.attitude_hz ({rates.attitude_hz}), "
                           f"got {rates.control_hz}")
    if abs(rates.physics_hz / rates.control_hz - round(rates.physics_hz / rates.control_hz)) > 1e-9:
        raise MissionError(f"rates.control_hz: must divide rates.physics_hz ({rates.physics_hz}), "
                           f"got {rates.control_hz}")
    # every airframe parameter is overridable; Jr, Omega_r may be 0 and max_thrust_n = 0 means 2 m g
    may_be_zero = {"jr_kgm2", "omega_r_radps", "max_thrust_n"}
    airframe = Airframe(**{k: _num(a, k, "airframe", Airframe.__dataclass_fields__[k].default, 0.0,
                                   strict_lo=k not in may_be_zero)
                           for k in Airframe.__dataclass_fields__})
    gains = Gains(
        attitude_poles=_vec(g, "attitude_poles", "gains", 2, Gains.attitude_poles, positive=True),
        altitude_poles=_vec(g, "altitude_poles", "gains", 2, Gains.altitude_poles, positive=True),
        xy_poles=_vec(g, "xy_poles", "gains", 2, Gains.xy_poles, positive=True),
        max_tilt_deg=_num(g, "max_tilt_deg", "gains", 30.0, 0.0, 80.0, strict_lo=True),
        k1=_num(g, "k1", "gains", 0.2, 0.0, strict_lo=True),
        k2=_num(g, "k2", "gains", 1.0, 0.0, strict_lo=True),
        k3=_num(g, "k3", "gains", 1.0, 0.0, strict_lo=True),
    )

    raw_v = doc.get("vehicles")
    if not isinstance(raw_v, list) or not raw_v:
        raise MissionError("vehicles: missing; give at least one [[vehicles]] table")
    vehicles = []
    for i, v in enumerate(raw_v):
        path = f"vehicles[{i}]"
        _table(v, path, {"id", "start_m", "altitude_m", "heading_deg"})
        if "id" not in v:
            raise MissionError(f"{path}.id: missing (system id 1..250)")
        vid = _int(v, "id", path, 0, 1, 250)
        start = _vec(v, "start_m", path, 3)
        if start[2] < 0:
            raise MissionError(f"{path}.start_m: altitude (third value) must be >= 0, got {start[2]}")
        alt = _num(v, "altitude_m", path, None, 0.0, 1000.0, strict_lo=True)
        if alt is None:
            raise MissionError(f"{path}.altitude_m: missing (the assigned altitude, m)")
        hd = v.get("heading_deg", "goal")
        if hd == "goal":
            heading = None
        else:
            heading = _num(v, "heading_deg", path, 0.0, -360.0, 360.0)
        vehicles.append(VehicleSpec(vid, start, alt, heading))
    ids = [v.id for v in vehicles]
    for i, vid in enumerate(ids):
        if vid in ids[:i]:
            raise MissionError(f"vehicles[{i}].id: {vid} is used twice; ids must be unique")
    k_min = _num(z, "logn_k_min", "rendezvous", 0.5, 0.0, 100.0, strict_lo=True)
    k_max = _num(z, "logn_k_max", "rendezvous", 1.6, 0.0, 100.0, strict_lo=True)
    if k_max < k_min:
        raise MissionError(f"rendezvous.logn_k_max: must be >= logn_k_min ({k_min}), got {k_max}")
    vbase = _int(p, "vehicle_base", "ports", 0, 0, 65535)
    pbase = _int(p, "peer_base", "ports", 0, 0, 65535)
    n = len(vehicles)
    if vbase and pbase and (vbase < pbase + n and pbase < vbase + n):
        raise MissionError(f"ports.peer_base: ports {pbase}..{pbase + n - 1} collide with "
                           f"ports.vehicle_base {vbase}..{vbase + n - 1}")
    if vbase + n > 65536 or pbase + n > 65536:
        raise MissionError("ports: base + number of vehicles exceeds 65535")
    return Mission(
        name=_str(m, "name", "mission", "mission"),
        vehicles=tuple(vehicles),
        goal_xy_m=_vec(m, "goal_xy_m", "mission", 2, (0.0, 0.0)),
        start_s=_num(m, "start_s", "mission", 2.0, 0.0, 3600.0),
        time_limit_s=_num(m, "time_limit_s", "mission", 90.0, 0.0, 86400.0, strict_lo=True),
        radii_m=tuple(sorted((float(x) for x in radii), reverse=True)),
        land_after_s=None if land < 0 else land,
        out_dir=_str(m, "out_dir", "mission", "runs/latest"),
        clock=_str(c, "mode", "clock", "lockstep", ("lockstep", "realtime")),
        speedup=_num(c, "speedup", "clock", 1.0, 0.0, 1000.0, strict_lo=True),
        rates=rates,
        airframe=airframe,
        gains=gains,
        protocol=_bool(z, "protocol", "rendezvous", True),
        law=_str(z, "law", "rendezvous", "logn", ("paper", "logn")),
        logn_c=_num(z, "logn_c", "rendezvous", 5.0, 0.0, 1000.0, strict_lo=True),
        logn_k_min=k_min,
        logn_k_max=k_max,
        logn_aging=_bool(z, "logn_aging", "rendezvous", True),
        peer_timeout_s=_num(z, "peer_timeout_s", "rendezvous", 1.0, 0.0, 3600.0, strict_lo=True),
        vehicle_base_port=vbase,
        peer_base_port=pbase,
        key_file=_str(sec, "key_file", "security", "") or None,
    )


def load(path: str | Path | None = None) -> Mission:
    """Read a mission file (None: the embedded paper scenario). Raises MissionError with one line."""
    if path is None:
        text = resources.files("mission").joinpath(DEFAULT_MISSION).read_text()
        source = "paper.toml (embedded)"
    else:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise MissionError(f"{p}: cannot read: {exc.strerror}") from None
        source = str(p)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{source}: invalid TOML: {exc}") from None
    try:
        m = parse(doc, source)
    except MissionError as exc:
        raise MissionError(f"{source}: {exc}") from None
    if m.key_file and path is not None and not Path(m.key_file).is_absolute():
        m = replace(m, key_file=str((Path(path).parent / m.key_file).resolve()))  # relative to the mission file
    return m


def random_mission(base: Mission, n: int, seed: int) -> Mission:
    """N vehicles at seeded random places 10-25 m from the goal, distinct altitudes 1.0, 1.5, 2.0, ..."""
    rng = random.Random(seed)
    gx, gy = base.goal_xy_m
    vehicles = []
    for i in range(n):
        r = rng.uniform(10.0, 25.0)
        a = rng.uniform(-math.pi, math.pi)
        z0 = rng.uniform(0.1, 3.0)
        vehicles.append(VehicleSpec(i + 1, (gx + r * math.cos(a), gy + r * math.sin(a), z0), 1.0 + 0.5 * i, None))
    return replace(base, name=f"random-n{n}-s{seed}", vehicles=tuple(vehicles))


def to_toml(m: Mission) -> str:
    """Serialise a Mission back to TOML (so companions read exactly what the launcher used)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(float(v)) if isinstance(v, float) else str(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(type(v))

    lines = ["[mission]", f"name = {val(m.name)}", f"goal_xy_m = {val(m.goal_xy_m)}", f"start_s = {val(m.start_s)}",
             f"time_limit_s = {val(m.time_limit_s)}", f"radii_m = {val(m.radii_m)}",
             f"land_after_s = {val(-1.0 if m.land_after_s is None else m.land_after_s)}",
             f"out_dir = {val(m.out_dir)}", "", "[clock]", f"mode = {val(m.clock)}", f"speedup = {val(m.speedup)}",
             "", "[rates]"]
    lines += [f"{k} = {val(getattr(m.rates, k))}" for k in Rates.__dataclass_fields__]
    lines += ["", "[airframe]"] + [f"{k} = {val(getattr(m.airframe, k))}" for k in Airframe.__dataclass_fields__]
    lines += ["", "[gains]"] + [f"{k} = {val(getattr(m.gains, k))}" for k in Gains.__dataclass_fields__]
    lines += ["", "[rendezvous]", f"protocol = {val(m.protocol)}", f"law = {val(m.law)}",
              f"logn_c = {val(m.logn_c)}", f"logn_k_min = {val(m.logn_k_min)}", f"logn_k_max = {val(m.logn_k_max)}",
              f"logn_aging = {val(m.logn_aging)}",
              f"peer_timeout_s = {val(m.peer_timeout_s)}", "", "[ports]",
              f"vehicle_base = {m.vehicle_base_port}", f"peer_base = {m.peer_base_port}"]
    if m.key_file:
        lines += ["", "[security]", f"key_file = {val(m.key_file)}"]
    for v in m.vehicles:
        lines += ["", "[[vehicles]]", f"id = {v.id}", f"start_m = {val(v.start_m)}",
                  f"altitude_m = {val(v.altitude_m)}",
                  f"heading_deg = {val('goal' if v.heading_deg is None else v.heading_deg)}"]
    return "\n".join(lines) + "\n"

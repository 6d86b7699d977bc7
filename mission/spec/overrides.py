"""Changes to a mission by name, one definition for `rendezvous run`'s flags and the Python API's overrides.

Two kinds, applied in this order:

- the flags of `rendezvous run` (`RUN_OPTIONS`), with their meaning there: `uavs` (N seeded random vehicles, placed
  by `seed`, default 1), `seed` (also seeds the weather, [environment] seed, as a sweep job's seed does), `clock`
  ([clock] mode), `law`, `protocol`, `speedup`, `time_limit_s`, `wind` ("SPEED@DIR": [environment] wind_mps and
  wind_dir_deg), `turbulence`, `sensors` (the [sensors] preset), `inner_loop` ([airframe] inner_loop for every
  vehicle: "ideal", "px4" or "ardupilot", each vehicle's own cleared; a vehicle whose autopilot does not fly it is
  one line);
- any other mission-file key by its name in the file (every key name is unique across the tables: `radii_m`,
  `start_s`, `goal_xy_m`, `wind_mps`, `k1`, `logn_c`, `mass_kg`, `peer_timeout_s`, ...; `vehicles` = a list of
  [[vehicles]] tables), written into the mission's TOML and read back, so each is checked by the rule the file
  would be (one MissionError line naming the field).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from typing import Any

from mission.spec.schema import (
    INNER_LOOPS,
    PARAM_TABLES,
    SENSOR_PRESETS,
    TABLES,
    TURBULENCE_LEVELS,
    Mission,
    MissionError,
    check_inner_loops,
    parse,
    random_mission,
    table_keys,
    to_toml,
)

# the `rendezvous run` flag of each run option (its name in error lines from the command line)
RUN_OPTIONS = {"uavs": "--uavs", "seed": "--seed", "clock": "--clock", "law": "--law", "protocol": "--no-protocol",
               "speedup": "--speedup", "time_limit_s": "--time-limit", "wind": "--wind",
               "turbulence": "--turbulence", "sensors": "--sensors", "inner_loop": "--inner-loop"}
CLOCKS = ("lockstep", "realtime")
LAWS = ("paper", "logn")


def parse_wind(text: str, label: str = "--wind") -> tuple[float, float]:
    """`SPEED@DIR` as (m/s, deg FROM, clockwise from north). Raises MissionError with one line."""
    speed, sep, direction = text.partition("@")
    try:
        v, d = float(speed), float(direction)
    except ValueError:
        v = d = math.nan
    if not sep or not (math.isfinite(v) and math.isfinite(d)):
        raise MissionError(f"{label} {text!r}: expected SPEED@DIR (m/s @ deg the wind blows from), e.g. 6@270")
    if not 0.0 <= v <= 100.0 or not -360.0 <= d <= 360.0:
        raise MissionError(f"{label} {text!r}: speed must be in [0, 100] m/s and direction in [-360, 360] deg")
    return v, d


def mission_keys() -> dict[str, str]:
    """Every mission-file key name -> its table ("vehicles" -> the [[vehicles]] list)."""
    out = {k.name: t for t in (*TABLES, *PARAM_TABLES) for k in table_keys(t)}
    out["vehicles"] = "vehicles"
    return out


def apply(m: Mission, *, flags: bool = False, uavs: int | None = None, seed: int | None = None,
          clock: str | None = None, law: str | None = None, protocol: bool | None = None,
          speedup: float | None = None, time_limit_s: float | None = None, wind: str | None = None,
          turbulence: str | None = None, sensors: str | None = None, inner_loop: str | None = None,
          **keys: Any) -> Mission:
    """`m` with the run options (None: unchanged) and then the mission-file `keys` applied. `flags`: name the
    command-line flag in errors (`--time-limit`), else the keyword (`time_limit_s`). Raises MissionError."""
    def name(option: str) -> str:
        return RUN_OPTIONS[option] if flags else option

    if uavs is not None:
        if isinstance(uavs, bool) or not isinstance(uavs, int) or not 2 <= uavs <= 250:
            raise MissionError(f"{name('uavs')}: must be in [2, 250], got {uavs}")
        m = random_mission(m, uavs, 1 if seed is None else seed)
    if seed is not None:  # as a sweep job's seed (mission.sweep.spec.job_mission): the same mission
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise MissionError(f"{name('seed')}: must be an integer, got {seed!r}")
        m = replace(m, environment=replace(m.environment, seed=seed))
    if clock is not None:
        if clock not in CLOCKS:
            raise MissionError(f"{name('clock')}: must be one of {', '.join(CLOCKS)}, got {clock!r}")
        m = replace(m, clock=clock)
    if law is not None:
        if law not in LAWS:
            raise MissionError(f"{name('law')}: must be one of {', '.join(LAWS)}, got {law!r}")
        m = replace(m, law=law)
    if protocol is not None:
        m = replace(m, protocol=bool(protocol))
    if speedup is not None:
        if not speedup > 0:
            raise MissionError(f"{name('speedup')}: must be > 0, got {speedup}")
        m = replace(m, speedup=float(speedup))
    if time_limit_s is not None:
        if not time_limit_s > 0:
            raise MissionError(f"{name('time_limit_s')}: must be > 0, got {time_limit_s}")
        m = replace(m, time_limit_s=float(time_limit_s))
    env, sens = m.environment, m.sensors
    if wind is not None:
        speed, direction = parse_wind(wind, name("wind"))
        env = replace(env, wind_mps=speed, wind_dir_deg=direction)
    if turbulence is not None:
        if turbulence not in TURBULENCE_LEVELS:
            raise MissionError(f"{name('turbulence')}: must be one of {', '.join(TURBULENCE_LEVELS)}, "
                               f"got {turbulence!r}")
        env = replace(env, turbulence=turbulence)
    if sensors is not None:
        if sensors not in SENSOR_PRESETS:
            raise MissionError(f"{name('sensors')}: must be one of {', '.join(SENSOR_PRESETS)}, got {sensors!r}")
        sens = replace(sens, preset=sensors)
    m = replace(m, environment=env, sensors=sens)
    if inner_loop is not None:
        m = with_inner_loop(m, inner_loop, name("inner_loop"))
    return apply_keys(m, keys) if keys else m


def with_inner_loop(m: Mission, loop: str, label: str = "inner_loop") -> Mission:
    """`m` with every vehicle flying inner loop `loop` (the [airframe] key set, each vehicle's own cleared).
    Raises MissionError with one line: an unknown loop, or a vehicle whose autopilot does not fly it."""
    if loop not in INNER_LOOPS:
        raise MissionError(f"{label}: must be one of {', '.join(INNER_LOOPS)}, got {loop!r}")
    for v in m.vehicles:
        if loop != "ideal" and v.autopilot != loop:
            raise MissionError(f"{label} {loop}: vehicle {v.id} flies autopilot {v.autopilot!r}, whose personality "
                               f"does not run {loop}'s inner loop (use ideal, or {v.autopilot} for it)")
    m = replace(m, inner_loop=loop, vehicles=tuple(replace(v, inner_loop=None) for v in m.vehicles))
    check_inner_loops(m)
    return m


def apply_keys(m: Mission, keys: dict[str, Any]) -> Mission:
    """Mission-file keys by name over `m` (through its TOML: each checked by its rule). Raises MissionError."""
    tables = mission_keys()
    doc = tomllib.loads(to_toml(m))
    for key, value in keys.items():
        table = tables.get(key)
        if table is None:
            raise MissionError(f"{key}: not a run option ({', '.join(RUN_OPTIONS)}) nor a mission-file key "
                               f"(see mission/spec/paper.toml)")
        value = _plain(value)
        if table == "vehicles":
            doc["vehicles"] = value
        else:
            doc.setdefault(table, {})[key] = value
    return parse(doc, "overrides")


def _plain(v: Any) -> Any:
    """A value as TOML holds it: tuples as lists, recursively."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v

"""What a sweep flies: a base mission and its axes, from a sweep file (TOML) or the command line, as a list of jobs.

A job is a plain function of its parameters (`PARAMS`: law, protocol, uavs, seed, wind, turbulence, sensors, peer
link impairment, time limit; None = the base mission's own value; and `OPTIONAL_PARAMS`, the inner loop, only in a
sweep that has that axis or whose base mission flies an autopilot's own loop, so other sweeps' tables are as
before) and of the base mission, which travels with it as TOML text, so a worker on another host needs no file.
Jobs are numbered in a fixed order (the grid's product in the order its axes are written, the random draws
innermost); random draws come from the sweep's seed and the draw's index alone, never from a worker: the same sweep
is the same list of jobs everywhere.

    [sweep]
    mission = "mission.toml"   # the base mission, relative to this file (default: the paper scenario)
    engine = "batch"           # batch | stack | fleet (default stack, like the command line)
    seed = 7                   # seeds the [random] draws (default 0)

    [base.mission]             # [base.TABLE]: any mission-file keys applied over the base mission
    time_limit_s = 60.0

    [grid]                     # every combination, in this order
    law = ["paper", "logn"]
    protocol = [true, false]
    seed = "1-5"               # seeds also take "1-20" / "1,3,7"

    [random]                   # `count` seeded draws for every grid cell (the same draws in each cell)
    count = 20
    wind_mps = { uniform = [0.0, 8.0] }
    wind_dir_deg = { uniform = [0.0, 360.0] }
    turbulence = ["none", "light"]     # a list: one of these, equally likely
    uavs = { int = [2, 6] }            # an integer in [lo, hi]

`inner_loop` (grid or random: "ideal", "px4", "ardupilot") sets every vehicle's inner loop, as `run --inner-loop`
does (a vehicle whose autopilot does not fly it makes that job an error row).
"""

from __future__ import annotations

import itertools
import random
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from mission.net.impair import Impairment, parse_impairment
from mission.spec.overrides import parse_wind, with_inner_loop
from mission.spec.schema import (
    DEFAULT_MISSION,
    INNER_LOOPS,
    SENSOR_PRESETS,
    TURBULENCE_LEVELS,
    Mission,
    MissionError,
    parse,
    random_mission,
)

PARAMS = ("law", "protocol", "uavs", "seed", "wind_mps", "wind_dir_deg", "turbulence", "sensors", "impair",
          "time_limit_s")
OPTIONAL_PARAMS = ("inner_loop",)  # a job's and a row's only when the sweep has them (`uses_inner_loop`)


def parse_seeds(text: str) -> list[int]:
    """'1-20', '1,3,7' or '1-5,9' -> sorted unique seeds."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise MissionError(f"--seeds: expected e.g. 1-20 or 1,3,7, got {text!r}") from None
        if hi < lo:
            raise MissionError(f"--seeds: empty range {part!r}")
        out.update(range(lo, hi + 1))
    if not out:
        raise MissionError("--seeds: no seed given")
    return sorted(out)


def _number(lo: float, hi: float, strict_lo: bool = False) -> Callable[[Any], float]:
    def check(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi or (strict_lo and v == lo):
            raise ValueError(f"must be a number in {'(' if strict_lo else '['}{lo:g}, {hi:g}], got {v!r}")
        return float(v)
    return check


def _integer(lo: int, hi: int) -> Callable[[Any], int]:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"must be an integer in [{lo}, {hi}], got {v!r}")
        return v
    return check


def _one_of(*choices: Any) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if v not in choices or isinstance(v, bool) != isinstance(choices[0], bool):
            raise ValueError(f"expected one of {', '.join(map(str, choices))}, got {v!r}")
        return v
    return check


def _impair(v: Any) -> str:
    """A peer-link impairment 'loss=0.3,delay=100ms' ('peers:' optional); '' or 'none' = ideal links."""
    if not isinstance(v, str):
        raise ValueError(f"expected e.g. 'loss=0.3,delay=100ms' or 'none', got {v!r}")
    text = v.strip().removeprefix("peers:")
    if text in ("", "none"):
        return ""
    if text.startswith("vehicle:"):
        raise ValueError("the sweep impairs the peer link only (peers:...)")
    parse_impairment("peers:" + text)
    return text


CHECKS: dict[str, Callable[[Any], Any]] = {
    "law": _one_of("paper", "logn"), "protocol": _one_of(True, False), "uavs": _integer(2, 250),
    "seed": _integer(0, 2**31 - 1), "wind_mps": _number(0.0, 100.0), "wind_dir_deg": _number(-360.0, 360.0),
    "turbulence": _one_of(*TURBULENCE_LEVELS), "sensors": _one_of(*SENSOR_PRESETS), "impair": _impair,
    "time_limit_s": _number(0.0, 86400.0, strict_lo=True), "inner_loop": _one_of(*INNER_LOOPS)}


def check_param(name: str, value: Any, where: str) -> Any:
    """One parameter value, checked and normalised; a MissionError naming `where` otherwise."""
    if name not in CHECKS:
        raise MissionError(f"{where}: unknown parameter (known: {', '.join(PARAMS + OPTIONAL_PARAMS)}, and wind = "
                           "'SPEED@DIR')")
    try:
        return CHECKS[name](value)
    except ValueError as exc:
        raise MissionError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class Job:
    """One job of a sweep: its number (the table's key), a readable name, and its parameters."""

    job: int
    name: str
    params: dict[str, Any]  # every name of PARAMS; None = the base mission's value


@dataclass(frozen=True)
class SweepDef:
    """A sweep before expansion: the base mission, fixed parameters, grid axes, random draws."""

    base: Mission
    grid: list[tuple[str, list[Any]]]  # (parameter, values) in product order; values may be dicts (wind)
    fixed: dict[str, Any]
    random_count: int = 0
    random_axes: tuple[tuple[str, Any], ...] = ()  # (parameter, {"uniform": [lo, hi]} | {"int": ...} | [choices])
    seed: int = 0
    engine: str | None = None
    source: str = "command line"

    @property
    def cell_axes(self) -> list[str]:
        """What a summary cell is keyed by: law and protocol, and every other grid axis with more than one value
        but the seed (seeds, like random draws, are the population of a cell)."""
        out = ["law", "protocol"]
        for name, values in self.grid:
            if len(values) > 1:
                for p in (values[0] if isinstance(values[0], dict) else {name: None}):
                    if p != "seed" and p not in out:
                        out.append(p)
        return out


def _draw(rng: random.Random, spec: Any) -> Any:
    if isinstance(spec, list):
        return spec[rng.randrange(len(spec))]
    (kind, (lo, hi)), = spec.items()
    return rng.uniform(lo, hi) if kind == "uniform" else rng.randint(lo, hi)


def draws(d: SweepDef) -> list[dict[str, Any]]:
    """The random draws: draw k from its own generator seeded by (sweep seed, k), parameters in file order."""
    out = []
    for k in range(d.random_count):
        rng = random.Random(f"rendezvous-sweep:{d.seed}:{k}")
        out.append({name: check_param(name, _draw(rng, spec), f"random.{name}") for name, spec in d.random_axes})
    return out


def expand(d: SweepDef) -> list[Job]:
    """Every job of the sweep, numbered in order: the grid's product, then the draws innermost."""
    jobs = []
    cells = itertools.product(*[values for _, values in d.grid])
    for cell, draw in itertools.product(cells, draws(d) or [{}]):
        params: dict[str, Any] = dict.fromkeys(PARAMS)
        params.update(d.fixed)
        for (name, _), value in zip(d.grid, cell):
            params.update(value if isinstance(value, dict) else {name: value})
        params.update(draw)
        k = len(jobs)
        law = params["law"] or d.base.law
        proto = params["protocol"] if params["protocol"] is not None else d.base.protocol
        seed = f"_s{params['seed']}" if params["seed"] is not None else ""
        jobs.append(Job(k, f"{k:04d}_{law}_{'p' if proto else 'np'}{seed}", params))
    return jobs


def resolved(base: Mission, params: dict[str, Any]) -> dict[str, Any]:
    """A job's parameters as its row shows them: None replaced by the base mission's value (seed stays None); the
    inner loop too when the sweep has it (`uses_inner_loop`)."""
    env = base.environment
    own = {"law": base.law, "protocol": base.protocol, "uavs": len(base.vehicles), "wind_mps": env.wind_mps,
           "wind_dir_deg": env.wind_dir_deg, "turbulence": env.turbulence, "sensors": base.sensors.preset,
           "impair": "", "time_limit_s": base.time_limit_s, "seed": None, "inner_loop": _base_inner_loop(base)}
    names = PARAMS + OPTIONAL_PARAMS if uses_inner_loop(base, params) else PARAMS
    return {p: own[p] if params.get(p) is None else params[p] for p in names}


def uses_inner_loop(base: Mission, params: dict[str, Any]) -> bool:
    """Does a job's row show the inner loop (its column, its metrics)? With the axis, or a base mission that flies
    anything but the ideal loop."""
    return "inner_loop" in params or _base_inner_loop(base) != "ideal"


def _base_inner_loop(base: Mission) -> str:
    """The base mission's inner loop as a row shows it: the [airframe] one, or "mixed" when vehicles set their own."""
    loops = {v.inner_loop or base.inner_loop for v in base.vehicles}
    return loops.pop() if len(loops) == 1 else "mixed"


def job_mission(base_toml: str, params: dict[str, Any]) -> Mission:
    """The mission a job flies (lockstep): the base, `uavs` random vehicles placed by `seed` (1 if none), the
    seed also seeding the weather, then the law, protocol, weather and time limit."""
    m = parse(tomllib.loads(base_toml))
    p = params
    if p["uavs"] is not None:
        m = random_mission(m, p["uavs"], p["seed"] if p["seed"] is not None else 1)
    env, sensors = m.environment, m.sensors
    if p["seed"] is not None:
        env = replace(env, seed=p["seed"])
    for name in ("wind_mps", "wind_dir_deg", "turbulence"):
        if p[name] is not None:
            env = replace(env, **{name: p[name]})
    if p["sensors"] is not None:
        sensors = replace(sensors, preset=p["sensors"])
    m = replace(m, clock="lockstep", environment=env, sensors=sensors, law=p["law"] or m.law,
                protocol=m.protocol if p["protocol"] is None else p["protocol"],
                time_limit_s=p["time_limit_s"] or m.time_limit_s)
    if p.get("inner_loop") is not None:
        m = with_inner_loop(m, p["inner_loop"])
    return m


def job_impairment(params: dict[str, Any]) -> Impairment | None:
    """The job's peer-link impairment (None: ideal links)."""
    return parse_impairment("peers:" + params["impair"])[1] if params["impair"] else None


# ------------------------------------------------------------------------------------ sweep files
def _merge(into: dict, over: dict) -> dict:
    """`over`'s tables merged key by key into `into` (a list, e.g. [[vehicles]], replaces)."""
    out = dict(into)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _axis_values(name: str, raw: Any, where: str) -> list[Any]:
    """One [grid] axis: a non-empty list (seed also "1-20"), each value checked; wind "S@D" sets both wind keys."""
    if name == "seed" and isinstance(raw, str):
        return parse_seeds(raw)
    if not isinstance(raw, list) or not raw:
        raise MissionError(f"{where}: must be a non-empty list of values, got {raw!r}")
    if name == "wind":
        return [wind_params(v, f"{where}[{i}]") for i, v in enumerate(raw)]
    return [check_param(name, v, f"{where}[{i}]") for i, v in enumerate(raw)]


def wind_params(text: Any, where: str) -> dict[str, float]:
    """'6@270' as {wind_mps, wind_dir_deg} (m/s blowing FROM deg clockwise from north)."""
    if not isinstance(text, str):
        raise MissionError(f"{where}: expected 'SPEED@DIR', e.g. '6@270', got {text!r}")
    try:
        speed, direction = parse_wind(text)
    except MissionError as exc:
        raise MissionError(f"{where}: {exc}") from None
    return {"wind_mps": speed, "wind_dir_deg": direction}


def _random_axis(name: str, spec: Any, where: str) -> Any:
    """One [random] parameter: a list (a choice), {uniform = [lo, hi]} or {int = [lo, hi]}; bounds checked."""
    if isinstance(spec, list) and spec:
        return [check_param(name, v, f"{where}[{i}]") for i, v in enumerate(spec)]
    if isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in ("uniform", "int"):
        kind, bounds = next(iter(spec.items()))
        ok = isinstance(bounds, list) and len(bounds) == 2 and all(
            isinstance(b, int if kind == "int" else (int, float)) and not isinstance(b, bool) for b in bounds)
        if not ok or bounds[1] < bounds[0]:
            raise MissionError(f"{where}.{kind}: must be [lo, hi] with lo <= hi, got {bounds!r}")
        for b in bounds:
            check_param(name, b if kind == "int" else float(b), f"{where}.{kind}")
        return {kind: bounds}
    raise MissionError(f"{where}: expected a list of choices, {{uniform = [lo, hi]}} or {{int = [lo, hi]}}, "
                       f"got {spec!r}")


def _table(doc: dict, key: str, source: str) -> dict:
    v = doc.get(key, {})
    if not isinstance(v, dict):
        raise MissionError(f"{source}: {key}: must be a table")
    return v


def is_sweep_file(path: Path) -> bool:
    """A TOML file with a [sweep] table (else it is a mission file, the base of a command-line sweep)."""
    try:
        return "sweep" in tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False  # the mission loader reports it


def load_sweep(path: Path) -> SweepDef:
    """A sweep file, checked: every problem one MissionError line naming the field."""
    source = str(path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as exc:
        raise MissionError(f"{source}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{source}: invalid TOML: {exc}") from None
    unknown = sorted(set(doc) - {"sweep", "base", "grid", "random"})
    if unknown:
        raise MissionError(f"{source}: {unknown[0]}: unknown table (allowed: sweep, base, grid, random)")
    sw, base_over = _table(doc, "sweep", source), _table(doc, "base", source)
    grid_raw, rand_raw = _table(doc, "grid", source), _table(doc, "random", source)
    bad = sorted(set(sw) - {"mission", "engine", "seed"})
    if bad:
        raise MissionError(f"{source}: sweep.{bad[0]}: unknown key (allowed: engine, mission, seed)")
    mission = sw.get("mission")
    if mission is None:
        base_text, base_source = resources.files("mission.spec").joinpath(DEFAULT_MISSION).read_text(), DEFAULT_MISSION
    elif isinstance(mission, str):
        mpath = path.parent / mission
        try:
            base_text, base_source = mpath.read_text(), str(mpath)
        except OSError as exc:
            raise MissionError(f"{source}: sweep.mission: cannot read {mpath}: {exc.strerror}") from None
    else:
        raise MissionError(f"{source}: sweep.mission: must be a file name, got {mission!r}")
    try:
        base = parse(_merge(tomllib.loads(base_text), base_over), f"{base_source} + [base]")
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{base_source}: invalid TOML: {exc}") from None
    except MissionError as exc:
        raise MissionError(f"{source}: base: {exc}") from None
    seed = sw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise MissionError(f"{source}: sweep.seed: must be an integer, got {seed!r}")
    engine = sw.get("engine")
    if engine is not None and not isinstance(engine, str):
        raise MissionError(f"{source}: sweep.engine: must be a name, got {engine!r}")
    grid = [(name, _axis_values(name, raw, f"{source}: grid.{name}")) for name, raw in grid_raw.items()]
    count = rand_raw.get("count", 0 if not rand_raw else None)
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise MissionError(f"{source}: random.count: must be an integer >= 0, got {count!r}")
    axes = tuple((name, _random_axis(name, spec, f"{source}: random.{name}"))
                 for name, spec in rand_raw.items() if name != "count")
    names = [p for name, values in grid for p in (values[0] if isinstance(values[0], dict) else {name: 0})]
    for name, _ in axes:
        if name in names:
            raise MissionError(f"{source}: random.{name}: also a [grid] axis; give it in one of them")
    return SweepDef(base=base, grid=grid, fixed={}, random_count=count, random_axes=axes, seed=seed,
                    engine=engine, source=source)

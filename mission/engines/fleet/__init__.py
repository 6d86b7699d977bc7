"""The fleet engine: many missions stepped together as numpy arrays, for studies (`fly_fleet(jobs)`).

The vehicle axis is every vehicle of every mission: the plant (simlink/physics/dynamics.py's eq 2 with drag,
RK4 at the physics rate, simlink/physics/attitude.py's inner loop, ground contact), the weather
(simlink/environment/weather.py's steady wind, gusts and Dryden turbulence; sensors.py's estimator errors), the
companion's translational loop with its disturbance observer (companion/control/translation.py), the distance
filter (companion/control/filters.py), the unicycle and both laws with logn's dK_r/dt
(companion/control/rendezvous.py, companion/control/flight.py), and no protocol. No MAVLink: the distances a
companion would send its peers are exchanged in memory with batch's lockstep timing (engine.py says which
tick's). Modules: `plant` (the state and the integrator of many vehicles), `laws` (the peers' means per
mission), `control` (the observer's and the filter's state), `weather` (wind bookkeeping and sensors), `setup`
(the configs, from mission/spec/build.py and mission/spec/simbuild.py), `engine` (the loop, traces, metrics).

One implementation. Every law, the translational controller, the observer, the filters, eq 2, eqs 25-27, the
wind's and the sensors' formulas are written once, against an array namespace (companion/control/arrays.py): the
flight code and the simulator call them with `SCALAR` on floats (the same bits as before, and no dearer: a
companion tick runs 4.5 % fewer instructions than the separate scalar code did with logn and the observer, 7.5 %
fewer with the paper law, callgrind), the fleet with numpy on its arrays; the fleet adopts the simulator's state
layout and the companion's parameter types (floats, or one value per vehicle). The simulator keeps its
hand-inlined RK4 and inner loop as the measured hot path (simlink/physics/attitude.py `fly_attitude`), the only
second writing of eqs 2 and 25-27. What this package adds is structure: the vehicles of a mission as contiguous
groups (the peers' means), which vehicles recompute their cached Dryden terms or redraw their sensor error
(simlink/environment/sensors.py's error model; `weather.FleetSensors` keeps the delay line as a ring of ticks),
the fleet's RK4 over (12, N) arrays, its traces and metrics.
tests/test_fleet_laws.py runs each shared function with numpy and with SCALAR on random inputs reaching every
branch (it pins the namespace and the fleet's structure), and tests/test_fleet.py flies the same missions in fleet
and batch (arrival within 1 ms, positions within 1 cm; measured: at most 4.7e-7 s and 2.4e-6 m, the float32
rounding of the MAVLink fields batch has and the fleet has not).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build, check, loop_key
from mission.spec.schema import Mission

CHUNK_VEHICLES = 1024  # vehicles per fleet: past ~500 numpy's per-call cost is amortised; bounds the trace memory


class Job(Protocol):
    """What `fly_fleet` needs of a job (mission/sweep/engine.py's SweepJob has it)."""

    def mission(self) -> Mission: ...

    def impairment(self) -> Any: ...


def fly_missions(missions: Sequence[Mission], protocols: Sequence[bool]) -> list[dict]:
    """Fly missions as one fleet (same [rates] and start_s); one metrics dict per mission, in order."""
    return Fleet(build(list(missions), list(protocols))).run()


def _fly_chunk(chunk: list[tuple[int, Mission]]) -> list[dict | BaseException]:
    """One fleet's rows; if the fleet cannot be built (one mission's configuration fails, e.g. its key file),
    each mission alone, so only the failing ones become errors (one bad job must not stop the sweep)."""
    try:
        return list(fly_missions([m for _, m in chunk], [m.protocol for _, m in chunk]))
    except Exception:  # noqa: BLE001 - isolated below, mission by mission
        pass
    out: list[dict | BaseException] = []
    for _, m in chunk:
        try:
            out += fly_missions([m], [m.protocol])
        except Exception as exc:  # noqa: BLE001 - the job's result
            out.append(exc)
    return out


def fly_fleet(jobs: Sequence[Job], chunk_vehicles: int = CHUNK_VEHICLES) -> list[dict | BaseException]:
    """The sweep engine (mission/sweep/engine.py): per job, in job order, its metrics (the keys of batch's
    metrics.json, clock "fleet") or the exception that stopped it (the mission cannot be built, or asks for
    what the fleet does not model: landing, link impairment, an ArduCopter vehicle on the ideal loop, a start
    before 0.5 s, a hover parameter that would move a vehicle in the hold before the start).

    Jobs are flown in fleets of up to `chunk_vehicles` vehicles, grouped by clock ([rates], start_s) and inner
    loop (setup.loop_key: the loop, its parameters and rotors); a
    mission's metrics do not depend on its fleet mates (tests/test_fleet.py). `wall_time_s` of a row is its
    fleet's wall time divided by the fleet's missions (what one mission cost)."""
    results: list[dict | BaseException | None] = [None] * len(jobs)
    groups: dict[tuple, list[tuple[int, Mission]]] = {}
    for i, job in enumerate(jobs):
        try:
            m = job.mission()
            check(m)
            imp = job.impairment()
            if imp is not None and imp.active:
                raise ValueError("the fleet engine has ideal peer links only (impaired jobs: --engine batch)")
        except Exception as exc:  # noqa: BLE001 - the job's result
            results[i] = exc
            continue
        groups.setdefault((m.rates, m.start_s, loop_key(m)), []).append((i, m))
    for members in groups.values():
        start = 0
        while start < len(members):
            end, size = start, 0
            while end < len(members) and (end == start or size + len(members[end][1].vehicles) <= chunk_vehicles):
                size += len(members[end][1].vehicles)
                end += 1
            chunk = members[start:end]
            for (i, _m), res in zip(chunk, _fly_chunk(chunk)):
                results[i] = res
            start = end
    return [r for r in results if r is not None]

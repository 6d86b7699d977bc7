"""The default test run's real-time flights, flown at once: the by-hand recipe (tests/test_by_hand.py), `run
--clock realtime` at 1x (tests/test_run.py), an impaired vehicle link at x2 (tests/test_fuzz.py) and
`bench/soak.py --quick` (tests/test_soak.py).

Each of them spends its wall time waiting for the wall clock (29 s, 31 s, 15 s and ~45 s of it; together they
keep about one of this machine's two cores busy), so flown one after the other they are ~125 s of a run that does
little; flown side by side, ~45 s. `fly_all` starts them in threads (each one a few child processes) and
returns when all have ended; nothing else of the test run runs meanwhile, so they share the machine with one
another only. The first test that asks for them (the session fixture `realtime_flights`) waits for all of them;
the others read theirs. What each test asserts stays in its own module.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from conftest import free_udp_port, wait_json

REPO = Path(__file__).resolve().parent.parent
PY = [sys.executable, "-m", "mission.cli"]
SOAK = REPO / "bench" / "soak.py"
EVENT = re.compile(r"^t=\s*(?P<t>[-\d.]+) s\s+v(?P<id>\d+) (?P<text>.*)$")
Events = list[tuple[float, int, str]]  # (vehicle time s, vehicle id, text) of each event line a companion printed


def events_of(path: Path) -> Events:
    """The event lines a companion printed to `path`."""
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        m = EVENT.match(line)
        if m:
            out.append((float(m["t"]), int(m["id"]), m["text"]))
    return out


def stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM each by PID (in the order given), SIGKILL a straggler."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def fly_by_hand(tmp: Path) -> tuple[dict[int, Events], str]:
    """README's by-hand recipe: `sitl --vehicles 2` and one `companion --id i` per UAV, each its own process,
    every flag at its default but the ports; until both companions have arrived (at most 90 s). Returns each
    companion's events and the simulator's log."""
    ports_file = tmp / "sitl_ports.json"
    procs: list[subprocess.Popen] = []
    outs = [tmp / f"companion_v{i + 1}.out" for i in range(2)]
    try:
        with open(tmp / "sitl.log", "wb") as log:
            sim = subprocess.Popen([*PY, "sitl", "--vehicles", "2", "--local-port", "0", "--base-port", "0",
                                    "--gcs-port", "0", "--ports-file", str(ports_file)], stdout=log, stderr=log,
                                   stdin=subprocess.DEVNULL)
        procs.append(sim)
        vehicles = [v["port"] for v in wait_json(ports_file, sim)["vehicles"]]
        peers = [free_udp_port(), free_udp_port()]
        while peers[1] == peers[0]:
            peers[1] = free_udp_port()
        for i in range(2):
            with open(outs[i], "wb") as out, open(tmp / f"companion_v{i + 1}.err", "wb") as err:
                procs.insert(0, subprocess.Popen(
                    [*PY, "companion", "--vehicle", f"udpout://127.0.0.1:{vehicles[i]}", "--id", str(i + 1),
                     "--listen", f"127.0.0.1:{peers[i]}", "--peers", f"127.0.0.1:{peers[1 - i]}"],
                    stdout=out, stderr=err, stdin=subprocess.DEVNULL))
        deadline = time.monotonic() + 90.0  # the flight is 29 s of real time from the start
        while time.monotonic() < deadline and any(p.poll() is None for p in procs):
            if all(any("arrived" in e[2] for e in events_of(o)) for o in outs):
                break
            time.sleep(0.2)
    finally:
        stop(procs)  # companions first
    return {i + 1: events_of(outs[i]) for i in range(2)}, (tmp / "sitl.log").read_text()


def fly_realtime_run(tmp: Path) -> tuple[subprocess.CompletedProcess, Path]:
    """`rendezvous run --clock realtime --law paper` at 1x (about 31 s): its process and its run directory."""
    out = tmp / "rt"
    proc = subprocess.run([*PY, "run", "--clock", "realtime", "--law", "paper", "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=200)
    return proc, out


def fly_impaired_vehicle_link(tmp: Path) -> tuple[subprocess.CompletedProcess, Path]:
    """`rendezvous run --clock realtime --speedup 2` with every vehicle link impaired both ways (loss, delay, jitter,
    duplication; tests/test_fuzz.py): its process and its run directory."""
    out = tmp / "v"
    proc = subprocess.run([*PY, "run", "--quiet", "--clock", "realtime", "--speedup", "2", "--out", str(out),
                           "--impair", "vehicle:loss=0.05,delay=10ms,jitter=3ms,dup=0.02,seed=3"],
                          capture_output=True, text=True, timeout=200)
    return proc, out


def fly_quick_soak(tmp: Path) -> tuple[dict, str, int]:
    """`python bench/soak.py --quick`: its results file, its output, its exit code."""
    out = tmp / "soak.json"
    proc = subprocess.run([sys.executable, str(SOAK), "--quick", "--json", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert out.exists(), proc.stdout + proc.stderr
    return json.loads(out.read_text()), proc.stdout + proc.stderr, proc.returncode


FLIGHTS: dict[str, Callable[[Path], Any]] = {"by_hand": fly_by_hand, "realtime_run": fly_realtime_run,
                                             "impaired_vehicle_link": fly_impaired_vehicle_link,
                                             "quick_soak": fly_quick_soak}


class Flown:
    """What `fly_all` flew: `get(name)` returns a flight's result or raises what it raised."""

    def __init__(self, results: dict[str, tuple[Any, BaseException | None]]) -> None:
        self._results = results

    def get(self, name: str) -> Any:
        value, error = self._results[name]
        if error is not None:
            raise error
        return value


def fly_all(tmp: Path) -> Flown:
    """The flights side by side, each in its own directory under `tmp`; returns once all have ended."""
    def attempt(name: str) -> tuple[Any, BaseException | None]:
        d = tmp / name
        d.mkdir(parents=True, exist_ok=True)
        try:
            return FLIGHTS[name](d), None
        except BaseException as e:  # noqa: BLE001 - re-raised in the test that reads it
            return None, e

    with ThreadPoolExecutor(len(FLIGHTS)) as pool:
        futures = {name: pool.submit(attempt, name) for name in FLIGHTS}
        return Flown({name: f.result() for name, f in futures.items()})

"""Shared test helpers: an in-memory ground station codec and a `rendezvous sitl` subprocess launcher."""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.configuration import set_hypothesis_home_dir
from pymavlink.dialects.v20 import common as mavlink2

from companion.frames import quat_from_euler

REPO = Path(__file__).resolve().parent.parent

# Hypothesis: on CI (CI=true) every run draws the same examples (derandomized: CI never fails at random, and a
# failure replays exactly with the same command); elsewhere examples are random and a failure prints the
# `@reproduce_failure` blob and the seed to replay it (`pytest --hypothesis-seed=N`). No example database in
# the checkout either way: CI keeps none, a developer's (and hypothesis's caches) live in the user cache directory.
set_hypothesis_home_dir(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rendezvous-hypothesis")
settings.register_profile("ci", derandomize=True, database=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


class Gcs:
    """Encodes frames as a ground station would (default MAVSDK's ids 245/190) and decodes replies."""

    def __init__(self, system_id: int = 245, component_id: int = 190) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)

    def frame(self, msg: Any) -> bytes:
        """One MAVLink 2 frame, advancing the sequence number."""
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def command(self, command: int, *params: float, target: int = 1, component: int = 1) -> bytes:
        """COMMAND_LONG with up to 7 params (unused ones NaN, as MAVSDK sends them)."""
        p = list(params) + [math.nan] * (7 - len(params))
        return self.frame(self.mav.command_long_encode(target, component, command, 0, *p))

    def setpoint(
        self,
        roll: float = 0.0,
        pitch: float = 0.0,
        yaw: float = 0.0,
        thrust: float = 0.5,
        time_ms: int = 0,
        mask: int = 0x07,
        target: int = 1,
        q: tuple[float, float, float, float] | None = None,
    ) -> bytes:
        """SET_ATTITUDE_TARGET from NED/FRD roll, pitch, yaw [rad] (or an explicit quaternion) and thrust."""
        quat = q if q is not None else quat_from_euler(roll, pitch, yaw)
        return self.frame(
            self.mav.set_attitude_target_encode(time_ms, target, 1, mask, quat, 0.0, 0.0, 0.0, thrust)
        )

    @staticmethod
    def parse(data: bytes) -> list[Any]:
        """Every valid message in a datagram."""
        rx = mavlink2.MAVLink(None)
        rx.robust_parsing = True
        return [m for m in (rx.parse_buffer(data) or []) if not isinstance(m, mavlink2.MAVLink_bad_data)]


@pytest.fixture
def gcs() -> Gcs:
    """A fresh ground-station codec."""
    return Gcs()


def wait_json(path: Path, proc: subprocess.Popen, timeout_s: float = 20.0) -> dict:
    """The JSON a child process writes (e.g. its bound ports), waiting at most `timeout_s`; fails if it dies."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return json.loads(path.read_text())
        assert proc.poll() is None, f"process died before writing {path.name}"
        time.sleep(0.02)
    raise AssertionError(f"{path} not written")


def wait_for_frames(proc: subprocess.Popen, tlog: Path, frames: int, timeout_s: float = 60.0,
                    poll_s: float = 0.2) -> None:
    """Until `tlog` holds more than `frames` records (a run's flight is under way, not merely launched), `proc`
    ends, or `timeout_s` passes: bounded, and the caller's next step tells which happened."""
    from companion.link.tlog import read_tlog

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if tlog.exists() and len(read_tlog(tlog)[0]) > frames:
            return
        time.sleep(poll_s)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (bind 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class SitlProcess:
    """A running `rendezvous sitl` and the ports it bound."""

    proc: subprocess.Popen
    ports: list[int]
    info: dict


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM the process by PID, then SIGKILL it if it lingers."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[Callable[..., SitlProcess]]:
    """Factory: start `rendezvous sitl` on ephemeral ports with extra CLI args; stopped by PID at teardown."""
    procs: list[subprocess.Popen] = []

    def start(*args: str, timeout_s: float = 10.0) -> SitlProcess:
        ports_file = tmp_path / f"ports{len(procs)}.json"
        argv = [
            sys.executable,
            "-m",
            "mission.cli",
            "sitl",
            "--local-port",
            "0",
            "--gcs-port",
            "0",
            "--ports-file",
            str(ports_file),
        ]
        if "--base-port" not in args:
            argv += ["--base-port", "0"]
        argv += list(args)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        err_path = tmp_path / f"sitl{len(procs)}.err"
        with open(err_path, "wb") as err:
            proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err)
        procs.append(proc)
        deadline = time.monotonic() + timeout_s
        while not ports_file.exists():
            if proc.poll() is not None:
                raise RuntimeError(f"sitl exited with {proc.returncode}: {err_path.read_text()}")
            if time.monotonic() > deadline:
                raise TimeoutError("sitl did not write its ports file")
            time.sleep(0.02)
        info = json.loads(ports_file.read_text())
        return SitlProcess(proc, [v["port"] for v in info["vehicles"]], info)

    yield start
    for p in procs:
        _stop(p)


# metrics.json keys that depend on where the launcher stopped the processes (a race by design): the same run's
# metrics agree on everything else
# (the inner loop's metrics only when no UAV arrived: their window then ends with the samples)
TAIL_DEPENDENT = ("wall_time_s", "sim_time_s", "final_altitude_m", "time_at_tilt_limit_s", "plots", "min_separation",
                  "attitude_error_rms_deg", "max_tilt_deg", "motor_saturation_fraction")


def assert_clean_lockstep(metrics: dict) -> None:
    """Fail loudly if any bounded lockstep wait fired: such a run (a starved process on a loaded machine) is not
    the deterministic run, so its numbers must not be compared with a reference or another run."""
    counts = metrics.get("lockstep_timeouts")
    assert counts is not None, "metrics.json has no lockstep_timeouts (written by an older version?)"
    fired = {k: n for k, n in counts.items() if n}
    assert not fired, (f"bounded lockstep waits fired {fired} (simulator: stepped without a setpoint; peer_wait: "
                       "a companion stopped waiting for a peer): not the reproducible run, numbers not compared")


def utc_ms(v: Any) -> int:
    """UTC [ms] of simulated vehicle `v`'s now (its epoch + simulation time): the stamp a peer flying on the same
    clock puts on its distance (companions stamp peers in UTC, companion/clock.py)."""
    return v.telemetry.utc_epoch_us // 1000 + round(v.time_s * 1000)


def mission_ms(stamp_ms: int, epoch_utc_ms: int = 1_767_225_600_000) -> int:
    """A companion frame's 32-bit UTC stamp as mission time [ms] (UTC - the epoch, by default the lockstep one:
    companion.clock.SIM_EPOCH_UTC_MS), i.e. simulation time in a lockstep run."""
    from companion.clock import unwrap_ms

    return unwrap_ms(stamp_ms, epoch_utc_ms) - epoch_utc_ms


# ------------------------------------------------------------------------------------------------ shared flights
# Flights more than one test module reads, each flown once per session (`rendezvous run` in lockstep and the batch
# engine are deterministic, so a test reading a shared flight sees what its own would have flown). A test that
# alters a run's files works on a copy (test_replay.copy_run); nothing writes into a shared run directory.
PAPER_COMPARE = ("--compare", "--law", "paper")  # the paper law with the no-protocol baseline; not --quiet: its
# stderr carries both halves' live progress (tests/test_cli_runs.py)
LOGN = ("--law", "logn", "--quiet")  # the embedded paper mission with its default law
SHORT = ("--time-limit", "3", "--quiet")  # the default mission stopped 3 s after the start (exit 1: time limit)
N4 = ("--uavs", "4", "--seed", "1", "--time-limit", "3", "--quiet")  # 4 random UAVs, stopped at 3 s (exit 1)


@dataclass(frozen=True)
class Flight:
    """One `rendezvous run ARGS --out OUT` of the session: where it wrote, its exit code and what it printed."""

    out: Path
    returncode: int
    stdout: str
    stderr: str

    def metrics(self, sub: str = "") -> dict:
        """metrics.json of the run (of its `sub` directory, e.g. "protocol" of a --compare run): a fresh dict."""
        return json.loads((self.out / sub / "metrics.json").read_text())

    def expect(self, code: int = 0) -> Flight:
        """The flight, once its exit code is `code` (else fail, showing its output)."""
        assert self.returncode == code, (self.returncode, self.stdout + self.stderr)
        return self


@pytest.fixture(scope="session")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Flight]:
    """Factory: `rendezvous run *args` flown once per session per (args, instance); instance > 0 flies the same
    arguments again, for a test comparing two runs of one mission. Read it; never write into its directory."""
    done: dict[tuple[tuple[str, ...], int], Flight] = {}

    def fly(*args: str, instance: int = 0, timeout_s: float = 400.0) -> Flight:
        if (args, instance) not in done:
            out = tmp_path_factory.mktemp("flight")
            proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", *args, "--out", str(out)],
                                  capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
                                  stdin=subprocess.DEVNULL)
            done[args, instance] = Flight(out, proc.returncode, proc.stdout, proc.stderr)
        return done[args, instance]

    return fly


@pytest.fixture(scope="session")
def batch_flight() -> Callable[..., tuple[Any, dict]]:
    """Factory: (the Batch, a copy of its metrics) of a mission flown once per session by the batch engine, per
    (mission, protocol); the Batch (its traces, cores) is shared: read it only."""
    from mission.engines.batch import Batch

    done: dict[tuple[Any, bool], tuple[Batch, dict]] = {}

    def fly(mission: Any, protocol: bool = True) -> tuple[Batch, dict]:
        if (mission, protocol) not in done:
            b = Batch(mission, protocol=protocol)
            done[mission, protocol] = b, b.run()
        b, metrics = done[mission, protocol]
        return b, copy.deepcopy(metrics)

    return fly


SMALL_SWEEP = ("--uavs", "3", "--seeds", "1-2", "--law", "paper,logn", "--compare")  # 8 jobs


@pytest.fixture(scope="session")
def small_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    """`sweep SMALL_SWEEP --batch --jobs 1 --keep`, flown once for the tests that read it (test_sweep, and
    test_fleet_sweep's fleet rows against it; batch jobs are deterministic: --jobs and --keep change where they
    run and what is kept, not a row); its output directory and the finished command."""
    out = tmp_path_factory.mktemp("sweep")
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sweep", *SMALL_SWEEP, "--batch", "--jobs", "1",
                           "--keep", "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=REPO,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc


@pytest.fixture(scope="session")
def realtime_flights(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The by-hand recipe, `run --clock realtime`, an impaired vehicle link at x2 and the quick soak, flown side by
    side once per session (tests/realtime.py: each waits on the wall clock, so together they take the longest
    one's time)."""
    import realtime

    return realtime.fly_all(tmp_path_factory.mktemp("realtime"))

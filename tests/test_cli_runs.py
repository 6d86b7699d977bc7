"""Every README promise about the `rendezvous` command line that no other test checks, through the CLI itself
(`python -m mission.cli ...` in a subprocess): `run --no-protocol`, `run --batch` (== the stack), `run MISSION.toml`,
`--uavs/--seed`, `--impair peers:`, `verify --tolerance`, `replay --from`, `keygen` and lax key files, the time-limit
exit code, the tilt and altitude fields of metrics.json, `heading_deg`, and the live progress lines.

Numbers come from lockstep runs (deterministic: checked clean with `assert_clean_lockstep` before any comparison);
every tolerance is stated next to the figure it was derived from (measured on this machine, or from the math).
Timeouts only decide when to give up; nothing here asserts a wall-clock duration.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import socket
import statistics
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import PAPER_COMPARE, Flight, assert_clean_lockstep, mission_ms
from harness import kill_if_running, rewrite_one_record, write_tlog

from companion.link.codec import Codec
from companion.link.keys import load_key
from companion.link.tlog import read_tlog, scan_tlog
from mission.analysis import metrics as mx
from mission.replay.stream import frame_header
from mission.spec.schema import load, random_mission
from mission.stack.launch import MONITOR_PERIOD_S

REPO = Path(__file__).resolve().parent.parent
TICK_MS = 20  # control period of every mission here (50 Hz)

# README, "Rendezvous laws" and `rendezvous run --law paper --compare`: arrival [s] per radius and UAV, spread [ms]
README_PROTOCOL = {"1": {"1": 16.336, "2": 16.361}, "0.5": {"1": 19.944, "2": 19.963},
                   "0.1": {"1": 28.202, "2": 28.212}}
README_PROTOCOL_SPREAD_MS = {"1": 24.7, "0.5": 18.9, "0.1": 10.1}
README_NO_PROTOCOL = {"1": {"1": 16.098, "2": 16.599}, "0.5": {"1": 19.691, "2": 20.215},
                      "0.1": {"1": 27.926, "2": 28.487}}
README_NO_PROTOCOL_SPREAD_MS = {"1": 500.3, "0.5": 524.4, "0.1": 560.9}
# a lockstep run is deterministic, so the only slack is the README's rounding: 3 decimals in s, 1 decimal in ms
ARRIVAL_ROUNDING_S = 0.0005 + 1e-9
SPREAD_ROUNDING_S = 0.00005 + 1e-9

USER_MISSION = """\
[mission]
name = "two-user"
goal_xy_m = [1.0, -2.0]
time_limit_s = 60.0

[[vehicles]]
id = 3
start_m = [13.0, 3.0, 0.5]
altitude_m = 2.0
heading_deg = 90.0

[[vehicles]]
id = 7
start_m = [-7.0, -14.0, 2.0]
altitude_m = 1.2
heading_deg = "goal"
"""


def cli(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """Run `rendezvous ARGS` (bounded) and capture its output."""
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    """The command succeeded (exit 0); otherwise fail showing its output."""
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def metrics(d: Path) -> dict:
    """A run directory's metrics.json."""
    return json.loads((d / "metrics.json").read_text())


def one_error_line(proc: subprocess.CompletedProcess, code: int = 2) -> str:
    """The command failed with `code` and said why in exactly one stderr line, without a traceback."""
    assert proc.returncode == code, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def positions(path: Path, vid: int) -> dict[int, tuple[float, float, float]]:
    """Vehicle `vid`'s positions (paper frame) by time_boot_ms, from a tlog holding its LOCAL_POSITION_NED."""
    tr = mx.Trace()
    mx.read_positions(path, vid, (0.0, 0.0), tr)
    return {round(t * 1000): p for t, p in zip(tr.t_s, tr.pos_m)}


# ------------------------------------------------------------------------------------------------ shared runs
@pytest.fixture(scope="module")
def compare_run(flight: Callable[..., Flight]) -> Flight:
    """`run --compare --law paper` (lockstep, not --quiet), the session's shared flight (tests/conftest.py): the
    paper law (`protocol/`) and its no-protocol baseline (`no_protocol/`), each the run `run --law paper` and
    `run --law paper --no-protocol` fly (the same Launcher in lockstep), with both halves' live progress."""
    return flight(*PAPER_COMPARE).expect(0)


@pytest.fixture(scope="module")
def paper_run(compare_run: Flight) -> Path:
    """`run --law paper` (protocol on, lockstep): the README's laws-table row."""
    return compare_run.out / "protocol"


@pytest.fixture(scope="module")
def no_protocol_run(compare_run: Flight) -> tuple[Path, Flight]:
    """`run --law paper --no-protocol`: its directory, and the run that printed it."""
    return compare_run.out / "no_protocol", compare_run


@pytest.fixture(scope="module")
def batch_runs(flight: Callable[..., Flight]) -> dict[bool, tuple[Path, Flight]]:
    """`run --batch --law paper`, with and without the protocol (session-shared: tests/test_api.py reads the
    first)."""
    return {protocol: (f.out, f) for protocol in (True, False)
            for f in [flight("--batch", "--law", "paper", *([] if protocol else ["--no-protocol"])).expect(0)]}


@pytest.fixture(scope="module")
def user_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A user's 2-UAV mission: ids 3 and 7, goal off the origin, own starts, altitudes and headings."""
    path = tmp_path_factory.mktemp("user") / "two.toml"
    path.write_text(USER_MISSION)
    return path


@pytest.fixture(scope="module")
def user_run(tmp_path_factory: pytest.TempPathFactory, user_file: Path) -> tuple[Path, subprocess.CompletedProcess]:
    """`run two.toml` on the full stack (the file's default law, logn)."""
    out = tmp_path_factory.mktemp("userrun")
    return out, ok(cli("run", str(user_file), "--quiet", "--out", str(out)))


# ----------------------------------------------------------------------------------------- run --no-protocol
def test_no_protocol_flies_k_equal_one_and_spreads_as_the_readme_says(no_protocol_run):
    """`run --no-protocol` (the baseline half of the shared --compare run; that `--no-protocol` alone writes
    straight into --out is checked on `run --batch --no-protocol`, the same variant code): metrics say protocol
    false, every K_r the companions report is exactly 1, and the arrivals are the README's baseline (560.9 ms
    spread at 0.1 m)."""
    out, run = no_protocol_run
    m = metrics(out)
    assert_clean_lockstep(m)
    assert (m["protocol"], m["law"], m["clock"], m["uavs"]) == (False, "paper", "lockstep", [1, 2])
    assert "paper (no protocol, law paper, lockstep)" in run.stdout
    for r, per_uav in README_NO_PROTOCOL.items():
        assert m["arrival_s"][r] == pytest.approx(per_uav, abs=ARRIVAL_ROUNDING_S)  # measured 27.926, 28.487 at 0.1
        assert m["spread_s"][r] == pytest.approx(README_NO_PROTOCOL_SPREAD_MS[r] / 1000, abs=SPREAD_ROUNDING_S)
    codec = Codec(255, 0)
    for vid in (1, 2):
        kr = [msg.value for _, f in read_tlog(out / f"companion_v{vid}_monitor.tlog")[0] for msg in codec.parse(f)
              if msg.get_type() == "NAMED_VALUE_FLOAT" and mx._name(msg) == "kr"]
        assert len(kr) > 1000 and set(kr) == {1.0}  # 26 s of flight at 50 Hz, K_r = 1 at every tick


_PROGRESS = re.compile(r"t=\s*(-?\d+\.\d\d)s((?:\s+rho\d+=\s*\d+\.\d\d(?: K\d+=\d+\.\d{3})?)*)\s*")
_CELL = re.compile(r"rho(\d+)=\s*(\d+\.\d\d)(?: K\d+=(\d+\.\d{3}))?")


def _progress_halves(stderr: str) -> list[list[str]]:
    """The live progress lines of a --compare run, one list per variant flown: each run's mission time only grows,
    so a time smaller than the line before's starts the next run's lines."""
    halves: list[list[str]] = [[]]
    last_t = -math.inf
    for ln in stderr.splitlines():
        match = _PROGRESS.fullmatch(ln)
        if not ln.startswith("t=") or match is None:
            assert not ln.startswith("t="), ln  # every progress line has the documented form
            continue
        t = float(match.group(1))
        if t < last_t:
            halves.append([])
        halves[-1].append(ln)
        last_t = t
    return halves


def test_run_without_quiet_prints_live_progress_t_rho_and_k(compare_run):
    """Live progress on stderr (not a tty: one line per update): `t=...s  rho1=... K1=...  rho2=... K2=...`, with
    the mission time, each UAV's distance as its log records it at that time, and K_r (1.000 without the protocol),
    for each variant the run flies (protocol first, then the baseline)."""
    halves = _progress_halves(compare_run.stderr)
    assert len(halves) == 2 and all(halves), compare_run.stderr
    for variant, lines in zip(("protocol", "no_protocol"), halves, strict=True):
        out = compare_run.out / variant
        truth = {vid: positions(out / f"sitl_v{vid}.tlog", vid) for vid in (1, 2)}
        times, flying = [], 0
        for ln in lines:
            match = _PROGRESS.fullmatch(ln)
            assert match is not None
            t = float(match.group(1))
            times.append(t)
            cells = _CELL.findall(match.group(2))
            if len(cells) == 2 and all(k for _, _, k in cells):
                flying += 1
            for vid, rho, k in cells:
                if variant == "no_protocol":
                    assert k in ("", "1.000")
                # the printed rho is the newest the launcher heard from that UAV, which reports its distance at
                # most every MONITOR_PERIOD_S of vehicle time (and the printed t is the newest of any UAV): it is
                # the truth (perfect sensors) of one tick in the window [t - period - one tick, t], to the
                # 2-decimal rounding (0.005) plus float32 (~1e-6 m at 20 m)
                now_ms = round((t + 2.0) * 1000)
                window = range(now_ms - round(MONITOR_PERIOD_S * 1000) - 20, now_ms + 1, 20)
                near = [math.hypot(*truth[int(vid)][ms][:2]) for ms in window if ms in truth[int(vid)]]
                assert near and min(abs(float(rho) - r) for r in near) <= 0.0051, (variant, ln, near)
        assert times == sorted(times) and times[0] >= -2.0 and times[-1] <= metrics(out)["sim_time_s"]
        assert flying >= 1, variant  # a line with every UAV's rho and K_r while they fly (every 0.5 s of wall time)


# ----------------------------------------------------------------------------- run --law paper: the laws table
def test_paper_law_run_matches_the_readme_table_tilt_and_altitudes(paper_run):
    """The README laws table's paper-law row (lockstep, ideal link): arrivals, 10.1 ms spread at 0.1 m, peak tilt
    40.9 deg, 0.70 s at the tilt limit; and `assigned_altitude_m` = the mission's altitudes (1.0, 1.5 m)."""
    m = metrics(paper_run)
    assert_clean_lockstep(m)
    for r, per_uav in README_PROTOCOL.items():
        assert m["arrival_s"][r] == pytest.approx(per_uav, abs=ARRIVAL_ROUNDING_S)
        assert m["spread_s"][r] == pytest.approx(README_PROTOCOL_SPREAD_MS[r] / 1000, abs=SPREAD_ROUNDING_S)
    assert m["assigned_altitude_m"] == {"1": 1.0, "2": 1.5}
    # the altitude loop (poles 2, 3 rad/s) has settled 26 s after the start: final = assigned to float32
    assert m["final_altitude_m"] == pytest.approx(m["assigned_altitude_m"], abs=1e-4)
    # tilt = acos(cos(roll) cos(pitch)); each axis is clipped at 30 deg, so it can never exceed acos(0.75) = 41.41
    peak = max(m["peak_tilt_deg"].values())
    assert peak <= math.degrees(math.acos(0.75)) + 1e-6
    assert peak == pytest.approx(40.9, abs=0.05)  # README 40.9 (measured 40.916, UAV 2; UAV 1 38.03)
    # time at the limit is a sum of 20 ms setpoint samples: README 0.70 s = 35 samples (UAV 2; UAV 1 0.68 s)
    assert max(m["time_at_tilt_limit_s"].values()) == pytest.approx(0.70, abs=1e-6)
    assert m["time_at_tilt_limit_s"]["1"] == pytest.approx(0.68, abs=1e-6)


# ------------------------------------------------------------------------------------------------ run --batch
@pytest.mark.parametrize("protocol", [True, False])
def test_batch_run_is_the_same_run_as_the_full_stack(batch_runs, paper_run, no_protocol_run, protocol):
    """`run --batch` flies the same cores in memory: the README's "spread stack" = "spread batch". The controls
    are bitwise the same (same float32 telemetry in); only the metrics' inputs differ: the stack reads float32
    LOCAL_POSITION_NED from tlogs, the batch float64 states. At arrival (|x|, |y| <= 1 m, ulp 1.2e-7 m) over an
    approach speed >= k1 R = 0.02 m/s that is <= 1e-6 s (measured: 1.5e-7 s worst)."""
    out, proc = batch_runs[protocol]
    stack = metrics(paper_run if protocol else no_protocol_run[0])
    batch = metrics(out)
    assert_clean_lockstep(stack)
    assert batch["clock"] == "batch" and batch["protocol"] is protocol and batch["law"] == "paper"
    assert f"({'protocol' if protocol else 'no protocol'}, law paper, batch)" in proc.stdout
    assert not list(out.glob("*.tlog"))  # in memory: no sockets, no logs
    assert not (out / "no_protocol").exists() and not (out / "protocol").exists()  # one run, straight into --out
    for r in stack["arrival_s"]:
        assert batch["arrival_s"][r] == pytest.approx(stack["arrival_s"][r], abs=1e-6)
        assert batch["spread_s"][r] == pytest.approx(stack["spread_s"][r], abs=2e-6)
    # float32 ATTITUDE in the tlog vs float64 in memory: measured 1e-6 deg apart
    assert batch["peak_tilt_deg"] == pytest.approx(stack["peak_tilt_deg"], abs=1e-4)
    assert batch["time_at_tilt_limit_s"] == pytest.approx(stack["time_at_tilt_limit_s"], abs=1e-9)
    assert batch["assigned_altitude_m"] == stack["assigned_altitude_m"] and batch["uavs"] == stack["uavs"]


# ------------------------------------------------------------------------------------------ run MISSION.toml
def test_user_mission_file_is_flown_as_written(user_run, user_file, tmp_path):
    """`run two.toml`: the metrics are those of that mission (ids 3 and 7, its altitudes, its goal, its law) and
    equal to the batch run of the same file; the UAVs start where the file says and end at its goal."""
    out, proc = user_run
    m = metrics(out)
    assert_clean_lockstep(m)
    assert (m["mission"], m["law"], m["protocol"], m["uavs"]) == ("two-user", "logn", True, [3, 7])
    assert m["assigned_altitude_m"] == {"3": 2.0, "7": 1.2}
    assert m["final_altitude_m"] == pytest.approx({"3": 2.0, "7": 1.2}, abs=1e-4)
    assert m["arrived_all"] and not m["failures"]
    assert re.search(r"^\s+3\s", proc.stdout, re.M) and re.search(r"^\s+7\s", proc.stdout, re.M)
    # logn: distance ratios converge, every radius at the same instant (measured 0.03 ms at 0.1 m, 0.11 ms at 0.5 m)
    assert max(m["spread_s"].values()) <= 1e-3
    ok(cli("run", str(user_file), "--batch", "--out", str(tmp_path)))
    batch = metrics(tmp_path)
    # same cores; float32 positions near |goal| = 2.2 m (ulp 2.4e-7 m) over an approach speed >= k1 K_min R =
    # 0.01 m/s at R = 0.1 m: <= 2.4e-5 s (measured 1.8e-6 s)
    for r in m["arrival_s"]:
        assert batch["arrival_s"][r] == pytest.approx(m["arrival_s"][r], abs=3e-5)
    goal = (1.0, -2.0)
    for vid, start in ((3, (13.0, 3.0, 0.5)), (7, (-7.0, -14.0, 2.0))):
        pos = positions(out / f"companion_v{vid}_vehicle.tlog", vid)
        first, last = pos[min(pos)], pos[max(pos)]
        assert first == pytest.approx(start, abs=1e-5)  # spawned (and held) at start_m, float32
        assert math.hypot(last[0] - goal[0], last[1] - goal[1]) < 0.1  # it ended inside the arrival radius


def test_heading_deg_number_bends_the_stack_flight_towards_the_heading(user_run):
    """UAV 3 has heading_deg = 90 (paper frame: towards +y, west) while its goal lies south-west of it (bearing
    -157 deg, y decreasing all the way): its unicycle reference leaves along the heading, so the UAV first swings
    west of its start, by >= 0.5 m (measured 0.95 m; the same mission with heading "goal": 0.00 m, in batch)."""
    out, _ = user_run
    pos = positions(out / "companion_v3_vehicle.tlog", 3)
    flight = [p for t, p in pos.items() if t >= 2000]
    assert max(p[1] for p in flight) - 3.0 >= 0.5


def test_simulator_tlogs_are_named_by_system_id(user_run):
    """README, Logs: `sitl_v{id}.tlog` (vehicle end) for every mission vehicle id."""
    out, _ = user_run
    assert (out / "sitl_v3.tlog").exists() and (out / "sitl_v7.tlog").exists(), sorted(p.name for p in out.iterdir())


# ----------------------------------------------------------------------------------------- --uavs N --seed S
def test_random_missions_are_10_to_25_m_from_the_goal_at_altitudes_one_metre_up_by_half():
    """`random_mission`: N vehicles, ids 1..N, 10-25 m (horizontal) from the goal, altitudes 1.0, 1.5, 2.0, ...,
    heading at the goal; the same seed gives the same mission, another seed another one."""
    base = load()
    for n in (2, 5, 10, 50):
        for seed in range(20):
            m = random_mission(base, n, seed)
            assert [v.id for v in m.vehicles] == list(range(1, n + 1)) and m.name == f"random-n{n}-s{seed}"
            assert [v.altitude_m for v in m.vehicles] == [1.0 + 0.5 * i for i in range(n)]
            for v in m.vehicles:
                r = math.hypot(v.start_m[0] - base.goal_xy_m[0], v.start_m[1] - base.goal_xy_m[1])
                assert 10.0 <= r <= 25.0 and v.start_m[2] >= 0.0 and v.heading_deg is None
            assert random_mission(base, n, seed) == m
        assert random_mission(base, n, 1).vehicles != random_mission(base, n, 2).vehicles


def test_uavs_and_seed_on_the_cli_fly_that_random_mission(tmp_path):
    """`run --uavs 4 --seed 11`: the mission.toml the run writes (and flies) is random_mission(paper, 4, 11), and
    the metrics name its UAVs and altitudes. A 1 s time limit keeps it short (and exits 1: not arrived)."""
    out = tmp_path / "r"
    proc = cli("run", "--uavs", "4", "--seed", "11", "--time-limit", "1", "--quiet", "--out", str(out))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    flown = load(out / "mission.toml")
    want = random_mission(load(), 4, 11)
    assert flown.vehicles == want.vehicles and flown.name == "random-n4-s11"
    m = metrics(out)
    assert m["uavs"] == [1, 2, 3, 4] and m["assigned_altitude_m"] == {"1": 1.0, "2": 1.5, "3": 2.0, "4": 2.5}
    for v in want.vehicles:  # the simulator spawned each at its random start
        pos = positions(out / f"sitl_v{v.id}.tlog", v.id)
        assert pos[min(pos)] == pytest.approx(v.start_m, abs=1e-5)


# ----------------------------------------------------------------------------------------- time limit: exit 1
TIME_LIMIT_MISSION = USER_MISSION.replace("time_limit_s = 60.0", "time_limit_s = 1.0")


def test_time_limit_in_a_mission_file_fails_the_run_with_exit_1(tmp_path):
    """README: exit 1 on a failure such as the time limit; metrics still written, naming it."""
    mission = tmp_path / "short.toml"
    mission.write_text(TIME_LIMIT_MISSION)
    proc = cli("run", str(mission), "--quiet", "--out", str(tmp_path / "o"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    m = metrics(tmp_path / "o")
    assert m["failures"] == ["time limit of 1 s (simulated) reached"]
    assert "FAILURE: time limit of 1 s (simulated) reached" in proc.stdout
    assert not m["arrived_all"] and all(t is None for per in m["arrival_s"].values() for t in per.values())
    assert m["sim_time_s"] >= 1.0 - TICK_MS / 1000  # it flew up to the limit (12 m away: nowhere near arrival)


def test_batch_run_that_hits_the_time_limit_exits_1(tmp_path):
    """`run --batch` keeps the README's exit codes: the time limit is a failure (exit 1), named in metrics."""
    mission = tmp_path / "short.toml"
    mission.write_text(TIME_LIMIT_MISSION)
    proc = cli("run", str(mission), "--batch", "--out", str(tmp_path / "o"))
    m = metrics(tmp_path / "o")
    assert not m["arrived_all"]
    assert proc.returncode == 1 and m["failures"], (proc.returncode, m["failures"])


# ---------------------------------------------------------------------------------------- --impair peers: ...
IMPAIR = {"delay_ms": 100, "jitter_ms": 20, "dup": 0.2, "reorder": 0.1}


@pytest.fixture(scope="module")
def impaired_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`run --law paper --impair peers:delay=100ms,jitter=20ms,dup=0.2,reorder=0.1,seed=3`."""
    out = tmp_path_factory.mktemp("impaired")
    spec = (f"peers:delay={IMPAIR['delay_ms']}ms,jitter={IMPAIR['jitter_ms']}ms,dup={IMPAIR['dup']},"
            f"reorder={IMPAIR['reorder']},seed=3")
    ok(cli("run", "--law", "paper", "--quiet", "--impair", spec, "--out", str(out)))
    return out


def _peer_receptions(run: Path, vid: int) -> tuple[list[tuple[int, int, bytes]], int]:
    """What companion `vid` received on its peer link, in arrival order: (stamp_ms of the value, its own vehicle
    time when it arrived, the frame) of every distance, from its peer and vehicle tlogs (one process, one wall
    clock); and how many datagrams it sent (a distance each, the odd heartbeat-only one before its telemetry)."""
    codec = Codec(255, 0)
    clock: list[tuple[int, int]] = []  # (wall us, vehicle ms) of each telemetry sample it read
    for us, f in read_tlog(run / f"companion_v{vid}_vehicle.tlog")[0]:
        for msg in codec.parse(f):
            if msg.get_type() == "LOCAL_POSITION_NED" and msg.get_srcComponent() == 1:
                clock.append((us, msg.time_boot_ms))
    got, sent, k = [], 0, 0
    after_own_distance = False  # the previous record was a distance we sent (a datagram's first frame)
    for us, f in read_tlog(run / f"companion_v{vid}_peers.tlog")[0]:
        for msg in codec.parse(f):
            own = msg.get_srcSystem() == vid
            if msg.get_type() == "HEARTBEAT":  # the 1 Hz heartbeats: no value, no stamp; ours ride behind a
                sent += own and not after_own_distance  # distance, or alone before the first telemetry
                after_own_distance = False
                continue
            after_own_distance = own
            if own:
                sent += 1
                continue
            while k + 1 < len(clock) and clock[k + 1][0] <= us:
                k += 1
            got.append((mission_ms(msg.time_boot_ms), clock[k][1], f))  # UTC stamp -> simulation time
    return got, sent


def _copies(got: list[tuple[int, int, bytes]], window: int = 128) -> int:
    """Frames received more than once byte for byte (same seq too) within `window` receptions: the hub's
    duplicates, not resends. The hub delivers a duplicate within its in-flight count (~31 frames here) of the
    original; the sender's 8-bit seq repeats only after 256 of its frames, and before the lockstep start its
    stamp and distance stand still, so a byte-identical frame further back is a later frame (a loaded machine
    sends more of them before the start), not a copy."""
    last_seen: dict[bytes, int] = {}
    copies = 0
    for i, (_, _, f) in enumerate(got):
        if f in last_seen and i - last_seen[f] <= window:
            copies += 1
        last_seen[f] = i
    return copies


def test_impaired_peer_link_through_the_cli_delays_in_sim_time_dups_reorders_and_still_converges(impaired_run,
                                                                                                 paper_run):
    """`--impair peers:` routes the distances through the seeded hub: duplicates (20 %), reordering and a 100 ms
    delay + 20 ms jitter in *simulation* time (lockstep runs ~13x real time, so a wall-clock 100 ms would be
    ~1.3 s of vehicle time); the hub's counters in metrics.json agree with what the companions logged; the paper
    law still brings the spread at 0.1 m under 20 ms (measured 5.6-9.2 ms; ideal link 10.1 ms, no protocol 561 ms)."""
    m = metrics(impaired_run)
    counts = m["impairment"]["peers"]
    ages, received, sent_total, copies, inversions = [], 0, 0, 0, 0
    for vid in (1, 2):
        got, sent = _peer_receptions(impaired_run, vid)
        sent_total += sent
        received += len(got)
        copies += _copies(got)
        inversions += sum(1 for a, b in zip(got, got[1:]) if b[0] < a[0])
        ages += [now - s for s, now, _ in got if s >= 2000]  # from the mission start on
    # every distance went through the hub (one per datagram; two only if a companion read two telemetry samples
    # in one pass, which the lockstep barrier prevents once flying: measured equal) and none was dropped
    assert counts["dropped"] == 0 and counts["submitted"] <= sent_total <= 1.02 * counts["submitted"]
    p = IMPAIR["dup"]  # duplicated ~ Binomial(submitted, 0.2): within 3 sigma (measured 0.2005)
    assert abs(counts["duplicated"] / counts["submitted"] - p) <= 3 * math.sqrt(p * (1 - p) / counts["submitted"])
    # what the hub still held when the run stopped: at most (delay + jitter + reorder hold-back) / tick per link
    in_flight = 2 * (1 + p) * (2 * (IMPAIR["delay_ms"] + IMPAIR["jitter_ms"]) + TICK_MS) / TICK_MS
    assert 0 <= counts["submitted"] + counts["duplicated"] - received <= in_flight  # measured 17
    assert 0 <= counts["duplicated"] - copies <= in_flight  # the receivers got the hub's duplicates
    assert inversions >= IMPAIR["reorder"] / 2 * received  # reordered (measured 0.10 per datagram)
    # sim-time delay: never earlier than the delay (less one tick: a receiver may read the peer's value before its
    # own telemetry of that tick); typically delay + jitter quantised on ticks (measured median 120 ms)
    assert min(ages) >= IMPAIR["delay_ms"] - TICK_MS
    assert IMPAIR["delay_ms"] <= statistics.median(ages) <= IMPAIR["delay_ms"] + IMPAIR["jitter_ms"] + TICK_MS
    assert len({a for a in ages if a <= IMPAIR["delay_ms"] + IMPAIR["jitter_ms"] + TICK_MS}) >= 2  # jitter
    # the ideal link, for contrast: the same tick's value or the one before, in order, never a copy
    assert_clean_lockstep(metrics(paper_run))
    for vid in (1, 2):
        got, _ = _peer_receptions(paper_run, vid)
        assert all(-TICK_MS <= now - s <= 0 for s, now, _ in got if s >= 2000)
        assert all(b[0] >= a[0] for a, b in zip(got, got[1:])) and _copies(got) == 0
    assert m["arrived_all"] and m["spread_s"]["0.1"] <= 0.020


# -------------------------------------------------------------------------------------- verify --tolerance
def _copy_run(src: Path, dst: Path) -> Path:
    """A copy of a run directory's mission, metrics and tlogs."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in list(src.glob("*.tlog")) + [src / "mission.toml", src / "metrics.json"]:
        shutil.copy(f, dst / f.name)
    return dst


def _nudge_recorded_thrust(path: Path, vid: int, stamp_ms: int, delta: float) -> float:
    """Rewrite the thrust of the setpoint companion `vid` recorded for `stamp_ms` (valid frame, same seq)."""
    sp, new = rewrite_one_record(
        path, f"setpoint of {vid} at {stamp_ms} ms",
        lambda m: m.get_type() == "SET_ATTITUDE_TARGET" and m.get_srcSystem() == vid and m.time_boot_ms == stamp_ms,
        lambda sp, enc: enc.set_attitude_target_encode(stamp_ms, sp.target_system, sp.target_component, sp.type_mask,
                                                       sp.q, sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate,
                                                       sp.thrust + delta))
    return float(new.thrust) - sp.thrust


def test_verify_tolerance_passes_within_and_fails_beyond(paper_run, tmp_path):
    """One recorded setpoint's thrust moved by 5e-4 (float32): exact verify fails there, `--tolerance 1e-3` passes
    reporting max |diff| 0.0005, `--tolerance 1e-4` fails naming that setpoint's vehicle time."""
    d = _copy_run(paper_run, tmp_path / "run")
    diff = _nudge_recorded_thrust(d / "companion_v1_vehicle.tlog", 1, 12000, 5e-4)
    assert diff == pytest.approx(5e-4, abs=1e-7)  # float32 near 0.5: ulp 6e-8
    exact = cli("verify", str(d), "--vehicle", "1")
    assert exact.returncode == 1 and "vehicle time 12.000 s" in exact.stdout and "exact required" in exact.stdout
    within = cli("verify", str(d), "--vehicle", "1", "--tolerance", "1e-3")
    assert within.returncode == 0, within.stdout + within.stderr
    assert "tolerance 0.001 on q and thrust" in within.stdout and "verify: OK" in within.stdout
    line = next(ln for ln in within.stdout.splitlines() if ln.startswith("v1:"))
    assert "max |diff| 0.0005" in line and int(line.split()[1]) > 1400, line  # every setpoint compared
    beyond = cli("verify", str(d), "--vehicle", "1", "--tolerance", "1e-4")
    assert beyond.returncode == 1 and "verify: FAILED" in beyond.stdout
    line = next(ln for ln in beyond.stdout.splitlines() if ln.startswith("v1:"))
    assert "DIVERGED" in line and "vehicle time 12.000 s" in line and "> tolerance 0.0001" in line, line


# ------------------------------------------------------------------------------------------- replay --from
def _receive_replay(tlog: Path, *args: str, expect: int) -> tuple[list[bytes], subprocess.CompletedProcess]:
    """Replay `tlog` to a UDP socket bound on 127.0.0.1:0; returns the datagrams received and the finished process."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        sink.settimeout(0.2)
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(tlog), "--to",
                                 f"udpout://127.0.0.1:{sink.getsockname()[1]}", "--speed", "20", *args],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        got: list[bytes] = []
        try:
            for _ in range(300):  # gives up after ~60 s of silence checks
                try:
                    got.append(sink.recv(65535))
                except TimeoutError:
                    if proc.poll() is not None or len(got) >= expect:
                        break
            out, err = proc.communicate(timeout=30)
            while True:  # whatever was still queued
                try:
                    got.append(sink.recv(65535))
                except TimeoutError:
                    break
        finally:
            kill_if_running(proc)
    return got, subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.parametrize("sender", ["1:1", "1:191"])
def test_replay_from_sends_only_that_sources_frames(paper_run, tmp_path, sender):
    """`replay --from SYSID:COMPID` on a link log holding both directions (vehicle 1:1 and companion 1:191): only
    that source's frames reach the receiver, all of them, in the log's order."""
    records = scan_tlog(paper_run / "companion_v1_vehicle.tlog").records[:600]
    assert {frame_header(f)[:2] for _, f in records} == {(1, 1), (1, 191)}
    short = tmp_path / "both.tlog"
    write_tlog(short, records)
    sysid, compid = (int(x) for x in sender.split(":"))
    want = [f for _, f in records if frame_header(f)[:2] == (sysid, compid)]
    got, proc = _receive_replay(short, "--from", sender, expect=len(want))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert got == want
    assert f"replayed {len(want)} of {len(want)} frames" in proc.stdout


# -------------------------------------------------------------------------------------------------- keys
def test_keygen_writes_a_new_32_byte_key_mode_600_and_never_overwrites(tmp_path):
    """`keygen FILE`: 32 random bytes (64 hex characters), mode 600; a second key differs; an existing file is
    refused (exit 2, one line) and left as it was."""
    a, b = tmp_path / "a.key", tmp_path / "b.key"
    proc = ok(cli("keygen", str(a), timeout=30))
    assert proc.stdout.strip() == f"wrote {a} (32-byte key, mode 600)"
    assert a.stat().st_mode & 0o777 == 0o600
    text = a.read_text()
    assert re.fullmatch(r"[0-9a-f]{64}\n", text)
    assert len(load_key(a)) == 32 and load_key(a) == bytes.fromhex(text.strip())
    ok(cli("keygen", str(b), timeout=30))
    assert load_key(b) != load_key(a)
    assert "exists; refusing to overwrite" in one_error_line(cli("keygen", str(a), timeout=30))
    assert a.read_text() == text


@pytest.mark.parametrize("mode", [0o640, 0o604])
def test_key_readable_by_others_is_refused_before_anything_starts(tmp_path, mode):
    """A key file group/other can read: `run --key` and `companion --key` exit 2 with one line naming the file and
    its mode; nothing is started (no output directory)."""
    key = tmp_path / "k.key"
    ok(cli("keygen", str(key), timeout=30))
    key.chmod(mode)
    out = tmp_path / "o"
    line = one_error_line(cli("run", "--key", str(key), "--quiet", "--out", str(out), timeout=60))
    assert line == f"error: key file {key}: readable by others (mode {mode:o}); chmod 600 it"
    assert not out.exists()
    line = one_error_line(cli("companion", "--key", str(key), "--id", "1", "--vehicle", "udpout://127.0.0.1:9",
                              timeout=60))
    assert "readable by others" in line and str(key) in line

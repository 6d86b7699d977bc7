"""The soak (bench/soak.py): a long flight in real time stays flat. `--quick` end to end, and its arithmetic.

`python bench/soak.py` is the benchmark (N = 3 and 10, real time x20, one simulated hour at the goal; its table is
in README's reliability section). Here `--quick` flies N = 3 at x5 for 150 simulated s at the goal (about 45 s of
wall time) and the bounds are the quick run's: descriptors and losses exact, the hold error the full target, RSS
growth loose but finite (2 simulated minutes extrapolated to an hour: measured 0-6 MiB/h, bound 16). What a loaded
2-core machine cannot move is asserted always; the hold error and peer silences only when the run kept real time
(no offboard failsafe, the speedup kept: else skipped, saying so); the share of ticks answered is reported only.
"""

from __future__ import annotations

import importlib.util
import math
import struct
from pathlib import Path

import pytest

from companion.link import frame as wire

REPO = Path(__file__).resolve().parent.parent
SOAK = REPO / "bench" / "soak.py"

_spec = importlib.util.spec_from_file_location("bench_soak", SOAK)
soak = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(soak)  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def quick(realtime_flights) -> tuple[dict, str, int]:
    """One `python bench/soak.py --quick` (its results file, its output, its exit code), flown by
    tests/realtime.py beside the default test run's other real-time flights."""
    return realtime_flights.get("quick_soak")


def test_quick_soak_stays_flat(quick: tuple[dict, str, int]) -> None:
    """N = 3 holding at the goal in real time: every process keeps its descriptors, memory grows at most the
    quick bound per simulated hour, no setpoint or telemetry frame is lost, and the UAVs hold within 1 cm."""
    doc, text, code = quick
    assert code in (0, 1), text  # 1: a target missed (asserted one by one below, with the reason)
    (run,) = doc["runs"]
    assert not run.get("error"), (run.get("error"), run.get("failures"), text)
    assert run["failures"] == [], run["failures"]
    assert len(run["arrival_s"]) == 3 and None not in run["arrival_s"].values()
    procs = run["processes"]
    assert set(procs) == {"launcher", "sitl", "companion_v1", "companion_v2", "companion_v3"}, procs.keys()
    bound = soak.QUICK_TARGETS["rss_mib_per_h"]
    for name, r in procs.items():
        assert "error" not in r, (name, r)
        assert r["fd_range"] == 0 and r["fds_start"] == r["fds_end"], (name, r)  # descriptors: exactly constant
        g = r["rss_growth_mib_per_h"]
        assert g is not None and math.isfinite(g) and g <= bound, (name, g, text)
        assert 15.0 < r["rss_start_mib"] < 200.0, (name, r)  # a Python process of this project, sampled
        if name != "launcher":
            assert r["tlog_bps_first"] > 1000.0 and r["tlog_bps_last"] > 1000.0, (name, r)  # its logs are written
    lk = run["links"]
    assert lk["setpoints_sent"] > 1000 and lk["telemetry_sent"] > 1000, lk
    assert lk["setpoints_lost"] == 0 and lk["telemetry_lost"] == 0, lk  # loopback, 4 MiB buffers: none, ever
    assert run["hold_samples"] >= 20, run["hold_samples"]
    assert "| run | process |" in text  # the markdown summary
    if run["events"]["failsafes"] or run["achieved_speedup"] < soak.PACED_SPEEDUP * run["speedup"]:
        # the machine did not give the processes the time real time needs (1 s of simulation without a setpoint
        # is 0.2 s of wall time at x5: the vehicle's offboard failsafe): the flight is then not the one measured
        pytest.skip(f"real time not kept: x{run['achieved_speedup']:.2f}, {run['events']['failsafes']} failsafes")
    assert run["peers_lost"] == 0, text
    # it held, then landed: land_after_s ran out after the hold (asserted with real time kept: once, with this
    # machine at a load of 8, two UAVs were still at their hold altitude when the run ended)
    assert all(abs(z) < 0.05 for z in run["final_altitude_m"].values()), (run["final_altitude_m"], text)
    assert max(lk["hold_xy_m"], lk["hold_z_m"]) <= soak.QUICK_TARGETS["hold_error_m"], (lk, text)


def test_fit_is_least_squares() -> None:
    xs = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert soak._fit(xs, [2.0 + 0.5 * x for x in xs]) == pytest.approx(0.5)
    assert soak._fit(xs, [1.0, 1.0, 1.0, 1.0, 1.0]) == 0.0
    assert soak._fit([0.0, 1.0], [0.0, 1.0]) is None  # too few points to call it a trend


def test_processes_and_tlog_owners_hosted() -> None:
    """A hosted companion is one process (its host's name) and its tlogs are the host's."""
    samples = [{"pids": {"launcher": 10, "sitl": 11, "companion_host1": 12, "companion_v1": 12, "companion_v2": 12,
                         "companion_host2": 13, "companion_v3": 13}}]
    names, writer = soak._processes(samples)
    assert names == ["launcher", "sitl", "companion_host1", "companion_host2"]
    assert soak._owner("companion_v2_peers.tlog", writer) == "companion_host1"
    assert soak._owner("companion_v3_vehicle.tlog", writer) == "companion_host2"
    assert soak._owner("sitl_v3.tlog", writer) == "sitl"
    names, writer = soak._processes([{"pids": {"launcher": 1, "sitl": 2, "companion_v10": 4, "companion_v2": 3}}])
    assert names == ["launcher", "sitl", "companion_v2", "companion_v10"]
    assert soak._owner("companion_v10_monitor.tlog", writer) == "companion_v10"


def _tlog(path: Path, records: list[tuple[int, bytes]]) -> None:
    path.write_bytes(b"".join(struct.pack(">Q", us) + f for us, f in records))


def test_tlog_rates_from_the_records(tmp_path: Path) -> None:
    """Bytes per simulated second of each process's tlogs over two windows, from the records' stamps (the wall
    instant of each simulated instant: sitl_v1.tlog's LOCAL_POSITION_NED), with what changed by message."""
    lpn = [(1_000_000 + 10_000 * k, wire.build_v2(k % 256, 1, 1, 32, struct.pack("<I3f", 20 * k, 1.0, 2.0, -1.0),
                                                 185)) for k in range(1000)]  # 50 Hz at x2: 10 ms apart
    _tlog(tmp_path / "sitl_v1.tlog", lpn)
    beat = wire.build_v2(0, 1, 191, 0, bytes(9), 50)
    # the companion's log: one heartbeat per simulated second in [0, 10) s, two per second in [10, 20) s
    _tlog(tmp_path / "companion_v1_vehicle.tlog", [(1_000_000 + 500_000 * k, beat) for k in range(10)]
          + [(6_000_000 + 250_000 * k, beat) for k in range(20)])
    windows = {"first": (0.0, 10.0), "last": (10.0, 19.98)}
    rates = soak.tlog_rates(tmp_path, {"companion_v1": "companion_v1"}, windows)
    size = 8 + len(lpn[0][1])
    assert rates["sitl"]["first"]["bps"] == pytest.approx(50 * size)
    assert rates["sitl"]["first"]["by_msg"] == {32: [500, 500 * size]}
    comp = rates["companion_v1"]
    assert comp["first"]["bps"] == pytest.approx(8 + len(beat))
    assert comp["last"]["by_msg"][0][0] == 20
    comp["first_s"] = comp["last_s"] = 10.0
    rec = 8 + len(beat)  # a record: stamp + frame
    assert soak.rate_change(comp) == f"msg 0: 1.00 -> 2.00 frames/s, {rec:.2f} -> {rec:.2f} B/record"


def test_check_on_a_synthetic_run() -> None:
    """A grown RSS, a new descriptor and a lost frame are each a missed target."""
    flat = {"rss_start_mib": 28.0, "rss_end_mib": 28.0, "rss_growth_mib_per_h": 0.0, "fds_start": 9, "fds_end": 9,
            "fd_range": 0, "tlog_bps_first": 1000.0, "tlog_bps_last": 1000.0, "tlog_ratio": 1.0}
    res = {"n": 3, "clock": "lockstep", "speedup": 1.0, "failures": [], "peers_lost": 0,
           "processes": {"launcher": dict(flat), "sitl": dict(flat), "companion_v1": dict(flat)},
           "links": {"setpoints_lost": 0, "telemetry_lost": 0, "hold_xy_m": 1e-6, "hold_z_m": 0.0,
                     "ticks_answered": 1.0}, "events": {"failsafes": 0, "link_lost": 0}}
    assert soak.check(res, soak.TARGETS) == []
    res["processes"]["sitl"]["rss_growth_mib_per_h"] = 1.5
    res["processes"]["companion_v1"].update(fds_end=10, fd_range=1)
    res["links"]["telemetry_lost"] = 1
    misses = soak.check(res, soak.TARGETS)
    assert len(misses) == 3 and "sitl: RSS grows 1.50" in misses[0] and "descriptors 9 -> 10" in misses[1], misses
    assert "1 telemetry" in misses[2], misses


def test_untrimmed_length_counts_the_trimmed_zeros() -> None:
    """A MAVLink 2 ATTITUDE whose trailing rates are zero is sent short; counted untrimmed it is the full 28-byte
    payload (+ 8 stamp + 10 header + 2 CRC), as its untrimmed twin."""
    full = wire.build_v2(0, 1, 1, 30, struct.pack("<I6f", 1000, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03), 39)
    short = wire.build_v2(0, 1, 1, 30, struct.pack("<I6f", 1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), 39)
    assert len(short) < len(full)
    assert soak.untrimmed_len(short) == soak.untrimmed_len(full) == 8 + 10 + 28 + 2

"""Determinism of the fast paths: two lockstep runs (and two batch runs) of one mission are the same run.

No timing assertions here: speed is measured by bench/run.py, not tested.
"""

from __future__ import annotations

import json
import struct
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import N4, SHORT, TAIL_DEPENDENT, assert_clean_lockstep

from companion.link.tlog import read_tlog
from mission.engines.batch import Batch
from mission.spec.schema import load, random_mission

# streamed telemetry (simulation-time paced) and the setpoints received by the simulator
STREAMED = {30: "ATTITUDE", 31: "ATTITUDE_QUATERNION", 32: "LOCAL_POSITION_NED", 33: "GLOBAL_POSITION_INT",
            83: "ATTITUDE_TARGET", 82: "SET_ATTITUDE_TARGET"}


# The launcher stops the processes once it sees the time limit (start 2 s + 3 s), by wall clock: how far past
# it the simulator got is a race by design. Up to one tick before the limit every frame was sent and consumed
# (lockstep only advanced past a tick once every setpoint for it had been received).
LAST_MS = 5000 - 20


def _streamed_payloads(path: Path) -> list[tuple[int, bytes]]:
    """(msgid, payload) of the streamed messages in 0 < t <= LAST_MS, in order; no tlog stamp, sequence, CRC.

    Before every companion streams, time is frozen at 0 and telemetry is paced by the wall clock, so t = 0
    frames (and heartbeats, paced by the wall clock throughout) differ in number between runs by design.
    """
    records, skipped = read_tlog(path)
    assert skipped == 0
    out = []
    for _stamp, frame in records:
        assert frame[0] == 0xFD
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if msgid not in STREAMED:
            continue
        payload = frame[10 : 10 + frame[1]]
        payload += bytes(4 - len(payload)) if len(payload) < 4 else b""  # trailing zeros stripped on the wire
        t_ms = struct.unpack_from("<I", payload)[0]
        if t_ms == 0 or t_ms > LAST_MS:
            continue
        out.append((msgid, payload))
    return out


@pytest.fixture(scope="module")
def two_runs(flight):
    """`run --time-limit 3` twice (the first is the session's shared flight, tests/conftest.py): each exits 1, the
    time limit (3 s after the start, 12 m and more from the goal: no arrival), a fixed outcome in lockstep."""
    runs = []
    for instance in (0, 1):
        f = flight(*SHORT, instance=instance).expect(1)
        runs.append((f.out, f.metrics()))
    for _, m in runs:
        assert_clean_lockstep(m)  # a starved run is a different run: say so instead of diffing it
    return tuple(runs)


def test_two_lockstep_runs_give_identical_metrics(two_runs):
    (_, ma), (_, mb) = two_runs
    ma, mb = dict(ma), dict(mb)
    assert ma["sim_time_s"] >= 2.5
    for m in (ma, mb):
        for key in TAIL_DEPENDENT:
            m.pop(key, None)
    assert ma == mb, {k: (ma.get(k), mb.get(k)) for k in ma.keys() | mb.keys() if ma.get(k) != mb.get(k)}


def test_two_lockstep_runs_give_identical_mavlink_payloads(two_runs):
    (a, _), (b, _) = two_runs
    for vid in (1, 2):
        pa = _streamed_payloads(a / f"sitl_v{vid}.tlog")
        pb = _streamed_payloads(b / f"sitl_v{vid}.tlog")
        kinds = {STREAMED[k] for k, _ in pa}
        assert {"LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_TARGET", "SET_ATTITUDE_TARGET"} <= kinds
        assert len(pa) > 500
        # sent telemetry and received setpoints each in order (how the two interleave in one log is a race)
        pa = [x for x in pa if x[0] != 82] + [x for x in pa if x[0] == 82]
        pb = [x for x in pb if x[0] != 82] + [x for x in pb if x[0] == 82]
        pairs = enumerate(zip(pa, pb, strict=False))
        first = next((i for i, (x, y) in pairs if x != y), min(len(pa), len(pb)))
        assert pa == pb, f"vehicle {vid}: first difference at streamed frame {first} of {len(pa)}/{len(pb)}"


def test_two_batch_runs_give_identical_metrics():
    m = replace(random_mission(load(None), 3, 5), time_limit_s=3.0)
    ra, rb = Batch(m).run(), Batch(m).run()
    assert ra["sim_time_s"] >= 2.5
    ra.pop("wall_time_s")
    rb.pop("wall_time_s")
    assert ra == rb


def test_fast_telemetry_framing_matches_pymavlink():
    """simlink.wire builds the very bytes pymavlink would, sequence numbers included, in every state."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    from physics import flying_vehicles

    vs = flying_vehicles(2)
    for k in range(200):
        for v in vs:
            v.last_setpoint_s = v.time_s
            v.advance(0.02)
            if k % 50 == 0:
                v.landed = not v.landed  # EXTENDED_SYS_STATE appears when the landed state changes
            seq, reported = v.codec.mav.seq, v._last_landed_reported
            sent = dict(v.telemetry._last_sent_us)  # the interval schedule (SYSTEM_TIME at 1 Hz) moves too
            ref = v.telemetry_frames_pymavlink()
            after_ref = (v.codec.mav.seq, v._last_landed_reported, v._next_telemetry_s)
            v.codec.mav.seq, v._last_landed_reported = seq, reported
            v.telemetry._last_sent_us = sent
            assert v.telemetry_frames() == ref
            assert (v.codec.mav.seq, v._last_landed_reported, v._next_telemetry_s) == after_ref


@pytest.fixture(scope="module")
def radio_run(flight):
    """`run --uavs 4 --seed 1 --time-limit 3` (the session's shared flight): exit 1, the time limit."""
    f = flight(*N4).expect(1)
    m = f.metrics()
    assert_clean_lockstep(m)
    return f.out, m


def test_peer_radio_sends_one_datagram_per_companion_per_tick(radio_run):
    """From 3 UAVs on the default peer link is the simulator's radio: every distance frame in is forwarded to
    each other member (frames out = frames in x (N - 1), but for the last tick's, which may still wait when the
    run is stopped), and each release hands every member at most one datagram, so peer datagrams per tick grow
    as N, not N(N-1). The counts are the radio's own (radio.json)."""
    for d, m in (radio_run,):
        n = len(m["uavs"])
        assert n == 4
        c = json.loads((d / "radio.json").read_text())["counts"]
        # still held at the stop: the last tick's n distances, plus the 1 Hz peer HEARTBEATs that rode behind some
        # of them in the same datagrams (at most n): at most 2n frames, each owed to n - 1 receivers
        assert 0 <= c["frames_in"] * (n - 1) - c["frames_out"] <= 2 * n * (n - 1)
        # one datagram per companion poll: two distances share one when two samples came in before it ran
        assert c["datagrams_in"] <= c["frames_in"]
        assert c["datagrams_out"] <= n * c["releases"]
        # the moving ticks (t > 0) are released once each: a lockstep run of >= 2.5 s has >= 125 of them. (An
        # expired radio wait can only be a companion that started late, at t = 0: assert_clean_lockstep already
        # refused any run in which a companion's own wait fired.)
        assert c["releases"] >= 125 and not c.get("unknown_address")


def test_companion_asks_for_what_it_uses_at_the_control_rate_and_the_rest_at_ground_station_rates(two_runs):
    """What the vehicle streamed once the companion's SET_MESSAGE_INTERVAL requests (sent with the setpoint of the
    mission start, 2 s) took effect: ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET in every 50 Hz sample, and
    ATTITUDE_QUATERNION at 10 Hz (every 5th sample), GLOBAL_POSITION_INT at 5 Hz (every 10th): over n samples a
    grid of every k-th sample holds n/k of them, +-1 at either end."""
    from companion.core import CONTROL_RATE_MESSAGES, GROUND_STATION_HZ, CompanionConfig

    assert CompanionConfig(1).message_intervals_us() == {30: 20_000, 32: 20_000, 83: 20_000, 31: 100_000,
                                                         33: 200_000}
    assert set(CONTROL_RATE_MESSAGES) | set(GROUND_STATION_HZ) == {30, 31, 32, 33, 83}
    for d, _ in two_runs:
        for vid in (1, 2):
            counts: dict[int, int] = {}
            for msgid, payload in _streamed_payloads(d / f"sitl_v{vid}.tlog"):
                t_ms = struct.unpack_from("<I", payload)[0]
                if t_ms > 2000:  # sent after the requests were honoured
                    counts[msgid] = counts.get(msgid, 0) + 1
                elif t_ms > 0:  # before: the vehicle's defaults, every message in every sample
                    assert msgid in (30, 31, 32, 33, 83, 82)
            n = counts[32]
            assert n > 140 and counts[30] == n and counts[83] == n
            assert abs(counts[31] - n / 5) <= 1 and abs(counts[33] - n / 10) <= 1
        log = (d / "companion_v1.log").read_text()
        assert "message intervals ACCEPTED x5" in log

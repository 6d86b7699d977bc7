"""The companion's time base (companion/clock.py), pure: the TIMESYNC and SYSTEM_TIME estimator, the 32-bit wire
stamps, and the start rule "every peer ready, plus S"."""

from __future__ import annotations

import random
from collections import deque

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.clock import (
    BOOT_MS_QUANTUM_US,
    SIM_EPOCH_UTC_MS,
    SYSTEM_TIME_REQUESTS,
    TIMESYNC_MAX_RTT_NS,
    WIRE_MS,
    ClockEstimator,
    ReadyStart,
    TimeBase,
    TimeKeeper,
    unwrap_ms,
    wire_ms,
)
from companion.link.codec import MAV, Codec, TimesyncV2
from mission.engines.batch import BATCH_EPOCH_UTC_S
from simlink.config import LOCKSTEP_EPOCH_UTC_US

MS_NS = 1_000_000


def test_one_epoch_for_the_simulator_the_companion_and_batch():
    """Mission time 0 of a simulated mission is one instant everywhere (the companion may not import simlink)."""
    assert LOCKSTEP_EPOCH_UTC_US == SIM_EPOCH_UTC_MS * 1000 == int(BATCH_EPOCH_UTC_S * 1e6)


@given(st.integers(0, 4 * WIRE_MS), st.integers(-(WIRE_MS // 2) + 1, WIRE_MS // 2 - 1))
def test_wire_stamps_unwrap_to_the_instant_nearest_the_receivers_clock(utc_ms: int, skew_ms: int):
    """A 32-bit stamp names the sent instant exactly while the receiver's clock is within 24.8 days of it."""
    assert 0 <= wire_ms(utc_ms) < WIRE_MS
    assert unwrap_ms(wire_ms(utc_ms), utc_ms + skew_ms) == utc_ms


# ------------------------------------------------------------------------------------------------ TIMESYNC
def _exchange(est: ClockEstimator, theta_ns: int, t0_ns: int, up_ns: int, down_ns: int) -> bool:
    """One request sent at our t0, answered after `up_ns` by an autopilot whose clock is ours - theta, received
    `down_ns` later."""
    tc1 = t0_ns + up_ns - theta_ns
    return est.on_timesync(tc1, t0_ns, t0_ns + up_ns + down_ns)


def test_round_trips_over_the_bound_are_rejected_and_counted():
    est = ClockEstimator()
    theta = 123_456_789_012
    assert not _exchange(est, theta, 10**12, 6 * MS_NS, 5 * MS_NS)  # 11 ms > 10 ms
    assert est.rejected == {"timesync_slow": 1} and est.local_minus_boot_ns is None and est.source is None
    assert _exchange(est, theta, 2 * 10**12, 5 * MS_NS, 5 * MS_NS)  # exactly the bound: kept
    assert est.best_timesync().rtt_ns == TIMESYNC_MAX_RTT_NS
    # an "answer" echoing a stamp we never sent (in our future) or carrying no time is not ours
    assert not est.on_timesync(5, 3 * 10**12, 2 * 10**12) and not est.on_timesync(0, 10, 20)
    assert est.rejected["timesync_not_ours"] == 2


@given(st.integers(-10**18, 10**14), st.lists(st.tuples(st.integers(0, 9 * MS_NS), st.integers(0, 9 * MS_NS)),
                                            min_size=1, max_size=40))
def test_timesync_offset_is_within_half_the_best_round_trip(theta_ns: int, delays: list[tuple[int, int]]):
    """offset = (ts1 + now)/2 - tc1 = theta + (down - up)/2: wrong by at most rtt/2 whatever the asymmetry. The
    estimate is the smallest accepted round trip's (of the last 16), so its error is at most that rtt / 2 (+ 1 ns
    of integer division); samples over the 10 ms bound never count."""
    est = ClockEstimator()
    t = 10**15
    kept = []
    for up, down in delays:
        if _exchange(est, theta_ns, t, up, down):
            kept.append(up + down)
        t += 100 * MS_NS  # 10 Hz
    accepted = [u + d for u, d in delays if u + d <= TIMESYNC_MAX_RTT_NS]
    assert kept == accepted
    if not kept:
        assert est.local_minus_boot_ns is None
        return
    best = est.best_timesync()
    assert best.rtt_ns == min(kept[-16:])
    assert abs(est.local_minus_boot_ns - theta_ns) <= best.rtt_ns // 2 + 1


def test_timesync_gives_utc_only_when_the_autopilot_has_none():
    """Our clock taken as UTC is the fallback once the autopilot says it has no UTC (time_unix_usec = 0); before
    that nothing (in lockstep our clock is the wall, unrelated to the vehicle's); a UTC from the autopilot wins."""
    est = ClockEstimator()
    boot_to_ours_ns = 1_767_225_600 * 10**9
    _exchange(est, boot_to_ours_ns, 1_767_225_610 * 10**9, MS_NS, MS_NS)
    assert est.local_minus_boot_ns == boot_to_ours_ns and est.source is None and est.boot_to_utc_us is None
    assert not est.on_system_time(0, 10_000)  # time_unix_usec 0: the autopilot has no UTC
    assert est.source == "timesync" and est.boot_to_utc_us == boot_to_ours_ns // 1000
    assert est.on_system_time(1_767_225_700_000_000, 10_000)
    assert est.source == "system_time" and est.boot_to_utc_us == 1_767_225_690_000_000


def test_keeper_asks_for_system_time_then_falls_back_to_its_own_clock():
    """An autopilot that never sends SYSTEM_TIME (ArduPilot streams none by default) is asked once a second;
    after SYSTEM_TIME_REQUESTS unanswered requests the companion's clock is taken as UTC."""
    k = TimeKeeper(TimeBase(), 3, 191, (1, 2))
    reqs = [k.system_time_request(float(t)) for t in range(SYSTEM_TIME_REQUESTS + 2)]
    assert all(r.command == MAV.MAV_CMD_REQUEST_MESSAGE and r.param1 == MAV.MAVLINK_MSG_ID_SYSTEM_TIME
               and r.target_system == 3 for r in reqs[:SYSTEM_TIME_REQUESTS])
    assert reqs[SYSTEM_TIME_REQUESTS:] == [None, None] and k.estimator.timesync_utc
    k2 = TimeKeeper(TimeBase(), 3, 191, (1, 2))
    assert k2.system_time_request(0.0) is not None and k2.system_time_request(0.5) is None  # 1 s apart
    k2.estimator.on_system_time(1_767_225_600_000_000, 0)
    assert k2.system_time_request(1.0) is None and not k2.estimator.timesync_utc  # answered: no more requests


# --------------------------------------------------------------------------------------------- SYSTEM_TIME
def test_system_time_of_a_clock_on_whole_milliseconds_is_exact():
    """Our simulator samples both clocks on whole milliseconds: every sample's bound is the offset itself."""
    est = ClockEstimator()
    off_us = 1_767_225_600_000_000 - 123_400_000
    for k in range(5):
        boot_ms = 123_400 + 1000 * k
        est.on_system_time(boot_ms * 1000 + off_us, boot_ms)
    assert est.utc_minus_boot_us == off_us and est.boot_to_utc_ms * 1000 == off_us


def test_system_time_truncated_boot_clock_is_bounded_by_the_intersection():
    """PX4 truncates time_boot_ms: one sample puts the offset in (u - 1 ms, u]; the estimate (the upper end of the
    intersection) is never below the truth and exceeds it by less than the intersection's width (<= 1 ms)."""
    rng = random.Random(13)
    est = ClockEstimator()
    theta_us = 1_767_225_600_123_457
    boot_us = 5_000_000
    for k in range(40):
        boot_us += 1_000_000 + rng.randrange(1000)  # 1 Hz with a random sub-millisecond phase
        est.on_system_time(boot_us + theta_us, boot_us // 1000)
        err = est.utc_minus_boot_us - theta_us
        assert 0 <= err < est.system_time_width_us <= BOOT_MS_QUANTUM_US, (k, err)
    assert est.system_time_width_us < 200  # 16 random phases: the intersection has shrunk (seeded)


def test_system_time_step_restarts_the_window():
    """Bounds that no longer intersect (the autopilot's UTC stepped, e.g. at a GPS fix): the new offset wins."""
    est = ClockEstimator()
    for k in range(3):
        est.on_system_time(1_000_000_000 + 1000 * (1000 * k), 1000 * k)
    assert est.utc_minus_boot_us == 1_000_000_000
    est.on_system_time(1_000_000_000 + 5_000_000 + 3_000_000, 3000)  # UTC steps by +5 s
    assert est.utc_minus_boot_us == 1_005_000_000 and est.rejected == {"system_time_step": 1}


# --------------------------------------------------------------------------------------------- start rule
def _rule(me: int, ids: tuple[int, ...], after_ms: int = 3000) -> ReadyStart:
    return ReadyStart(frozenset(i for i in ids if i != me), after_ms)


def test_every_companion_agrees_on_the_start_whatever_the_order_it_hears_in():
    """Each companion's first distance to its peers is stamped with its ready instant: every receiver holds the
    same numbers, so start = max(ready) + S is one instant everywhere; it is fixed once known."""
    ids = (1, 2, 3)
    ready = {1: SIM_EPOCH_UTC_MS + 1_240, 2: SIM_EPOCH_UTC_MS + 860, 3: SIM_EPOCH_UTC_MS + 2_020}
    starts = []
    for me in ids:
        r = _rule(me, ids)
        others = [i for i in ids if i != me]
        for i in reversed(others):  # heard out of order, and the later distances too
            for k in (2, 0, 1):
                r.note_peer(i, wire_ms(ready[i] + 20 * k))
        assert r.start_ms is None  # not ready ourselves yet
        r.note_own(ready[me])
        starts.append(r.start_ms)
        r.note_peer(others[0], wire_ms(ready[others[0]] - 5000))  # too late to change anything
        assert r.start_ms == starts[-1]
    assert starts == [ready[3] + 3000] * 3


def test_start_waits_for_every_peer_and_a_lost_first_distance_costs_one_tick():
    ids = (1, 2)
    r = _rule(1, ids)
    r.note_own(SIM_EPOCH_UTC_MS + 500)
    r.note_peer(9, wire_ms(SIM_EPOCH_UTC_MS))  # not a peer of this mission
    assert r.start_ms is None
    r.note_peer(2, wire_ms(SIM_EPOCH_UTC_MS + 1000 + 20))  # peer 2 ready at +1000; its first frame was lost
    assert r.start_ms == SIM_EPOCH_UTC_MS + 1000 + 20 + 3000  # one control period late, never earlier


@pytest.mark.parametrize("near_wrap", [False, True])
def test_start_rule_across_the_32_bit_wrap(near_wrap: bool):
    """Ready instants on both sides of a 2^32 ms boundary still compare in UTC."""
    base = (SIM_EPOCH_UTC_MS // WIRE_MS + 1) * WIRE_MS - 100 if near_wrap else SIM_EPOCH_UTC_MS
    r = _rule(1, (1, 2), after_ms=1000)
    r.note_peer(2, wire_ms(base + 300))
    r.note_own(base)
    assert r.start_ms == base + 300 + 1000


def test_keeper_answers_the_autopilots_own_requests_and_takes_only_answers_to_us():
    """PX4 syncs to its companion too: a request (tc1 = 0) gets tc1 = our clock, ts1 echoed, the requester's ids;
    an answer is taken only when addressed to us (or from a v1 responder, targets 0)."""
    k = TimeKeeper(TimeBase(), 3, 191, ())
    vehicle = Codec(3, 1)

    def rx(msg: object) -> object:
        return Codec(255, 0).parse(vehicle.pack(msg))[0]

    reply = k.on_vehicle_message(rx(TimesyncV2(0, 777, 0, 0)), local_ns=5_000)
    assert (reply.tc1, reply.ts1, reply.target_system, reply.target_component) == (5_000, 777, 3, 1)
    assert k.on_vehicle_message(rx(TimesyncV2(10**9, 4_000, 3, 190)), local_ns=6_000) is None  # another component's
    assert k.estimator.timesync == deque()
    k.on_vehicle_message(rx(TimesyncV2(10**9, 4_000, 3, 191)), local_ns=6_000)
    assert k.estimator.local_minus_boot_ns == 5_000 - 10**9

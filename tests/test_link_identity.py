"""Manners on every link, in memory: the peer-link HEARTBEAT, duplicate system ids, peer silences in the results.

The companion core and the sans-IO vehicle are driven as in tests/test_control.py (lockstep, one 20 ms tick per
step); addresses are plain tuples, so a "forged second sender" is the same frames from another tuple.
"""

from __future__ import annotations

from typing import Any

import pytest
from conftest import mission_ms, utc_ms
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core import COMPANION_COMPONENT, Companion, CompanionConfig
from companion.link import frame as wire
from companion.link.claims import SystemClaims
from companion.link.codec import MAV, Codec
from companion.peers import encode_distance
from mission.analysis import metrics as mx
from mission.stack.launch import Progress
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

VEHICLE = ("127.0.0.1", 14581)
PEER_A = ("127.0.0.1", 40002)
PEER_B = ("127.0.0.1", 40102)
KEY = bytes(range(32))


def utc() -> float:
    """A signing clock for the tests (any UTC instant will do; the signer keeps its stamps increasing)."""
    return 1.8e9


class Flight:
    """Vehicle 1 + companion 1 in lockstep; peer 2 publishes a distance every tick unless told to be silent."""

    def __init__(self, wall_step_s: float = 0.02, signing_key: bytes | None = None, start_s: float = 1.0) -> None:
        self.v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(5.0, 0.0, 2.0), signing_key=signing_key),
                             clock_utc=utc)
        self.c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,), altitude_m=2.0, start_s=start_s,
                                           signing_key=signing_key), clock_utc=utc)
        self.wall = 0.0
        self.wall_step_s = wall_step_s
        self.peer = Codec(2, COMPANION_COMPONENT, signing_key, clock=utc)
        self.sent: list[tuple[int, str, bytes]] = []  # (vehicle ms at the tick, destination, frame)

    def ticks(self, n: int, peer: Any = PEER_A, silent: bool = False) -> None:
        v, c = self.v, self.c
        for _ in range(n):
            data = b"".join(v.telemetry_frames())
            if int(self.wall / 1.0) != int((self.wall - self.wall_step_s) / 1.0):
                data = b"".join(v.heartbeat_frames()) + data
            c.on_vehicle_datagram(data, self.wall, VEHICLE)
            if not silent:
                c.on_peer_datagram(encode_distance(self.peer, utc_ms(v), 4.0), peer, self.wall)
            for dest, frame in c.poll(self.wall):
                self.sent.append((v.time_boot_ms, dest, frame))
                if dest == "vehicle":
                    v.receive(frame, ("127.0.0.1", 50001), v.time_s)
            for frame, _ in v.take_outbox():
                c.on_vehicle_datagram(frame, self.wall, VEHICLE)
            v.advance(0.02)
            self.wall += self.wall_step_s

    def peer_heartbeats(self) -> list[int]:
        """Vehicle ms of the ticks at which a HEARTBEAT went to the peers."""
        return [t for t, dest, f in self.sent if dest == "peers" and wire.msg_id(f) == MAV.MAVLINK_MSG_ID_HEARTBEAT]

    def monitor(self, name: str) -> list[tuple[int, float]]:
        codec = Codec(255, 0)
        return [(mission_ms(m.time_boot_ms), m.value) for _, dest, f in self.sent if dest == "monitor"  # UTC stamps
                for m in codec.parse(f)
                if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == name]


# ------------------------------------------------------------------------------ the peer-link HEARTBEAT
def test_peer_heartbeat_is_1_hz_in_vehicle_time_whatever_the_wall_clock_does() -> None:
    """One HEARTBEAT per second of vehicle time, at the first tick of each second, and the same ticks whether
    the wall clock runs at the simulation's pace or 7x faster (lockstep: the run must be the same run)."""
    runs = []
    for wall_step_s in (0.02, 0.14):
        f = Flight(wall_step_s=wall_step_s)
        f.ticks(250)  # vehicle time 0 .. 4.98 s
        runs.append(f.peer_heartbeats())
    # one per whole second of vehicle time, 0 .. 4000 ms (telemetry runs: the wall clock sends none)
    assert runs[0] == [0, 1000, 2000, 3000, 4000]
    assert runs[1] == runs[0]


def test_without_vehicle_time_the_wall_clock_keeps_the_peer_heartbeat_at_1_hz() -> None:
    """No telemetry (connecting, or the vehicle link lost): a ground station watching the peer link still sees
    the companion: one HEARTBEAT at the first poll, then one per second of wall time."""
    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,)))
    sent_at = []
    for k in range(31):
        now = k * 0.1
        if any(dest == "peers" and wire.msg_id(f) == MAV.MAVLINK_MSG_ID_HEARTBEAT for dest, f in c.poll(now)):
            sent_at.append(round(now, 1))
        assert c.next_wake(now) <= sent_at[-1] + 1.0 + 1e-9
    assert sent_at == [0.0, 1.0, 2.0, 3.0]


def test_peer_heartbeat_identifies_an_onboard_controller_and_is_signed_with_a_key() -> None:
    f = Flight(signing_key=KEY)
    f.ticks(60)
    frames = [fr for _, dest, fr in f.sent if dest == "peers" and wire.msg_id(fr) == MAV.MAVLINK_MSG_ID_HEARTBEAT]
    assert frames
    for fr in frames:
        assert wire.signature(fr) is not None  # HEARTBEAT may go unsigned (PX4 rules); ours are signed
        hb = Codec(255, 0, KEY, clock=utc).parse(fr)[0]
        assert (hb.type, hb.autopilot) == (MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, MAV.MAV_COMP_ID_ONBOARD_COMPUTER)


def test_received_peer_heartbeats_are_counted_and_change_nothing() -> None:
    """A peer's signed HEARTBEAT is accepted and counted, never a distance; on a signed link an unsigned one is
    dropped by the codec (counted "unsigned") before it can count as a heartbeat or claim the id: the peer table,
    K_r and the rejection counters stay as they were; an unsigned distance stays rejected."""
    f = Flight(signing_key=KEY)
    f.ticks(80)
    assert f.c.phase == "FLYING"
    values, gain, dropped = dict(f.c.peers.values), f.c.gain, dict(f.c.peers.dropped)
    signed, unsigned = f.peer, Codec(2, COMPANION_COMPONENT)  # f.peer: the genuine stream, its clock
    for codec in (signed, unsigned):
        hb = codec.pack(codec.mav.heartbeat_encode(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID,
                                                   0, 7, MAV.MAV_STATE_ACTIVE, 3))
        assert f.c.on_peer_datagram(hb, PEER_A, f.wall) == 0
    assert f.c.peer_link.heartbeats[2] == 1 and f.c.codec.dropped["unsigned"] == 1
    assert f.c.on_peer_datagram(encode_distance(unsigned, utc_ms(f.v), 1.0), PEER_A, f.wall) == 0
    assert (f.c.peers.values, f.c.gain, dict(f.c.peers.dropped)) == (values, gain, dropped)


# ------------------------------------------------------------------------------ peer silences, reported
def test_a_silent_peer_is_lost_and_back_on_the_monitor_link_and_in_the_results() -> None:
    """Peer 2 silent from 3.0 s to 5.0 s of vehicle time (timeout 1 s): lost at the first tick its newest value
    (2.98 s) is older than 1 s, i.e. 4.0 s, back at 5.0 s; the monitor link says so, the metrics pair the two,
    the table and the launcher's progress line print it (mission time: minus start_s = 1 s)."""
    f = Flight()
    f.ticks(150)  # 0 .. 2.98 s
    f.ticks(100, silent=True)  # 3.0 .. 4.98 s
    f.ticks(20)
    # value stamped 2980 ms: fresh while now - 2980 <= 1000, so stale from the 4000 ms tick on (4000 - 2980 > 1000
    # first at 4000: 1020 ms)
    assert f.monitor("peer_lost") == [(4000, 2.0)]
    assert f.monitor("peer_back") == [(5000, 2.0)]
    tr = mx.Trace()
    codec = Codec(255, 0)
    records = [(0, fr) for _, dest, fr in f.sent if dest == "monitor"]
    mx.add_gains(records, 1, tr)
    lost = mx.peers_lost({1: tr}, start_s=1.0)
    assert lost == [{"peer": 2, "by": 1, "lost_s": 3.0, "back_s": 4.0}]
    metrics = mx.compute({1: tr}, start_s=1.0, radii_m=(1.0,), protocol=True, law="paper", clock="lockstep",
                         mission="m")
    assert metrics["peers_lost"] == lost
    assert "peer 2 lost at 3.0 s, back at 4.0 s (seen by 1)" in mx.table(metrics).splitlines()
    progress = Progress()
    for _, dest, fr in f.sent:
        if dest == "monitor":
            for m in codec.parse(fr):
                progress.on_monitor(m)
    assert progress.line(1.0).endswith("peer 2 lost at 3.0 s, back at 4.0 s (seen by 1)")


def test_a_peer_never_back_is_reported_so() -> None:
    tr = mx.Trace(peer_events=[(4.0, "lost", 3)])
    e = mx.peers_lost({2: tr}, start_s=1.0)
    assert e == [{"peer": 3, "by": 2, "lost_s": 3.0, "back_s": None}]
    assert mx.peer_silence_text(e[0]) == "peer 3 lost at 3.0 s, never back (seen by 2)"


# ------------------------------------------------------------------------------ duplicate system ids
def test_claims_keep_the_owner_and_name_a_rival_once_it_is_live() -> None:
    """A rival's frames are dropped from the first; it is a conflict once they span 1.5 s with the owner alive."""
    cl = SystemClaims("peer link of companion 1", live_s=3.0)
    assert cl.observe(2, PEER_A, 0.0)
    for t in (0.1, 0.6, 1.1):
        assert not cl.observe(2, PEER_B, t)  # dropped: it touches nothing
        assert cl.observe(2, PEER_A, t + 0.05)
    assert cl.conflicts == []
    assert cl.transients == ["peer link of companion 1: 127.0.0.1:40102 sent as system id 2 (held by "
                             "127.0.0.1:40002): dropped"]
    assert not cl.observe(2, PEER_B, 1.6)  # its frames span 1.5 s, the owner spoke 0.45 s ago: two live systems
    assert cl.conflicts == ["peer link of companion 1: two systems with system id 2: 127.0.0.1:40002 and "
                            "127.0.0.1:40102"]
    assert not cl.observe(2, PEER_B, 1.7) and cl.dropped[2] == 5
    assert cl.owner(2) == PEER_A


def test_claims_a_burst_of_forged_frames_is_transient() -> None:
    """Five frames in 50 ms, and again 5 s later (a new span): counted, one line, never a conflict."""
    cl = SystemClaims("vehicle 1", live_s=3.0)
    for k in range(600):  # the owner at 50 Hz for 12 s
        t = k * 0.02
        assert cl.observe(2, PEER_A, t)
        if k in (100, 101, 102, 103, 104, 350, 351, 352, 353, 354):
            assert not cl.observe(2, PEER_B, t + 0.001)
    assert cl.conflicts == [] and len(cl.transients) == 1 and cl.dropped[2] == 10 and cl.owner(2) == PEER_A


def test_claims_hand_an_id_over_when_its_owner_went_silent() -> None:
    """A restarted process on a new port (the old one dead for more than 3 s) takes the id over: no conflict;
    while the owner was alive the newcomer's frames were dropped."""
    cl = SystemClaims("vehicle 1", live_s=3.0)
    assert cl.observe(1, PEER_A, 0.0)
    assert not cl.observe(1, PEER_B, 0.5)  # the owner spoke 0.5 s ago
    assert cl.observe(1, PEER_B, 3.5)  # silent for 3.5 s: handed over
    assert cl.observe(1, PEER_B, 4.0)
    assert cl.owner(1) == PEER_B and cl.conflicts == []


def test_claims_our_own_id_from_elsewhere_is_a_conflict_once_live() -> None:
    cl = SystemClaims("peer link of companion 1", own_id=1, own_addr=PEER_A, own_what="companion 1")
    assert cl.observe(1, PEER_A, 0.0)  # our own frames reflected back
    assert not cl.observe(1, PEER_B, 0.0, what="a peer")  # one forged frame: dropped, no conflict
    assert cl.conflicts == []
    assert not cl.observe(1, PEER_B, 1.5, what="a peer")
    assert cl.conflicts == ["peer link of companion 1: a peer at 127.0.0.1:40102 uses system id 1, the id of "
                            "companion 1 at 127.0.0.1:40002"]


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.floats(0.0, 1.499), min_size=1, max_size=20), st.floats(0.0, 20.0), st.booleans())
def test_claims_no_burst_shorter_than_the_live_span_changes_anything(offsets: list[float], at_s: float,
                                                                     own: bool) -> None:
    """Any number of forged frames within less than 1.5 s, at any time, from one address, with the owner speaking
    every 20 ms: every forged frame dropped, every owner frame kept, no conflict, the owner unchanged."""
    cl = SystemClaims("l", live_s=3.0, own_id=1 if own else None, own_addr=PEER_A)
    sid = 1 if own else 2
    forged = sorted(at_s + o for o in offsets)
    t, i = 0.0, 0
    while t < at_s + 3.0:
        assert cl.observe(sid, PEER_A, t)
        while i < len(forged) and forged[i] <= t + 0.02:
            assert not cl.observe(sid, PEER_B, forged[i])
            i += 1
        t += 0.02
    assert cl.conflicts == [] and cl.owner(sid) == PEER_A and cl.dropped[sid] == len(forged)


def _alternate(f: Flight, seconds: float, send) -> None:
    """`seconds` of ticks, calling `send()` (a second sender's frame) after each."""
    for _ in range(round(seconds / f.wall_step_s)):
        f.ticks(1)
        send()


def test_companion_refuses_two_peers_with_one_id_before_the_flight() -> None:
    f = Flight(start_s=5.0)  # the flight starts after the duplicate is live
    f.ticks(10)
    assert f.c.refusal is None
    _alternate(f, 1.0, lambda: f.c.on_peer_datagram(encode_distance(f.peer, utc_ms(f.v), 4.0), PEER_B, f.wall))
    assert f.c.refusal is None  # 1 s of a second sender: not yet a live system
    _alternate(f, 0.6, lambda: f.c.on_peer_datagram(encode_distance(f.peer, utc_ms(f.v), 4.0), PEER_B, f.wall))
    assert f.c.refusal == ("peer link of companion 1: two systems with system id 2: 127.0.0.1:40002 and "
                           "127.0.0.1:40102")


def test_after_the_start_a_duplicate_peer_is_logged_counted_and_the_owner_flown() -> None:
    """Flying: the second sender's distances never reach the table, the conflict is an event and a count,
    not a refusal; the established peer's values keep coming."""
    f = Flight()
    f.ticks(80)
    assert f.c.phase == "FLYING"
    forger = Codec(2, COMPANION_COMPONENT)
    n = []
    _alternate(f, 2.0, lambda: n.append(f.c.on_peer_datagram(encode_distance(forger, utc_ms(f.v), 0.01), PEER_B,
                                                             f.wall)))
    assert set(n) == {0} and f.c.refusal is None
    assert f.c.peer_link.claims.dropped[2] == len(n) == 100
    assert f.c.peers.values[2].rho_m == pytest.approx(4.0)
    texts = [str(text) for _, text in f.c.events]
    assert sum("duplicate system id: peer link of companion 1: two systems with system id 2" in t
               for t in texts) == 1
    assert sum(t.startswith("transient sender: peer link of companion 1: 127.0.0.1:40102") for t in texts) == 1


def test_companion_refuses_a_peer_using_its_own_id() -> None:
    f = Flight(start_s=5.0)  # the flight starts after the duplicate is live
    f.c.peer_link.claims.own_addr = PEER_A
    f.ticks(3)
    me = Codec(1, COMPANION_COMPONENT)
    f.c.on_peer_datagram(encode_distance(me, 0, 3.0), PEER_B, f.wall)
    assert f.c.refusal is None  # one frame: a forgery, dropped
    _alternate(f, 1.6, lambda: f.c.on_peer_datagram(encode_distance(me, 0, 3.0), PEER_B, f.wall))
    assert f.c.refusal == ("peer link of companion 1: a peer at 127.0.0.1:40102 uses system id 1, the id of "
                           "companion 1 at 127.0.0.1:40002")


def test_companion_refuses_two_vehicles_with_one_id() -> None:
    f = Flight(start_s=5.0)  # the flight starts after the duplicate is live
    f.ticks(3)
    other = VehicleCore(VehicleConfig(instance=0))  # a second vehicle with system id 1, elsewhere
    _alternate(f, 1.6, lambda: f.c.on_vehicle_datagram(b"".join(other.heartbeat_frames()), f.wall,
                                                       ("127.0.0.1", 14582)))
    assert f.c.refusal == ("vehicle link of companion 1: two systems with system id 1: 127.0.0.1:14581 and "
                           "127.0.0.1:14582")


def test_companion_refuses_a_ground_station_using_its_id() -> None:
    f = Flight(start_s=5.0)  # the flight starts after the duplicate is live
    f.ticks(3)
    gcs = Codec(1, 190)  # a ground station set to system id 1
    hb = gcs.pack(gcs.mav.heartbeat_encode(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    f.c.on_vehicle_datagram(hb, f.wall, ("127.0.0.1", 14550))
    assert f.c.refusal is None
    _alternate(f, 1.6, lambda: f.c.on_vehicle_datagram(hb, f.wall, ("127.0.0.1", 14550)))
    assert f.c.refusal == ("vehicle link of companion 1: a system at 127.0.0.1:14550 (component 190) uses system "
                           "id 1, this companion's (the vehicle is at 127.0.0.1:14581)")


def test_replayed_input_without_addresses_never_conflicts() -> None:
    """verify feeds recorded frames without addresses: nothing to compare, nothing refused."""
    f = Flight()
    f.ticks(3)
    forger = Codec(2, COMPANION_COMPONENT)
    assert f.c.on_peer_datagram(encode_distance(forger, utc_ms(f.v), 3.0)) == 1
    assert f.c.refusal is None


def test_simulator_keeps_the_first_sender_of_a_system_id() -> None:
    """Two addresses sending as system id 245 to one vehicle: the other one's commands are dropped from the first
    (no ACK); once it has sent for 1.5 s with the owner alive the conflict names both, and everyone is told
    (STATUSTEXT WARNING)."""
    from conftest import Gcs

    v = VehicleCore(VehicleConfig())
    gcs = Gcs()
    me, other = ("127.0.0.1", 5000), ("127.0.0.1", 6000)
    assert v.receive(gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), me, 0.0)
    v.take_outbox()
    assert v.receive(gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), other, 0.1) == []
    assert v.take_outbox() == [] and v.claims.conflicts == []
    assert v.receive(gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), me, 1.0)
    v.take_outbox()
    assert v.receive(gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), other, 1.6) == []
    assert v.claims.conflicts == ["vehicle 1: two systems with system id 245: 127.0.0.1:5000 and 127.0.0.1:6000"]
    texts = [m for data, addr in v.take_outbox() for m in gcs.parse(data) if m.get_type() == "STATUSTEXT"]
    assert [(t.severity, t.text) for t in texts] == [(MAV.MAV_SEVERITY_WARNING, "duplicate id 245: refused")]
    assert v.receive(gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0), other, 1.7) == []
    assert v.take_outbox() == [] and not v.armed

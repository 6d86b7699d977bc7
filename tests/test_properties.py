"""Property-based tests (hypothesis) on every parser and sans-IO core: random and mutated input never raises
and never changes state unless it is valid and addressed to the receiver; each property states an exact
invariant (what is kept, what is dropped, and under which counter)."""

from __future__ import annotations

import copy
import math
import struct
from collections import Counter
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink2

from companion.core import Companion, CompanionConfig
from companion.link.codec import Codec
from companion.link.signing import NEW_STREAM_MAX_AGE, STAMP_PER_S, Verifier, wall_stamp
from companion.link.tlog import scan_bytes
from mission.spec.schema import MissionError, parse
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

# examples and deadline only: randomness, database and health checks come from the profile tests/conftest.py loads
SETTINGS = settings(max_examples=300, deadline=None)
GCS = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
MAGIC = (0xFD, 0xFE)  # MAVLink 2 / 1 start bytes


def _frame(msg: Any, mav: Any = GCS) -> bytes:
    """One packed frame of `msg` from `mav` (the ground station by default)."""
    return bytes(msg.pack(mav))


VALID = [
    _frame(GCS.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
    _frame(GCS.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)),
    _frame(GCS.set_attitude_target_encode(0, 1, 1, 0x07, (1, 0, 0, 0), 0, 0, 0, 0.6)),
    _frame(GCS.param_set_encode(1, 1, b"SIM_MASS", 0.7, 9)),
    _frame(GCS.named_value_float_encode(10, b"rho", 3.0)),
]


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid frame with some bytes flipped, cut short, or with garbage around it."""
    f = bytearray(draw(st.sampled_from(VALID)))
    for _ in range(draw(st.integers(0, 4))):
        i = draw(st.integers(0, len(f) - 1))
        f[i] = draw(st.integers(0, 255))
    cut = draw(st.integers(1, len(f)))
    return draw(st.binary(max_size=8)) + bytes(f[:cut]) + draw(st.binary(max_size=8))


datagrams = st.one_of(st.binary(max_size=300), mutated())
no_magic = st.binary(min_size=1, max_size=40).map(lambda b: bytes(x for x in b if x not in MAGIC) or b"\x00")


@st.composite
def common_frames(draw: st.DrawFn) -> bytes:
    """A valid MAVLink 2 frame of the common dialect from any sender: per-tick messages (the codec's fast path)
    and others (pymavlink's parser)."""
    mav = mavlink2.MAVLink(None, srcSystem=draw(st.integers(1, 255)), srcComponent=draw(st.integers(0, 255)))
    mav.seq = draw(st.integers(0, 255))
    t = draw(st.integers(0, 2**32 - 1))
    x = draw(st.floats(width=32, allow_nan=False, allow_infinity=False))
    make = draw(st.sampled_from([
        lambda: mav.local_position_ned_encode(t, x, x, x, x, x, x),
        lambda: mav.attitude_encode(t, x, x, x, x, x, x),
        lambda: mav.named_value_float_encode(t, b"rho", x),
        lambda: mav.heartbeat_encode(2, 12, 0, t, 4, 3),
        lambda: mav.command_long_encode(1, 1, 400, 0, x, 0, 0, 0, 0, 0, 0),
        lambda: mav.param_set_encode(1, 1, b"SIM_MASS", x, 9),
        lambda: mav.statustext_encode(6, b"hello"),
        lambda: mav.system_time_encode(t, t),
    ]))
    return _frame(make(), mav)


def _vehicle_state(v: VehicleCore) -> tuple:
    sp = v.setpoint
    return (v.armed, v.mode, v.failsafe, v.state, v.last_setpoint_s, sp.phi_rad, sp.theta_rad, sp.thrust_norm,
            v.cfg.airframe.mass_kg)


def _addressed_valid(data: bytes) -> bool:
    """Does the datagram hold a frame that parses cleanly and targets system 1 (or broadcast)?"""
    for m in Codec(255, 0).parse(data):
        if getattr(m, "target_system", 0) in (0, 1):
            return True
    return False


def _oracle_parse(data: bytes) -> list[Any]:
    """Messages of a datagram by pymavlink's own parser, independent of the project's codec."""
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    try:
        msgs = rx.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - pymavlink raises on some malformed headers; then nothing is valid
        return []
    return [m for m in msgs if not isinstance(m, (mavlink2.MAVLink_bad_data, mavlink2.MAVLink_unknown))]


# ---------------------------------------------------------------------------------------------- codec
@st.composite
def codec_datagram(draw: st.DrawFn) -> tuple[bytes, list[bytes], Counter[str]]:
    """(datagram, the valid frames it holds, the drop counters it must add): optional junk (no start byte: one
    bad run each) around one body: valid frames, a frame cut short, a frame with a corrupted byte, a frame of a
    message the common dialect does not know, or junk alone."""
    kind = draw(st.sampled_from(["valid", "truncated", "bad_crc", "unknown", "junk"]))
    expect: Counter[str] = Counter()
    frames: list[bytes] = []
    if kind == "junk":
        return draw(no_magic), [], Counter(bad_data=1)
    if kind == "valid":
        frames = draw(st.lists(common_frames(), min_size=1, max_size=3))
        body = b"".join(frames)
    elif kind == "truncated":
        f = draw(common_frames())
        body = f[: draw(st.integers(1, len(f) - 1))]
        expect["truncated"] += 1
    elif kind == "bad_crc":
        f = bytearray(draw(common_frames()))
        i = draw(st.integers(10, len(f) - 1))  # payload or CRC bytes: the framing stays intact
        f[i] ^= draw(st.integers(1, 255))
        body = bytes(f)
        expect["bad_crc"] += 1
    else:
        mav = apm.MAVLink(None, srcSystem=draw(st.integers(1, 255)), srcComponent=1)
        body = _frame(mav.ahrs_encode(0, 0, 0, 0, 0, 0, 0), mav)
        expect["unknown_message"] += 1
    prefix = draw(st.one_of(st.just(b""), no_magic))
    suffix = b"" if kind == "truncated" else draw(st.one_of(st.just(b""), no_magic))
    expect["bad_data"] += bool(prefix) + bool(suffix)
    return prefix + body + suffix, frames, expect


@SETTINGS
@given(st.lists(codec_datagram(), min_size=1, max_size=8))
def test_codec_returns_exactly_the_valid_frames_and_counts_every_bad_input(batch):
    """Per datagram exactly its valid frames come out; the drop counters equal the bad inputs generated, by kind."""
    c = Codec(1, 1)
    expect: Counter[str] = Counter()
    for data, frames, adds in batch:
        msgs = c.parse(data)
        assert [bytes(m.get_msgbuf()) for m in msgs] == frames
        expect += adds
    assert +c.dropped == expect  # every bad input, under its reason; nothing else


@SETTINGS
@given(datagrams)
def test_codec_never_raises_and_counts_what_it_drops(data):
    """Random and mutated bytes: no exception, and a datagram that yields nothing leaves a count behind."""
    c = Codec(1, 1)
    msgs = c.parse(data)
    assert all(m.get_header().mlen is not None for m in msgs)
    if data and not msgs:
        assert sum(c.dropped.values()) >= 1  # a datagram that yields nothing is counted as dropped


# ---------------------------------------------------------------------------------------------- vehicle
@SETTINGS
@given(datagrams)
def test_vehicle_state_changes_only_on_valid_addressed_input(data):
    v = VehicleCore(VehicleConfig(instance=0))
    before = copy.deepcopy(_vehicle_state(v))
    v.receive(data, ("x", 1), 0.0)
    v.advance(0.02)
    ref = VehicleCore(VehicleConfig(instance=0))
    ref.advance(0.02)
    if not _addressed_valid(data):
        assert _vehicle_state(v)[:3] == before[:3]
        assert _vehicle_state(v) == _vehicle_state(ref)
    # a NaN never reaches the physics, whatever came in
    assert all(math.isfinite(x) for x in v.state)
    assert 0.0 <= v.setpoint.thrust_norm <= 1.0


# ---------------------------------------------------------------------------------------------- companion
OWN_ID, PEER_IDS = 1, (2, 3)
# Well inside / outside the receiver's admission window (companion/peers.py: stamps at most 0.5 s ahead of its own
# clock and 1 s behind, distances up to 10 km): a genuine peer leads by one control tick plus jitter.
NEAR_MS = st.integers(-500, 100)
FAR_MS = st.one_of(st.integers(5_000, 10**7), st.integers(-10**6, -5_000))
GOOD_RHO = st.floats(0.0, 1000.0, width=32)
BAD_RHO = st.one_of(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(-1e6, -0.5, width=32),
                    st.floats(1e5, 1e30))


@st.composite
def peer_datagram(draw: st.DrawFn, clock_ms: int) -> bytes:
    """1-3 frames on the peer link: distances from the genuine peers, from ourselves and strangers, with good and
    bad distances and stamps; other names; heartbeats; or random bytes."""
    if draw(st.integers(0, 9)) == 0:
        return draw(datagrams)
    out = b""
    for _ in range(draw(st.integers(1, 3))):
        mav = mavlink2.MAVLink(None, srcSystem=draw(st.sampled_from([*PEER_IDS, *PEER_IDS, OWN_ID, 4, 245])),
                               srcComponent=191)
        mav.seq = draw(st.integers(0, 255))
        stamp = max(0, clock_ms + draw(st.one_of(NEAR_MS, NEAR_MS, FAR_MS)))
        rho = draw(st.one_of(GOOD_RHO, GOOD_RHO, BAD_RHO))
        kind = draw(st.sampled_from(["rho", "rho", "rho", "other_name", "heartbeat"]))
        if kind == "heartbeat":
            msg = mav.heartbeat_encode(18, 8, 0, 0, 4, 3)
        else:
            msg = mav.named_value_float_encode(stamp, b"rho" if kind == "rho" else b"rhox", rho)
        out += _frame(msg, mav)
    return out


@st.composite
def peer_scenario(draw: st.DrawFn) -> tuple[int, list[bytes]]:
    """The receiver's own clock (its last telemetry stamp) and what arrives on its peer link."""
    clock_ms = draw(st.integers(2_000, 10**7))
    return clock_ms, draw(st.lists(peer_datagram(clock_ms), max_size=12))


def _is_good(m: Any, clock_ms: int) -> bool:
    """Is `m` a distance the receiver must take: from a genuine peer, named rho, plausible, in the window?"""
    return (m.get_msgId() == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT and m.name == "rho"
            and m.get_srcSystem() in PEER_IDS and math.isfinite(m.value) and 0.0 <= m.value <= 1000.0
            and -500 <= m.time_boot_ms - clock_ms <= 100)


@SETTINGS
@given(peer_scenario())
def test_companion_peer_table_holds_exactly_the_newest_valid_distances(scenario):
    """Only genuine peers' plausible, in-window distances enter, newest stamp first; every other one is counted
    (a forged far-future stamp or an absurd distance must not lock a peer out)."""
    clock_ms, batch = scenario
    c = Companion(CompanionConfig(vehicle_id=OWN_ID, peer_ids=PEER_IDS))
    own = mavlink2.MAVLink(None, srcSystem=OWN_ID, srcComponent=1)
    # its UTC (SYSTEM_TIME) equals its boot clock here, so the peers' UTC stamps read as boot-clock stamps
    c.on_vehicle_datagram(_frame(own.system_time_encode(clock_ms * 1000, clock_ms), own)
                          + _frame(own.local_position_ned_encode(clock_ms, 5.0, 0, -1, 0, 0, 0), own), 0.0)
    assert c.tel.stamp_ms == clock_ms and c.utc_ms == clock_ms
    expect: dict[int, tuple[int, float]] = {}
    offered = taken = 0
    for data in batch:
        newest = 0
        for m in _oracle_parse(data):
            offered += 1
            if _is_good(m, clock_ms) and (m.get_srcSystem() not in expect
                                          or m.time_boot_ms > expect[m.get_srcSystem()][0]):
                expect[m.get_srcSystem()] = (m.time_boot_ms, m.value)
                newest += 1
        got = c.on_peer_datagram(data)
        assert got == newest
        taken += got
    assert {i: (v.stamp_ms, v.rho_m) for i, v in c.peers.values.items()} == expect
    # every message that reached the table and was not taken is counted under a reason; heartbeats (accepted
    # from anyone, ignored for control) are counted apart
    assert taken + sum(c.peers.dropped.values()) + sum(c.peer_link.heartbeats.values()) == offered


@SETTINGS
@given(st.lists(datagrams, max_size=5))
def test_companion_never_raises_on_random_input(batch):
    """Random bytes on both links: no exception, and nothing non-finite or from a stranger in the peer table."""
    c = Companion(CompanionConfig(vehicle_id=OWN_ID, peer_ids=PEER_IDS))
    for d in batch:
        c.on_vehicle_datagram(d, 0.0)
        c.on_peer_datagram(d)
        c.poll(0.0)
    for v in c.peers.values.values():
        assert math.isfinite(v.rho_m) and v.rho_m >= 0.0
    assert set(c.peers.values) <= set(PEER_IDS)


# ---------------------------------------------------------------------------------------------- tlog scanner
@SETTINGS
@given(st.binary(max_size=2000))
def test_tlog_scanner_accounts_for_every_byte(data):
    """Any bytes: each one is in exactly one record or counted as skipped; problem() is None only for a clean log."""
    scan = scan_bytes(data)
    assert scan.size == len(data)
    assert scan.skipped + sum(8 + len(f) for _, f in scan.records) == len(data)
    assert (scan.first_bad_offset is None) == (scan.skipped == 0)
    assert 0 <= scan.tail <= scan.skipped
    assert (scan.problem() is None) == (bool(scan.records) and scan.skipped == 0 and not scan.mavlink1
                                        and not scan.unknown)


def _stamp_us(k: int) -> int:
    """The k-th of increasing 2023-ish microsecond stamps none of whose bytes is a MAVLink start byte."""
    digits = []
    for _ in range(4):
        k, d = divmod(k, 0xFD)
        digits.append(d)
    return 0x0006_0000_0000_0000 + int.from_bytes(bytes(reversed(digits)), "big")


@st.composite
def tlog_piece_frames(draw: st.DrawFn) -> tuple[bytes, str]:
    """A record's frame and its kind: MAVLink 2 (common), MAVLink 1, or MAVLink 2 of another dialect."""
    kind = draw(st.sampled_from(["v2", "v2", "v1", "other"]))
    if kind == "v2":
        return draw(common_frames()), kind
    t = draw(st.integers(0, 2**32 - 1))
    if kind == "v1":
        mav = mavlink1.MAVLink(None, srcSystem=draw(st.integers(1, 255)), srcComponent=1)
        return _frame(mav.attitude_encode(t, 0.5, 0, 0, 0, 0, 0), mav), kind
    mav = apm.MAVLink(None, srcSystem=draw(st.integers(1, 255)), srcComponent=1)
    return _frame(mav.ahrs_encode(0.25, 0, 0, 0, 0, 0, 0), mav), kind


@st.composite
def tlog_with_damage(draw: st.DrawFn) -> dict:
    """A tlog of valid records with junk between them (no start byte, so it cannot hide a record) and maybe a
    last record cut inside its frame; with the exact records, counts and offsets a reader must report."""
    n = draw(st.integers(1, 12))
    ks = sorted(draw(st.lists(st.integers(0, 10**8), min_size=n, max_size=n, unique=True)))
    data, records, skipped, first_bad, v1, other = b"", [], 0, None, 0, 0
    for k in ks:
        junk = draw(st.one_of(st.just(b""), st.just(b""), no_magic))
        if junk:
            first_bad = len(data) if first_bad is None else first_bad
            skipped += len(junk)
            data += junk
        frame, kind = draw(tlog_piece_frames())
        if kind == "other" and not records:
            frame = draw(common_frames())  # first record of an unknown message: only vouched for in 2001-2100
            kind = "v2"
        us = _stamp_us(k)
        data += struct.pack(">Q", us) + frame
        records.append((us, frame))
        v1 += kind == "v1"
        other += kind == "other"
    tail = 0
    if draw(st.booleans()):
        frame, _ = draw(tlog_piece_frames())
        cut = struct.pack(">Q", _stamp_us(10**8 + 1)) + frame
        tail = draw(st.integers(9, len(cut) - 1))  # the stamp and at least the start byte
        first_bad = len(data) if first_bad is None else first_bad
        data += cut[:tail]
        skipped += tail
    return {"data": data, "records": records, "skipped": skipped, "first_bad": first_bad, "tail": tail,
            "mavlink1": v1, "unknown": other}


@SETTINGS
@given(tlog_with_damage())
def test_tlog_scanner_keeps_every_record_and_counts_exactly_the_damage(log):
    scan = scan_bytes(log["data"])
    assert scan.records == log["records"]
    assert scan.skipped == log["skipped"] and scan.first_bad_offset == log["first_bad"]
    assert scan.tail == log["tail"] and scan.mavlink1 == log["mavlink1"] and scan.unknown == log["unknown"]
    assert scan.skipped + sum(8 + len(f) for _, f in scan.records) == len(log["data"])


# ---------------------------------------------------------------------------------------------- verifier
KEY, WRONG_KEY = bytes(range(32)), bytes(range(1, 33))
FRESH_S = st.integers(-50, 50)  # seconds from now: a new stream may start up to 60 s in the past
STALE_S = st.integers(-10**6, -70)  # a new stream this old is a captured replay


def _signed(sysid: int, link: int, stamp: int, key: bytes, value: float) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link, stamp
    return _frame(mav.named_value_float_encode(1000, b"rho", value), mav)


def _recrc(frame: bytearray) -> bytes:
    """Recompute a MAVLink 2 frame's CRC after its payload changed (the signature is left as it was)."""
    n = frame[1]
    crc = mavlink2.x25crc(bytes(frame[1:10 + n]))
    crc.accumulate(bytes([mavlink2.MAVLink_named_value_float_message.crc_extra]))
    frame[10 + n:12 + n] = struct.pack("<H", crc.crc)
    return bytes(frame)


@st.composite
def signing_events(draw: st.DrawFn, now: int) -> list[tuple[str, bytes, tuple[int, int, int], int]]:
    """(kind, frame, stream, stamp) on a signed link: genuine frames (fresh or captured-old stamps), frames signed
    with a wrong key or with a tampered payload (re-CRC'd, so only the signature can tell; any stamp, far future
    included), replays of earlier genuine frames, unsigned commands and unsigned heartbeats."""
    events: list[tuple[str, bytes, tuple[int, int, int], int]] = []
    for _ in range(draw(st.integers(1, 15))):
        kind = draw(st.sampled_from(["genuine", "genuine", "wrong_key", "tampered", "replay", "unsigned",
                                     "heartbeat"]))
        sysid, link = draw(st.sampled_from([2, 3])), draw(st.sampled_from([0, 1]))
        stream = (sysid, 191, link)
        offset_s = draw(st.one_of(FRESH_S, FRESH_S, STALE_S, st.integers(60, 10**6)))
        stamp = max(1, now + offset_s * STAMP_PER_S + draw(st.integers(0, STAMP_PER_S)))
        value = draw(st.floats(0, 100, width=32))
        if kind == "replay":
            earlier = [e for e in events if e[0] == "genuine"]
            if earlier:
                events.append(draw(st.sampled_from(earlier)))
            continue
        if kind == "unsigned" or kind == "heartbeat":
            mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
            msg = (mav.heartbeat_encode(18, 8, 0, 0, 4, 3) if kind == "heartbeat"
                   else mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            events.append((kind, _frame(msg, mav), stream, 0))
            continue
        frame = _signed(sysid, link, stamp, WRONG_KEY if kind == "wrong_key" else KEY, value)
        if kind == "tampered":
            f = bytearray(frame)
            f[10 + draw(st.integers(0, f[1] - 1))] ^= draw(st.integers(1, 255))
            frame = _recrc(f)
        events.append((kind, frame, stream, stamp))
    return events


@SETTINGS
@given(st.data())
def test_verifier_takes_genuine_frames_and_counts_every_rejection_by_reason(data):
    now_utc_s = 1_800_000_000.0  # the verifier's injected clock: fixed, so FRESH/STALE are exact
    now = wall_stamp(now_utc_s)
    events = data.draw(signing_events(now))
    c = Codec(1, 191, KEY, clock=lambda: now_utc_s)
    held: dict[tuple[int, int, int], int] = {}
    expect: Counter[str] = Counter()
    for kind, frame, stream, stamp in events:
        if kind in ("heartbeat", "unsigned"):  # PX4 takes HEARTBEAT unsigned; our signed links take nothing
            reason = "unsigned"
        elif kind == "unsigned":
            reason = "unsigned"
        elif kind in ("wrong_key", "tampered"):
            reason = "bad_signature"
        elif stream in held:
            reason = "replayed" if stamp <= held[stream] else None
        else:
            reason = "replayed" if stamp + NEW_STREAM_MAX_AGE < now else None
        if reason is None and kind != "heartbeat":
            held[stream] = stamp  # only a genuine frame moves a stream's stamp: forgeries cannot lock it out
        msgs = c.parse(frame)
        assert [bytes(m.get_msgbuf()) for m in msgs] == ([frame] if reason is None else []), (kind, reason)
        expect[reason or "accepted"] += 1
    del expect["accepted"]
    assert +c.dropped == expect
    assert c.verifier is not None and c.verifier.streams == held


@SETTINGS
@given(datagrams)
def test_verifier_never_accepts_a_frame_it_cannot_authenticate(data):
    """Random and mutated input: nothing here was signed with this key, so only unsigned heartbeats pass."""
    v = Verifier(KEY, lambda: 1_800_000_000.0)
    reason = v.check(data)
    if len(data) < 12 or data[0] != 0xFD:
        assert reason == "not_mavlink2"
    elif data[2] & 1:
        assert reason == "bad_signature"
    else:
        assert reason == (None if int.from_bytes(data[7:10], "little") in v.unsigned_allowed else "unsigned")
    assert not v.streams  # nothing it could not authenticate moved a stream's stamp


_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
              st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)
_keys = st.sampled_from(["mission", "clock", "rates", "airframe", "gains", "rendezvous", "ports", "vehicles",
                         "security", "bogus"])


@SETTINGS
@given(st.dictionaries(_keys, _values, max_size=5))
def test_mission_parser_fails_only_with_mission_errors(doc):
    try:
        parse(doc)
    except MissionError as exc:
        assert "\n" not in str(exc)


_f32 = st.floats(width=32, allow_nan=False)


@SETTINGS
@given(st.integers(0, 2**32 - 1), _f32, _f32, _f32, _f32, st.integers(1, 255), st.text("abcrho", max_size=10),
       st.booleans(), st.integers(0, 255))
def test_fast_decoder_builds_exactly_what_pymavlink_builds(t, a, b, c, d, sysid, name, signed, seq):
    """The per-tick fast path of Codec.parse must be indistinguishable from pymavlink's parser."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.seq = seq
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(32), True, 1000
    msgs = [mav.local_position_ned_encode(t, a, b, c, d, a, b), mav.attitude_encode(t, a, b, c, d, a, b),
            mav.named_value_float_encode(t, name.encode(), a),
            mav.set_attitude_target_encode(t, sysid, 1, 7, (a, b, c, d), 0, 0, 0, a),
            mav.attitude_target_encode(t, 7, (a, b, c, d), a, b, c, d),
            mav.heartbeat_encode(2, 12, sysid, t, 4, 3)]
    data = b"".join(bytes(m.pack(mav)) for m in msgs)
    fast = Codec(9, 9).parse(data)
    slow_codec = Codec(9, 9)
    slow_codec._parse_fast = lambda _d: None
    slow = slow_codec.parse(data)
    assert len(fast) == len(slow) == len(msgs)
    for x, y in zip(fast, slow):
        assert type(x) is type(y)
        assert x.__dict__.keys() == y.__dict__.keys()
        for k in x.__dict__:
            if k == "_header":
                assert x._header.__dict__ == y._header.__dict__
            else:
                xv, yv = x.__dict__[k], y.__dict__[k]
                assert xv == yv or (xv != xv and yv != yv), k  # NaN-safe equality

"""Property-based tests (hypothesis) on every parser and sans-IO core: random and mutated input never raises
and never changes state unless it is valid and addressed to the receiver."""

from __future__ import annotations

import copy
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from companion.autopilot import Companion, CompanionConfig
from companion.link.codec import Codec
from companion.link.signing import Verifier
from companion.link.tlog import scan_bytes
from mission.spec import MissionError, parse
from simlink.vehicle import VehicleConfig, VehicleCore

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
GCS = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)


def _frame(msg) -> bytes:
    return bytes(msg.pack(GCS))


VALID = [
    _frame(GCS.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
    _frame(GCS.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)),
    _frame(GCS.set_attitude_target_encode(0, 1, 1, 0x07, (1, 0, 0, 0), 0, 0, 0, 0.6)),
    _frame(GCS.param_set_encode(1, 1, b"SIM_MASS", 0.7, 9)),
    _frame(GCS.named_value_float_encode(10, b"rho", 3.0)),
]


@st.composite
def mutated(draw) -> bytes:
    """A valid frame with some bytes flipped, cut short, or with garbage around it."""
    f = bytearray(draw(st.sampled_from(VALID)))
    for _ in range(draw(st.integers(0, 4))):
        i = draw(st.integers(0, len(f) - 1))
        f[i] = draw(st.integers(0, 255))
    cut = draw(st.integers(1, len(f)))
    return draw(st.binary(max_size=8)) + bytes(f[:cut]) + draw(st.binary(max_size=8))


datagrams = st.one_of(st.binary(max_size=300), mutated())


def _vehicle_state(v: VehicleCore):
    sp = v.setpoint
    return (v.armed, v.mode, v.failsafe, v.state, v.last_setpoint_s, sp.phi_rad, sp.theta_rad, sp.thrust_norm,
            v.cfg.airframe.mass_kg)


def _addressed_valid(data: bytes) -> bool:
    """Does the datagram hold a frame that parses cleanly and targets system 1 (or broadcast)?"""
    for m in Codec(255, 0).parse(data):
        if getattr(m, "target_system", 0) in (0, 1):
            return True
    return False


@SETTINGS
@given(datagrams)
def test_codec_never_raises_and_counts(data):
    c = Codec(1, 1)
    msgs = c.parse(data)
    assert isinstance(msgs, list)
    assert all(m.get_header().mlen is not None for m in msgs)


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


@SETTINGS
@given(st.lists(datagrams, max_size=5))
def test_companion_never_raises_and_peer_table_only_takes_valid_distances(batch):
    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,)))
    for d in batch:
        c.on_vehicle_datagram(d, 0.0)
        c.on_peer_datagram(d)
        c.poll(0.0)
    for v in c.peers.values.values():
        assert math.isfinite(v.rho_m) and v.rho_m >= 0.0
    assert set(c.peers.values) <= {2}


@SETTINGS
@given(st.binary(max_size=2000))
def test_tlog_scanner_never_raises(data):
    scan = scan_bytes(data)
    assert scan is not None


@SETTINGS
@given(datagrams)
def test_verifier_never_accepts_a_forged_signed_frame(data):
    v = Verifier(bytes(32))
    if len(data) >= 12 and data[0] == 0xFD and data[2] & 1:
        # nothing here was signed with the zero key, so any signed frame must be rejected
        assert v.check(data) is not None
    else:
        v.check(data)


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

"""The companion's cheaper per-tick paths (the fast decoders and framing) against the paths they stand in for.

Each fast path must give the very bytes or values of the general one (pymavlink's packer and parser), and leave
everything unusual to the general path with its counters.
"""

from __future__ import annotations

import contextlib
import copy
import select
import socket
import struct
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from companion.link import frame as wire
from companion.link.codec import _PACK_FAST, Codec, TimesyncV2, telemetry_frames
from companion.link.tlog import TlogWriter, scan_tlog
from companion.link.udp import UdpLoop, bind_udp
from companion.peers import decode_distance, decode_distances, encode_distance

SETTINGS = settings(max_examples=300, deadline=None)
CLASSES = sorted(_PACK_FAST, key=lambda c: c.id)

_INT_RANGE = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _field(ftype: str, n: int) -> st.SearchStrategy[Any]:
    """Values a generated message accepts for one field of type `ftype` with array length `n` (0: scalar)."""
    if ftype == "char":
        return st.binary(max_size=max(n, 1)).map(lambda b: b.replace(b"\x00", b"a"))
    if ftype in ("float", "double"):
        one: st.SearchStrategy[Any] = st.floats(width=32 if ftype == "float" else 64, allow_nan=False)
    else:
        lo, hi = _INT_RANGE[ftype]
        # zeros often: MAVLink 2 strips a payload's trailing zero bytes, the case most worth checking
        one = st.one_of(st.just(0), st.integers(lo, hi))
    return st.lists(one, min_size=n, max_size=n) if n else one


@st.composite
def _messages(draw: st.DrawFn) -> Any:
    """Any message of the dialect (TIMESYNC as TimesyncV2, with its extension fields), random fields."""
    cls = draw(st.sampled_from(CLASSES))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    return cls(*[draw(_field(types[name], lengths[name])) for name in cls.fieldnames])


@SETTINGS
@given(_messages(), st.integers(1, 255), st.integers(0, 255), st.integers(0, 255))
def test_unsigned_pack_gives_pymavlink_bytes_for_every_message_of_the_dialect(msg, sysid, compid, seq):
    """Codec.pack frames an unsigned message itself (frame.build_v2 around the message's own payload): byte for
    byte what pymavlink's `pack` builds, for every generated class (STATUSTEXT's field named `id` included), with
    the same sequence number, advanced the same way."""
    ref = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    ref.seq = seq
    expected = bytes(msg.pack(ref))
    codec = Codec(sysid, compid)
    codec.mav.seq = seq
    assert codec.pack(msg) == expected
    assert codec.mav.seq == (seq + 1) % 256
    assert "_pack" not in msg.__dict__  # the stand-in is gone: the message packs as before afterwards
    assert bytes(msg.pack(ref)) == expected


def _filled(cls: Any, k: int) -> Any:
    """A message of `cls` with every field k (chars: k letters, arrays: k in each element; 0 = all zeros)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    vals = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        one = b"x" * min(k, max(n, 1)) if ftype == "char" else (float(k) if ftype in ("float", "double") else k)
        vals.append(one if ftype == "char" or not n else [one] * n)
    return cls(*vals)


def test_unsigned_pack_gives_pymavlink_bytes_for_each_class_all_zeros_and_all_set():
    """Every class of the table, deterministically (hypothesis samples them): all zeros (the payload stripped to
    one byte) and every field 1."""
    assert mavlink2.MAVLink_statustext_message in _PACK_FAST  # has a field named `id`: the frame's id is not it
    for cls in CLASSES:
        for k in (0, 1):
            msg = _filled(cls, k)
            ref = mavlink2.MAVLink(None, srcSystem=7, srcComponent=191)
            assert Codec(7, 191).pack(msg) == bytes(msg.pack(ref)), cls.__name__


def test_a_hand_written_message_class_packs_through_its_own_pack():
    """A class outside the dialect's table (a subclass someone wrote) is never framed by the fast path."""

    class Odd(mavlink2.MAVLink_heartbeat_message):
        def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
            return b"odd"

    assert Odd not in _PACK_FAST and Codec(1, 1).pack(Odd(1, 2, 3, 4, 5, 6)) == b"odd"
    assert TimesyncV2 in _PACK_FAST  # the one replacement in the table packs its extension fields itself


def test_signed_pack_is_pymavlink_signing():
    """With a key the fast path is off: the frame is pymavlink's signed frame (checked by our verifier)."""
    key = bytes(range(32))
    codec = Codec(3, 191, key, clock=lambda: 1_800_000_000.0)
    frame = codec.pack(codec.mav.named_value_float_encode(5, b"rho", 1.5))
    assert wire.header(frame).signed and len(frame) == wire.MIN_LEN_V2 + frame[1] + wire.SIGNATURE_LEN
    rx = Codec(9, 9, key, clock=lambda: 1_800_000_000.0)
    [m] = rx.parse(frame)
    assert (m.time_boot_ms, m.value) == (5, 1.5) and not rx.dropped


_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False, min_value=0.0, max_value=10_000.0)


@SETTINGS
@given(st.lists(st.tuples(st.integers(1, 255), st.integers(0, 2**32 - 1), _f32), min_size=1, max_size=12),
       st.integers(0, 11), st.integers(0, 7), st.sampled_from(["crc", "name", "cut", "tail", "other", "none"]))
def test_fast_distances_equal_the_codec_or_defer_to_it(peers, which, bit, damage):
    """A datagram of "rho" frames: decode_distances reads exactly what the codec's messages say. One damaged
    frame (a flipped CRC bit, another name, a cut frame, trailing bytes, another message) makes it defer the whole
    datagram (None) to the codec, which drops and counts what is wrong and keeps the rest."""
    frames = [encode_distance(Codec(sid, 191), stamp, rho) for sid, stamp, rho in peers]
    which %= len(frames)
    if damage == "crc":
        f = frames[which]
        frames[which] = f[:-2] + bytes([f[-2] ^ (1 << bit)]) + f[-1:]
    elif damage == "name":
        c = Codec(peers[which][0], 191)
        frames[which] = c.pack(c.mav.named_value_float_encode(peers[which][1], b"rhp", peers[which][2]))
    elif damage == "other":
        c = Codec(peers[which][0], 191)
        frames[which] = c.pack(c.mav.heartbeat_encode(18, 8, 0, 0, 4, 3))
    data = b"".join(frames)
    if damage == "cut":
        data = data[:-1]
    elif damage == "tail":
        data += b"\x00"
    fast = decode_distances(data)
    codec = Codec(100, 191)
    slow = [decode_distance(m) for m in codec.parse(data)]
    if damage == "none":
        assert fast == slow and len(fast) == len(peers) and not codec.dropped
    else:
        assert fast is None
        if damage in ("crc", "cut", "tail"):
            assert sum(codec.dropped.values()) >= 1  # counted by the robust path, as before


def test_write_all_records_every_frame_with_strictly_increasing_stamps(tmp_path: Path):
    """One clock reading per batch: stamps still strictly increase (+1 us within a batch, and past a write with a
    stamp from the future), every frame is recorded in order, and close() leaves all of it on disk."""
    path = tmp_path / "w.tlog"
    w = TlogWriter(path)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(6):
        frames.append(bytes(enc.heartbeat_encode(2, 12, 0, i, 4, 3).pack(enc)))
        enc.seq += 1
    future_us = int(time.time() * 1e6) + 10_000_000  # 10 s ahead: the batch must continue after it
    w.write(frames[0], stamp_us=future_us)
    w.write_all(frames[1:4])
    w.write_all([])
    w.write_all(frames[4:])
    assert w.records == 6
    w.close()
    w.write_all(frames)  # after close: ignored, no exception
    records = scan_tlog(path).records
    assert [f for _, f in records] == frames
    stamps = [s for s, _ in records]
    assert stamps == list(range(future_us, future_us + 6))


@pytest.mark.parametrize("epoll", [True, False])
def test_udp_loop_drains_lower_priority_first_and_every_queued_datagram(epoll: bool, monkeypatch):
    """The epoll loop (and its selectors fallback): datagrams already queued on two sockets are handed over
    socket by socket, the lower priority first, all of them in one pass, then `service` runs; loopback only,
    bounded by the loop time."""
    if not epoll:
        monkeypatch.delattr(select, "epoll")
    lo, hi = bind_udp(), bind_udp()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got: list[tuple[str, bytes]] = []
    loop = UdpLoop()
    assert (loop._ep is not None) == epoll
    loop.add(hi, lambda d, _a, _t: got.append(("hi", d)), priority=1)
    loop.add(lo, lambda d, _a, _t: got.append(("lo", d)), priority=0)
    passes: list[int] = []

    def service(now: float) -> float:
        passes.append(len(got))
        if len(got) == 6:
            loop.stop()
        return now + 0.01

    try:
        for i in range(3):
            tx.sendto(struct.pack("B", i), hi.getsockname())
            tx.sendto(struct.pack("B", i), lo.getsockname())
        time.sleep(0.05)  # all six queued before the loop's first pass (loopback delivers at once)
        loop.run(service, duration_s=2.0)
    finally:
        loop.close()
        for s in (lo, hi, tx):
            s.close()
    assert got == [("lo", b"\x00"), ("lo", b"\x01"), ("lo", b"\x02"), ("hi", b"\x00"), ("hi", b"\x01"),
                   ("hi", b"\x02")]
    assert passes[:2] == [0, 6]  # one pass handed over every queued datagram


# ----------------------------------------------------------------- the vehicle's telemetry datagram from its bytes
_TELEMETRY_CLASSES = (mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_local_position_ned_message,
                      mavlink2.MAVLink_attitude_quaternion_message, mavlink2.MAVLink_global_position_int_message,
                      mavlink2.MAVLink_attitude_target_message)


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(_TELEMETRY_CLASSES), st.integers(0, 1)), min_size=1, max_size=6),
       st.integers(1, 255), st.integers(0, 255), st.data())
def test_telemetry_frames_read_what_pymavlink_reads(kinds, sysid, seq, data):
    """Any run of telemetry messages from the vehicle: every frame, its sequence number and (ATTITUDE,
    LOCAL_POSITION_NED) its fields in wire order are what pymavlink's parser makes of them."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    msgs = [cls(*[data.draw(_field(t, dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))[n]))
                  for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]) if k else _filled(cls, 0)
            for cls, k in kinds]
    frames = []
    for m in msgs:
        frames.append(bytes(m.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    got = telemetry_frames(b"".join(frames), sysid)
    ref = Codec(9, 9).parse(b"".join(frames))
    assert got is not None and len(got) == len(ref) == len(msgs)
    for (mid, fseq, frame, fields), m, f in zip(got, ref, frames, strict=True):
        assert (mid, fseq, frame) == (m.get_msgId(), m.get_seq(), f)
        if mid in (mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            assert fields == tuple(getattr(m, n) for n in m.ordered_fieldnames)
        else:
            assert fields == ()


def _telemetry_datagram(sysid: int = 1, compid: int = 1) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = []
    for m in (mav.attitude_encode(20, 0.1, 0.2, 0.3, 0, 0, 0), mav.local_position_ned_encode(20, 1, 2, 3, 0, 0, 0)):
        out.append(bytes(m.pack(mav)))
        mav.seq += 1
    return out


def test_telemetry_frames_defer_anything_unusual_to_the_codec():
    """Another system or component, another message, a bad CRC, a signed or cut frame, trailing bytes: None (the
    codec's path, with its counters and conflict reports, takes the datagram)."""
    att, lpn = _telemetry_datagram()
    assert telemetry_frames(att + lpn, 1) is not None
    hb = Codec(1, 1).pack(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
    signed = lpn[:2] + bytes([lpn[2] | wire.INCOMPAT_SIGNED]) + lpn[3:] + bytes(wire.SIGNATURE_LEN)
    bad_crc = lpn[:-1] + bytes([lpn[-1] ^ 1])
    for unusual in (att + lpn + b"\x00", att + lpn[:-1], att + bad_crc, hb + att, att + signed,
                    b"".join(_telemetry_datagram(sysid=2)), b"".join(_telemetry_datagram(compid=191)), b""):
        assert telemetry_frames(unusual, 1) is None
    codec = Codec(9, 9)
    assert len(codec.parse(att + bad_crc)) == 1 and codec.dropped == {"bad_crc": 1}  # counted, as ever


def test_the_dialects_read_none_of_the_telemetry_messages():
    """The fast path skips `dialect.on_message` for telemetry: both dialects ignore these messages (they read
    COMMAND_ACK and PARAM_VALUE), changing nothing."""
    from companion.vehicle.dialect import ArduCopter, Px4

    for d in (Px4(), ArduCopter(50.0)):
        before = copy.deepcopy(vars(d))
        for cls in _TELEMETRY_CLASSES:
            assert d.on_message(_filled(cls, 1)) is False
        assert vars(d) == before


def _flight_inputs(ticks: int) -> list[tuple[str, bytes, float]]:
    """What one companion is fed in a short lockstep flight against the simulator's vehicle core with a peer
    publishing a distance every tick: ("vehicle" | "peer" | "poll", datagram, wall time), in order."""
    from companion.core import Companion, CompanionConfig
    from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

    v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(5.0, 0.0, 2.0)))
    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,), altitude_m=2.0, start_s=1.0, lockstep=True))
    peer = Codec(2, 191)
    inputs: list[tuple[str, bytes, float]] = []
    wall = 0.0

    def feed(kind: str, data: bytes) -> None:
        inputs.append((kind, data, wall))
        if kind == "vehicle":
            c.on_vehicle_datagram(data, wall)
        else:
            c.on_peer_datagram(data)

    for k in range(ticks):
        data = b"".join(v.telemetry_frames())
        feed("vehicle", b"".join(v.heartbeat_frames()) + data if k % 50 == 0 else data)
        utc = c.utc_ms
        if utc is not None:
            feed("peer", encode_distance(peer, utc, 4.0))
        inputs.append(("poll", b"", wall))
        for dest, frame in c.poll(wall):
            if dest == "vehicle":
                v.receive(frame, ("c", 1), v.time_s)
        for frame, _ in v.take_outbox():
            feed("vehicle", frame)
        v.advance(0.02)
        wall += 0.02
    return inputs


_FLIGHT = _flight_inputs(200)  # streaming, OFFBOARD, armed, started and flying (start_s 1 s): ~200 datagrams


def _replay(inputs: list[tuple[str, bytes, float]], fast: bool) -> tuple[list[Any], dict[str, Any]]:
    """Every output of a fresh core fed `inputs` (with the telemetry fast path or without it), and its state."""
    from unittest import mock

    from companion.core import Companion, CompanionConfig

    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,), altitude_m=2.0, start_s=1.0, lockstep=True))
    outs: list[Any] = []
    off = mock.patch("companion.core.telemetry_frames", lambda *_a: None)  # the codec's path only
    with contextlib.nullcontext() if fast else off:
        for kind, data, wall in inputs:
            if kind == "vehicle":
                outs.append(c.on_vehicle_datagram(data, wall, ("127.0.0.1", 14581)))
            elif kind == "peer":
                outs.append(c.on_peer_datagram(data))
            else:
                outs.append(c.poll(wall))
    order = c.acq.order
    state = {"tel": vars(c.tel), "phase": c.phase, "seq": (order.newest, order.mode_from), "events": c.events,
             "dropped": dict(c.codec.dropped), "claims": (dict(c.vehicle_claims.dropped), c.vehicle_claims.conflicts),
             "rho": c.rho_m, "gain": c.gain, "peers": dict(c.peers.dropped)}
    return outs, state


def _mutate(data: bytes, how: str, at: int, older: bytes) -> bytes:
    """One kind of damage or oddity on a vehicle datagram (one already emptied or broken by an earlier mutation of
    the same datagram is left as it is)."""
    if not data or (how in ("foreign", "component") and not wire.split(data)):
        return data
    if how == "flip":
        i = at % len(data)
        return data[:i] + bytes([data[i] ^ 0x55]) + data[i + 1:]
    if how == "cut":
        return data[: at % len(data)]
    if how == "older":  # a stale datagram replayed (time and sequence go back)
        return older
    if how in ("foreign", "component"):  # the first frame as another system / component, CRC fixed
        f = wire.split(data)[0]
        h = wire.header(f)
        sysid, compid = (7, h.component_id) if how == "foreign" else (h.system_id, 5)
        extra = wire.crc_extra(h.msg_id)
        if extra is None:  # an earlier mutation made it a message nobody knows: it cannot be re-framed
            return data
        return wire.build_v2(h.seq, sysid, compid, h.msg_id, wire.payload(f), extra) + data[len(f):]
    return data


def test_the_telemetry_fast_path_changes_nothing_in_a_flight():
    """A lockstep flight's inputs into a core with the fast path and one without it: every output (setpoints,
    distances, commands, the frames to log) and the final state are equal, and the fast path did run."""
    fast, fast_state = _replay(_FLIGHT, fast=True)
    slow, slow_state = _replay(_FLIGHT, fast=False)
    assert fast_state["phase"] == "FLYING" and fast_state == slow_state
    assert fast == slow
    assert sum(1 for kind, data, _ in _FLIGHT if kind == "vehicle" and telemetry_frames(data, 1)) > 150


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_FLIGHT) - 1),
                          st.sampled_from(["flip", "cut", "older", "foreign", "component"]),
                          st.integers(0, 10_000), st.integers(1, 40)), max_size=8))
def test_the_telemetry_fast_path_changes_nothing_with_damaged_or_odd_datagrams(mutations):
    """The same with some vehicle datagrams damaged, cut, from another system or component, or replayed late:
    both cores still agree on every output, every counter and the final state."""
    inputs = list(_FLIGHT)
    for index, how, at, back in mutations:
        kind, data, wall = inputs[index]
        if kind != "vehicle":
            continue
        older = next((d for k, d, _ in reversed(inputs[: max(0, index - back)]) if k == "vehicle"), data)
        inputs[index] = (kind, _mutate(data, how, at, older), wall)
    fast, fast_state = _replay(inputs, fast=True)
    slow, slow_state = _replay(inputs, fast=False)
    assert fast_state == slow_state
    assert fast == slow


def test_a_companion_process_loads_only_its_own_command():
    """`rendezvous companion ...` builds that command's parser alone (start-up CPU per UAV): the other commands'
    modules stay unloaded, its options parse as before, and every other command line still sees all commands."""
    import subprocess
    import sys

    code = ("import sys\nfrom mission.cli import main as cli\n"
            "a = cli.build_parser(['companion', '--vehicle', 'udpout://127.0.0.1:9', '--id', '3']).parse_args("
            "['companion', '--vehicle', 'udpout://127.0.0.1:9', '--id', '3'])\n"
            "print(a.id, a.func.__name__, ' '.join(sorted(m for m in sys.modules if m.startswith('mission.'))))\n"
            "full = cli.build_parser(['run'])\n"
            "print(sorted(full._subparsers._group_actions[0].choices))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.splitlines()
    vid, func, modules = first.split(" ", 2)
    assert (vid, func) == ("3", "cmd_companion")
    assert not {"mission.analysis.report", "mission.sweep.runner", "mission.replay.stream",
            "mission.analysis.verify"} & set(modules.split())
    assert second == str(sorted(["sitl", "companion", "companion-host", "run", "report", "replay", "verify", "sweep",
                                 "keygen"]))


def test_a_still_air_simulator_and_companion_load_no_numpy() -> None:
    """numpy (~40-60 ms to import) is loaded only by a run with noise or wind (simlink.weather.vehicle_rng): the
    launcher preloads the simulator's and the companions' modules before it forks them (mission/stack/spawn.py)."""
    import subprocess
    import sys

    code = ("import sys; from mission.stack.spawn import preload; preload(); import mission.stack.launch; "
            "from simlink.endpoint.vehicle import VehicleCore; from mission.spec.simbuild import vehicle_configs; "
            "from mission.spec.schema import load; m = load(None); "
            "[VehicleCore(c) for c in vehicle_configs(m)]; print('numpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"

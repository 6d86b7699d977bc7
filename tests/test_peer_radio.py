"""The peer radio (simlink/radio.py): one datagram per member per tick, frames forwarded intact (signatures too),
the bounded wait for a silent member, impairment per pair, and the companion reading several frames from one
datagram. In memory: the radio core is sans-IO."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import pytest

from companion.clock import SIM_EPOCH_UTC_MS, wire_ms
from companion.core import Companion, CompanionConfig
from companion.link import frame as wire
from companion.link.codec import Codec
from companion.peers import encode_distance
from mission.engines.batch import Batch
from mission.net.impair import Impairer, Impairment
from mission.spec.schema import load, random_mission
from simlink.radio import Radio

KEY = bytes(range(32))
UTC_S = 1_767_225_600.0  # a fixed signing clock: the test's frames are reproducible


def _codecs(ids: list[int], key: bytes | None = None) -> dict[int, Codec]:
    return {i: Codec(i, 191, key, clock=(lambda: UTC_S) if key else None) for i in ids}


def _addr(i: int) -> tuple[str, int]:
    return ("127.0.0.1", 40000 + i)


def _receiver() -> Companion:
    """A signing companion 1 whose vehicle's clock is known (boot 1000 ms = the lockstep epoch + 1 s, as its
    autopilot's SYSTEM_TIME says): the peer admission window (companion/peers.py) is around that UTC instant."""
    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2, 3, 4), signing_key=KEY), clock_utc=lambda: UTC_S)
    c.tel.stamp_ms = 1000
    assert c.time.estimator.on_system_time((SIM_EPOCH_UTC_MS + 1000) * 1000, 1000)
    return c


def _tick(radio: Radio, codecs: dict[int, Codec], tick_ms: int, wall: float, silent: frozenset[int] = frozenset(),
          stamp_ms: int | None = None) -> tuple[list[list[tuple]], dict[int, bytes]]:
    """Every member but `silent` sends its distance of `tick_ms` (stamped `stamp_ms` on the wire, by default the
    tick in UTC, 32 bits); returns what each service call released (one list per arrival) and the frames sent."""
    sent, released = {}, []
    for i, c in codecs.items():
        if i in silent:
            continue
        stamp = wire_ms(SIM_EPOCH_UTC_MS + tick_ms) if stamp_ms is None else stamp_ms  # as companions stamp
        sent[i] = encode_distance(c, stamp, 10.0 + i + tick_ms / 1e4)
        radio.on_datagram(sent[i], _addr(i), tick_ms, tick_ms / 1000.0, wall)
        released.append(radio.service(tick_ms, tick_ms / 1000.0, wall))
    return released, sent


def test_one_datagram_per_member_per_tick_holding_its_peers_frames_intact():
    """N members, T ticks: N datagrams out per tick (not N(N-1)), released only once the last member's frame is
    in, each holding exactly the other members' frames, byte for byte."""
    ids = [1, 2, 3, 4, 5, 6]
    codecs = _codecs(ids)
    radio = Radio({i: _addr(i) for i in ids})
    ticks = range(20, 2020, 20)
    for k in ticks:
        released, sent = _tick(radio, codecs, k, wall=0.0)
        assert all(r == [] for r in released[:-1])  # nothing before the tick is complete
        out = released[-1]
        assert sorted(a for a, _ in out) == sorted(_addr(i) for i in ids)
        for addr, data in out:
            me = addr[1] - 40000
            assert wire.split(data) == [sent[j] for j in ids if j != me]  # intact, in arrival order
    assert radio.counts["datagrams_out"] == len(ids) * len(ticks)
    assert radio.counts["datagrams_in"] == len(ids) * len(ticks)
    assert radio.counts["frames_out"] == len(ids) * (len(ids) - 1) * len(ticks)


def test_signed_frames_cross_the_radio_and_verify_at_the_receiver():
    """The radio forwards the signed bytes as sent: a signing companion accepts every peer's distance from one
    bundled datagram, and drops nothing."""
    ids = [1, 2, 3, 4]
    codecs = _codecs(ids, KEY)
    radio = Radio({i: _addr(i) for i in ids})
    receiver = _receiver()
    released, sent = _tick(radio, codecs, 1000, wall=0.0)
    (data,) = [d for a, d in released[-1] if a == _addr(1)]
    assert all(wire.header(f).signed for f in wire.split(data))
    assert receiver.on_peer_datagram(data) == 3
    assert {i: v.rho_m for i, v in receiver.peers.values.items()} == pytest.approx(
        {i: 10.0 + i + 0.1 for i in (2, 3, 4)}, abs=1e-5)  # float32 on the wire: ulp at 13 m is 1e-6
    assert not receiver.codec.dropped and not receiver.peers.dropped
    # one forged byte in the middle frame: that frame alone is dropped, the other two still count
    frames = wire.split(data)
    bad = frames[1][:-1] + bytes([frames[1][-1] ^ 1])
    receiver2 = _receiver()
    assert receiver2.on_peer_datagram(frames[0] + bad + frames[2]) == 2
    assert sum(receiver2.codec.dropped.values()) == 1


def test_a_silent_member_costs_one_bounded_wait_then_is_not_waited_for():
    ids = [1, 2, 3]
    codecs = _codecs(ids)
    radio = Radio({i: _addr(i) for i in ids}, wait_s=0.5)
    released, _ = _tick(radio, codecs, 20, wall=10.0, silent=frozenset({3}))
    assert released[-1] == []
    assert radio.service(20, 0.02, 10.49) == []  # inside the bound: still waiting for 3
    out = radio.service(20, 0.02, 10.5)
    assert sorted(a for a, _ in out) == [_addr(1), _addr(2), _addr(3)]  # 3 still receives its peers' frames
    assert radio.counts["wait_expired"] == 1
    # the next tick: released as soon as 1 and 2 are in, no wall time passing
    released, _ = _tick(radio, codecs, 40, wall=10.5, silent=frozenset({3}))
    assert len(released[-1]) == 3 and radio.counts["wait_expired"] == 1
    # 3 comes back (sending last): not waited for in the tick it catches up in, its frame follows at once...
    released, _ = _tick(radio, codecs, 60, wall=10.6)
    assert [len(r) for r in released] == [0, 3, 2]
    # ...and from the next tick on it is waited for again
    released, _ = _tick(radio, codecs, 80, wall=10.7)
    assert [len(r) for r in released] == [0, 0, 3]


def test_a_far_future_stamp_moves_nothing():
    """A stamp is capped at the world's tick: a member claiming the far future does not make the others late."""
    ids = [1, 2]
    codecs = _codecs(ids)
    radio = Radio({i: _addr(i) for i in ids}, wait_s=0.5)
    far = wire_ms(SIM_EPOCH_UTC_MS + 10_000_000)  # 10 000 s ahead (inside the 2^31 ms an unwrap can tell apart)
    radio.on_datagram(encode_distance(codecs[1], far, 1.0), _addr(1), 20, 0.02, 0.0)
    radio.on_datagram(encode_distance(codecs[2], wire_ms(SIM_EPOCH_UTC_MS + 20), 2.0), _addr(2), 20, 0.02, 0.0)
    assert len(radio.service(20, 0.02, 0.0)) == 2
    assert radio.counts["wait_expired"] == 0


def test_datagrams_from_unknown_addresses_are_dropped_and_counted():
    radio = Radio({1: _addr(1), 2: _addr(2)})
    radio.on_datagram(encode_distance(Codec(2, 191), 20, 1.0), ("127.0.0.1", 9), 20, 0.02, 0.0)
    assert radio.counts["unknown_address"] == 1 and not any(radio.pending.values())


def test_impairment_per_pair_in_simulation_time_is_seeded():
    """30 % loss and 100 ms delay per (sender, receiver): frames come out 100 ms of simulation time later, about
    70 % of them, the same ones for the same seed."""
    ids = [1, 2, 3]
    spec = Impairment(loss=0.3, delay_s=0.1, seed=4)

    def fly() -> list[tuple[int, tuple, bytes]]:
        codecs = _codecs(ids)
        radio = Radio({i: _addr(i) for i in ids}, impairer=lambda a, b: Impairer(spec, 1000 * a + b))
        got = []
        for k in range(20, 20 * 501, 20):
            released, sent = _tick(radio, codecs, k, wall=0.0)
            for out in released:
                for addr, data in out:
                    for f in wire.split(data):
                        stamp = radio.tick_of(wire.first_u32(f), k)
                        assert k - stamp == pytest.approx(100, abs=20)  # due at stamp + 100 ms, next release
                        got.append((k, addr, f))
        return got

    a, b = fly(), fly()
    assert a == b
    n = 500 * len(ids) * (len(ids) - 1)  # frames submitted (the last 5 ticks' are still in flight)
    delivered = len(a) / (n - 5 * 6)
    # binomial: sd of the delivered fraction sqrt(0.3 * 0.7 / 2970) = 0.0084; 5 sd
    assert delivered == pytest.approx(0.7, abs=5 * math.sqrt(0.21 / (n - 30)))
    assert Counter(addr for _, addr, _ in a).keys() == {_addr(i) for i in ids}


class RadioBatch(Batch):
    """Batch with the peer link through the radio core instead of every companion to every other one."""

    def __init__(self, m) -> None:
        super().__init__(m)
        self.radio = Radio({v.id: ("peer", i) for i, v in enumerate(m.vehicles)})
        self.per_tick: Counter[int] = Counter()  # datagrams the radio sent, by world tick

    def _route(self, i: int, out: list[tuple[str, bytes]]) -> bool:
        peers = [f for dest, f in out if dest == "peers"]
        if peers:
            self.radio.on_datagram(b"".join(peers), ("peer", i), self.world.tick_ms, self.world.time_s, self.wall)
        for addr, data in self.radio.service(self.world.tick_ms, self.world.time_s, self.wall):
            self.per_tick[self.world.tick_ms] += 1
            self.net.send("radio", addr, data, self.world.time_s)
        return super()._route(i, [(d, f) for d, f in out if d != "peers"]) or bool(peers)


def test_the_radio_flies_the_same_mission_with_n_datagrams_per_tick():
    """N = 6 through the radio: the very same metrics as every companion unicasting to every other one, with
    exactly N peer datagrams per moving tick (N(N-1) = 30 before)."""
    m = replace(random_mission(load(None), 6, 2), time_limit_s=3.0)
    ref, rb = Batch(m).run(), RadioBatch(m)
    got = rb.run()
    for r in (ref, got):
        r.pop("wall_time_s")
    assert got == ref
    moving = {k: n for k, n in rb.per_tick.items() if k > 0}
    assert len(moving) > 100 and set(moving.values()) == {6}


def test_fast_distance_decoding_equals_the_codec_path_and_defers_anything_unusual():
    """A radio datagram's distances read straight from the bytes are exactly what pymavlink's messages say; any
    frame that is not a well-formed "rho" (bad CRC, another message, another name) sends the whole datagram
    down the codec's robust path (None), where it is counted."""
    from companion.peers import decode_distance, decode_distances

    frames = [encode_distance(Codec(i, 191), wire_ms(SIM_EPOCH_UTC_MS + 1000 + i), 0.1 * i + 1e-3)
              for i in range(2, 40)]
    data = b"".join(frames)
    assert decode_distances(data) == [decode_distance(m) for m in Codec(1, 191).parse(data)]
    c = Codec(5, 191)
    other = c.pack(c.mav.named_value_float_encode(1000, b"kr", 1.0))
    bad = frames[0][:-1] + bytes([frames[0][-1] ^ 0xFF])
    for mixed in (other + data, data[:-1] + bytes([data[-1] ^ 1]), bad + data, data + b"\x00"):
        assert decode_distances(mixed) is None
    receiver = Companion(CompanionConfig(vehicle_id=1, peer_ids=tuple(range(2, 40))))
    receiver.tel.stamp_ms = 1100  # boot 1100 ms = the epoch + 1.1 s (its autopilot's SYSTEM_TIME): UTC-stamped peers
    assert receiver.time.estimator.on_system_time((SIM_EPOCH_UTC_MS + 1100) * 1000, 1100)
    assert receiver.on_peer_datagram(bad + b"".join(frames[1:])) == len(frames) - 1
    assert receiver.codec.dropped["bad_crc"] == 1


def test_the_radio_reads_utc_stamps_as_ticks_across_the_32_bit_wrap():
    """Distances carry UTC ms modulo 2^32: the radio maps them back onto simulation time with its epoch (a
    realtime simulator's wall clock at start), including a tick whose UTC crosses a multiple of 2^32 ms."""
    wrap = 1 << 32
    epoch = 411 * wrap - 30_000  # 30 s before a wrap of the low 32 bits
    radio = Radio({1: _addr(1), 2: _addr(2)}, epoch_utc_ms=epoch)
    for tick in (0, 20, 29_980, 30_000, 30_020, 90_000):
        for stamp in (tick - 20, tick):
            assert radio.tick_of(wire_ms(epoch + stamp), tick) == stamp

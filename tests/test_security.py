"""MAVLink 2 signing: keys, the verifier's policy, the vehicle and companion behind it, and a signed run."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest
from conftest import LOGN, assert_clean_lockstep
from pymavlink.dialects.v20 import common as mavlink2

from companion.clock import SIM_EPOCH_UTC_MS, wire_ms
from companion.link.codec import Codec, split_frames
from companion.link.keys import KeyFileError, SigningClocks, keygen, load_key
from companion.link.signing import Signer, Verifier, wall_stamp
from companion.link.tlog import read_tlog

KEY = bytes(range(32))


def _signed(key: bytes, sysid: int, msg_factory, stamp: int | None = None) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = wall_stamp(time.time()) if stamp is None else stamp
    return bytes(msg_factory(mav).pack(mav))


def test_keygen_writes_private_key_and_refuses_overwrite(tmp_path):
    p = keygen(tmp_path / "k")
    assert oct(p.stat().st_mode & 0o777) == "0o600"
    assert len(load_key(p)) == 32
    with pytest.raises(FileExistsError):
        keygen(p)
    os.chmod(p, 0o644)
    with pytest.raises(KeyFileError, match="readable by others"):
        load_key(p)


def test_verifier_policy():
    v = Verifier(KEY, time.time)
    nvf = lambda m: m.named_value_float_encode(1, b"rho", 2.0)  # noqa: E731
    good = _signed(KEY, 2, nvf)
    assert v.check(good) is None
    assert v.check(good) == "replayed"
    assert v.check(_signed(bytes(32), 2, nvf)) == "bad_signature"
    unsigned = bytes(mavlink2.MAVLink(None, 2, 1).named_value_float_encode(1, b"rho", 2.0).pack(
        mavlink2.MAVLink(None, 2, 1)))
    assert v.check(unsigned) == "unsigned"
    hb = mavlink2.MAVLink(None, 2, 1)
    assert v.check(bytes(hb.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(hb))) is None  # PX4 allows unsigned HEARTBEAT
    old = _signed(KEY, 3, nvf, stamp=wall_stamp(time.time()) - 120 * 100_000)
    assert v.check(old) == "replayed"  # a new stream that starts two minutes in the past: a captured replay
    tampered = bytearray(_signed(KEY, 2, nvf))
    tampered[14] ^= 0x40
    assert v.check(bytes(tampered)) == "bad_signature"


def test_forged_far_future_frame_does_not_lock_out_the_genuine_stream():
    """pymavlink records a stream's stamp before checking the signature; ours checks first."""
    v = Verifier(KEY, time.time)
    nvf = lambda m: m.named_value_float_encode(1, b"rho", 2.0)  # noqa: E731
    assert v.check(_signed(KEY, 2, nvf)) is None
    # same stream, stamp 115 days ahead
    forged = _signed(os.urandom(32), 2, nvf, stamp=wall_stamp(time.time()) + 10**12)
    assert v.check(forged) == "bad_signature"
    time.sleep(0.001)
    assert v.check(_signed(KEY, 2, nvf)) is None  # the genuine stream still flows


def test_signing_stamp_survives_restart_even_if_clock_steps_back(tmp_path):
    state = tmp_path / "stamp"
    s1 = Signer(KEY, time.time)
    clocks = SigningClocks([(s1, state)])
    last = max(s1.next_stamp() for _ in range(5))
    clocks.save()
    s2 = Signer(KEY, lambda: 1420070400.0 + 1e-5)  # the clock went back to 2015
    SigningClocks([(s2, state)])  # the shell restores it from the file
    assert s2.next_stamp() > last


def _vehicle(key):
    from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

    return VehicleCore(VehicleConfig(instance=0, signing_key=key), clock_utc=time.time)


def _acks(frames: list[tuple[bytes, object]]) -> list:
    c = Codec(255, 0)
    return [m for f, _ in frames for m in c.parse(f) if m.get_type() == "COMMAND_ACK"]


def test_vehicle_obeys_only_the_key_holder():
    v = _vehicle(KEY)
    arm = lambda m: m.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # noqa: E731
    gcs = mavlink2.MAVLink(None, 245, 190)
    v.receive(bytes(arm(gcs).pack(gcs)), ("x", 1), 0.0)
    v.receive(_signed(os.urandom(32), 245, arm), ("x", 1), 0.0)
    assert not v.armed and _acks(v.take_outbox()) == []  # nothing acknowledged, nothing changed
    assert v.codec.dropped["unsigned"] == 1 and v.codec.dropped["bad_signature"] == 1
    v.receive(_signed(KEY, 245, arm), ("x", 1), 0.0)
    assert v.armed
    out = v.take_outbox()
    assert _acks(out)[0].result == 0
    assert all(f[2] & 1 for f, _ in out)  # its replies are signed


def test_companion_accepts_only_signed_distances_from_mission_ids():
    from companion.core import Companion, CompanionConfig

    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,), signing_key=KEY), clock_utc=time.time)
    c.tel.stamp_ms = 100  # its own clock: peer stamps are judged against it (admission window), in UTC
    c.time.estimator.on_system_time(SIM_EPOCH_UTC_MS * 1000 + 100_000, 100)  # its vehicle's: epoch + 0.1 s
    utc = SIM_EPOCH_UTC_MS + 100
    nvf = lambda m: m.named_value_float_encode(wire_ms(utc), b"rho", 7.0)  # noqa: E731
    u = mavlink2.MAVLink(None, 2, 191)
    assert c.on_peer_datagram(bytes(nvf(u).pack(u))) == 0
    assert c.on_peer_datagram(_signed(KEY, 9, nvf)) == 0  # signed, but not a vehicle of the mission
    assert c.on_peer_datagram(_signed(KEY, 2, nvf)) == 1
    assert c.peers.fresh(utc) == {2: 7.0}
    assert c.codec.dropped["unsigned"] == 1 and c.peers.dropped["unknown_sender"] == 1


def test_signed_run_signs_every_link_and_rejects_unsigned(tmp_path, flight):
    """A full signed run arrives; every frame recorded on every link is signed; an unsigned ARM sent to the
    running simulator is not acknowledged. Signing changes the bytes, not the flight: a lockstep run is
    deterministic, so its arrivals and spreads are the unsigned run's (the session's shared flight) exactly."""
    key = keygen(tmp_path / "key")
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", *LOGN, "--key", str(key), "--out",
                           str(out)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    unsigned = flight(*LOGN).expect(0).metrics()
    for run in (m, unsigned):
        assert_clean_lockstep(run)
    assert m["arrived_all"]
    assert (m["arrival_s"], m["spread_s"]) == (unsigned["arrival_s"], unsigned["spread_s"])
    counted = 0
    for log in out.glob("*.tlog"):
        records, skipped = read_tlog(log)
        assert skipped == 0
        for _, frame in records:
            assert frame[2] & 1, (log.name, frame[:12].hex())
            counted += 1
    assert counted > 10000


def test_running_signed_simulator_ignores_unsigned_commands(tmp_path):
    key = keygen(tmp_path / "key")
    mission = tmp_path / "m.toml"
    mission.write_text(f'[security]\nkey_file = "{key}"\n[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\n'
                       'altitude_m = 1.0\n[clock]\nmode = "realtime"\n')
    ports = tmp_path / "ports.json"
    p = subprocess.Popen([sys.executable, "-m", "mission.cli", "sitl", "--mission", str(mission), "--ports-file",
                          str(ports)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + 20
        while not ports.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        port = json.loads(ports.read_text())["vehicles"][0]["port"]
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        gcs = mavlink2.MAVLink(None, 245, 190)
        signed_gcs = Codec(245, 190, load_key(key), clock=time.time)

        def listen(seconds: float) -> tuple[int, int, int]:
            c = Codec(255, 0)
            armed = acks = hb = 0
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                try:
                    data = s.recv(65535)
                except TimeoutError:
                    continue
                for f in split_frames(data):
                    assert f[2] & 1  # everything the vehicle sends is signed
                for msg in c.parse(data):
                    if msg.get_type() == "COMMAND_ACK":
                        acks += 1
                    if msg.get_type() == "HEARTBEAT":
                        hb += 1
                        armed += bool(msg.base_mode & 128)
            return hb, armed, acks

        for _ in range(20):
            # an unsigned HEARTBEAT (which PX4 accepts) is dropped like the rest: it registers no address
            s.sendto(bytes(gcs.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(gcs)), ("127.0.0.1", port))
            s.sendto(bytes(gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)),
                     ("127.0.0.1", port))
            time.sleep(0.05)
        assert listen(1.5) == (0, 0, 0)  # nothing comes back to an unsigned sender
        s.sendto(signed_gcs.pack(signed_gcs.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), ("127.0.0.1", port))
        hb, armed, acks = listen(2.5)  # a signed HEARTBEAT makes us a peer that receives telemetry
        assert hb >= 2 and armed == 0 and acks == 0
    finally:
        s.close()
        p.terminate()
        p.wait(timeout=10)


def test_signed_batch_run_drops_nothing(tmp_path, batch_flight):
    """Every frame is packed in sending order, so no signed stream ever goes backwards: a signed flight loses
    nothing to the replay check (frames queued during a step used to overtake, and be overtaken by, newer ones),
    and flies the unsigned batch run exactly (batch is deterministic)."""
    from dataclasses import replace

    from mission.engines.batch import Batch
    from mission.spec.schema import load

    b = Batch(replace(load(), key_file=str(keygen(tmp_path / "k"))))
    r = b.run()
    _, unsigned = batch_flight(load())
    assert r["arrived_all"]
    assert (r["arrival_s"], r["spread_s"]) == (unsigned["arrival_s"], unsigned["spread_s"])
    assert all(not c.codec.dropped for c in b.companions)
    assert all(not v.codec.dropped for v in b.vehicles)

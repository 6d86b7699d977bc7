"""Manners over loopback, real processes: duplicate system ids refused at start-up (exit 2, one line naming both
addresses) by `rendezvous companion` and `rendezvous sitl`, with a forged second sender; MAVSDK reads the
simulator's version and a hardware uid per vehicle."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from conftest import free_udp_port, wait_json
from harness import kill_if_running, mavsdk_autopilot

from companion.link.codec import MAV, Codec
from companion.peers import encode_distance

if TYPE_CHECKING:
    from conftest import Gcs, SitlProcess

PY = [sys.executable, "-m", "mission.cli"]
MISSION = ('[mission]\nstart_s = 1.0\n[clock]\nmode = "lockstep"\n'
           '[[vehicles]]\nid = 1\nstart_m = [3.0, 0.0, 1.0]\naltitude_m = 1.0\n'
           '[[vehicles]]\nid = 2\nstart_m = [0.0, 3.0, 1.0]\naltitude_m = 1.5\n')


@pytest.fixture
def senders() -> Iterator[Callable[[], socket.socket]]:
    """Factory of UDP sockets bound to 127.0.0.1 ephemeral ports (the genuine and the forged sender)."""
    socks: list[socket.socket] = []

    def make() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        return s

    yield make
    for s in socks:
        s.close()


def _addr(s: socket.socket) -> str:
    host, port = s.getsockname()
    return f"{host}:{port}"


def _companion(tmp_path: Path, vehicle_url: str) -> tuple[subprocess.Popen, dict]:
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    proc = subprocess.Popen(PY + ["companion", "--mission", str(mission), "--id", "1", "--vehicle", vehicle_url,
                                  "--listen", "127.0.0.1:0", "--ports-file", str(tmp_path / "c.json"), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return proc, wait_json(tmp_path / "c.json", proc)


def _refused(proc: subprocess.Popen, send: Callable[[], None], timeout_s: float = 10.0) -> str:
    """Keep sending (bounded) until the process exits; its exit code must be 2; returns its stderr."""
    try:
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            send()
            time.sleep(0.05)
        _, err = proc.communicate(timeout=5.0) if proc.stderr else (None, "")
        assert proc.returncode == 2, (proc.returncode, err)
        return err
    finally:
        kill_if_running(proc)


def test_companion_refuses_two_peers_with_one_id(tmp_path: Path, senders: Callable[[], socket.socket]) -> None:
    """Peer 2's distances from two addresses (the genuine one, a forged copy, the genuine again): exit 2 before
    any vehicle was seen, one line naming both addresses."""
    proc, ports = _companion(tmp_path, f"udpout://127.0.0.1:{free_udp_port()}")
    genuine, forged = senders(), senders()
    codec = Codec(2, 191)
    dest = ("127.0.0.1", ports["peers"])

    def send() -> None:
        for s in (genuine, forged, genuine):
            s.sendto(encode_distance(codec, 0, 5.0), dest)

    err = _refused(proc, send)
    assert (f"error: peer link of companion 1: two systems with system id 2: {_addr(genuine)} and "
            f"{_addr(forged)}") in err.splitlines()


def test_companion_refuses_a_peer_using_its_own_id(tmp_path: Path, senders: Callable[[], socket.socket]) -> None:
    proc, ports = _companion(tmp_path, f"udpout://127.0.0.1:{free_udp_port()}")
    forged = senders()
    codec = Codec(1, 191)  # companion 1's own identity
    err = _refused(proc, lambda: forged.sendto(encode_distance(codec, 0, 5.0), ("127.0.0.1", ports["peers"])))
    assert (f"error: peer link of companion 1: a peer at {_addr(forged)} uses system id 1, the id of companion 1 "
            f"at 127.0.0.1:{ports['peers']}") in err.splitlines()


def test_companion_refuses_two_vehicles_with_one_id(tmp_path: Path, senders: Callable[[], socket.socket]) -> None:
    """udpin (PX4 SITL style): two 'vehicles' with system id 1 answer; exit 2 naming both."""
    proc, ports = _companion(tmp_path, "udpin://127.0.0.1:0")
    first, second = senders(), senders()
    vehicle = Codec(1, 1)
    dest = ("127.0.0.1", ports["vehicle"])

    def send() -> None:
        for s in (first, second, first):
            s.sendto(vehicle.pack(vehicle.mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4,
                                                               0, 0, MAV.MAV_STATE_STANDBY, 3)), dest)

    err = _refused(proc, send)
    assert (f"error: vehicle link of companion 1: two systems with system id 1: {_addr(first)} and "
            f"{_addr(second)}") in err.splitlines()


def test_simulator_refuses_two_senders_with_one_id_before_arming(
        sitl: Callable[..., SitlProcess], gcs: Gcs, senders: Callable[[], socket.socket], tmp_path: Path) -> None:
    sim = sitl("--clock", "realtime")
    a, b = senders(), senders()
    dest = ("127.0.0.1", sim.ports[0])
    hb = gcs.frame(gcs.mav.heartbeat_encode(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    deadline = time.monotonic() + 10.0
    while sim.proc.poll() is None and time.monotonic() < deadline:
        for s in (a, b, a):
            s.sendto(hb, dest)
        time.sleep(0.05)
    sim.proc.wait(timeout=5.0)
    assert sim.proc.returncode == 2
    err = (tmp_path / "sitl0.err").read_text().splitlines()
    assert f"error: vehicle 1: two systems with system id 245: {_addr(a)} and {_addr(b)}" in err


def test_simulator_after_arming_logs_the_duplicate_and_keeps_the_first(
        sitl: Callable[..., SitlProcess], gcs: Gcs, senders: Callable[[], socket.socket], tmp_path: Path) -> None:
    """Armed: the simulator flies on; the second sender's commands never get an answer while the genuine one's
    do; once both have been alive for 1.5 s the line goes to stderr."""
    sim = sitl("--clock", "realtime")
    a, b = senders(), senders()
    for s in (a, b):
        s.settimeout(0.05)
    dest = ("127.0.0.1", sim.ports[0])

    def acks(s: socket.socket, data: bytes, seconds: float = 1.0) -> list[int]:
        s.sendto(data, dest)
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                got, _ = s.recvfrom(65535)
            except TimeoutError:
                continue
            out += [m.result for m in gcs.parse(got) if m.get_type() == "COMMAND_ACK"]
        return out

    a.sendto(gcs.setpoint(thrust=0.5), dest)
    assert acks(a, gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)) == [MAV.MAV_RESULT_ACCEPTED]
    for _ in range(4):  # 2 s of both, the genuine one heard every 0.5 s
        assert acks(b, gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), 0.25) == []  # never answered
        assert acks(a, gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, 148), 0.25) == [MAV.MAV_RESULT_ACCEPTED]
    assert sim.proc.poll() is None
    deadline = time.monotonic() + 5.0
    line = f"simulator: vehicle 1: two systems with system id 245: {_addr(a)} and {_addr(b)}"
    while line not in (tmp_path / "sitl0.err").read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert line in (tmp_path / "sitl0.err").read_text()


# ------------------------------------------------------------------------------ MAVSDK: who is the vehicle
async def _mavsdk_identity(port: int) -> tuple[tuple[int, int, int], str]:
    from mavsdk.asyncio.plugins.info import InfoAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        info = InfoAsync(system)
        deadline = time.monotonic() + 10.0
        while True:  # MAVSDK answers from what AUTOPILOT_VERSION told it; until then the call raises
            try:
                ver, ident = await info.get_version(), await info.get_identification()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.1)
        return (ver.flight_sw_major, ver.flight_sw_minor, ver.flight_sw_patch), ident.hardware_uid


def test_mavsdk_reads_px4_version_and_a_hardware_uid_per_vehicle(sitl: Callable[..., SitlProcess]) -> None:
    """One MAVSDK per vehicle, each on its vehicle's companion port (base + i, as PX4 SITL's 14540 + i): both
    report PX4 1.14.0, and their hardware uids differ."""
    import mavsdk.asyncio  # noqa: F401  (the test extra pins it: a broken install fails, never skips)

    base = free_udp_port()
    while not all(_free(base + i) for i in range(2)):
        base = free_udp_port()
    sitl("--clock", "realtime", "--vehicles", "2", "--base-port", str(base))
    seen = [asyncio.run(asyncio.wait_for(_mavsdk_identity(base + i), timeout=40.0)) for i in range(2)]
    assert [v for v, _ in seen] == [(1, 14, 0), (1, 14, 0)]
    uids = [u for _, u in seen]
    print(f"MAVSDK: versions {[v for v, _ in seen]}, hardware uids {uids}")
    assert all(u and set(u) != {"0"} for u in uids) and uids[0] != uids[1], uids


def _free(port: int) -> bool:
    """The UDP port can be bound on 127.0.0.1 right now (MAVSDK will bind it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True

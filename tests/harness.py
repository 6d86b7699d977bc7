"""Harness the test modules share, imported by name (`from harness import ...`): MAVLink names, the bounded cleanup
of child processes, tlog surgery, and the real ground stations (MAVSDK, MAVProxy) against `rendezvous sitl`.

Plain functions and context managers rather than fixtures: each takes what it works on (the `sitl` factory, a
process, a path) and a test shows in its own body what it starts and where that is stopped. Fixtures pytest injects
(`sitl`, `gcs`, `flight`, ...) stay in conftest.py."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

from conftest import SitlProcess, free_udp_port
from pymavlink.dialects.v20 import common as mav

from companion.link.codec import Codec
from companion.link.tlog import read_tlog

T = TypeVar("T")

# ------------------------------------------------------------------------------------------- MAVLink names
# the short names more than one module uses (a module's own few stay in it)
ACCEPTED = mav.MAV_RESULT_ACCEPTED
SET_INTERVAL = mav.MAV_CMD_SET_MESSAGE_INTERVAL
GET_INTERVAL = mav.MAV_CMD_GET_MESSAGE_INTERVAL
REQUEST = mav.MAV_CMD_REQUEST_MESSAGE
LPN = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
# PX4's custom_mode words in HEARTBEAT (main mode << 16 | sub mode << 24), written out here rather than taken from
# the simulator, so a test checks the simulator against PX4's numbers and not against itself
HOLD_WORD = (4 << 16) | (3 << 24)  # AUTO / LOITER
OFFBOARD_WORD = 6 << 16


# ----------------------------------------------------------------------------------------------- loopback
def stamps_by_type(sock: socket.socket, seconds: float,
                   parse: Callable[[bytes], Iterable[Any]] | None = None) -> dict[str, list[int]]:
    """For `seconds` of wall time: the time_boot_ms (simulation time) of every stamped message system 1 sends to
    the listener `sock`, by message type, decoded with `parse` (by default a fresh Codec(255, 0)'s). Rates are
    judged from these stamps, not from when the datagrams arrived."""
    parse = parse or Codec(255, 0).parse
    out: dict[str, list[int]] = {}
    deadline = time.monotonic() + seconds
    sock.settimeout(0.05)
    while time.monotonic() < deadline:
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        for m in parse(data):
            if m.get_srcSystem() == 1 and hasattr(m, "time_boot_ms"):
                out.setdefault(m.get_type(), []).append(m.time_boot_ms)
    return out


# --------------------------------------------------------------------------------------------- processes
def kill_if_running(*procs: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGKILL each process that still runs (by its PID) and reap it, waiting at most `timeout_s` for each: the
    `finally` of a test whose children must not outlive it, whether it passed or failed half-way."""
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=timeout_s)


def interrupt(proc: subprocess.Popen, timeout_s: float = 30.0) -> str:
    """Ctrl-C `proc`: SIGINT by its PID, then what it printed on stdout until it exited (at most `timeout_s`, else
    subprocess.TimeoutExpired; pair it with `kill_if_running` in a `finally`)."""
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=timeout_s)
    return out


# -------------------------------------------------------------------------------------------------- tlogs
_STAMP = struct.Struct(">Q")  # a tlog record: big-endian stamp [us], then the frame


def write_tlog(path: Path, records: list[tuple[int, bytes]]) -> None:
    """Write records as a tlog without the writer (exact stamps)."""
    path.write_bytes(b"".join(_STAMP.pack(s) + f for s, f in records))


def rewrite_one_record(path: Path, what: str, matches: Callable[[Any], bool],
                       rewrite: Callable[[Any, mav.MAVLink], Any]) -> tuple[Any, Any]:
    """Replace in the tlog at `path` the first record whose (first) message `matches`: `rewrite(old, enc)` builds
    the new message with `enc`, an encoder carrying the old frame's source and sequence number, so the new frame is
    valid (CRC) and in sequence where the old one stood, under the same stamp. Returns (old, new) message; fails
    with "no `what` in `path`" if nothing matches, and on a log with unreadable bytes."""
    records, skipped = read_tlog(path)
    assert skipped == 0
    codec = Codec(255, 0)
    for k, (us, frame) in enumerate(records):
        msgs = codec.parse(frame)
        if not msgs or not matches(msgs[0]):
            continue
        old = msgs[0]
        enc = mav.MAVLink(None, srcSystem=old.get_srcSystem(), srcComponent=old.get_srcComponent())
        enc.seq = old.get_seq()
        new = rewrite(old, enc)
        records[k] = (us, bytes(new.pack(enc)))
        write_tlog(path, records)
        return old, new
    raise AssertionError(f"no {what} in {path}")


# ------------------------------------------------------------------------------------------------- MAVSDK
def need_mavsdk() -> None:
    """The MAVSDK-Python 4.x binding (with its embedded C++ core) must load: the test extra pins it, so a
    missing or wrong version fails instead of silently skipping the interop check."""
    import mavsdk.asyncio  # noqa: F401  (ImportError here = a broken test install)


async def until(get: Callable[[], Awaitable[T]], ok: Callable[[T], bool], timeout_s: float, what: str) -> T:
    """Poll an async getter every 50 ms until `ok(value)`; fail with `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < deadline:
        try:
            last = await get()
            if ok(last):
                return last
        except Exception as exc:  # a getter may raise until its first message arrived
            last = exc
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last value {last!r}")


@asynccontextmanager
async def mavsdk_autopilot(url: str) -> AsyncIterator[Any]:
    """MAVSDK as a ground station on `url` (e.g. udpin://127.0.0.1:PORT) and the first autopilot it discovers
    within 10 s (fails if none); MAVSDK and its link are shut down when the block ends."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the vehicle"
        yield system


def run_mavsdk_on_probed_port(sitl: Callable[..., SitlProcess], client: Callable[[int], Awaitable[None]],
                              *sitl_args: str, timeout_s: float = 60.0) -> SitlProcess:
    """Start `rendezvous sitl *sitl_args --base-port P` on a probed free port P (vehicle 1 sends there) and run the
    MAVSDK coroutine `client(P)`, which listens on P (udpin), to its end within `timeout_s`.

    MAVSDK binds P itself, so another process may take it between the probe and that bind: on MAVSDK's BIND_ERROR
    this simulator is stopped (SIGTERM; the `sitl` fixture reaps it) and it all starts over on a fresh port, three
    times at most. Any other error is the test's. Returns the simulator the client ran against."""
    from mavsdk.asyncio.exceptions import MavsdkConnectionError

    for _attempt in range(3):
        port = free_udp_port()
        sim = sitl(*sitl_args, "--base-port", str(port))
        try:
            asyncio.run(asyncio.wait_for(client(port), timeout=timeout_s))
            return sim
        except MavsdkConnectionError as exc:
            if "BIND_ERROR" not in str(exc):
                raise
            sim.proc.terminate()
    raise AssertionError("three probed ports were all taken before MAVSDK bound them")


# ----------------------------------------------------------------------------------------------- MAVProxy
def mavproxy_exe() -> Path:
    """The mavproxy.py script of this interpreter's environment."""
    exe = Path(sys.executable).parent / "mavproxy.py"
    assert exe.exists(), "MAVProxy is not installed (it is in the test extra): pip install -e '.[test]'"
    return exe


class LineReader:
    """Collects a subprocess's stdout lines in a thread, with a bounded wait for a pattern."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._t = threading.Thread(target=self._run, args=(proc,), daemon=True)
        self._t.start()

    def _run(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        try:
            for raw in proc.stdout:
                with self._cv:
                    self.lines.append(raw.decode(errors="replace").rstrip())
                    self._cv.notify_all()
        except (ValueError, OSError):  # the pipe closed under us at the end (communicate)
            pass

    def wait_for(self, text: str, timeout_s: float) -> str:
        """The first line containing `text`, waiting at most `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for line in self.lines:
                    if text in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"no {text!r} from MAVProxy within {timeout_s} s:\n" + "\n".join(self.lines)
                    )
                self._cv.wait(left)


class Mavproxy(NamedTuple):
    """A MAVProxy that detected vehicle 1 on the GCS port of `sim`: its process (stdin takes its commands) and the
    reader of what it prints."""

    sim: SitlProcess
    proc: subprocess.Popen
    out: LineReader


@contextmanager
def mavproxy_on_gcs_port(sitl: Callable[..., SitlProcess], cwd: Path, *sitl_args: str) -> Iterator[Mavproxy]:
    """Start `rendezvous sitl *sitl_args --gcs-port P` on a probed free port P and MAVProxy listening there
    (udpin, `--no-state`, run in `cwd`), and wait (15 s at most) until it detected vehicle 1.

    MAVProxy binds P itself: if another process took it in between (MAVProxy then prints EADDRINUSE), that MAVProxy
    is killed, the simulator stopped (the `sitl` fixture reaps it), and it starts over on a fresh port, three times
    at most. When the block ends MAVProxy is closed by EOF on its stdin, and killed if it has not exited in 10 s."""
    exe = mavproxy_exe()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc: subprocess.Popen | None = None
    try:
        for _attempt in range(3):
            gcs_port = free_udp_port()
            sim = sitl(*sitl_args, "--gcs-port", str(gcs_port))
            proc = subprocess.Popen(
                [sys.executable, str(exe), f"--master=udpin:127.0.0.1:{gcs_port}", "--no-state"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=cwd, env=env)
            out = LineReader(proc)
            try:
                out.wait_for("Detected vehicle 1:1", 15.0)
                break
            except AssertionError:
                if not any("Address already in use" in ln for ln in out.lines):
                    raise
                proc.kill()
                proc.wait(timeout=5.0)
                sim.proc.terminate()
        else:
            raise AssertionError("three probed GCS ports were all taken before MAVProxy bound them")
        yield Mavproxy(sim, proc, out)
    finally:
        if proc is not None and proc.poll() is None:
            try:
                proc.communicate(input=b"", timeout=10.0)  # stdin EOF: MAVProxy exits
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)

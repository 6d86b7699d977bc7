"""Every child of `rendezvous run` holds only its own descriptors (mission/stack/spawn.py, mission/stack/launch.py),
from the
first Python function it calls once os.fork has returned in it to mid-flight: the simulator the launcher's
sockets that were passed to it (its vehicle sockets) and none of a companion's, a companion its own peer socket
and none of a sibling's or the simulator's, a companion host the peer sockets of the companions it runs. A
sibling's socket held by a child would keep that port bound after the sibling died (a restarted simulator could
not bind it) and could read its datagrams.

Each run is `rendezvous run` in a fresh interpreter of its own (this file run as a script: pytest's process may
hold threads, and then spawn rightly would not fork) whose launcher records, at each start of a child, the
sockets it holds and the ones it passes (by inode and port), and arms a profile hook that, in a forked child,
reads /proc/self/fd at the first Python function the child calls after os.fork (and notes the C functions called
before it): the earliest point at which the child's own code could run. The test reads every child's
/proc/PID/fd from the moment its start has returned (when pids.json lists it) until the flight is well under way.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PROBE_DIR = "fdprobe"  # in the run directory: spawn-<name>.json (the launcher), first-<pid>.json (the child)
UNDER_WAY_FRAMES = 1200  # simulator tlog records of vehicle 1: ~3.5 s of mission time, past the start (2 s)

# name -> (`rendezvous run` arguments, the processes the launcher starts, which of them are forked)
CASES = {
    "lockstep": ((), ("sitl", "companion_v1", "companion_v2"), {"sitl", "companion_v1", "companion_v2"}),
    "realtime": (("--clock", "realtime"), ("sitl", "companion_v1", "companion_v2"),
                 {"sitl", "companion_v1", "companion_v2"}),
    "hosted": (("--companions-per-process", "2"), ("sitl", "companion_host1"), {"sitl", "companion_host1"}),
    # the relays are threads of the launcher: the companions started after them are fresh interpreters
    "relayed": (("--impair", "vehicle:loss=0.05"), ("sitl", "companion_v1", "companion_v2"), {"sitl"}),
}


# ------------------------------------------------------------------------------------------------ /proc
def udp_ports() -> dict[str, int]:
    """Socket inode -> local port of every UDP socket of this network namespace."""
    ports = {}
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            ports[cols[9]] = int(cols[1].rsplit(":", 1)[1], 16)
    return ports


def fd_table(pid: int | str = "self") -> dict[int, str] | None:
    """{fd: what it is} of a process (None once it is gone); the directory's own descriptor is left out."""
    table = {}
    try:
        names = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    for name in names:
        try:
            table[int(name)] = os.readlink(f"/proc/{pid}/fd/{name}")
        except OSError:
            pass  # closed meanwhile (listdir's own)
    return table


def sockets(table: dict[int, str]) -> dict[int, str]:
    """{fd: socket inode} of an fd table."""
    return {fd: t[len("socket:["):-1] for fd, t in table.items() if t.startswith("socket:[")}


# ---------------------------------------------------------------------------------- the launcher's side
def _first_call_probe(launcher: int, probe_dir: Path, name: str):
    """A profile hook: in a child of `launcher` (a forked one: the hook does not survive an exec), once os.fork has
    returned there, the child's fd table and its UDP ports at the first Python function it calls, into
    first-<pid>.json (with the C functions called before it, and the interpreter's own at-fork handlers that ran
    inside os.fork); then off."""
    at_fork: list[str] = []  # Python functions run inside os.fork (os.register_at_fork: threading, random, ...)
    calls: list[str] = []  # C functions called after os.fork returned, before the first Python function
    forked = False

    def hook(frame, event, arg) -> None:
        nonlocal forked
        if os.getpid() == launcher:
            return
        if not forked:
            if event == "call":
                at_fork.append(f"{frame.f_globals.get('__name__')}.{frame.f_code.co_qualname}")
            forked = event == "c_return" and getattr(arg, "__name__", "") == "fork"
            return
        if event == "c_call":
            calls.append(getattr(arg, "__name__", repr(arg)))
        if event != "call":
            return
        sys.setprofile(None)
        table = fd_table()  # first: the file written below is the child's own
        ports = udp_ports()
        info = {"name": name, "function": frame.f_code.co_name, "calls": calls, "at_fork": at_fork, "fds": table,
                "ports": {fd: ports.get(inode) for fd, inode in sockets(table).items()}}
        (probe_dir / f"first-{os.getpid()}.json").write_text(json.dumps(info))

    return hook


def drive(out: Path, args: list[str]) -> int:
    """`rendezvous run --quiet --out OUT ARGS` with the launcher's `spawn` recorded and the child probe armed."""
    from mission.cli import main as cli
    from mission.stack import launch
    from mission.stack.spawn import ForkedChild

    probe_dir = out / PROBE_DIR
    probe_dir.mkdir(parents=True, exist_ok=True)
    real_spawn = launch.spawn

    def recording_spawn(argv, log_path, pass_fds=(), **kw):
        name = Path(log_path).stem
        mine = sockets(fd_table() or {})
        ports = udp_ports()
        record = {"name": name, "argv": argv, "pass_fds": list(pass_fds),
                  "launcher": {inode: ports.get(inode) for inode in mine.values()},
                  "passed": {fd: [mine.get(fd), ports.get(mine.get(fd, ""))] for fd in pass_fds}}
        sys.setprofile(_first_call_probe(os.getpid(), probe_dir, name))
        try:
            p = real_spawn(argv, log_path, pass_fds, **kw)
        finally:
            sys.setprofile(None)
        record.update(pid=p.pid, forked=isinstance(p, ForkedChild))
        tmp = probe_dir / f"spawn-{name}.json.tmp"
        tmp.write_text(json.dumps(record))
        tmp.replace(probe_dir / f"spawn-{name}.json")
        return p

    launch.spawn = recording_spawn
    return cli.main(["run", "--quiet", "--out", str(out), *args])


# -------------------------------------------------------------------------------------------- the test
def _records(out: Path) -> dict[str, dict]:
    found = {}
    for f in (out / PROBE_DIR).glob("spawn-*.json"):
        r = json.loads(f.read_text())
        found[r["name"]] = r
    return found


def _sim_frames(out: Path) -> int:
    from companion.link.tlog import read_tlog

    tlog = out / "sitl_v1.tlog"
    try:
        return len(read_tlog(tlog)[0]) if tlog.exists() else 0
    except (OSError, ValueError):
        return 0


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT the launcher by PID (it stops its children), then SIGKILL it if it lingers."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.mark.parametrize("case", list(CASES))
def test_each_child_holds_only_its_own_sockets_from_its_first_call_to_mid_flight(tmp_path: Path, case: str) -> None:
    args, names, forked = CASES[case]
    out = tmp_path / "run"
    with open(tmp_path / "launcher.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, __file__, str(out), *args], cwd=REPO, stdout=log,
                                stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONPATH=str(REPO)))
    seen: dict[int, list[tuple[bool, dict[int, str], dict[str, int]]]] = {}  # pid -> (under way?, fds, ports)
    try:
        deadline = time.monotonic() + 120
        records: dict[str, dict] = {}
        under_way = False
        while time.monotonic() < deadline and proc.poll() is None:
            records = _records(out) if (out / PROBE_DIR).exists() else {}
            for r in records.values():  # every child as early as it is known (its spawn has returned)
                table = fd_table(r["pid"])
                if table is not None:
                    seen.setdefault(r["pid"], []).append((under_way, table, udp_ports()))
            if under_way:
                break  # every child read once more, mid-flight
            under_way = len(records) == len(names) and _sim_frames(out) > UNDER_WAY_FRAMES
            time.sleep(0.01)
    finally:
        _stop(proc)
    launcher_log = (tmp_path / "launcher.log").read_text(errors="replace")
    assert proc.returncode in (0, 130), launcher_log  # done, or stopped by the SIGINT above
    records = _records(out)
    assert sorted(records) == sorted(names), launcher_log
    assert {n for n, r in records.items() if r["forked"]} == forked  # both ways of starting a child are covered

    # the launcher passes each child only its own sockets
    sim_ports = sorted(v["port"] for v in json.loads((out / "ports.json").read_text())["vehicles"])
    assert sorted(port for _, port in records["sitl"]["passed"].values()) == sim_ports
    peer_ports = [port for n, r in records.items() if n != "sitl" for _, port in r["passed"].values()]
    assert len(peer_ports) == 2 and len(set(peer_ports)) == 2 and not set(peer_ports) & set(sim_ports)
    for r in records.values():
        assert all(inode is not None for inode, _ in r["passed"].values()), r  # each a socket of the launcher

    bound: dict[str, int | None] = {}  # every socket the launcher held at any start: none is a child's but its own
    for r in records.values():
        bound.update(r["launcher"])
    for name, r in records.items():
        own = {inode for inode, _ in r["passed"].values()}
        own_ports = sorted(port for _, port in r["passed"].values())
        snaps = seen.get(r["pid"], [])
        assert any(mid for mid, _, _ in snaps), f"{name} was not read while the flight was under way"
        for mid, table, ports in snaps:
            held = set(sockets(table).values())
            when = "mid-flight" if mid else "early"
            inherited = sorted(ports.get(i) or -1 for i in held & set(bound))
            assert held & set(bound) == own, f"{name} ({when}) holds the launcher's ports {inherited}, own {own_ports}"
        if not r["forked"]:
            continue
        first = out / PROBE_DIR / f"first-{r['pid']}.json"
        assert first.exists(), f"{name}: the forked child's first call was not probed"
        info = json.loads(first.read_text())
        fds = {int(fd): what for fd, what in info["fds"].items()}
        # once os.fork returned: the few system calls that close the launcher's descriptors, and at its first
        # Python function only 0-2 and what was passed to it
        assert info["calls"] and set(info["calls"]) <= {"dup2", "closerange", "freeze"}, (name, info)
        assert sorted(fds) == sorted({0, 1, 2, *r["pass_fds"]}), (name, info)
        assert fds[0] == os.devnull and fds[1] == fds[2] == os.path.realpath(out / f"{name}.log"), (name, info)
        assert sorted(info["ports"].values()) == own_ports, (name, info)


if __name__ == "__main__":
    sys.exit(drive(Path(sys.argv[1]), sys.argv[2:]))

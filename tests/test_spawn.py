"""mission/stack/spawn.py: a child forked from the launcher behaves as the fresh interpreter it replaces (its output in
its log, only its own descriptors, Popen's exit codes), and a launcher with a second thread falls back to a fresh
interpreter. The fork cases run in a fresh interpreter of their own, as the launcher is: this pytest process may
hold threads of earlier tests (a tlog flusher), and then spawn rightly would not fork."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mission.stack.spawn import ForkedChild, spawn


def _fresh(case: str, tmp_path: Path) -> None:
    """Run `case` of this file in a fresh single-threaded interpreter (its assertion, if any, fails this test)."""
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, __file__, case, str(tmp_path)], cwd=root, capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, PYTHONPATH=str(root)))
    assert r.returncode == 0, r.stdout + r.stderr


def _wait_for(predicate, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_a_forked_child_runs_the_command_and_writes_to_its_log(tmp_path: Path) -> None:
    _fresh("case_a_forked_child_runs_the_command_and_writes_to_its_log", tmp_path)


def case_a_forked_child_runs_the_command_and_writes_to_its_log(tmp_path: Path) -> None:
    log = tmp_path / "child.log"
    p = spawn(["sitl", "--help"], log)
    assert isinstance(p, ForkedChild)
    assert p.wait(timeout=20) == 0 and p.returncode == 0
    assert "usage: rendezvous sitl" in log.read_text()


def test_a_lockstep_child_runs_under_sched_batch(tmp_path: Path) -> None:
    _fresh("case_a_lockstep_child_runs_under_sched_batch", tmp_path)


def case_a_lockstep_child_runs_under_sched_batch(tmp_path: Path) -> None:
    for sched_batch, policy in ((True, os.SCHED_BATCH), (False, os.SCHED_OTHER)):
        ports = tmp_path / f"ports_{sched_batch}.json"
        p = spawn(["sitl", "--local-port", "0", "--ports-file", str(ports), "--base-port", "0", "--gcs-port", "0"],
                  tmp_path / "sitl.log", sched_batch=sched_batch)
        try:
            _wait_for(ports.exists)
            assert os.sched_getscheduler(p.pid) == policy
            assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the launcher's own is unchanged
        finally:
            p.kill()
            p.wait(timeout=10)


def test_a_forked_childs_bad_arguments_exit_2_with_the_reason_in_its_log(tmp_path: Path) -> None:
    _fresh("case_a_forked_childs_bad_arguments_exit_2_with_the_reason_in_its_log", tmp_path)


def case_a_forked_childs_bad_arguments_exit_2_with_the_reason_in_its_log(tmp_path: Path) -> None:
    log = tmp_path / "child.log"
    log.write_text("earlier line\n")
    p = spawn(["sitl", "--clock", "sideways"], log)
    assert p.wait(timeout=20) == 2
    text = log.read_text()
    assert text.startswith("earlier line\n")  # appended, as the launcher's logs are
    assert "invalid choice: 'sideways'" in text


def test_a_forked_child_holds_only_its_descriptors_and_stops_on_sigterm(tmp_path: Path) -> None:
    _fresh("case_a_forked_child_holds_only_its_descriptors_and_stops_on_sigterm", tmp_path)


def case_a_forked_child_holds_only_its_descriptors_and_stops_on_sigterm(tmp_path: Path) -> None:
    passed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    passed.bind(("127.0.0.1", 0))
    kept_here = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the launcher's own: not the child's
    kept_here.bind(("127.0.0.1", 0))
    ports = tmp_path / "ports.json"
    try:
        p = spawn(["sitl", "--vehicle-fds", str(passed.fileno()), "--ports-file", str(ports), "--base-port", "0",
                   "--gcs-port", "0", "--log-dir", str(tmp_path)], tmp_path / "sitl.log", (passed.fileno(),))
        try:
            _wait_for(ports.exists)
            assert json.loads(ports.read_text())["vehicles"][0]["port"] == passed.getsockname()[1]
            inodes = {os.readlink(f"/proc/{p.pid}/fd/{fd}") for fd in os.listdir(f"/proc/{p.pid}/fd")}
            mine = {fd: os.readlink(f"/proc/self/fd/{fd}") for fd in (passed.fileno(), kept_here.fileno())}
            assert mine[passed.fileno()] in inodes
            assert mine[kept_here.fileno()] not in inodes
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=20) == 0  # it stopped as asked: logs closed, exit 0
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    finally:
        passed.close()
        kept_here.close()
    assert "simulator stopped" in (tmp_path / "sitl.log").read_text()


def test_a_killed_forked_child_reports_the_signal_as_popen_does(tmp_path: Path) -> None:
    _fresh("case_a_killed_forked_child_reports_the_signal_as_popen_does", tmp_path)


def case_a_killed_forked_child_reports_the_signal_as_popen_does(tmp_path: Path) -> None:
    ports = tmp_path / "ports.json"
    p = spawn(["sitl", "--local-port", "0", "--ports-file", str(ports), "--base-port", "0", "--gcs-port", "0"],
              tmp_path / "sitl.log")
    try:
        _wait_for(ports.exists)
        assert p.poll() is None
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(timeout=0.05)
        p.kill()
        assert p.wait(timeout=20) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def test_with_a_second_thread_the_child_is_a_fresh_interpreter(tmp_path: Path) -> None:
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        p = spawn(["sitl", "--help"], tmp_path / "child.log")
        assert isinstance(p, subprocess.Popen)
        assert p.wait(timeout=30) == 0
    finally:
        stop.set()
        t.join(timeout=5)
    assert "usage: rendezvous sitl" in (tmp_path / "child.log").read_text()



def _fd_table(pid: int | str = "self") -> dict[int, str]:
    """{fd: what it is} of a process ({} once it is gone); listdir's own descriptor left out."""
    table = {}
    try:
        names = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return table
    for name in names:
        try:
            table[int(name)] = os.readlink(f"/proc/{pid}/fd/{name}")
        except OSError:
            pass
    return table


def test_a_forked_child_runs_no_python_before_it_holds_only_its_descriptors(tmp_path: Path) -> None:
    _fresh("case_a_forked_child_runs_no_python_before_it_holds_only_its_descriptors", tmp_path)


def case_a_forked_child_runs_no_python_before_it_holds_only_its_descriptors(tmp_path: Path) -> None:
    """A profile hook inherited by the child reads its fd table at the first Python function it calls once
    os.fork has returned (before: only the interpreter's own at-fork handlers, inside os.fork)."""
    passed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    passed.bind(("127.0.0.1", 0))
    kept_here = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the launcher's own: not the child's
    kept_here.bind(("127.0.0.1", 0))
    held_file = open(tmp_path / "launcher.txt", "w")  # the launcher's own file
    log = tmp_path / "child.log"
    probe = tmp_path / "first.json"
    launcher = os.getpid()
    state: dict = {"forked": False, "calls": []}

    def hook(frame, event, arg) -> None:
        if os.getpid() == launcher:
            return
        if not state["forked"]:
            state["forked"] = event == "c_return" and getattr(arg, "__name__", "") == "fork"
            return
        if event == "c_call":
            state["calls"].append(getattr(arg, "__name__", repr(arg)))
        if event != "call":
            return
        sys.setprofile(None)
        table = _fd_table()  # before the file below is opened
        probe.write_text(json.dumps({"function": frame.f_code.co_name, "calls": state["calls"], "fds": table}))

    try:
        sys.setprofile(hook)
        try:
            p = spawn(["sitl", "--help"], log, (passed.fileno(),))
        finally:
            sys.setprofile(None)
        # once spawn has returned, the child holds nothing of the launcher's but what was passed
        others = {_fd_table()[fd] for fd in (kept_here.fileno(), held_file.fileno())}
        assert not others & set(_fd_table(p.pid).values())
        assert p.wait(timeout=20) == 0
        first = json.loads(probe.read_text())
        # after os.fork returned: the system calls that close (no Python function), then only its own
        assert "closerange" in first["calls"] and set(first["calls"]) <= {"dup2", "closerange", "freeze"}, first
        fds = {int(fd): what for fd, what in first["fds"].items()}
        mine = os.path.realpath(log)
        assert fds == {0: os.devnull, 1: mine, 2: mine, passed.fileno(): _fd_table()[passed.fileno()]}, first
    finally:
        passed.close()
        kept_here.close()
        held_file.close()


def test_a_launcher_socket_collected_in_the_child_never_closes_one_of_the_childs(tmp_path: Path) -> None:
    _fresh("case_a_launcher_socket_collected_in_the_child_never_closes_one_of_the_childs", tmp_path)


def case_a_launcher_socket_collected_in_the_child_never_closes_one_of_the_childs(tmp_path: Path) -> None:
    """The launcher's unreachable socket has a number that the child, having closed it, reuses for a socket of
    its own: a collection in the child must not finalize the launcher's object (it would close the child's)."""
    import gc

    import mission.cli.main

    gc.disable()  # the cycle below stays uncollected until the child collects
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    number = garbage.fileno()
    cycle: list = [garbage]
    cycle.append(cycle)
    del garbage, cycle
    result = tmp_path / "result.json"

    def child_main(argv: list[str]) -> int:  # what the forked child runs as `main` (it imports mission.cli's)
        mine = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM)]
        while mine[-1].fileno() != number and len(mine) < 64:
            mine.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        before = os.readlink(f"/proc/self/fd/{number}")
        gc.collect()
        after = _fd_table().get(number)
        result.write_text(json.dumps({"reused": mine[-1].fileno() == number, "before": before, "after": after}))
        return 0

    mission.cli.main.main = child_main
    p = spawn(["collect"], tmp_path / "child.log")
    assert p.wait(timeout=20) == 0, (tmp_path / "child.log").read_text()
    r = json.loads(result.read_text())
    assert r["reused"] and r["after"] == r["before"], r


@pytest.mark.parametrize("how", ["forked", "fresh"])
def test_a_child_holds_only_its_descriptors_and_dies_with_its_launcher(tmp_path: Path, how: str) -> None:
    """Either way of starting (fresh: the launcher runs a second thread): the child holds the socket passed to it
    and not the launcher's own, runs under SCHED_BATCH as asked, and gets SIGTERM when its launcher dies."""
    root = Path(__file__).resolve().parent.parent
    with open(tmp_path / "launcher.err", "wb") as err:
        launcher = subprocess.Popen([sys.executable, __file__, f"case_launch_and_wait_{how}", str(tmp_path)],
                                    cwd=root, env=dict(os.environ, PYTHONPATH=str(root)), stdout=subprocess.DEVNULL,
                                    stderr=err)
    report = tmp_path / "child.json"
    try:
        _wait_for(lambda: report.exists() or launcher.poll() is not None, 60)
        assert report.exists(), (tmp_path / "launcher.err").read_text()
        child = json.loads(report.read_text())
        assert child["kind"] == how
        assert child["passed"] in child["fds"] and child["kept_here"] not in child["fds"], child
        assert child["policy"] == os.SCHED_BATCH
    finally:
        launcher.kill()  # by PID: SIGKILL, no chance to stop its child itself
        launcher.wait(timeout=10)

    def gone() -> bool:
        try:
            return Path(f"/proc/{child['pid']}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
        except OSError:
            return True

    try:
        _wait_for(gone, 20)
    finally:
        if not gone():
            os.kill(child["pid"], signal.SIGKILL)
    assert "simulator stopped" in (tmp_path / "sitl.log").read_text()  # it stopped on SIGTERM, cleanly


def case_launch_and_wait_forked(tmp_path: Path) -> None:
    _launch_and_wait(tmp_path, ForkedChild)


def case_launch_and_wait_fresh(tmp_path: Path) -> None:
    stop = threading.Event()
    threading.Thread(target=stop.wait, daemon=True).start()  # a second thread: spawn starts a fresh interpreter
    _launch_and_wait(tmp_path, subprocess.Popen)


def _launch_and_wait(tmp_path: Path, kind: type) -> None:
    passed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    passed.bind(("127.0.0.1", 0))
    kept_here = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    kept_here.bind(("127.0.0.1", 0))
    ports = tmp_path / "ports.json"
    p = spawn(["sitl", "--vehicle-fds", str(passed.fileno()), "--ports-file", str(ports), "--base-port", "0",
               "--gcs-port", "0", "--log-dir", str(tmp_path)], tmp_path / "sitl.log", (passed.fileno(),),
              sched_batch=True)
    assert isinstance(p, kind)
    _wait_for(ports.exists)
    mine = _fd_table()
    tmp = tmp_path / "child.json.tmp"
    tmp.write_text(json.dumps({"pid": p.pid, "kind": "forked" if kind is ForkedChild else "fresh",
                               "fds": list(_fd_table(p.pid).values()), "passed": mine[passed.fileno()],
                               "kept_here": mine[kept_here.fileno()], "policy": os.sched_getscheduler(p.pid)}))
    tmp.replace(tmp_path / "child.json")
    time.sleep(60)  # until the test kills this launcher (bounded: the child dies with it either way)

if __name__ == "__main__":
    assert threading.active_count() == 1
    globals()[sys.argv[1]](Path(sys.argv[2]))

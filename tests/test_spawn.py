"""mission/spawn.py: a child forked from the launcher behaves as the fresh interpreter it replaces (its output in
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

from mission.spawn import ForkedChild, spawn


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


if __name__ == "__main__":
    assert threading.active_count() == 1
    globals()[sys.argv[1]](Path(sys.argv[2]))

"""Start a `rendezvous ...` child: forked from the launcher (its modules already loaded), or a fresh interpreter.

A fresh `python -m mission.cli sitl ...` spends ~0.1 s of CPU importing before it serves, and a run starts the
simulator and every companion at once on this 2-core machine: ~0.3 s of wall time before the first tick of the
paper scenario, a quarter of its whole flight. A child forked from the launcher after `preload()` starts in a few
milliseconds and runs exactly the same `mission.cli.main(argv)`. Fork is used only while the launcher has a single
thread (a thread holding a lock at fork time would leave that lock held forever in the child); otherwise, and where
fork does not exist, the child is a fresh interpreter, as before. Either way the caller gets an object with
Popen's `pid / poll / wait / send_signal / kill / returncode`, and the child writes its output to its log, gets
SIGTERM when the launcher dies (PR_SET_PDEATHSIG) and holds only its own descriptors (0-2 and `pass_fds`).
"""

from __future__ import annotations

import atexit
import ctypes
import gc
import io
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

_PR_SET_PDEATHSIG = 1
# what the simulator, a companion and a companion host import after `main` dispatches to them
PRELOAD = ("simlink.server", "simlink.world", "simlink.vehicle", "simlink.radio", "companion.app",
           "companion.host", "companion.link.udp", "companion.link.keys", "mission.impair")


def die_with_parent() -> None:
    """In the child before it runs: SIGTERM it when the launcher dies."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def preload() -> None:
    """Import, once in the launcher, what every forked child would otherwise import on its own."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)


class ForkedChild:
    """A forked child seen through Popen's interface (the part the launcher uses)."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def _reap(self, flags: int) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, flags)
            except ChildProcessError:  # reaped elsewhere: its status is gone
                self.returncode = -1
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)  # -N when killed by signal N, as Popen
        return self.returncode

    def poll(self) -> int | None:
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        if timeout is None:
            rc = self._reap(0)
            assert rc is not None
            return rc
        deadline = time.monotonic() + timeout
        delay = 0.0005
        while (rc := self._reap(os.WNOHANG)) is None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(min(delay, left))
            delay = min(2 * delay, 0.02)
        return rc

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def batch_policy() -> None:
    """SCHED_BATCH for this process: a child it wakes with a datagram does not preempt it (it runs on the other
    core or once this one waits). A lockstep flight is a chain of such wake-ups; measured side by side on this
    2-core machine (3 runs each): N = 10 with 5 companions per process flight 9.7-9.9x -> 10.2-11.2x, the paper
    scenario and N = 10 one per process unchanged within their spread. Not for real time: it would add latency."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass  # not Linux, or refused: the default policy flies the same mission, a little slower


def spawn(argv: list[str], log_path: Path, pass_fds: tuple[int, ...] = (),
          sched_batch: bool = False) -> subprocess.Popen | ForkedChild:
    """Start `rendezvous ARGV` with stdout and stderr appended to `log_path` and stdin from /dev/null
    (`sched_batch`: under SCHED_BATCH, `batch_policy`)."""
    if not hasattr(os, "fork") or threading.active_count() > 1:
        log = open(log_path, "ab")
        try:
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            return subprocess.Popen([sys.executable, "-m", "mission.cli", *argv], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, pass_fds=pass_fds,
                                    env=env, preexec_fn=_preexec(sched_batch))
        finally:
            log.close()
    log_fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    null_fd = os.open(os.devnull, os.O_RDONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()  # or the child would print what the launcher had buffered
        except (OSError, ValueError):
            pass
    pid = os.fork()
    if pid:
        os.close(log_fd)
        os.close(null_fd)
        return ForkedChild(pid, argv)
    _run_child(argv, log_fd, null_fd, pass_fds, sched_batch)  # never returns


def _preexec(sched_batch: bool):
    def setup() -> None:
        die_with_parent()
        if sched_batch:
            batch_policy()
    return setup


def _run_child(argv: list[str], log_fd: int, null_fd: int, pass_fds: tuple[int, ...], sched_batch: bool) -> None:
    """In the forked child: a clean process as exec would give it, then `main(argv)`, then exit (never back into
    the launcher's frames: their cleanup is the launcher's)."""
    rc = 1
    try:
        die_with_parent()
        if sched_batch:
            batch_policy()
        atexit._clear()  # the launcher's exit handlers are not this process's
        # what a fresh interpreter's signal dispositions would be (main installs its own)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        # collect the launcher's unreachable objects now, while their descriptors are still theirs: a socket
        # collected after the close below would close a number this process may have reused
        gc.collect()
        os.dup2(null_fd, 0)
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        keep = sorted({0, 1, 2, *pass_fds})
        for lo, hi in zip(keep, keep[1:] + [os.sysconf("SC_OPEN_MAX")]):
            os.closerange(lo + 1, hi)
        for fd in pass_fds:
            os.set_inheritable(fd, True)
        os.environ["PYTHONUNBUFFERED"] = "1"
        # unbuffered like PYTHONUNBUFFERED (the originals stay referenced as sys.__stdout__/__stderr__)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True, line_buffering=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True, line_buffering=True,
                                      errors="backslashreplace")
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        sys.argv = [sys.argv[0], *argv]
        from .cli import main

        try:
            rc = main(argv)
        except SystemExit as exc:
            code = exc.code
            if code is None or isinstance(code, int):
                rc = code or 0
            else:
                print(code, file=sys.stderr)
                rc = 1
        # as the interpreter does at exit: join the non-daemon threads, run the exit handlers
        threading._shutdown()  # type: ignore[attr-defined]  # (multiprocessing's fork children do the same)
        atexit._run_exitfuncs()
    except BaseException:
        try:
            traceback.print_exc()
        except BaseException:
            pass
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except BaseException:
                pass
        os._exit(rc if isinstance(rc, int) and 0 <= rc < 256 else 1)

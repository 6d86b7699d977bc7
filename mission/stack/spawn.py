"""Start a `rendezvous ...` child: forked from the launcher (its modules already loaded), or a fresh interpreter.

A fresh `python -m mission.cli sitl ...` spends ~0.1 s of CPU importing before it serves, and a run starts the
simulator and every companion at once on this 2-core machine: ~0.3 s of wall time before the first tick of the
paper scenario, a quarter of its whole flight. A child forked from the launcher after `preload()` starts in a few
milliseconds and runs exactly the same entry point, `ENTRY` (the `rendezvous` console script,
"mission.cli.main:main", named as a string and imported when the child runs it: this module imports nothing of the
command line, which imports it). Fork is used only while the launcher has a single thread (a thread holding a lock
at fork time would leave that lock held forever in the child); otherwise, and where fork does not exist, the child
is a fresh interpreter (`python -m mission.stack.spawn`, `_fresh_main`). Either way the caller gets an object with
Popen's `pid / poll / wait / send_signal / kill / returncode`, and the child writes its
output to its log, gets SIGTERM when the launcher dies (PR_SET_PDEATHSIG) and holds only its own descriptors (0-2
and `pass_fds`).

Only its own descriptors: a forked child starts with a copy of every descriptor of the launcher (the monitor
socket, every companion's peer socket, the simulator's vehicle sockets), and one that kept a sibling's socket would
keep that port bound after the sibling died (a restarted process could not bind it again) and could read its
datagrams. So once os.fork has returned in the child (inside it, only the interpreter's own at-fork handlers ran:
threading's, random's, logging's), its first act, before it calls any Python function, is a few system calls
worked out beforehand by the launcher: stdin, stdout and stderr onto /dev/null and its log, every other
descriptor but `pass_fds` closed. `spawn` returns only once it has (the child's copy of a pipe's write end is among
those closed: the launcher waits for the EOF), so by the time the child's pid is known it holds nothing of the
launcher's. Nor can anything of the launcher's close one of the child's descriptors later: the launcher's objects
are frozen out of the garbage collector (`gc.freeze`; collection is off from before the fork until then), so an
unreachable socket of the launcher is never finalized in the child, where its number may be a descriptor the child
opened since; and no signal handler of the launcher's runs in the child (signals are blocked across the fork until
the child's own dispositions are in place). A fresh interpreter gets the same from `subprocess`: close_fds closes
before exec with no Python code in between (no preexec_fn), and Popen returns once the exec is done.
"""

from __future__ import annotations

import atexit
import ctypes
import fcntl
import gc
import importlib
import io
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

_PR_SET_PDEATHSIG = 1
ENTRY = "mission.cli.main:main"  # what a child runs with its argv: the `rendezvous` command (pyproject's script)
# what the simulator, a companion and a companion host import after `main` dispatches to them
PRELOAD = ("simlink.server", "simlink.world", "simlink.endpoint.vehicle", "simlink.radio", "companion.app",
           "companion.host", "companion.link.udp", "companion.link.keys", "mission.net.impair")
# a forked child's references to the launcher's standard streams, once it has replaced them: never released, so
# none is finalized in the child (its descriptor number may be the child's own by then)
_LAUNCHER_STREAMS: list[object] = []


def entry_point() -> Callable[[list[str]], int]:
    """`ENTRY`, imported by name (module:function)."""
    module, _, name = ENTRY.partition(":")
    return getattr(importlib.import_module(module), name)


def die_with_parent() -> None:
    """In the child before it runs: SIGTERM it when the launcher dies."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def _outlived(launcher: int) -> None:
    """After `die_with_parent`: if the launcher died before it was called, die now as it would have made us."""
    if os.getppid() != launcher:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.raise_signal(signal.SIGTERM)


def preload() -> None:
    """Import, once in the launcher, what every forked child would otherwise import on its own."""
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
    """Start `rendezvous ARGV` with stdout and stderr appended to `log_path`, stdin from /dev/null and no
    descriptor of this process but `pass_fds` (`sched_batch`: under SCHED_BATCH, `batch_policy`)."""
    if not hasattr(os, "fork") or threading.active_count() > 1:
        return _spawn_fresh(argv, log_path, pass_fds, sched_batch)
    log_fd = _above_stdio(os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644))
    null_fd = _above_stdio(os.open(os.devnull, os.O_RDONLY))
    closing = _closing_ranges(pass_fds)  # worked out here: the child closes before it runs any Python function
    closed_r, closed_w = os.pipe()  # EOF on closed_r: the child has closed its copy of closed_w, i.e. all of ours
    launcher = os.getpid()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()  # or the child would print what the launcher had buffered
        except (OSError, ValueError):
            pass
    collecting = gc.isenabled()
    gc.disable()  # no collection from here to the child's gc.freeze: it would finalize the launcher's objects there
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())  # nor a handler of the launcher's
    pid = -1
    try:
        pid = os.fork()
    finally:
        if pid:  # the launcher (-1: the fork failed)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            if collecting:
                gc.enable()
            for fd in (log_fd, null_fd, closed_w):
                os.close(fd)
            if pid == -1:
                os.close(closed_r)
    if pid == 0:
        # the child's first act: only its own descriptors (system calls only, no Python function runs)
        try:
            os.dup2(null_fd, 0)
            os.dup2(log_fd, 1)
            os.dup2(log_fd, 2)
            for lo, hi in closing:
                os.closerange(lo, hi)
            gc.freeze()  # the launcher's objects: never collected here (their descriptors were closed above)
        except BaseException:
            os._exit(127)
        _run_child(argv, launcher, pass_fds, sched_batch, collecting, mask)  # never returns
    try:
        while os.read(closed_r, 1):  # (nothing is ever written: b"" once the child has closed, or died)
            pass
    except BaseException:  # interrupted: no child left behind unsupervised
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        raise
    finally:
        os.close(closed_r)
    return ForkedChild(pid, argv)


def _above_stdio(fd: int) -> int:
    """`fd` moved above 0-2 if it is there (a launcher started with a standard stream closed): the child's
    dup2 onto 0-2 must not overwrite its own log or /dev/null."""
    if fd > 2:
        return fd
    try:
        return fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 3)
    finally:
        os.close(fd)


def _closing_ranges(pass_fds: tuple[int, ...]) -> list[tuple[int, int]]:
    """The [lo, hi) ranges of descriptor numbers a child closes to keep only 0-2 and `pass_fds`."""
    keep = sorted({0, 1, 2, *pass_fds})
    top = max(os.sysconf("SC_OPEN_MAX"), keep[-1] + 1)
    return [(lo + 1, hi) for lo, hi in zip(keep, keep[1:] + [top]) if hi > lo + 1]


def _spawn_fresh(argv: list[str], log_path: Path, pass_fds: tuple[int, ...],
                 sched_batch: bool) -> subprocess.Popen:
    """`rendezvous ARGV` in a fresh interpreter (`_fresh_main`); subprocess closes every descriptor but 0-2 and
    `pass_fds` before exec and runs no Python code in the child before it does (no preexec_fn: that would run
    with every descriptor still open, and is not safe while threads run, which is when this path is taken)."""
    log = open(log_path, "ab")
    try:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "mission.stack.spawn", str(os.getpid()), "batch" if sched_batch else "normal",
            *argv]
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                close_fds=True, pass_fds=pass_fds, env=env)
    finally:
        log.close()


def _fresh_main(args: list[str]) -> int:
    """`python -m mission.stack.spawn LAUNCHER_PID batch|normal ARGV...`: a fresh child's set-up, then
    `ENTRY(ARGV)`."""
    launcher, policy, *argv = args
    die_with_parent()
    _outlived(int(launcher))
    if policy == "batch":
        batch_policy()
    sys.argv = [sys.argv[0], *argv]
    return entry_point()(argv)


def _run_child(argv: list[str], launcher: int, pass_fds: tuple[int, ...], sched_batch: bool, collecting: bool,
               mask: set[signal.Signals]) -> None:
    """In the forked child, once it holds only its own descriptors (`spawn`): a clean process as exec would give
    it, then `ENTRY(argv)`, then exit (never back into the launcher's frames: their cleanup is the launcher's)."""
    rc = 1
    try:
        # the launcher's exit handlers are not this process's (cleared before the child opens anything: an object
        # released here can only close a number that is already closed)
        atexit._clear()
        # what a fresh interpreter's signal dispositions would be (main installs its own), then the launcher's mask
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        die_with_parent()
        _outlived(launcher)
        if sched_batch:
            batch_policy()
        if collecting:
            gc.enable()  # for the child's own objects (the launcher's stay frozen)
        for fd in pass_fds:
            os.set_inheritable(fd, True)
        os.environ["PYTHONUNBUFFERED"] = "1"
        # unbuffered like PYTHONUNBUFFERED (the launcher's stay referenced: _LAUNCHER_STREAMS)
        _LAUNCHER_STREAMS.extend((sys.stdin, sys.stdout, sys.stderr))
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True, line_buffering=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True, line_buffering=True,
                                      errors="backslashreplace")
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        sys.argv = [sys.argv[0], *argv]
        main = entry_point()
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


if __name__ == "__main__":
    sys.exit(_fresh_main(sys.argv[1:]))

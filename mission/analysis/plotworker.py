"""The run's plots off the critical path: a child process loads matplotlib (most of the plots' cost) and warms up
its fonts and PNG encoder before the launcher hands it the traces, then renders every figure at once (one forked
child per figure). `rendezvous run` prints its table first and waits for the plots only before it exits, so they
exist when the command returns.

When it starts is the launcher's choice (Launcher.run), measured on this 2-core machine, alternating runs: with
the flight, at a lower priority (nice NICE: ~1/10 of a contended core), when the flight leaves cores idle (the
paper scenario: whole run 17.8x -> 22x); when the flight is over, while the processes stop and the logs are read,
when the flight keeps every core busy (N = 10: flight 9.5x with the worker beside it, 10.0x without). SCHED_IDLE
would be gentler still but cannot be left without privileges: a render would starve on a busy machine.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
import traceback
from pathlib import Path

NICE = 10  # the worker's niceness: its CPU share against a normal process is ~110/1024


class PlotWorker:
    """One child per run: `start()` at the run's start, `submit(...)` after the flight, `wait()` at the end."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self._writer: threading.Thread | None = None

    def start(self) -> None:
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "mission.analysis.plotworker"], stdin=subprocess.PIPE,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                         preexec_fn=lambda: os.nice(NICE))
        except OSError:
            self.proc = None  # submit() then renders in this process

    def submit(self, traces: dict, start_s: float, goal_xy_m: tuple[float, float], out: Path,
               title: str) -> list[Path]:
        """Hand the job over (or render here if the child is gone); returns the paths the plots will have."""
        from mission.stack.rundir import RunDir

        d = RunDir(out)
        job = (traces, start_s, goal_xy_m, out, title)
        if self.proc is not None and self.proc.poll() is None and self.proc.stdin is not None:
            # written by a thread: the child reads only once matplotlib is loaded, and the job is larger than a
            # pipe holds, so writing here would wait for that import
            self._writer = threading.Thread(target=self._write, args=(self.proc.stdin, pickle.dumps(job)),
                                            daemon=True)
            self._writer.start()
            return [d.trajectories_png, d.distance_png, d.separation_png]  # (separation: when it has pairs)
        self.stop()
        return render(*job)

    @staticmethod
    def _write(pipe, data: bytes) -> None:
        try:
            pipe.write(data)
            pipe.close()
        except OSError:
            pass  # the child died: wait() reports it

    def wait(self, timeout_s: float = 60.0) -> str | None:
        """Wait for the plots; None when they were written, else what went wrong (one line)."""
        if self.proc is None:
            return None
        try:
            self.proc.wait(timeout=timeout_s)
            if self._writer is not None:
                self._writer.join(timeout=5)  # (a traceback on stderr is far below the pipe's buffer)
        except subprocess.TimeoutExpired:
            self.stop()
            return "plots: the plot process did not finish"
        err = self.proc.stderr.read() if self.proc.stderr else b""
        if self.proc.returncode:
            return "plots: " + ((err or b"").decode(errors="replace").strip().splitlines() or ["failed"])[-1]
        return None

    def stop(self) -> None:
        """End the child without a job (an interrupted or failed run)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.proc = None


def render(traces: dict, start_s: float, goal_xy_m: tuple[float, float], out: Path, title: str) -> list[Path]:
    """Every figure, one after the other (in the caller's process)."""
    from mission.analysis.plots import plot_run
    from mission.stack.rundir import RunDir

    return plot_run(traces, start_s, goal_xy_m, RunDir(out), title)


def render_side_by_side(traces: dict, start_s: float, goal_xy_m: tuple[float, float], out: Path,
                        title: str) -> None:
    """Every figure at once: each but the first in a child forked after matplotlib is loaded (the launcher is idle
    by now, so the figures share the cores; the paper run's wait for its plots went from 0.57-0.72 s to ~0.47 s
    with this alone). Raises if one failed."""
    if not hasattr(os, "fork"):
        render(traces, start_s, goal_xy_m, out, title)
        return
    from mission.analysis.plots import FIGURES
    from mission.stack.rundir import RunDir

    d = RunDir(out)
    d.path.mkdir(parents=True, exist_ok=True)
    args = (traces, start_s, goal_xy_m, d, title)
    children = []
    for figure in FIGURES[1:]:
        pid = os.fork()
        if pid == 0:  # the child renders one figure and leaves
            code = 1
            try:
                figure(*args)
                code = 0
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stderr.flush()
                os._exit(code)
        children.append((pid, figure.__name__))
    FIGURES[0](*args)
    failed = [name for pid, name in children if os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) != 0]
    if failed:
        raise RuntimeError(f"plots: {', '.join(failed)} failed")


def main() -> int:
    """The child: load matplotlib now, render the one job the launcher sends on stdin (none: exit quietly)."""
    from mission.analysis import plots  # the expensive part, while the flight runs

    plots.warm_up()
    data = sys.stdin.buffer.read()
    if not data:
        return 0
    render_side_by_side(*pickle.loads(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

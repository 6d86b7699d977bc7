"""The Python API, for notebooks and scripts: load a mission, fly it with any engine, sweep many.

    from mission.api import fly, load_mission, sweep

    m = load_mission("paper")                     # the embedded paper scenario, or a mission file's path
    r = fly(m, law="paper")                       # batch: the flight software's cores in memory (~1 s)
    r.arrival_s[0.1][1], r.spread_s[0.1]          # radius as the mission's float, UAV ids as ints
    r.metrics                                     # what metrics.json holds (`rendezvous run --batch`'s, key for key)
    tr = r.trajectory(1)                          # numpy arrays: t_s, pos_ned_m (n, 3), vel_ned_mps (n, 3), ...
    fig_map, fig_distance = r.plot()              # the paper's Fig 6 and Fig 7 as matplotlib figures
    fly(m, engine="stack", wind="6@270")          # the whole stack (simulator + companion processes, UDP)
    rows = sweep(m, uavs=[2, 3], seeds="1-5", engine="fleet")   # the rows `rendezvous sweep` writes

Engines: "batch" (mission/engines/batch.py, as `rendezvous run --batch`), "fleet" (mission/engines/fleet: the
missions as numpy arrays; ideal peer links, PX4 vehicles, no landing) and "stack" (mission/stack/launch.py, as
`rendezvous run`: processes and sockets, its run directory in a temporary directory unless `out` is given).

Overrides (`fly(m, **overrides)`, mission/spec/overrides.py): the flags of `rendezvous run` by their names,
`uavs`, `seed`, `clock`, `law`, `protocol`, `speedup`, `time_limit_s`, `wind` ("SPEED@DIR"), `turbulence`,
`sensors` (a preset), with the meaning they have there (`uavs=3, seed=2` is `--uavs 3 --seed 2`), and any other
mission-file key by its name in the file (`radii_m`, `start_s`, `goal_xy_m`, `wind_mps`, `k1`, `logn_c`,
`peer_timeout_s`, `vehicles`, ...: mission/spec/paper.toml lists them), checked as the file's would be.
`impair` ("peers:loss=0.3,delay=100ms"; a list for several links) impairs the links as `run --impair` does
(batch: the peer link only; fleet: none).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.analysis import metrics as mx
from mission.spec import overrides as ov
from mission.spec.schema import Mission, load, to_toml

ENGINES = ("batch", "fleet", "stack")


def load_mission(name_or_path: str | Path | Mission | None = "paper") -> Mission:
    """A mission: "paper" (or None) is the embedded paper scenario, anything else a mission file's path; a Mission
    is returned as it is. Raises MissionError with one line."""
    if isinstance(name_or_path, Mission):
        return name_or_path
    if name_or_path is None or name_or_path == "paper":
        return load(None)
    return load(Path(name_or_path))


@dataclass(frozen=True)
class FlightResult:
    """One flight: its metrics (metrics.json's dictionary), and the traces behind them."""

    mission: Mission  # as flown (overrides applied)
    engine: str
    metrics: dict[str, Any]
    traces: dict[int, mx.Trace] = field(repr=False)
    velocities_ned_mps: dict[int, np.ndarray] = field(repr=False)  # (n, 3) per UAV, at its trace's samples
    run_dir: Path | None = None  # the stack's run directory, when kept (`out`)

    def _by_radius(self, key: str) -> dict[float, Any]:
        return {float(r): self.metrics[key][mx.radius_key(r)] for r in self.mission.radii_m}

    @property
    def arrival_s(self) -> dict[float, dict[int, float | None]]:
        """Arrival of each UAV at each radius, s after the mission start (None: not within it)."""
        return {r: {int(u): t for u, t in per.items()} for r, per in self._by_radius("arrival_s").items()}

    @property
    def spread_s(self) -> dict[float, float | None]:
        """Latest minus earliest arrival at each radius (None unless every UAV arrived)."""
        return self._by_radius("spread_s")

    @property
    def mean_arrival_s(self) -> dict[float, float | None]:
        """Mean arrival at each radius, s after the start (None unless every UAV arrived)."""
        return self._by_radius("mean_arrival_s")

    @property
    def arrived_all(self) -> bool:
        return bool(self.metrics["arrived_all"])

    @property
    def uavs(self) -> list[int]:
        return sorted(self.traces)

    def trajectory(self, uav_id: int) -> dict[str, np.ndarray]:
        """One UAV's samples (50 Hz, the control rate), numpy arrays of one length n:

        - `t_s`: seconds after the mission start (negative before it; the fleet begins at the start);
        - `pos_ned_m` (n, 3) and `vel_ned_mps` (n, 3): position and velocity, NED (north, east, down), the true
          state (batch, fleet; the stack: the simulator's LOCAL_POSITION_NED, its truth log in weather; the
          fleet keeps no velocity: central differences of its positions); `pos_paper_m` (n, 3) the position in
          the mission file's frame (x north, y west, z up);
        - `rho_m`: horizontal distance to the goal (what the arrival times are measured on);
        - `k_r`: the companion's gain K_r of the latest control tick at or before each sample (NaN before its
          first; the fleet does not record it: all NaN);
        - `tilt_deg`: the tilt from the vertical (the stack's ATTITUDE, interpolated to the samples)."""
        tr = self.traces[uav_id]
        t = np.asarray(tr.t_s, dtype=float)
        paper = np.asarray(tr.pos_m, dtype=float).reshape(-1, 3)
        ned = paper * np.array([1.0, -1.0, -1.0])
        k_r = np.full(t.shape, np.nan)
        if tr.kr_t_s:
            idx = np.searchsorted(np.asarray(tr.kr_t_s), t, side="right") - 1
            kr = np.asarray(tr.kr, dtype=float)
            k_r = np.where(idx >= 0, kr[np.clip(idx, 0, None)], np.nan)
        tilt = np.full(t.shape, np.nan)
        if tr.tilt_t_s:
            tilt = np.interp(t, np.asarray(tr.tilt_t_s), np.asarray(tr.tilt_deg), left=np.nan, right=np.nan)
        return {"t_s": t - self.metrics["start_s"], "pos_ned_m": ned, "vel_ned_mps": self.velocities_ned_mps[uav_id],
                "pos_paper_m": paper, "rho_m": np.asarray(tr.rho_m, dtype=float), "k_r": k_r, "tilt_deg": tilt}

    def plot(self) -> tuple[Any, Any]:
        """Two matplotlib figures (no pyplot state: they show in a notebook, `fig.savefig(...)` writes them):
        the paper's Fig 6 (map view x-y, and altitude over time) and Fig 7 (rho linear and log, K_r)."""
        from matplotlib.figure import Figure

        m = self.mission
        title = f"{m.name}: {f'law {m.law}' if self.metrics['protocol'] else 'no protocol'} ({self.engine})"
        fig6 = Figure(figsize=(12, 5.5), layout="constrained")
        ax_xy, ax_z = fig6.subplots(1, 2, gridspec_kw={"width_ratios": [1.2, 1]})
        fig7 = Figure(figsize=(9, 10), layout="constrained")
        ax_lin, ax_log, ax_k = fig7.subplots(3, 1, sharex=True)
        for vid in self.uavs:
            tr = self.trajectory(vid)
            p, t = tr["pos_paper_m"], tr["t_s"]
            (line,) = ax_xy.plot(p[:, 1], p[:, 0], label=f"UAV {vid}")
            if len(p):
                ax_xy.plot(p[0, 1], p[0, 0], "o", color=line.get_color())
            ax_z.plot(t, p[:, 2], label=f"UAV {vid}")
            ax_lin.plot(t, tr["rho_m"], label=f"UAV {vid}")
            ax_log.semilogy(t, np.maximum(tr["rho_m"], 1e-4), label=f"UAV {vid}")
            ax_k.plot(t, tr["k_r"], label=f"UAV {vid}")
        ax_xy.plot(m.goal_xy_m[1], m.goal_xy_m[0], "k*", markersize=12, label="goal")
        ax_xy.set(xlabel="y (west) [m]", ylabel="x (north) [m]", title="trajectories (x-y)")
        ax_xy.invert_xaxis()  # west to the left when looking north: a map view
        ax_xy.set_aspect("equal", adjustable="datalim")
        ax_z.set(xlabel="time since start [s]", ylabel="z (altitude) [m]", title="altitude")
        ax_lin.set(ylabel="rho [m]", title="distance to the goal")
        ax_log.set(ylabel="rho [m] (log)")
        ax_k.set(xlabel="time since start [s]", ylabel="K_r")
        for r in m.radii_m:
            ax_log.axhline(r, color="grey", linewidth=0.6, linestyle=":")
        for ax in (ax_xy, ax_z, ax_lin, ax_log, ax_k):
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig6.suptitle(title)
        fig7.suptitle(title)
        return fig6, fig7


def _impairments(impair: str | Iterable[str] | None) -> dict[str, Any]:
    """`impair` as `run --impair`'s: {link: Impairment} (the last one given for a link wins)."""
    from mission.net.impair import parse_impairment

    texts = [impair] if isinstance(impair, str) else list(impair or [])
    out = {}
    for text in texts:
        link, spec = parse_impairment(text)
        out[link] = spec
    return out


def fly(mission: Mission | str | Path | None = "paper", *, law: str | None = None, engine: str = "batch",
        seed: int | None = None, impair: str | Iterable[str] | None = None, out: str | Path | None = None,
        **overrides: Any) -> FlightResult:
    """Fly one mission (a Mission, "paper" or a file's path) with `engine` ("batch" | "fleet" | "stack"); `law`,
    `seed` and `overrides` as `rendezvous run`'s flags and the mission file's keys (the module's docstring).
    `out`: write metrics.json there (the stack: its whole run directory, kept). Raises MissionError (one line)
    for a bad override, ValueError for what an engine cannot fly, RunError when the stack fails to run."""
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    m = ov.apply(load_mission(mission), law=law, seed=seed, **overrides)
    links = _impairments(impair)
    if engine == "stack":
        return _fly_stack(m, links, out)
    if engine == "batch":
        from mission.engines.batch import Batch

        if "vehicle" in links:
            raise ValueError("impair: batch has no vehicle link to impair (peers only; engine='stack' has both)")
        b = Batch(m, protocol=m.protocol, peer_impairment=links.get("peers"), record_velocity=True)
        metrics = b.run()
        assert b.velocities is not None
        vel = {vid: np.asarray(v, dtype=float).reshape(-1, 3) * np.array([1.0, -1.0, -1.0])
               for vid, v in b.velocities.items()}
        result = FlightResult(m, engine, metrics, b.traces, vel)
    else:
        from mission.engines.fleet.engine import Fleet
        from mission.engines.fleet.setup import build, check

        if any(s.active for s in links.values()):
            raise ValueError("impair: the fleet engine has ideal links only (engine='batch' or 'stack')")
        check(m)
        fleet = Fleet(build([m], [m.protocol]))
        metrics = fleet.run()[0]
        traces = fleet.traces(0)
        result = FlightResult(m, engine, metrics, traces, {vid: _differentiated(tr) for vid, tr in traces.items()})
    if out is not None:
        from mission.stack.rundir import RunDir

        d = RunDir(Path(out))
        d.path.mkdir(parents=True, exist_ok=True)
        d.metrics_json.write_text(json.dumps(metrics, indent=2))
    return result


def _fly_stack(m: Mission, links: dict[str, Any], out: str | Path | None) -> FlightResult:
    """`rendezvous run` of `m` (quiet), in `out` or a temporary directory; the traces from its logs."""
    from mission.analysis.report import read_logs, sources_in
    from mission.stack.launch import Launcher

    with tempfile.TemporaryDirectory(prefix="rendezvous-api-") as tmp:
        run_dir = Path(out) if out is not None else Path(tmp)
        launcher = Launcher(m, run_dir, protocol=m.protocol, quiet=True, impair=links)
        metrics = launcher.run()
        launcher.wait_plots(metrics)
        if launcher.interrupted:
            raise KeyboardInterrupt
        flown = launcher.m  # the mission as flown (e.g. the real-time start written into it)
        src = sources_in(launcher.run_dir.tlogs(), launcher.run_dir)
        traces = read_logs(flown, src).traces
        vel = {}
        for vid, tr in traces.items():
            # the log read_logs took the positions from: the truth log (weather), else the link's
            logs = [p for p in (src.truth.get(vid), src.positions.get(vid)) if p is not None]
            found = (v for v in (_log_velocities(p, vid) for p in logs) if len(v) == len(tr.t_s))
            vel[vid] = next(found, None)
            if vel[vid] is None:
                vel[vid] = _differentiated(tr)
        if out is None:
            metrics["plots"] = []  # they were in the temporary directory
    return FlightResult(m, "stack", metrics, traces, vel, Path(out) if out is not None else None)


def _log_velocities(path: Path, system_id: int) -> np.ndarray:
    """LOCAL_POSITION_NED's velocity (NED) of `system_id`, one per distinct stamp: the samples
    metrics.add_positions takes from the same log, in the same order."""
    from companion.link.codec import MAV, Codec
    from companion.link.tlog import read_tlog

    records, _ = read_tlog(path)
    codec = Codec(255, 0)
    last_ms = None
    out = []
    for _, frame in records:
        for msg in codec.parse(frame):
            if msg.get_srcSystem() != system_id or msg.get_msgId() != MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                continue
            if last_ms is not None and msg.time_boot_ms <= last_ms:
                continue
            last_ms = msg.time_boot_ms
            out.append((msg.vx, msg.vy, msg.vz))
    return np.asarray(out, dtype=float).reshape(-1, 3)


def _differentiated(tr: mx.Trace) -> np.ndarray:
    """Velocity (NED) by central differences of the trace's positions (one-sided at the ends)."""
    p = np.asarray(tr.pos_m, dtype=float).reshape(-1, 3) * np.array([1.0, -1.0, -1.0])
    if len(p) < 2:
        return np.zeros_like(p)
    return np.gradient(p, np.asarray(tr.t_s, dtype=float), axis=0)


def _axis(values: Any) -> str | None:
    """An axis as the command line takes it: "1-20" or [1, 2, 3] or range(1, 4) -> "1,2,3"."""
    if values is None:
        return None
    if isinstance(values, (str, int, float)):
        return str(values)
    return ",".join(str(v) for v in values)


def sweep(mission: Mission | str | Path | None = "paper", *, engine: str | None = "batch",
          law: str | Iterable[str] | None = None, uavs: int | Iterable[int] | None = None,
          seeds: str | Iterable[int] | None = None, compare: bool = False, protocol: bool = True,
          wind: str | Iterable[str] | None = None, turbulence: str | Iterable[str] | None = None,
          sensors: str | Iterable[str] | None = None, impair: str | Iterable[str] | None = None,
          time_limit_s: float | None = None, workers: int | None = None, scheduler: str | None = None,
          out: str | Path | None = None, resume: bool = False, keep: bool = False, timeout_s: float = 900.0,
          progress: bool = False) -> list[dict[str, Any]]:
    """`rendezvous sweep` from Python: the rows it writes to sweep.jsonl (sorted by job; every radius's columns,
    mission/sweep/table.py). `mission`: a Mission, "paper", a mission file or a sweep file (TOML with [sweep]:
    then its axes, and its engine with engine=None). The axes take a value, a list, or the command line's text
    ("1-20", "paper,logn"); law default "paper,logn" as the command line's. On Dask: a local cluster of `workers`
    (default: a worker per core for batch and fleet) or `scheduler`'s. `out`: where the tables go (default: a
    temporary directory, removed). `progress`: the progress bar on stderr. Raises MissionError for a bad axis,
    SweepSetupError when Dask is missing or the scheduler unreachable."""
    from mission.spec.schema import MissionError
    from mission.sweep.runner import execute, plan_sweep

    if engine is not None and engine not in ("batch", "stack", "fleet"):
        raise MissionError(f"engine: expected one of batch, stack, fleet, got {engine!r}")
    with tempfile.TemporaryDirectory(prefix="rendezvous-sweep-") as tmp:
        if isinstance(mission, Mission):
            path: Path | None = Path(tmp) / "base_mission.toml"
            path.write_text(to_toml(mission))
        elif mission is None or mission == "paper":
            path = None
        else:
            path = Path(mission)
        impairs = [impair] if isinstance(impair, str) else list(impair or [])
        args = argparse.Namespace(
            mission=path, uavs=_axis(uavs), seeds=_axis(seeds), law=_axis(law), no_protocol=not protocol,
            compare=compare, wind=_axis(wind), turbulence=_axis(turbulence), sensors=_axis(sensors),
            impair=impairs, engine=engine, batch=False, workers=workers, scheduler=scheduler, resume=resume,
            time_limit=time_limit_s, timeout=timeout_s, out=Path(out) if out is not None else Path(tmp) / "sweep",
            keep=keep)
        plan = plan_sweep(args)
        return execute(plan, bar_stream=sys.stderr if progress else io.StringIO()).rows


__all__ = ["ENGINES", "FlightResult", "fly", "load_mission", "sweep"]

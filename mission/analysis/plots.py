"""PNG plots of a run: the paper's Fig 6 (x-y trajectories with z(t)), Fig 7 (rho(t) linear and log, K_r(t)) and,
with two UAVs or more, the safety plot: the minimum pairwise 3-D separation over time and, when the run has
wind, the wind speed at each UAV (from the simulator's truth log)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mission.analysis.metrics import Trace, separation_series  # noqa: E402
from mission.stack.rundir import RunDir  # noqa: E402


def warm_up() -> None:
    """Draw and encode a small figure with text, a legend and a log axis once: the fonts, the text layout and
    the PNG encoder load here (in the plot worker while the flight runs), not in the first real figure."""
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.semilogy([1.0, 2.0], [1.0, 10.0], label="warm")
    ax.set_xlabel("t [s]")
    ax.legend()
    fig.suptitle("warm-up")
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", dpi=50)
    plt.close(fig)


def plot_run(traces: dict[int, Trace], start_s: float, goal_xy_m: tuple[float, float], out: RunDir,
             title: str) -> list[Path]:
    """Write the run's trajectories.png (Fig 6), distance.png (Fig 7) and separation.png; returns their paths."""
    paths = [fig(traces, start_s, goal_xy_m, out, title) for fig in FIGURES]
    return [p for p in paths if p is not None]


def plot_trajectories(traces: dict[int, Trace], start_s: float, goal_xy_m: tuple[float, float], out: RunDir,
                      title: str) -> Path:
    """trajectories.png (the paper's Fig 6): x-y map view and z(t)."""
    out.path.mkdir(parents=True, exist_ok=True)
    fig, (ax_xy, ax_z) = plt.subplots(1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [1.2, 1]})
    for vid, tr in sorted(traces.items()):
        xs = [p[0] for p in tr.pos_m]
        ys = [p[1] for p in tr.pos_m]
        ax_xy.plot(ys, xs, label=f"UAV {vid}")
        if xs:
            ax_xy.plot(ys[0], xs[0], "o", color=ax_xy.lines[-1].get_color())
        ax_z.plot([t - start_s for t in tr.t_s], [p[2] for p in tr.pos_m], label=f"UAV {vid}")
    ax_xy.plot(goal_xy_m[1], goal_xy_m[0], "k*", markersize=12, label="goal")
    ax_xy.set_xlabel("y (west) [m]")
    ax_xy.set_ylabel("x (north) [m]")
    ax_xy.invert_xaxis()  # west to the left when looking north: a map view
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend()
    ax_xy.set_title("trajectories (x-y)")
    ax_z.set_xlabel("time since start [s]")
    ax_z.set_ylabel("z (altitude) [m]")
    ax_z.grid(True, alpha=0.3)
    ax_z.set_title("altitude")
    fig.suptitle(title)
    fig.tight_layout()
    p = out.trajectories_png
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_distance(traces: dict[int, Trace], start_s: float, goal_xy_m: tuple[float, float], out: RunDir,
                  title: str) -> Path:
    """distance.png (the paper's Fig 7): rho(t) linear and log, K_r(t)."""
    out.path.mkdir(parents=True, exist_ok=True)
    fig, (ax_lin, ax_log, ax_k) = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    for vid, tr in sorted(traces.items()):
        t = [x - start_s for x in tr.t_s]
        ax_lin.plot(t, tr.rho_m, label=f"UAV {vid}")
        ax_log.semilogy(t, [max(r, 1e-4) for r in tr.rho_m], label=f"UAV {vid}")
        ax_k.plot([x - start_s for x in tr.kr_t_s], tr.kr, label=f"UAV {vid}")
    ax_lin.set_ylabel("rho [m]")
    ax_log.set_ylabel("rho [m] (log)")
    ax_k.set_ylabel("K_r")
    ax_k.set_xlabel("time since start [s]")
    for ax in (ax_lin, ax_log, ax_k):
        ax.grid(True, alpha=0.3, which="both")
        ax.legend()
        ax.set_xlim(left=0.0)
    ax_lin.set_title("distance to the rendezvous point")
    fig.suptitle(title)
    fig.tight_layout()
    p = out.distance_png
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def plot_separation(traces: dict[int, Trace], start_s: float, out: RunDir, title: str) -> Path | None:
    """separation.png: the minimum pairwise separation over time (and the wind speed at each UAV when the truth
    log has wind); None with fewer than two UAVs."""
    series = separation_series(traces, start_s)
    if not series:
        return None
    windy = any(any(w != (0.0, 0.0, 0.0) for w in tr.wind_ned_mps) for tr in traces.values())
    fig, axes = plt.subplots(2 if windy else 1, 1, figsize=(9, 7 if windy else 4), sharex=True, squeeze=False)
    ax = axes[0][0]
    t_min, d_min, a, b = min(series, key=lambda x: x[1])
    ax.plot([x[0] for x in series], [x[1] for x in series], color="k")
    ax.plot(t_min, d_min, "ro", label=f"min {d_min:.3f} m (UAVs {a} and {b}, t={t_min:.2f} s)")
    ax.set_ylabel("min pairwise 3-D separation [m]")
    ax.set_title("separation (the closest pair at each instant)")
    if windy:
        ax_w = axes[1][0]
        for vid, tr in sorted(traces.items()):
            ax_w.plot([t - start_s for t in tr.wind_t_s], [math.hypot(*w) for w in tr.wind_ned_mps], label=f"UAV {vid}")
        ax_w.set_ylabel("wind speed at the UAV [m/s]")
        ax_w.set_title("wind (steady + turbulence + gusts, 3-D)")
    for row in axes:
        row[0].grid(True, alpha=0.3)
        row[0].legend()
        row[0].set_xlim(left=0.0)
    axes[-1][0].set_xlabel("time since start [s]")
    fig.suptitle(title)
    fig.tight_layout()
    out.path.mkdir(parents=True, exist_ok=True)
    p = out.separation_png
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _separation_figure(traces: dict[int, Trace], start_s: float, goal_xy_m: tuple[float, float], out: RunDir,
                       title: str) -> Path | None:
    return plot_separation(traces, start_s, out, title)


# every figure of a run, each a function of the same arguments writing one file (None: nothing to plot), so the
# plot worker can render them side by side
FIGURES = (plot_trajectories, plot_distance, _separation_figure)

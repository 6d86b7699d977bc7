"""PNG plots of a run: the paper's Fig 6 (x-y trajectories with z(t)) and Fig 7 (rho(t) linear and log, K_r(t))."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .metrics import Trace  # noqa: E402
from .rundir import RunDir  # noqa: E402


def plot_run(traces: dict[int, Trace], start_s: float, goal_xy_m: tuple[float, float], out: RunDir,
             title: str) -> list[Path]:
    """Write the run's trajectories.png (Fig 6) and distance.png (Fig 7); returns their paths."""
    out.path.mkdir(parents=True, exist_ok=True)
    paths = []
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
    paths.append(p)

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
    paths.append(p)
    return paths

"""Weather metrics: the minimum pairwise 3-D separation (the safety number of a rendezvous)."""

from __future__ import annotations

import math

import pytest

from mission.analysis import metrics as mx


def _trace(points: list[tuple[float, tuple[float, float, float]]]) -> mx.Trace:
    tr = mx.Trace()
    for t, p in points:
        tr.t_s.append(t)
        tr.pos_m.append(p)
        tr.rho_m.append(math.hypot(p[0], p[1]))
    return tr


def test_min_separation_is_the_closest_pair_over_common_instants_after_the_start():
    a = _trace([(1.0, (0.0, 0.0, 0.0)), (2.0, (1.0, 0.0, 1.0)), (2.02, (0.5, 0.0, 1.0)), (2.04, (0.2, 0.0, 1.0))])
    b = _trace([(1.0, (0.0, 0.0, 0.0)), (2.0, (4.0, 0.0, 1.0)), (2.02, (0.5, 0.0, 1.3)), (2.04, (3.0, 0.0, 1.0))])
    c = _trace([(2.0, (9.0, 9.0, 9.0)), (2.02, (9.0, 9.0, 9.0))])  # no sample at 2.04: that instant is skipped
    sep = mx.min_separation({1: a, 2: b, 3: c}, start_s=2.0)  # (1.0 s, distance 0) is before the start
    assert sep == {"m": 0.30000000000000004, "t_s": 0.020000000000000018, "uavs": [1, 2]}
    assert mx.min_separation({1: a}, start_s=0.0) is None


def test_min_separation_appears_in_metrics_and_the_table():
    a = _trace([(2.0, (3.0, 0.0, 1.0)), (2.02, (2.0, 0.0, 1.0))])
    b = _trace([(2.0, (0.0, 3.0, 1.5)), (2.02, (0.0, 2.0, 1.5))])
    m = mx.compute({1: a, 2: b}, start_s=2.0, radii_m=(0.1,), protocol=True, law="logn", clock="batch",
                   mission="t")
    assert m["min_separation"]["uavs"] == [1, 2] and m["min_separation"]["t_s"] == 0.020000000000000018
    assert m["min_separation"]["m"] == math.dist((2.0, 0.0, 1.0), (0.0, 2.0, 1.5))
    assert "min separation 2.872 m (UAVs 1 and 2, t=0.02 s)" in mx.table(m)


def _png_size(path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_separation_series_and_the_safety_plot_with_and_without_wind(tmp_path) -> None:
    """The series is the closest pair at every common instant after the start, its minimum the metric; the plot
    gets a wind panel (a taller figure: 7 in vs 4 in at 110 dpi) only when a trace has wind."""
    from mission.analysis.plots import plot_separation
    from mission.stack.rundir import RunDir

    a = _trace([(1.0, (0.0, 0.0, 1.0)), (2.0, (3.0, 0.0, 1.0)), (2.02, (2.0, 0.0, 1.0)), (2.04, (1.0, 0.0, 1.0))])
    b = _trace([(1.0, (0.0, 0.0, 1.0)), (2.0, (0.0, 0.0, 1.0)), (2.02, (0.0, 0.0, 1.0)), (2.04, (0.0, 0.0, 1.0))])
    series = mx.separation_series({1: a, 2: b}, start_s=2.0)
    assert [(round(t, 3), d) for t, d, _, _ in series] == [(0.0, 3.0), (0.02, 2.0), (0.04, 1.0)]
    assert mx.min_separation({1: a, 2: b}, 2.0)["m"] == 1.0
    still = plot_separation({1: a, 2: b}, 2.0, RunDir(tmp_path / "still"), "t")
    b.wind_t_s, b.wind_ned_mps = [2.0, 2.02], [(0.0, -6.0, 0.0), (0.5, -6.0, 0.0)]
    windy = plot_separation({1: a, 2: b}, 2.0, RunDir(tmp_path / "windy"), "t")
    assert still is not None and windy is not None
    assert _png_size(still)[1] == 4 * 110 and _png_size(windy)[1] == 7 * 110
    assert plot_separation({1: a}, 2.0, RunDir(tmp_path / "one"), "t") is None


def test_a_figure_that_fails_in_the_plot_worker_is_named(tmp_path, monkeypatch):
    """The worker renders each figure but the first in a forked child: a child's failure is not lost, the
    worker raises naming the figure (the launcher then reports "plots: ..." and the others are written)."""
    from mission.analysis import plots, plotworker

    def broken(*_args):
        raise ValueError("no axes today")

    monkeypatch.setattr(plots, "FIGURES", (plots.plot_trajectories, broken, plots._separation_figure))
    a = _trace([(2.0, (3.0, 0.0, 1.0)), (2.02, (2.0, 0.0, 1.0)), (2.04, (1.0, 0.0, 1.0))])
    b = _trace([(2.0, (0.0, 3.0, 1.0)), (2.02, (0.0, 2.0, 1.0)), (2.04, (0.0, 1.0, 1.0))])
    with pytest.raises(RuntimeError, match="broken failed"):
        plotworker.render_side_by_side({1: a, 2: b}, 2.0, (0.0, 0.0), tmp_path, "t")
    assert (tmp_path / "trajectories.png").stat().st_size > 0
    assert (tmp_path / "separation.png").stat().st_size > 0

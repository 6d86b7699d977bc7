"""The two rendezvous laws: the paper's eq 37 and the rate-normalised log-distance consensus ('logn')."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from companion import rendezvous as rv
from mission.batch import Batch
from mission.impair import Impairment
from mission.spec import load, random_mission

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

P = rv.LognParams()
G = rv.UnicycleGains()


def test_logn_gain_formula_clip_and_guards():
    k = rv.logn_gain(10.0, [8.0, 12.0], 0.3, P)
    e = math.log(10.0) - (math.log(8.0) + math.log(12.0)) / 2
    assert k == pytest.approx((1 + 5.0 * e) / math.cos(0.3) ** 2)
    assert rv.logn_gain(30.0, [1.0], 0.0, P) == P.k_max
    assert rv.logn_gain(1.0, [30.0], 0.0, P) == P.k_min
    assert rv.logn_gain(5.0, [5.0], math.pi / 2, P) == P.k_max  # cos^2 = 0: sits at its clip
    assert math.isfinite(rv.logn_gain(0.0, [0.0], 0.0, P))  # at the goal: ln guarded
    assert rv.logn_gain(5.0, [], 0.2, P) == pytest.approx(1 / math.cos(0.2) ** 2)  # alone: nominal log-rate


def test_aging_moves_a_held_distance_at_the_nominal_rate():
    assert rv.aged(10.0, 0.5, 0.2) == pytest.approx(10.0 * math.exp(-0.1))
    assert rv.aged(10.0, -1.0, 0.2) == 10.0  # a stamp from the future is not extrapolated backwards


@pytest.mark.parametrize("deltas", [(0.0, 0.0, 0.0), (0.6, -0.4, 0.2)])
def test_logn_disagreement_decays_at_k1_c_n_over_n_minus_1(deltas):
    """Idealised kinematics (the unicycles themselves): while no clip is active, every e_i = ln rho_i - mean_j
    ln rho_j decays as exp(-k1 c N/(N-1) t), on straight and on curved paths."""
    n = 3
    states = [rv.Polar(r, 0.0, d) for r, d in zip((10.0, 10.5, 9.6), deltas)]

    def disagreement(ss):
        logs = [math.log(s.rho_m) for s in ss]
        return [logs[i] - (sum(logs) - logs[i]) / (n - 1) for i in range(n)]

    e0 = disagreement(states)
    dt, t_end = 1e-3, 1.5
    for _ in range(int(t_end / dt)):
        ks = [rv.logn_gain(s.rho_m, [o.rho_m for o in states if o is not s], s.gamma_rad, P) for s in states]
        assert all(P.k_min < k < P.k_max for k in ks)  # the derivation's premise
        states = [rv.step(s, k, G, dt) for s, k in zip(states, ks)]
    rate = G.k1 * P.c * n / (n - 1)
    for a, b in zip(disagreement(states), e0):
        # the gain is held over each step (zero-order hold): the first-order error is ~ rate*dt/2 relative
        assert a == pytest.approx(b * math.exp(-rate * t_end), rel=5e-3)


def test_reference_logn_paper_scenario_spread_below_1ms():
    ts, rho, _ = ref.simulate([(4.0, -20.0, 0.1), (8.0, 20.0, 3.0)], [1.0, 1.5], law="logn", t_end=28.0)
    t1, t2 = (ref.crossing(ts, rho[i], 0.1) for i in range(2))
    assert abs(t1 - t2) <= 0.001


def _run(tmp: Path, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", "--quiet", "--out", str(tmp), *args],
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((tmp / "metrics.json").read_text())


def test_full_stack_n10_each_law(tmp_path):
    """N = 10 lockstep over MAVLink: logn arrives within 1 ms, the paper law leaves a residual (hundreds of ms)."""
    logn = _run(tmp_path / "logn", "--uavs", "10", "--seed", "2", "--law", "logn")
    paper = _run(tmp_path / "paper", "--uavs", "10", "--seed", "2", "--law", "paper")
    assert logn["law"] == "logn" and paper["law"] == "paper"
    assert logn["spread_s"]["0.1"] <= 0.001
    assert paper["spread_s"]["0.1"] >= 0.05
    # mission time no more than 10 % longer than the paper law's
    assert logn["mean_arrival_s"]["0.1"] <= 1.10 * paper["mean_arrival_s"]["0.1"]
    print(f"N=10 seed 2: logn {logn['spread_s']['0.1'] * 1e3:.2f} ms, paper {paper['spread_s']['0.1'] * 1e3:.1f} ms")


def test_lossy_delayed_peer_link_needs_aging():
    """30 % loss + 100 ms delay on the peer link (batch mode, same cores): with aging the N = 10 spread stays
    below 5 ms; without it the stale distances cost most of the advantage."""
    m = replace(random_mission(load(), 10, 4), law="logn")
    imp = Impairment(loss=0.3, delay_s=0.1, seed=7)
    aged_run = Batch(m, peer_impairment=imp).run()
    raw_run = Batch(replace(m, logn_aging=False), peer_impairment=imp).run()
    assert aged_run["spread_s"]["0.1"] <= 0.005
    assert raw_run["spread_s"]["0.1"] > 3 * aged_run["spread_s"]["0.1"]

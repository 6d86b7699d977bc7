"""The two rendezvous laws: the paper's eq 37 and the rate-normalised log-distance consensus ('logn')."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import assert_clean_lockstep

from companion.control import rendezvous as rv
from mission.engines.batch import Batch
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build
from mission.net.impair import Impairment
from mission.spec import overrides
from mission.spec.schema import load, random_mission

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

P = rv.LognParams()
G = rv.UnicycleGains()
PAPER_STARTS = [(4.0, -20.0, 0.1), (8.0, 20.0, 3.0)]
PAPER_ALTS = [1.0, 1.5]


def test_logn_gain_formula_clip_and_guards() -> None:
    """The logn gain: formula, both clips, cos^2 and ln guards, no peers."""
    k = rv.logn_gain(10.0, [8.0, 12.0], 0.3, P)
    e = math.log(10.0) - (math.log(8.0) + math.log(12.0)) / 2
    assert k == pytest.approx((1 + 5.0 * e) / math.cos(0.3) ** 2)
    assert rv.logn_gain(30.0, [1.0], 0.0, P) == P.k_max
    assert rv.logn_gain(1.0, [30.0], 0.0, P) == P.k_min
    assert rv.logn_gain(5.0, [5.0], math.pi / 2, P) == P.k_max  # cos^2 = 0: sits at its clip
    assert math.isfinite(rv.logn_gain(0.0, [0.0], 0.0, P))  # at the goal: ln guarded
    assert rv.logn_gain(5.0, [], 0.2, P) == pytest.approx(1 / math.cos(0.2) ** 2)  # alone: nominal log-rate


def test_aging_moves_a_held_distance_at_the_nominal_rate() -> None:
    """Held peer distances are aged at the nominal rate rho exp(-k1 age), never backwards."""
    assert rv.aged(10.0, 0.5, 0.2) == pytest.approx(10.0 * math.exp(-0.1))
    assert rv.aged(10.0, -1.0, 0.2) == 10.0  # a stamp from the future is not extrapolated backwards


@pytest.mark.parametrize(("deltas", "rel"), [((0.0, 0.0, 0.0), 1e-9), ((0.6, -0.4, 0.2), 2e-3)])
def test_logn_disagreement_decays_at_k1_c_n_over_n_minus_1(deltas: tuple[float, float, float], rel: float) -> None:
    """Idealised kinematics (the project's unicycles themselves): while no clip is active, every e_i = ln rho_i -
    mean_j ln rho_j decays at the rate k1 c N/(N-1), on straight and on curved paths.

    The gain is held over each step (zero-order hold) and d(ln rho)/dt = -k1 K cos^2(gamma) is integrated exactly
    along a straight path, so there e obeys the explicit-Euler map e <- (1 - rate dt) e: measured agreement 1.6e-12
    relative (tolerance 1e-9). On curved paths gamma moves within a step while K holds its start-of-step
    cos^2(gamma) normalisation, a first-order effect: measured 5.7e-4 relative (tolerance 2e-3)."""
    n = 3
    states = [rv.Polar(r, 0.0, d) for r, d in zip((10.0, 10.5, 9.6), deltas)]

    def disagreement(ss: list[rv.Polar]) -> list[float]:
        logs = [math.log(s.rho_m) for s in ss]
        return [logs[i] - (sum(logs) - logs[i]) / (n - 1) for i in range(n)]

    e0 = disagreement(states)
    dt, steps = 1e-3, 1500
    for _ in range(steps):
        ks = [rv.logn_gain(s.rho_m, [o.rho_m for o in states if o is not s], s.gamma_rad, P) for s in states]
        assert all(P.k_min < k < P.k_max for k in ks)  # the derivation's premise
        states = [rv.step(s, k, G, dt) for s, k in zip(states, ks)]
    rate = G.k1 * P.c * n / (n - 1)
    for a, b in zip(disagreement(states), e0):
        assert a == pytest.approx(b * (1.0 - rate * dt) ** steps, rel=rel)


@pytest.fixture(scope="module")
def paper_scenario(batch_flight) -> dict[str, dict]:
    """The paper scenario flown by the project's cores (mission.batch: World, VehicleCore, Companion), per law:
    the session's shared batch flights (tests/conftest.py)."""
    return {law: batch_flight(replace(load(), law=law))[1] for law in ("paper", "logn")}


@pytest.mark.parametrize("law", ["paper", "logn"])
def test_paper_scenario_project_matches_reference(paper_scenario: dict[str, dict], law: str) -> None:
    """The project's cores against the independent reference (tests/reference.py), paper scenario: every arrival
    within 1 us (measured 0.10 us) and every spread within 1 us (measured 0.07 us) at radii 1, 0.5, 0.1 m."""
    m = paper_scenario[law]
    assert_clean_lockstep(m)
    assert m["law"] == law and m["arrived_all"]
    last = max(m["arrival_s"]["0.1"].values())
    t_end = math.floor((last + 0.4) * 10) / 10  # as tests/test_run.py, so one session computes each reference once
    ts, rho, _ = ref.simulate_cached(tuple(PAPER_STARTS), tuple(PAPER_ALTS), True, law, t_end, (0.0, 0.0),
                                     (None, None))
    arrival_err, spread_err = ref.arrival_errors(m, ts, rho, [1, 2])
    assert arrival_err <= 1e-6, arrival_err
    assert spread_err <= 1e-6, spread_err


def test_logn_paper_scenario_arrives_together(paper_scenario: dict[str, dict]) -> None:
    """logn on the paper scenario (project's cores): spread at 0.1 m 0.022 us measured with the reference's dK_r/dt
    term (2.47 us without it; README: 0.00 ms), bound 0.07 us (3x); the paper law's 10.13 ms (README) for
    contrast, within 5 us (printed precision)."""
    assert paper_scenario["logn"]["spread_s"]["0.1"] <= 0.07e-6
    assert paper_scenario["paper"]["spread_s"]["0.1"] == pytest.approx(0.01013, abs=5e-6)


def test_logn_arrives_sooner_than_paper_law(paper_scenario: dict[str, dict]) -> None:
    """README: mean arrival at 0.1 m 26.73 s (logn) against 28.21 s (paper law) on the paper scenario; measured
    26.7284 s (26.7279 s without dK_r/dt) and 28.2067 s: each within 5 ms (the README's printed precision), logn
    sooner."""
    logn, paper = (paper_scenario[k]["mean_arrival_s"]["0.1"] for k in ("logn", "paper"))
    assert logn == pytest.approx(26.73, abs=0.005)
    assert paper == pytest.approx(28.21, abs=0.005)
    assert logn < paper


def _run(tmp: Path, *args: str) -> dict:
    """`rendezvous run --quiet` into tmp; its metrics.json."""
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", "--quiet", "--out", str(tmp), *args],
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((tmp / "metrics.json").read_text())


def test_n10_each_law_logn_through_the_full_stack(tmp_path: Path) -> None:
    """N = 10 (seed 2), both laws: logn lockstep over MAVLink, the paper law in batch (the stack's lockstep run
    to 1e-6 s, tests/test_batch.py: flying it through the stack too would add a minute and no check). Measured:
    spread at 0.1 m logn 0.96 us (87 us before the reference's dK_r/dt term), paper 392.3 ms; mean arrival logn
    25.554 s, paper 27.031 s. Bounds: logn spread <= 2.9 us (3x), paper spread in [131, 1177] ms (3x either way),
    each mean arrival within 10 ms of its measured figure (both runs are reproducible), logn sooner."""
    logn = _run(tmp_path / "logn", "--uavs", "10", "--seed", "2", "--law", "logn")
    paper = Batch(overrides.apply(load(), uavs=10, seed=2, law="paper")).run()
    assert_clean_lockstep(logn)
    for m in (logn, paper):
        assert m["uavs"] == list(range(1, 11)) and m["arrived_all"]
    assert logn["law"] == "logn" and paper["law"] == "paper"
    assert logn["spread_s"]["0.1"] <= 2.9e-6
    assert 0.131 <= paper["spread_s"]["0.1"] <= 1.177
    assert logn["mean_arrival_s"]["0.1"] == pytest.approx(25.554, abs=0.01)
    assert paper["mean_arrival_s"]["0.1"] == pytest.approx(27.031, abs=0.01)
    assert logn["mean_arrival_s"]["0.1"] < paper["mean_arrival_s"]["0.1"]


def test_lossy_delayed_peer_link_needs_aging() -> None:
    """30 % loss + 100 ms delay on the peer link (batch mode, the project's cores), N = 10 seed 4, logn. Measured:
    spread at 0.1 m 0.92 us with aging (0.86 us on an ideal link: the peers' rates of dK_r/dt come from their own
    stamps, so loss and delay cost the term little), 2.49 ms without. Bounds (3x): aged <= 2.8 us, unaged
    >= 0.83 ms, and unaged/aged >= 900 (measured 2690). Before the dK_r/dt term: 80 us, 3.35 ms, 42."""
    m = replace(random_mission(load(), 10, 4), law="logn")
    imp = Impairment(loss=0.3, delay_s=0.1, seed=7)
    aged_run = Batch(m, peer_impairment=imp).run()
    raw_run = Batch(replace(m, logn_aging=False), peer_impairment=imp).run()
    aged, raw = aged_run["spread_s"]["0.1"], raw_run["spread_s"]["0.1"]
    assert aged <= 2.8e-6
    assert raw >= 0.83e-3
    assert raw >= 900 * aged


def test_logn_n10_spread_with_the_gain_rate_term() -> None:
    """The target: logn N = 10, mean spread at 0.1 m over seeds 1-5 <= 10 us with the reference's dK_r/dt term.
    The six flights as one fleet (the law's own code on arrays; 4x faster than six batch runs): per seed 0.91, 0.87,
    0.90, 0.82, 0.78 us, mean 0.86 (batch: 0.90, 0.90, 0.90, 0.86, 0.79); without the term seed 1 89.1 us (batch
    89.1, the old code's figure bit for bit: the switch off restores it). Bounds: mean <= 2.6 us (3x), seed 1
    without the term >= 30 us."""
    ms = [replace(random_mission(load(), 10, s), law="logn") for s in range(1, 6)]
    off = replace(ms[0], gains=replace(ms[0].gains, reference_kdot=False))
    *spreads, off_spread = [r["spread_s"]["0.1"] for r in Fleet(build([*ms, off], [True] * 6)).run()]
    assert sum(spreads) / len(spreads) <= 2.6e-6, spreads
    assert off_spread >= 30e-6, off_spread

"""The hover thrust the companion flies (companion/control/hover.py): the vehicle's hover parameter when it offers
one (PX4's MPC_THR_HOVER, read by the PX4 dialect; ArduCopter's MOT_THST_HOVER), and PX4's hover thrust estimator
run in the companion on its own telemetry, so it flies a vehicle whose thrust curve it is not told; inert, bit for
bit, where the hover it has is right (the paper runs).

The vehicle "hovering at 0.62" is the simulator's ideal loop with its max thrust set to m g / 0.62 by PARAM_SET
(SIM_THRUST_MAX) before the flight: the companion is not told (its mission says 2 m g, hover 0.5) and our PX4 has
no MPC_THR_HOVER. Numbers are from lockstep batch runs (deterministic) and seeded synthetic data; every bound
is stated next to the figure measured on this machine."""

from __future__ import annotations

import math
import random
from dataclasses import replace
from typing import Any

import pytest

from companion.clock import unwrap_ms
from companion.control import hover as hv
from companion.control.translation import VehicleModel
from companion.core import HOVER_NAME
from companion.link.codec import MAV, Codec
from companion.vehicle import dialect
from mission.analysis import metrics as mx
from mission.engines.batch import Batch
from mission.spec.schema import load

G = 9.81
TRUE_HOVER = 0.62
PAPER = replace(load(None), law="paper")


# ------------------------------------------------------------------------ the estimator on synthetic data
def _synthetic(true_h: float = TRUE_HOVER, prior: float = 0.5, sigma_v: float = 0.0, sigma_att: float = 0.0,
               glitches: float = 0.0, seconds: float = 20.0, seed: int = 1, mode: str = "on",
               closed: bool = True, change_at_s: float = math.inf, changed_h: float = TRUE_HOVER
               ) -> tuple[hv.Learner, list[tuple[float, float | None]]]:
    """A vehicle whose thrust is linear in the command with hover `true_h` (from `change_at_s` on: `changed_h`),
    rolling +-0.15 rad at 0.3 Hz, sampled at 50 Hz, its measured vertical velocity with white noise sigma_v (and a
    1 m/s glitch in a fraction `glitches` of the samples), its attitude with noise sigma_att; flown by an altitude
    PD through the hover the learner says to fly (`closed`), or by thrust commands 0.62 / cos(phi) +- 10 % at
    0.5 Hz (open loop). The learner and its estimate after every sample (t [s], estimate)."""
    rng = random.Random(seed)
    ln = hv.start(mode, prior)
    z = vz = 0.0
    out: list[tuple[float, float | None]] = []
    for k in range(int(seconds * 50)):
        t_ms = 20 * k
        t = t_ms / 1000.0
        h_true = true_h if t < change_at_s else changed_h
        phi = 0.15 * math.sin(2 * math.pi * 0.3 * t)
        e3 = math.cos(phi)
        vz_meas = vz + rng.gauss(0.0, sigma_v) + (rng.choice((-1.0, 1.0)) if rng.random() < glitches else 0.0)
        ln = hv.sample(ln, t_ms, (0.5 * math.cos(0.7 * t), 0.0, vz_meas), math.cos(phi + rng.gauss(0.0, sigma_att)),
                       True, G)
        h = ln.in_use(t_ms) or prior
        if closed:
            a_des = -6.0 * z - 5.0 * vz + math.sin(2 * math.pi * 0.2 * t)
            thrust = min(max(h * (G + a_des) / G / e3, 0.0), 1.0)
        else:
            thrust = TRUE_HOVER / e3 * (1.0 + 0.1 * math.sin(2 * math.pi * 0.5 * t))
        ln = hv.sent(ln, t_ms, thrust)
        a = G * thrust * e3 / h_true - G  # the plant over the interval: thrust held along R e3
        z += vz * 0.02 + 0.5 * a * 0.02 * 0.02
        vz += a * 0.02
        out.append((t + 0.02, ln.estimate))
    return ln, out


def _within_from(out: list[tuple[float, float | None]], target: float, rel: float) -> float | None:
    """The time from which the estimate stays within `rel` of `target` to the end (None: not at the end)."""
    since = None
    for t, e in out:
        if e is None or abs(e - target) > rel * target:
            since = None
        elif since is None:
            since = t
    return since


@pytest.mark.parametrize("closed", [True, False], ids=["closed-loop", "open-loop"])
def test_estimator_converges_on_a_hover_of_0_62(closed: bool) -> None:
    """From MPC_THR_HOVER's default 0.5, noise-free: within 1 % of 0.62 after 1.5 s for good (measured 0.76 s
    closed loop, 0.72 s open loop), within 0.05 % after 20 s (measured 0.009 %)."""
    ln, out = _synthetic(closed=closed)
    since = _within_from(out, TRUE_HOVER, 0.01)
    assert since is not None and since <= 1.5, since
    assert ln.estimate == pytest.approx(TRUE_HOVER, rel=5e-4)
    assert ln.converged


@pytest.mark.parametrize("seed", range(1, 6))
def test_estimator_is_robust_to_noise_and_glitches(seed: int) -> None:
    """Seeded noise on the measured vertical velocity and attitude, closed loop:
    - RTK-grade (0.02 m/s, 3.5 mrad, white at 50 Hz: 1.4 m/s^2 of acceleration noise): within 1 % of 0.62 after
      4 s for good (measured <= 1.24 s over these seeds);
    - 0.05 m/s (3.5 m/s^2): within 2 % after 20 s (measured <= 1.28 %);
    - RTK-grade plus a 1 m/s glitch in 2 % of the samples (50 m/s^2 spikes, mostly rejected by the 3-sigma
      innovation gate): within 2 % after 20 s (measured <= 1.27 %)."""
    _, out = _synthetic(sigma_v=0.02, sigma_att=0.0035, seed=seed)
    since = _within_from(out, TRUE_HOVER, 0.01)
    assert since is not None and since <= 4.0, since
    ln, _ = _synthetic(sigma_v=0.05, sigma_att=0.0035, seed=seed)
    assert ln.estimate == pytest.approx(TRUE_HOVER, rel=0.02)
    ln, _ = _synthetic(sigma_v=0.02, sigma_att=0.0035, glitches=0.02, seed=seed)
    assert ln.estimate == pytest.approx(TRUE_HOVER, rel=0.02)


def test_estimator_fuses_only_intervals_that_qualify() -> None:
    """Not gated (on the ground, landing, not flying our setpoints) at either end, tilted past 20 deg, a thrust
    clipped to 0 or 1, no setpoint sent since the last sample, a gap over 0.25 s: nothing fused; a repeated stamp
    changes nothing; "off" never starts."""

    def fused(*steps: tuple[int, float, bool, float | None]) -> bool:
        ln = hv.start("on", 0.5)
        for stamp, e3z, gated, thrust in steps:
            ln = hv.sample(ln, stamp, (0.0, 0.0, -0.05 * stamp / 1000.0), e3z, gated, G)
            if thrust is not None:
                ln = hv.sent(ln, stamp, thrust)
        return ln.ekf is not None

    assert fused((0, 1.0, True, 0.5), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, False, 0.5), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, 0.5), (20, 1.0, False, 0.5))
    tilted = math.cos(math.radians(21.0))
    assert not fused((0, tilted, True, 0.5), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, 0.5), (20, tilted, True, 0.5))
    assert fused((0, math.cos(math.radians(19.0)), True, 0.5), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, 1.0), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, 0.0), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, None), (20, 1.0, True, 0.5))
    assert not fused((0, 1.0, True, 0.5), (260, 1.0, True, 0.5))
    assert fused((0, 1.0, True, 0.5), (250, 1.0, True, 0.5))
    ln = hv.sample(hv.start("on", 0.5), 0, (0.0, 0.0, 0.0), 1.0, True, G)
    assert hv.sample(ln, 0, (0.0, 0.0, 1.0), 1.0, True, G) is ln
    off = hv.start("off", 0.5)
    assert hv.sample(off, 0, (0.0, 0.0, 0.0), 1.0, True, G) is off and off.in_use(0) is None
    with pytest.raises(ValueError, match="hover_estimator"):
        hv.start("sometimes", 0.5)


def test_auto_flies_the_estimate_only_when_the_prior_is_wrong() -> None:
    """"auto": a right prior is never flown over (noise-free and RTK-grade noise: in_use None throughout, the
    thrust model untouched); a wrong one (0.5 against 0.62) is engaged within 1.5 s (measured 0.94 s), ramped in
    linearly over 1 s from the prior, then followed, and the flight ends at 0.62. A change after the first 3 s
    (a payload dropped: 0.62 -> 0.55 at 8 s) is not flown by "auto", but is by "on", at the pace of PX4's process
    noise (within 1 % of 0.55 by 40 s; measured from 37.1 s on)."""
    for sigma_v in (0.0, 0.02):
        ln, out = _synthetic(true_h=0.5, prior=0.5, sigma_v=sigma_v, sigma_att=0.0035 if sigma_v else 0.0,
                             mode="auto")
        assert ln.engaged_ms is None and ln.in_use(20_000) is None
        assert ln.estimate == pytest.approx(0.5, rel=0.005)
    ln, _ = _synthetic(mode="auto")
    assert ln.engaged_ms is not None and ln.engaged_ms <= 1500, ln.engaged_ms
    e = ln.engaged_ms
    assert ln.in_use(e) == ln.base == 0.5
    assert ln.in_use(e + 500) == pytest.approx(0.5 + 0.5 * (ln.estimate - 0.5))
    assert ln.in_use(e + 1000) == ln.estimate == pytest.approx(TRUE_HOVER, rel=1e-3)
    auto, _ = _synthetic(true_h=0.62, prior=0.62, mode="auto", change_at_s=8.0, changed_h=0.55, seconds=40.0)
    on, _ = _synthetic(true_h=0.62, prior=0.62, mode="on", change_at_s=8.0, changed_h=0.55, seconds=40.0)
    assert auto.engaged_ms is None and auto.in_use(40_000) is None
    assert on.in_use(40_000) == on.estimate == pytest.approx(0.55, rel=0.01)


def test_a_new_prior_restarts_an_estimate_not_flown_and_keeps_one_flown() -> None:
    ln, _ = _synthetic(true_h=0.5, prior=0.5, mode="auto", seconds=2.0)
    assert ln.ekf is not None and ln.engaged_ms is None
    fresh = hv.with_prior(ln, 0.62)
    assert (fresh.prior, fresh.ekf, fresh.first_ms, fresh.converged) == (0.62, None, -1, False)
    assert hv.with_prior(ln, 0.5) is ln
    flown, _ = _synthetic(mode="auto", seconds=5.0)
    kept = hv.with_prior(flown, 0.6)
    assert kept.prior == 0.6 and kept.ekf == flown.ekf and kept.engaged_ms == flown.engaged_ms


# --------------------------------------------------------------------------------- the PX4 dialect
def test_px4_dialect_reads_mpc_thr_hover_without_waiting_for_it() -> None:
    """PARAM_REQUEST_READ of MPC_THR_HOVER at once, again every retry_s, 3 times at most (a vehicle without it,
    like our simulator's ideal loop, never answers); OFFBOARD is not held up; the answer makes the thrust model
    linear through it (max thrust m g / MPC_THR_HOVER); out-of-range or other parameters change nothing."""
    d = dialect.Px4(retry_s=0.5)
    mav = Codec(1, 191).mav
    vehicle = Codec(1, 1).mav
    (m,) = d.poll(0.0, mav, 1)
    assert m.get_type() == "PARAM_REQUEST_READ" and m.param_id == "MPC_THR_HOVER" and m.param_index == -1
    assert (m.target_system, m.target_component) == (1, 1)
    assert d.poll(0.4, mav, 1) == [] and d.next_wake() == 0.5
    assert len(d.poll(0.5, mav, 1)) == 1 and len(d.poll(1.0, mav, 1)) == 1
    assert d.poll(1.5, mav, 1) == [] and d.poll(9.0, mav, 1) == [] and d.next_wake() == math.inf
    assert d.ready_for_mode(5, 5)
    model = VehicleModel(0.65, G, 2 * 0.65 * G)
    assert d.model(model) is model
    for name, value in ((b"MPC_THR_HOVER", 0.0), (b"MPC_THR_HOVER", 1.0), (b"MPC_THR_MAX", 0.62)):
        assert not d.on_message(vehicle.param_value_encode(name, value, MAV.MAV_PARAM_TYPE_REAL32, 1, 0))
    assert d.on_message(vehicle.param_value_encode(b"MPC_THR_HOVER", 0.62, MAV.MAV_PARAM_TYPE_REAL32, 1, 0))
    assert not d.on_message(vehicle.param_value_encode(b"MPC_THR_HOVER", 0.62, MAV.MAV_PARAM_TYPE_REAL32, 1, 0))
    assert d.model(model).max_thrust_n == pytest.approx(0.65 * G / 0.62, rel=1e-7)
    answered = dialect.Px4()
    answered.on_message(vehicle.param_value_encode(b"MPC_THR_HOVER", 0.62, MAV.MAV_PARAM_TYPE_REAL32, 1, 0))
    assert answered.poll(0.0, mav, 1) == []  # known before it was asked: nothing to ask


# ------------------------------------------------------------------------------- companion + vehicle
def _hovering_at(b: Batch, hover: float) -> Batch:
    """Every simulated vehicle of `b` with max thrust m g / hover, set by PARAM_SET before the flight (the
    companions are not told)."""
    gcs = Codec(255, 190)
    for v in b.vehicles:
        a = v.cfg.airframe
        msg = gcs.mav.param_set_encode(v.cfg.system_id, 1, b"SIM_THRUST_MAX", a.mass_kg * a.g_mps2 / hover,
                                       MAV.MAV_PARAM_TYPE_REAL32)
        v.receive(gcs.pack(msg), ("gcs", 0), 0.0)
        v.take_outbox()
        assert v.cfg.airframe.max_thrust_n == pytest.approx(a.mass_kg * a.g_mps2 / hover)
    return b


def _answering_mpc_thr_hover(b: Batch, value: float) -> Batch:
    """Every vehicle of `b` also answers PARAM_REQUEST_READ of MPC_THR_HOVER with `value` (as a real PX4 does;
    ours has no such parameter), on its own link and sequence."""
    for i, v in enumerate(b.vehicles):
        def handler(data: bytes, _src: Any, i: int = i, v: Any = v) -> None:
            b.world.on_datagram(i, data, ("companion", i), b.wall)
            for msg in Codec(255, 0).parse(data):
                if (msg.get_msgId() == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ
                        and dialect.param_name(msg.param_id) == "MPC_THR_HOVER"):
                    reply = v.codec.mav.param_value_encode(b"MPC_THR_HOVER", value, MAV.MAV_PARAM_TYPE_REAL32, 1, 0)
                    b.net.send(("vehicle", i), ("companion", i), v.codec.pack(reply), b.world.time_s)
        b.net.attach(("vehicle", i), handler)
    return b


def _monitor_log(b: Batch) -> dict[int, mx.Records]:
    """What each companion sends on its monitor link, as (stamp, frame) records (the stack's monitor tlog)."""
    logs: dict[int, mx.Records] = {v.id: [] for v in b.m.vehicles}
    for i, v in enumerate(b.m.vehicles):
        def handler(data: bytes, _src: Any, i: int = i, vid: int = v.id) -> None:
            logs[vid].append((round(b.world.time_s * 1e6), data))
            b._on_monitor(i, data)
        b.net.attach(("monitor", i), handler)
    return logs


def _altitude_gap(b: Batch, nominal: Batch, from_s: float) -> dict[int, float]:
    """Largest |z - z_nominal| per UAV over the samples from `from_s` (simulation time) on."""
    out = {}
    for vid, tr in b.traces.items():
        ref = {round(t * 1000): p[2] for t, p in zip(nominal.traces[vid].t_s, nominal.traces[vid].pos_m)}
        out[vid] = max(abs(p[2] - ref[round(t * 1000)]) for t, p in zip(tr.t_s, tr.pos_m)
                       if t >= from_s and round(t * 1000) in ref)
    return out


@pytest.fixture(scope="module")
def nominal(batch_flight) -> tuple[Batch, dict]:
    """The paper-law batch flight (the session's shared one, tests/conftest.py): read it only."""
    return batch_flight(PAPER)


def test_companion_learns_a_vehicle_hovering_at_0_62(nominal: tuple[Batch, dict]) -> None:
    """The paper mission against vehicles hovering at 0.62, the companions told 0.5 and offered no MPC_THR_HOVER.

    Without the estimator ("off") both settle (0.62 / 0.5 - 1) g / K1 = 0.392 m below their altitudes (measured
    0.3924 m). With it ("auto") each learns 0.62 in the hold and flies it: the estimate on the monitor link
    ("hover", read into metrics.json's hover_thrust) within 2 % of 0.62 (measured 0.6200), an event when it is
    engaged and when it converges, every altitude within 2 cm of the nominal flight's from 6 s of simulation time
    on (measured 9.6 mm; UAV 1, spawned at 0.1 m, first sinks to the ground in the hold and waits there: the
    estimator pauses while the vehicle reports itself landed) and within 1 mm at the end (measured 0.1 mm); the
    arrivals within 1 ms of the nominal ones (measured 3 us)."""
    nom_b, nom = nominal
    off = _hovering_at(Batch(PAPER), TRUE_HOVER)
    for c in off.companions:
        c.est.hover = hv.start("off", c.est.hover.prior)
    r_off = off.run()
    sag = (TRUE_HOVER / 0.5 - 1.0) * G / 6.0
    for v in PAPER.vehicles:
        assert r_off["final_altitude_m"][str(v.id)] == pytest.approx(v.altitude_m - sag, abs=2e-3)

    b = _hovering_at(Batch(PAPER), TRUE_HOVER)
    logs = _monitor_log(b)
    r = b.run()
    assert r["arrived_all"] and not r["failures"]
    for v in PAPER.vehicles:
        vid = str(v.id)
        assert r["hover_thrust"][vid]["companion"] == pytest.approx(TRUE_HOVER, rel=0.02)
        assert abs(r["final_altitude_m"][vid] - v.altitude_m) < 1e-3
        for radius, t in nom["arrival_s"].items():
            assert abs(r["arrival_s"][radius][vid] - t[vid]) < 1e-3
    assert max(_altitude_gap(b, nom_b, 6.0).values()) < 0.02
    for c in b.companions:
        texts = [str(e) for _, e in c.events]
        assert any("learned in flight, not 0.500: flying it" in e for e in texts), texts
        assert any(e.startswith("hover thrust estimate 0.6") for e in texts), texts
        assert c.est.hover.engaged_ms is not None and c._law.model.max_thrust_n == pytest.approx(
            0.65 * G / c.est.hover.estimate)
        # the monitor link: "hover" NAMED_VALUE_FLOAT at most once a second, stamped in UTC as "kr" (metrics
        # reads it as the stack's monitor tlog holds it)
        trace = mx.Trace()
        mx.add_gains(logs[c.cfg.vehicle_id], c.cfg.vehicle_id, trace, PAPER.epoch_utc_ms)
        assert trace.hover_companion == pytest.approx(TRUE_HOVER, rel=0.02)
        stamps = [unwrap_ms(m.time_boot_ms, PAPER.epoch_utc_ms) - PAPER.epoch_utc_ms
                  for _, f in logs[c.cfg.vehicle_id] for m in Codec(255, 0).parse(f)
                  if m.get_msgId() == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT and m.name == HOVER_NAME.decode()]
        assert 20 <= len(stamps) <= 40 and 0 <= stamps[0] < 3000 and stamps == sorted(stamps)


def test_a_vehicle_answering_mpc_thr_hover_is_flown_with_it_from_the_start(nominal: tuple[Batch, dict]) -> None:
    """Vehicles hovering at 0.62 that answer MPC_THR_HOVER = 0.62: each companion reads it while streaming,
    before it arms, and flies the nominal flight, off only by the float32 rounding of 0.62 (eps 7.7e-9): every
    altitude within 1e-5 m of the nominal one all flight long (measured 1.2e-7 m), arrivals within 1e-6 s
    (measured 6 ns); the estimator agrees (within 1 %) and is never flown."""
    nom_b, nom = nominal
    b = _answering_mpc_thr_hover(_hovering_at(Batch(PAPER), TRUE_HOVER), TRUE_HOVER)
    r = b.run()
    assert r["arrived_all"]
    for c in b.companions:
        assert isinstance(c.dialect, dialect.Px4) and c.dialect.hover_thrust == pytest.approx(TRUE_HOVER)
        assert c.est.hover.prior == pytest.approx(TRUE_HOVER) and c.est.hover.engaged_ms is None
        assert c.est.hover.estimate == pytest.approx(TRUE_HOVER, rel=0.01)
        assert c._law.model.max_thrust_n == pytest.approx(0.65 * G / TRUE_HOVER)
    assert max(_altitude_gap(b, nom_b, 0.0).values()) < 1e-5
    for radius, per in nom["arrival_s"].items():
        for vid, t in per.items():
            assert abs(r["arrival_s"][radius][vid] - t) < 1e-6


def test_the_paper_run_is_bitwise_the_run_without_the_estimator(nominal: tuple[Batch, dict]) -> None:
    """The default paper run ("auto"): its estimate stays within 1e-4 of 0.5 (measured 2.6e-5), is never flown,
    the thrust model is the mission's object itself, and every sample of every trace (positions, K_r, setpoints)
    and every arrival is bitwise that of the run with the estimator off; the README's table (28.202 / 28.212 s at
    0.1 m, spread 10.1 ms) still holds; the monitor link reports 0.5."""
    nom_b, nom = nominal
    off = Batch(PAPER)
    for c in off.companions:
        c.est.hover = hv.start("off", c.est.hover.prior)
    r_off = off.run()
    for c in nom_b.companions:
        assert c.est.hover.mode == "auto" and c.est.hover.engaged_ms is None and c.est.hover.departed_ms is None
        assert abs(c.est.hover.estimate - 0.5) < 1e-4
        assert c._law.model is c.cfg.model
    assert nom["arrival_s"] == r_off["arrival_s"] and nom["spread_s"] == r_off["spread_s"]
    for vid, tr in nom_b.traces.items():
        o = off.traces[vid]
        assert (tr.t_s, tr.pos_m, tr.kr_t_s, tr.kr, tr.sp_q) == (o.t_s, o.pos_m, o.kr_t_s, o.kr, o.sp_q)
    assert [round(nom["arrival_s"]["0.1"][v], 3) for v in ("1", "2")] == [28.202, 28.212]
    assert round(nom["spread_s"]["0.1"] * 1000, 1) == 10.1
    assert {h["companion"] for h in nom["hover_thrust"].values()} == {0.5}


# ------------------------------------------------------------------------ the same learner on arrays (fleet engine)
def test_the_fleets_learners_are_the_scalar_ones() -> None:
    """mission/engines/fleet/hover.py's learners (hover.py's formulas with numpy, the state machine on arrays)
    against hover.sample / sent / in_use and Estimates.learn's report on floats, vehicle by vehicle, over random
    samples reaching every branch (priors right and wrong, "auto" / "on" / "off", ungated, tilted, fast, clipped
    thrust): every state and event as the scalar learner's, the numbers to 1e-12 (numpy's hypot in the noise
    scale past 10 m/s may round apart from libm's by an ulp; measured 2e-16 relative)."""
    import numpy as np

    from companion.estimates import HOVER_REPORT_MS
    from mission.engines.fleet.hover import FleetHover

    rng = np.random.default_rng(11)
    n = 48
    modes = [("auto", "on", "off")[i % 3] for i in range(n)]
    priors = np.where(np.arange(n) % 2 == 0, 0.62, rng.uniform(0.4, 0.8, n))
    fleet = FleetHover(modes, priors, priors, np.zeros(n, dtype=bool), np.full(n, G), 0, [0])
    scalar = [hv.start(m, float(h)) for m, h in zip(modes, priors)]
    scalar = [hv.sent(hv.sample(ln, 0, (0.0, 0.0, 0.0), 1.0, False, G), 0, float(h)) for ln, h in zip(scalar, priors)]
    fleet.sent(priors.copy())
    report_ms, reported = [-HOVER_REPORT_MS] * n, [math.nan] * n
    vz, thrust = np.zeros(n), priors.copy()
    noise = np.where(np.arange(n) % 4 < 2, 0.001, 0.05)  # m/s per sample
    for k in range(1, 400):
        now = 20 * k
        e3z = np.cos(np.where(rng.uniform(size=n) < 0.05, 0.4, rng.uniform(0.0, 0.1, n)))
        vz = vz + 0.02 * (G * thrust * e3z / 0.62 - G) + rng.normal(0.0, 1.0, n) * noise  # hovering at 0.62
        vx, vy = rng.normal(0.0, 6.0, n), rng.normal(0.0, 6.0, n)
        gated = rng.uniform(size=n) > 0.05
        flown = fleet.sample(now, (vx, vy, vz), e3z, gated)
        thrust = np.clip(0.62 / e3z * (1.0 + rng.normal(0.0, 0.05, n)) - 0.2 * vz, 0.0, 1.0)
        thrust[rng.uniform(size=n) < 0.02] = 1.0
        fleet.sent(thrust)
        for i in range(n):
            ln = scalar[i]
            new = hv.sample(ln, now, (float(vx[i]), float(vy[i]), float(vz[i])), float(e3z[i]), bool(gated[i]), G)
            event = (new.converged and not ln.converged) or (new.engaged_ms is not None and ln.engaged_ms is None)
            if new is not ln and new.ekf is not None and (event or now - report_ms[i] >= HOVER_REPORT_MS):
                report_ms[i], reported[i] = now, float(np.float32(new.current))
            use = new.in_use(now)
            scalar[i] = hv.sent(new, now, float(thrust[i]))
            got = math.nan if flown is None else float(flown[i])
            assert (use is None and math.isnan(got)) or use == pytest.approx(got, rel=1e-12), (k, i)
            if new.ekf is not None:
                assert (new.ekf.hover, new.ekf.var, new.ekf.acc_var) == \
                    pytest.approx((fleet.hover[i], fleet.var[i], fleet.acc_var[i]), rel=1e-12), (k, i)
            assert (new.first_ms, -1 if new.departed_ms is None else new.departed_ms,
                    -1 if new.engaged_ms is None else new.engaged_ms, new.converged, new.anchor_ms) == \
                (fleet.first_ms[i], fleet.departed_ms[i], fleet.engaged_ms[i], fleet.converged[i],
                 fleet.anchor_ms[i]), (k, i)
            assert reported[i] == pytest.approx(fleet.reported[i], rel=1e-6, nan_ok=True)
    assert (fleet.engaged_ms >= 0).any() and fleet.converged.any() and (fleet.departed_ms >= 0).any()

"""Unit tests of the companion's pure cores: unicycle + gain, translational FL, peers, the client state machine."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest
from conftest import utc_ms

from companion.control import flight as fl
from companion.control import rendezvous as rv
from companion.control.translation import TILT_ANGLES, TranslationGains, VehicleModel, control
from companion.core import Companion, CompanionConfig
from companion.link.codec import Codec
from companion.peers import PeerTable, encode_distance
from mission.net.memnet import MemoryNet

G = rv.UnicycleGains()


def test_paper_gain_is_eq_37_for_two_agents():
    for a, b in [(20.4, 21.5), (3.0, 1.0), (0.0, 5.0)]:
        assert rv.paper_gain(a, [b]) == pytest.approx(1 + (a - b) / max(a, b))
    assert rv.paper_gain(0.0, [0.0]) == 1.0  # all at the goal: guarded
    assert rv.paper_gain(5.0, []) == 1.0  # no peers: plain regulation
    # N agents: mean of the others, normalised by the largest distance of all
    assert rv.paper_gain(10.0, [20.0, 30.0]) == pytest.approx(1 + (10 - 25) / 30)


def test_polar_integration_matches_cartesian_unicycle():
    """The polar form (no 1/rho) integrates the same unicycle as x' = v cos h, y' = v sin h, h' = omega."""
    goal = (1.0, -2.0)
    s = rv.polar_from_start((9.0, 14.0), goal, heading_rad=0.3)
    k = 1.3
    x, y = goal[0] - s.rho_m * math.cos(s.delta_rad), goal[1] - s.rho_m * math.sin(s.delta_rad)
    h = s.delta_rad - s.gamma_rad
    dt = 1e-4  # explicit Euler on the Cartesian side: global error ~ 1 mm here, the polar RK4 is far tighter
    for _ in range(50000):
        ref = rv.reference(s, k, G, goal)
        v = math.hypot(*ref.vel_xy_mps) * (1 if math.cos(s.gamma_rad) >= 0 else -1)
        omega = k * (G.k2 * s.gamma_rad + G.k1 * rv.sincos_over(s.gamma_rad) * (s.gamma_rad + G.k3 * s.delta_rad))
        x += v * math.cos(h) * dt
        y += v * math.sin(h) * dt
        h += omega * dt
        s = rv.step(s, k, G, dt)
    ref = rv.reference(s, k, G, goal)
    assert ref.pos_xy_m[0] == pytest.approx(x, abs=3e-3) and ref.pos_xy_m[1] == pytest.approx(y, abs=3e-3)


def test_reference_acceleration_is_derivative_of_velocity():
    s = rv.polar_from_start((4.0, -20.0), (0.0, 0.0))
    s = rv.step(s, 1.0, G, 1.0)
    dt = 1e-5
    a = rv.reference(s, 1.0, G, (0, 0))
    b = rv.reference(rv.step(s, 1.0, G, dt), 1.0, G, (0, 0))
    for i in range(2):
        assert (b.vel_xy_mps[i] - a.vel_xy_mps[i]) / dt == pytest.approx(a.acc_xy_mps2[i], rel=1e-3, abs=1e-6)


def test_reference_acceleration_includes_the_gain_rate():
    """With a time-varying gain K(t) = 1 + 0.3 sin(2 t) the reference velocity's derivative is the acceleration
    with k_dot = K'(t) (within 1e-3 relative); without the term it misses by K' k1 rho cos(gamma) along the path
    (here about 0.24 m/s^2)."""
    s = rv.step(rv.polar_from_start((8.0, 20.0), (0.0, 0.0), 0.4), 1.0, G, 1.0)
    dt = 1e-5

    def k(t: float) -> float:
        return 1.0 + 0.3 * math.sin(2.0 * t)

    t0 = 0.3
    a = rv.reference(s, k(t0), G, (0, 0), 0.6 * math.cos(2.0 * t0))
    b = rv.reference(rv.step(s, k(t0 + dt / 2), G, dt), k(t0 + dt), G, (0, 0))
    for i in range(2):
        assert (b.vel_xy_mps[i] - a.vel_xy_mps[i]) / dt == pytest.approx(a.acc_xy_mps2[i], rel=1e-3, abs=1e-6)
    held = rv.reference(s, k(t0), G, (0, 0))
    assert math.dist(held.acc_xy_mps2, a.acc_xy_mps2) == pytest.approx(
        0.6 * math.cos(0.6) * G.k1 * s.rho_m * abs(math.cos(s.gamma_rad)), rel=1e-9)


def _law(law: str = "logn", kdot: bool = True) -> fl.FlightLaw:
    return fl.FlightLaw((0.0, 0.0), 1.0, 0.0, G, TranslationGains(), VehicleModel(), True, law, rv.LognParams(),
                        kdot)


def test_gain_rate_is_the_backward_difference_of_the_flown_gains():
    """Every distance fresh at both ticks: dK/dt of the logn tick is (K_k - K_{k-1}) / dt of the gains it flew
    (to 1e-9; the independent reference, tests/reference.py, uses exactly that); the paper law and kdot = False
    give 0 (eq 38 as printed)."""
    v = fl.VehicleState((4.0, -20.0, 1.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    f = fl.start((4.0, -20.0), (0.0, 0.0), math.atan2(20.0, -4.0) - 0.3, 0)  # gamma = 0.3: curved, unclipped
    lw = _law()
    rhos = [(20.4, 21.5), (20.3, 21.35), (20.18, 21.2), (20.1, 21.02)]
    prev = None
    for k, (mine, peer) in enumerate(rhos):
        previous = {2: (prev, 0.02)} if prev is not None else {}
        g_prev = f.gain
        f1, _ = fl.tick(f, lw, v, mine, {2: (peer, 0.0)}, 20 * k, peer_previous=previous)
        dt = 0.02 if k else 0.0
        if k >= 1:
            rate = fl.gain_rate(lw, f, f1.gain, mine, {2: (peer, 0.0)}, previous, None, dt)
            assert rate == pytest.approx((f1.gain - g_prev) / dt, rel=1e-9, abs=1e-9)
            assert abs(rate) > 0.01
            assert fl.gain_rate(_law("paper"), f, f1.gain, mine, {2: (peer, 0.0)}, previous, None, dt) == 0.0
            assert fl.gain_rate(_law(kdot=False), f, f1.gain, mine, {2: (peer, 0.0)}, previous, None, dt) == 0.0
        f, prev = f1, peer


def test_a_peer_joining_the_mean_adds_no_spike_to_the_gain_rate():
    """Peer 3 comes back between two ticks: the gain jumps (the mean changed), its backward difference would
    command a spike of about 0.6 1/s x k1 rho; the rate from each distance's own stamped values does not see it
    (within 1e-9 of the rate with peer 3 present at both ticks)."""
    lw = _law()
    f = fl.Flight(rv.Polar(20.0, 0.05, 0.3), 1.0, 1000, 0, 20.0)
    one = {2: (21.0, 0.0)}
    both = {2: (21.0, 0.0), 3: (23.0, 0.0)}
    previous = {2: (21.1, 0.02), 3: (23.1, 0.02)}
    k_one = fl.gain(lw, 20.0, 0.05, one)
    k_both = fl.gain(lw, 19.9, 0.05, both)
    rate = fl.gain_rate(lw, f, k_both, 19.9, both, previous, None, 0.02)
    f_both = fl.Flight(f.polar, fl.gain(lw, 20.0, 0.05, {2: (21.1, 0.0), 3: (23.1, 0.0)}), 1000, 0, 20.0)
    assert abs((k_both - k_one) / 0.02) > 2.0  # what the gains' own difference would say
    assert rate == pytest.approx((k_both - f_both.gain) / 0.02, abs=1e-9)
    assert abs(rate) < 0.5


def test_peer_table_keeps_the_previous_value_for_rates():
    """The distance a newer one replaced stays, with its stamp: the peer's rate over whatever interval the link
    delivered (a lost value widens it, a late older one changes nothing)."""
    t = PeerTable((2,), timeout_s=1.0)
    assert t.previous(100) == {}
    assert t.update(2, 100, 5.0, now_ms=100)
    assert t.previous(100) == {}
    assert t.update(2, 140, 4.9, now_ms=140)  # 120 was lost
    assert not t.update(2, 120, 4.95, now_ms=140)  # arrives late: not newer, the history is unchanged
    assert t.previous(140) == {2: (5.0, pytest.approx(0.04))}
    assert t.previous(1141) == {}  # stale peers have no rate either


def test_the_observer_runs_only_while_the_vehicle_flies_our_setpoints():
    """Disturbance observer on, simulator vehicle in still air: no estimate while the vehicle sits on its crane
    (not armed), one from READY on, carried into the flight; with nothing to reject the estimate stays small
    (measured 6.8e-4 m/s^2 over the flight's first 3 s, the tilt clip active; bound 0.01)."""
    v, c = _pair(translation=TranslationGains(observer_pole_radps=4.0))
    wall = [0.0]
    seen_unarmed = seen_ready = False
    worst = 0.0
    for _ in range(200):
        _exchange(v, c, wall, ticks=1, peer_rho=5.0)
        if not c.tel.armed:
            assert c.acq.observer is None
            seen_unarmed = True
        if c.phase == "READY":
            seen_ready |= c.acq.observer is not None
        if c.flight is not None:
            assert c.flight.observer is not None
            worst = max(worst, max(abs(x) for x in c.flight.observer.dist_mps2))
    assert seen_unarmed and seen_ready and c.phase == "FLYING"
    assert worst < 0.01, worst


def test_rho_decays_as_exp_minus_k1_k_t_on_straight_line():
    """Heading at the goal and delta = 0: gamma stays 0 and rho = rho0 exp(-K k1 t) exactly."""
    s = rv.Polar(10.0, 0.0, 0.0)
    for _ in range(100):
        s = rv.step(s, 1.5, G, 0.02)
    assert s.rho_m == pytest.approx(10.0 * math.exp(-1.5 * 0.2 * 2.0), rel=1e-9)
    assert s.gamma_rad == 0.0


def test_sincos_series_is_continuous():
    for gam in (1e-4 * 0.999, 1e-4 * 1.001):
        assert rv.sincos_over(gam) == pytest.approx(math.sin(gam) * math.cos(gam) / gam, rel=1e-12)


MODEL = VehicleModel()
TG = TranslationGains()


def test_hover_gives_half_thrust_level():
    att = control((1, 2, 3), (0, 0, 0), 0.0, 0.0, (1, 2), (0, 0), (0, 0), 3.0, 0.0, TG, MODEL)
    assert att.thrust_norm == pytest.approx(0.5, abs=1e-12)
    assert att.phi_rad == 0.0 and att.theta_rad == 0.0


def test_inversion_is_exact_when_unsaturated():
    """R e3 (ZYX of the desired angles) x U1/m reproduces the commanded horizontal acceleration."""
    rng = random.Random(4)
    for _ in range(50):
        acc = (rng.uniform(-2, 2), rng.uniform(-2, 2))
        psi = rng.uniform(-1, 1)
        att = control((0, 0, 1), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi, TG, MODEL)
        u1 = att.thrust_norm * MODEL.max_thrust_n
        ph, th = att.phi_rad, att.theta_rad
        ux = math.cos(ph) * math.sin(th) * math.cos(psi) + math.sin(ph) * math.sin(psi)
        uy = math.cos(ph) * math.sin(th) * math.sin(psi) - math.sin(ph) * math.cos(psi)
        assert ux * u1 / MODEL.mass_kg == pytest.approx(acc[0], abs=1e-9)
        assert uy * u1 / MODEL.mass_kg == pytest.approx(acc[1], abs=1e-9)


def test_tilt_and_thrust_saturate():
    att = control((0, 0, 0), (0, 0, -50), 0.0, 0.0, (100, -100), (9, 9), (0, 0), 10.0, 0.0, TG, MODEL)
    assert abs(att.phi_rad) == pytest.approx(math.radians(30)) and abs(att.theta_rad) == pytest.approx(math.radians(30))
    assert att.thrust_norm == 1.0
    att = control((0, 0, 50), (0, 0, 50), 0.0, 0.0, (0, 0), (0, 0), (0, 0), 1.0, 0.0, TG, MODEL)
    assert att.thrust_norm == 0.0 and math.isfinite(att.phi_rad)


VECTOR = TranslationGains(thrust_max=0.9, tilt_mode=True)  # the outer-loop limits of an autopilot's own loop


def _e3_xy(att) -> tuple[float, float]:  # noqa: ANN001
    """The horizontal part of R e3 of a setpoint (thrust_axis, paper frame)."""
    ph, th, ps = att.phi_rad, att.theta_rad, att.psi_rad
    return (math.cos(ph) * math.sin(th) * math.cos(ps) + math.sin(ph) * math.sin(ps),
            math.cos(ph) * math.sin(th) * math.sin(ps) - math.sin(ph) * math.cos(ps))


def test_the_vector_tilt_limit_keeps_the_demands_direction_and_the_paper_clips_do_not():
    """The start of a rendezvous: the reference leaves at 7 m/s east-ish while the UAV is at rest, the demand far
    beyond the tilt limit. The paper's per-angle clips put theta_d at +-30 deg by the sign of a tiny pitch demand
    (the arcsine's argument is divided by the cosine of the *unclipped* roll, near 0): the setpoint flips by 60 deg
    when that sign does. The vector limit tilts by exactly its limit (the tilt both 30 deg clips allow together,
    arccos cos^2 30 deg = 41.4 deg), towards the demand, and a tiny pitch demand gives a tiny pitch."""
    lim = math.radians(30.0)
    vec_lim = math.acos(math.cos(lim) ** 2)
    for psi in (0.0, 0.7, -2.0):
        for tiny in (-0.05, 0.05):
            c, s = math.cos(psi), math.sin(psi)
            # a demand along the body's y axis (pure roll) with a small part along its x axis (pitch)
            acc = (25.0 * s + tiny * c, -25.0 * c + tiny * s)
            paper = control((0, 0, 1), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi, TG, MODEL)
            assert abs(paper.theta_rad) == pytest.approx(lim) and math.copysign(1, paper.theta_rad) == \
                math.copysign(1, tiny)  # bang-bang pitch
            att = control((0, 0, 1), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi, VECTOR, MODEL)
            ex, ey = _e3_xy(att)
            assert math.hypot(ex, ey) == pytest.approx(math.sin(vec_lim), abs=1e-12)  # tilted by the limit exactly
            assert math.atan2(ey, ex) == pytest.approx(math.atan2(acc[1], acc[0]), abs=1e-9)  # towards the demand
            assert abs(att.theta_rad) < math.radians(0.2) and abs(att.phi_rad) == pytest.approx(vec_lim, abs=1e-5)
    rng = random.Random(9)
    for _ in range(200):  # any demand: at most the limit, and the paper's angles (bitwise) wherever they are inside
        acc = (rng.uniform(-30, 30), rng.uniform(-30, 30))
        psi = rng.uniform(-3, 3)
        vz = rng.uniform(-3, 3)
        att = control((0, 0, 1), (0, 0, vz), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi, VECTOR, MODEL)
        tilt = math.acos(math.cos(att.phi_rad) * math.cos(att.theta_rad))
        assert tilt <= vec_lim + 1e-12
        ex, ey = _e3_xy(att)
        if math.hypot(ex, ey) > 1e-6:
            assert math.atan2(ey, ex) == pytest.approx(math.atan2(acc[1], acc[0]), abs=1e-9)
        unclipped = replace(VECTOR, tilt_mode=False, max_tilt_rad=math.pi / 2)
        free = control((0, 0, 1), (0, 0, vz), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi, unclipped, MODEL)
        if math.acos(math.cos(free.phi_rad) * math.cos(free.theta_rad)) < vec_lim - 1e-9:
            assert (att.phi_rad, att.theta_rad, att.thrust_norm) == (free.phi_rad, free.theta_rad, free.thrust_norm)


def test_the_thrust_ceiling_and_the_paper_defaults():
    """thrust_max caps the collective (a margin for the mixer's torque); the defaults are the paper's clips, and
    a ceiling of 1 is bitwise the model's maximum."""
    climb = ((0, 0, 0), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), (0, 0), 10.0, 0.0)
    assert control(*climb, VECTOR, MODEL).thrust_norm == pytest.approx(0.9, abs=1e-15)
    assert control(*climb, TG, MODEL).thrust_norm == 1.0
    assert TG.thrust_max == 1.0 and TG.tilt_mode == TILT_ANGLES
    same = replace(TG, thrust_max=1.0)
    rng = random.Random(3)
    for _ in range(50):
        args = ((0, 0, rng.uniform(0, 5)), (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)),
                rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), (rng.uniform(-9, 9), rng.uniform(-9, 9)),
                (rng.uniform(-5, 5), rng.uniform(-5, 5)), (1.0, -1.0), 3.0, rng.uniform(-3, 3))
        assert control(*args, same, MODEL) == control(*args, TG, MODEL)


def test_altitude_has_no_steady_error():
    """The corrected eq 30 holds altitude exactly at equilibrium (the printed sign left about -2g/K11)."""
    att = control((0, 0, 1.5), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), (0, 0), 1.5, 0.0, TG, MODEL)
    assert att.thrust_norm * MODEL.max_thrust_n == pytest.approx(MODEL.mass_kg * MODEL.g_mps2)


def test_peer_table_keeps_newest_by_stamp_not_arrival():
    t = PeerTable((2, 3), timeout_s=1.0)
    assert t.update(2, 100, 5.0, now_ms=100)
    assert t.update(2, 300, 4.0, now_ms=300)
    assert not t.update(2, 200, 9.0, now_ms=300)  # arrived later but older: ignored
    assert not t.update(2, 300, 9.0, now_ms=300)  # duplicate stamp
    assert t.fresh(300) == {2: 4.0}
    assert not t.update(7, 400, 1.0, now_ms=400)  # not a mission vehicle
    assert not t.update(3, 400, float("nan"), now_ms=400) and not t.update(3, 400, -1.0, now_ms=400)
    assert t.dropped == {"unknown_sender": 1, "bad_distance": 2, "not_newer": 2}


def test_forged_far_future_stamp_cannot_lock_a_peer_out():
    """The defect: one frame 'from peer 2' with a stamp 1000 s ahead used to become the newest value, so every
    genuine value was 'not newer' for 1000 s. Now stamps beyond the 0.5 s window of our own clock are refused,
    as are implausible distances, each counted; the genuine stream goes on being accepted."""
    t = PeerTable((2,), timeout_s=1.0)
    assert t.update(2, 5000, 12.0, now_ms=5000)
    assert not t.update(2, 5000 + 1_000_000, 1e30, now_ms=5000)  # the far-future lockout frame
    assert not t.update(2, 5000 + 1_000_000, 0.5, now_ms=5000)  # plausible distance, far-future stamp
    assert not t.update(2, 5020, 2e4, now_ms=5020)  # beyond 10 km
    assert t.update(2, 5000 + 500, 11.0, now_ms=5000)  # the edge of the window is still inside
    assert not t.update(2, 5000 + 501 + 20, 11.0, now_ms=5020)  # 501 ms ahead of the receiver at 5020
    assert not t.update(2, 3000, 11.0, now_ms=5020)  # older than timeout_s: could never be used
    assert t.dropped == {"implausible_distance": 2, "future_stamp": 2, "stale_stamp": 1}
    assert t.values[2].stamp_ms == 5500 and t.values[2].rho_m == 11.0
    for now in range(5520, 7000, 20):  # the genuine stream resumes on every tick after the window
        assert t.update(2, now, 10.0, now_ms=now)
    assert not t.update(2, 100, 1.0, now_ms=-1)  # no own clock yet: nothing to judge a stamp by
    assert t.dropped["before_own_clock"] == 1


def test_a_held_value_beyond_the_window_never_outlives_it():
    """Our own clock went back (vehicle restarted): a value held from before is now 'from the future'; it must
    not block the fresh values of the restarted run."""
    t = PeerTable((2,), timeout_s=1.0)
    assert t.update(2, 20_000, 3.0, now_ms=20_000)
    assert t.update(2, 100, 14.0, now_ms=100)  # held 20 s stamp is beyond 100 + 500 ms: replaced
    assert t.fresh(100) == {2: 14.0}


def test_forged_frames_leave_k_r_untouched_on_the_companion():
    """On the companion core: forged far-future / implausible distances from a mission peer id change neither
    the peer table nor K_r, and the genuine peer's next value is used."""
    v, c = _pair()
    wall = [0.0]
    forger = Codec(2, 191)
    _exchange(v, c, wall, ticks=80, peer_rho=4.0)
    assert c.phase == "FLYING"
    held = dict(c.peers.values)
    for stamp, rho in [(utc_ms(v) + 1_000_000, 1e30), (utc_ms(v) + 1_000_000, 0.5),
                       (utc_ms(v), 1e30), (utc_ms(v), float("inf"))]:
        assert c.on_peer_datagram(encode_distance(forger, stamp, rho)) == 0
    assert c.peers.values == held
    _exchange(v, c, wall, ticks=1, peer_rho=4.0)
    assert c.peers.values[2].stamp_ms == utc_ms(v) - 20 and c.peers.values[2].rho_m == pytest.approx(4.0)
    assert c.gain == pytest.approx(1 + (c.rho_m - 4.0) / max(c.rho_m, 4.0), abs=1e-3)


def test_stale_peer_is_absent_and_gain_falls_back_to_one():
    t = PeerTable((2,), timeout_s=1.0)
    t.update(2, 1000, 30.0, now_ms=1000)
    assert t.fresh(2000) == {2: 30.0}
    assert t.fresh(2001) == {}
    assert rv.paper_gain(10.0, t.fresh(2001).values()) == 1.0


def test_lockstep_sync_waits_only_for_peers_that_keep_up():
    t = PeerTable((2, 3), timeout_s=1.0)
    t.update(2, 980, 1.0, now_ms=1000)
    t.update(3, 500, 1.0, now_ms=1000)  # fell behind long ago: not waited for
    assert not t.synced(1000, slack_ms=60)
    t.update(2, 1000, 1.0, now_ms=1000)
    assert t.synced(1000, slack_ms=60)


# --------------------------------------------------------- client state machine vs the sans-IO vehicle
def _pair(**cfg):
    from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

    v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(5.0, 0.0, 2.0)))
    c = Companion(CompanionConfig(vehicle_id=1, peer_ids=(2,), altitude_m=2.0, start_s=1.0, **cfg))
    return v, c


def _exchange(v, c, wall, ticks=1, peer_rho=None):
    """Lockstep in memory, over the same in-memory network batch uses: telemetry -> companion -> setpoint and
    commands -> vehicle -> one period. `peer_rho`: a peer 2 that publishes that distance at every tick."""
    sent = []
    peer = Codec(2, 191)
    net = MemoryNet()
    net.attach("companion", lambda d, _src: c.on_vehicle_datagram(d, wall[0]))
    net.attach("vehicle", lambda d, _src: v.receive(d, ("c", 1), v.time_s))
    net.attach("peers", lambda d, _src: c.on_peer_datagram(d))
    for _ in range(ticks):
        data = b"".join(v.telemetry_frames())
        if wall[0] % 1.0 < 0.02:
            data = b"".join(v.heartbeat_frames()) + data
        net.send("vehicle", "companion", data, v.time_s)
        if peer_rho is not None:
            net.send("peer 2", "peers", encode_distance(peer, utc_ms(v), peer_rho), v.time_s)
        for dest, frame in c.poll(wall[0]):
            sent.append((dest, frame))
            if dest == "vehicle":
                net.send("companion", "vehicle", frame, v.time_s)
        for frame, _ in v.take_outbox():
            net.send("vehicle", "companion", frame, v.time_s)
        v.advance(0.02)
        wall[0] += 0.02
    return sent


def test_companion_streams_before_offboard_then_arms_and_flies():
    v, c = _pair()
    wall = [0.0]
    sent = _exchange(v, c, wall, ticks=20, peer_rho=5.0)
    kinds = []
    codec = Codec(255, 0)
    for dest, frame in sent:
        if dest == "vehicle":
            kinds += [m.get_type() for m in codec.parse(frame) if m.get_type() != "HEARTBEAT"]
    first_cmd = kinds.index("COMMAND_LONG")
    assert kinds[:first_cmd].count("SET_ATTITUDE_TARGET") >= 5  # PX4 wants a stream before OFFBOARD
    assert v.mode_name == "OFFBOARD" and v.armed
    assert c.phase == "READY"
    _exchange(v, c, wall, ticks=60, peer_rho=5.0)
    assert c.phase == "FLYING"
    assert c.gain == pytest.approx(1 + (c.rho_m - 5.0) / max(c.rho_m, 5.0), abs=1e-3)  # eq 37 on live values
    assert v.state[8] < 5.0  # it moves towards the goal


def test_silent_peer_in_lockstep_costs_one_bounded_wait_then_k_is_one():
    """A peer that falls silent: the companion waits at most peer_wait_s once, then flies on with K = 1."""
    v, c = _pair(lockstep=True, peer_wait_s=0.25)
    wall = [0.0]
    _exchange(v, c, wall, ticks=80, peer_rho=4.0)
    assert c.phase == "FLYING" and c.gain == pytest.approx(1 + (c.rho_m - 4.0) / max(c.rho_m, 4.0), abs=1e-3)
    # now the peer is silent: the next tick waits (no setpoint yet) until the wall-clock bound
    data = b"".join(v.telemetry_frames())
    c.on_vehicle_datagram(data, wall[0])
    out = c.poll(wall[0])
    assert not any(d == "vehicle" for d, _ in out)
    out = c.poll(wall[0] + 0.3)
    assert any(d == "vehicle" for d, _ in out)
    # the expired wait is counted and announced on the monitor link (DEBUG), naming the late peer
    assert c.peer_wait_timeouts == 1
    texts = [(m.severity, m.text) for d, f in out if d == "monitor" for m in Codec(255, 0).parse(f)
             if m.get_type() == "STATUSTEXT"]
    assert texts == [(7, "v1 peer wait timeout 2")]
    v.advance(0.02)  # that setpoint released the tick (a repeat of this telemetry would get no second answer)
    wall[0] += 0.32
    # later ticks do not wait again, and after peer_timeout_s the stale peer leaves the gain (K = 1)
    for _ in range(60):
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), wall[0])
        out = c.poll(wall[0])
        assert any(d == "vehicle" for d, _ in out)
        for d, frame in out:
            if d == "vehicle":
                v.receive(frame, ("c", 1), v.time_s)
        for frame, _ in v.take_outbox():
            c.on_vehicle_datagram(frame, wall[0])
        v.advance(0.02)
        wall[0] += 0.02
    assert c.gain == 1.0
    assert c.peer_wait_timeouts == 1  # paid once


def test_world_lockstep_timeout_is_announced_and_counted():
    """The barrier steps without a gating vehicle's setpoint after lockstep_timeout_s: a DEBUG STATUSTEXT goes
    out before that tick's telemetry (so the tlog shows it) and the world counts it."""
    from companion.link.texts import LOCKSTEP_TIMEOUT_TEXT
    from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
    from simlink.world import ClockConfig, World

    v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(0.0, 0.0, 1.0)))
    w = World([v], ClockConfig(mode="lockstep", lockstep_timeout_s=0.5))
    gcs = Codec(255, 0)
    w.service(0.0)
    w.on_datagram(0, gcs.pack(gcs.mav.set_attitude_target_encode(0, 1, 1, 0x07, (1, 0, 0, 0), 0, 0, 0, 0.5)),
                  ("g", 1), 0.0)
    w.service(0.0)  # the unstamped setpoint releases tick 0
    assert w.ticks == 1
    out, _ = w.service(0.1)  # stamped for nothing newer: waiting
    assert w.ticks == 1 and w.lockstep_timeouts == 0
    out, _ = w.service(0.7)
    assert w.ticks == 2 and w.lockstep_timeouts == 1
    msgs = [m for _, data, _ in out for m in gcs.parse(data)]
    kinds = [m.get_type() for m in msgs]
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and texts[0].severity == 7 and texts[0].text.startswith(LOCKSTEP_TIMEOUT_TEXT)
    assert kinds.index("STATUSTEXT") < kinds.index("LOCAL_POSITION_NED")


def test_fresh_companion_takes_back_a_vehicle_in_failsafe():
    """A restarted companion finds its vehicle armed in the offboard-loss failsafe (HOLD), streams, switches it
    back to OFFBOARD and flies on from where the UAV is."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=80, peer_rho=5.0)
    assert c.phase == "FLYING" and v.mode_name == "OFFBOARD"
    for _ in range(60):  # the companion died: 1.2 s without setpoints
        v.telemetry_frames()
        v.advance(0.02)
    assert v.failsafe and v.mode_name == "HOLD" and v.armed
    x_fail = v.state[8]
    c2 = Companion(c.cfg)
    _exchange(v, c2, wall, ticks=30, peer_rho=5.0)
    assert v.mode_name == "OFFBOARD" and not v.failsafe and c2.phase == "FLYING"
    _exchange(v, c2, wall, ticks=50, peer_rho=5.0)
    assert v.state[8] < x_fail - 0.05  # moving towards the goal again


def test_after_arrival_it_holds_then_lands_when_the_mission_says_so():
    """land_after_s: hold at the goal for that long after arrival, then NAV_LAND; the vehicle lands, disarms."""
    from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

    v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(0.6, 0.0, 1.0)))
    c = Companion(CompanionConfig(vehicle_id=1, altitude_m=1.0, start_s=0.5, arrival_radius_m=0.3,
                                  land_after_s=1.0))
    wall = [0.0]
    phases = []
    for _ in range(1500):  # bounded: 30 s of simulated time
        _exchange(v, c, wall, ticks=1)
        if not phases or phases[-1] != c.phase:
            phases.append(c.phase)
        if c.phase == "DONE":
            break
    assert phases[-3:] == ["ARRIVED", "LANDING", "DONE"], phases
    assert not v.armed and v.landed and v.state[6] == 0.0
    assert math.hypot(v.state[8], v.state[10]) < 0.3  # it landed at the rendezvous point

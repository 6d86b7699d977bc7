"""Physics of the simulated vehicle: model, hover, free fall, ground, inner loop poles, frames."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pytest
import scipy.linalg

from companion import frames
from simlink.endpoint.vehicle import MODE_OFFBOARD, VehicleConfig, VehicleCore
from simlink.physics.attitude import AttitudeGains, attitude_control
from simlink.physics.dynamics import Airframe, Model

if TYPE_CHECKING:
    from conftest import Gcs

AF = Airframe()
G = AF.g_mps2
MAV_CMD_ARM = 400
MAV_CMD_DO_SET_MODE = 176
DT = 0.001  # physics step


def rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-world rotation R = Rz(psi) Ry(theta) Rx(phi), built from elementary rotations."""
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rot_from_quat(q: tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion w, x, y, z (body to world)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def airborne_offboard(gcs: Gcs, z0: float, sp: bytes) -> VehicleCore:
    """A vehicle spawned at altitude z0, armed and switched to OFFBOARD tracking setpoint `sp` at t = 0."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(1.0, 2.0, z0)))
    v.receive(sp, "gcs", v.time_s)
    v.receive(gcs.command(MAV_CMD_ARM, 1, 0), "gcs", v.time_s)
    v.receive(gcs.command(MAV_CMD_DO_SET_MODE, 1 | 128, 6, 0), "gcs", v.time_s)
    assert v.armed and v.mode == MODE_OFFBOARD and not v.pinned
    return v


# ------------------------------------------------------------------------- model equations
def test_model_translational_acceleration_is_r_e3_thrust_minus_gravity() -> None:
    """x'', y'', z'' of the model equal R e3 U1/m - g e3 for random attitudes and thrusts."""
    model = Model(AF)
    rng = np.random.default_rng(7)
    for _ in range(200):
        phi, theta = rng.uniform(-1.4, 1.4, 2)
        psi = rng.uniform(-math.pi, math.pi)
        u1 = rng.uniform(0.0, AF.max_thrust_n)
        s = (
            phi,
            *rng.normal(size=1),
            theta,
            *rng.normal(size=1),
            psi,
            *rng.normal(size=1),
            *rng.normal(size=6),
        )
        d = model.derivative(tuple(float(v) for v in s), float(u1), 0.0, 0.0, 0.0)  # type: ignore[arg-type]
        expected = rot_zyx(phi, theta, psi) @ np.array([0.0, 0.0, 1.0]) * u1 / AF.mass_kg - np.array(
            [0, 0, G]
        )
        got = np.array([d[9], d[11], d[7]])  # x'', y'', z''
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        # kinematic rows: position derivatives are the velocities
        assert (d[6], d[8], d[10]) == (s[7], s[9], s[11])


def test_model_rotational_rows_use_the_corrected_coefficients() -> None:
    """phi'', theta'', psi'' follow eq 2 with the errata's a1..a5, b1..b3 (Omega_r nonzero: a2, a4 too)."""
    af = Airframe(omega_r_radps=30.0)
    model = Model(af)
    ix, iy, iz, jr, l = af.ix_kgm2, af.iy_kgm2, af.iz_kgm2, af.jr_kgm2, af.arm_m
    p, q, r, om = 0.3, -0.7, 1.1, 30.0
    u2, u3, u4 = 0.2, -0.1, 0.05
    d = model.derivative((0.1, p, 0.2, q, 0.3, r, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), 5.0, u2, u3, u4)
    assert d[1] == pytest.approx((iy - iz) / ix * q * r - jr / ix * q * om + l / ix * u2, abs=1e-12)
    assert d[3] == pytest.approx((iz - ix) / iy * p * r + jr / iy * p * om + l / iy * u3, abs=1e-12)
    assert d[5] == pytest.approx((ix - iy) / iz * p * q + 1.0 / iz * u4, abs=1e-12)
    assert (d[0], d[2], d[4]) == (p, q, r)


def test_model_free_fall_rk4_matches_parabola() -> None:
    """With U1 = 0 the model falls as z0 - g t^2 / 2 (RK4 is exact for a quadratic: only rounding)."""
    model = Model(AF)
    z0 = 10.0
    s = (0.0,) * 6 + (z0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(1000):
        s = model.rk4(s, 0.0, 0.0, 0.0, 0.0, DT)  # type: ignore[arg-type]
    assert s[6] == pytest.approx(z0 - 0.5 * G * 1.0, abs=1e-9)
    assert s[7] == pytest.approx(-G * 1.0, abs=1e-9)


# ------------------------------------------------------------------------------ hover
def test_hover_at_half_thrust_is_an_equilibrium(gcs: Gcs) -> None:
    """Level attitude at normalized thrust 0.5 (U1 = m g) holds position and attitude over 5 s."""
    sp = gcs.setpoint(thrust=0.5)
    v = airborne_offboard(gcs, 5.0, sp)
    start = v.state
    for k in range(250):
        v.receive(gcs.setpoint(thrust=0.5, time_ms=v.time_boot_ms), "gcs", v.time_s)
        v.advance(0.02)
        s = v.state
        assert abs(s[6] - 5.0) < 1e-9 and abs(s[8] - 1.0) < 1e-9 and abs(s[10] - 2.0) < 1e-9, (k, s)
        assert max(abs(s[i]) for i in (0, 1, 2, 3, 4, 5, 7, 9, 11)) < 1e-9, (k, s)
    assert v.time_s == pytest.approx(5.0)
    assert v.mode == MODE_OFFBOARD and not v.landed
    assert start[6] == 5.0


def test_thrust_above_half_climbs_with_the_expected_acceleration(gcs: Gcs) -> None:
    """Normalized thrust t gives z'' = (2 t - 1) g when level: z(1 s) = z0 + (2t-1) g / 2."""
    t = 0.7
    v = airborne_offboard(gcs, 2.0, gcs.setpoint(thrust=t))
    for _ in range(50):
        v.receive(gcs.setpoint(thrust=t), "gcs", v.time_s)
        v.advance(0.02)
    assert v.state[6] == pytest.approx(2.0 + 0.5 * (2 * t - 1) * G, abs=1e-6)


# ------------------------------------------------------------------- free fall and ground
def test_disarmed_vehicle_spawned_in_the_air_is_pinned() -> None:
    """A disarmed vehicle spawned at z > 0 is held in place (not falling) until armed."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 3.0)))
    v.advance(1.0)
    assert v.state[6] == 3.0 and v.state[7] == 0.0
    assert not v.landed


def test_free_fall_then_rests_on_the_ground(gcs: Gcs) -> None:
    """Armed at zero thrust: z = z0 - g t^2/2 until touchdown, then z = 0, no bounce, landed reported."""
    z0 = 3.0
    v = airborne_offboard(gcs, z0, gcs.setpoint(thrust=0.0))
    t0 = v.time_s
    t_fall = math.sqrt(2 * z0 / G)
    touchdown = None
    for _ in range(2000):  # 2 s at 1 ms
        v.receive(gcs.setpoint(thrust=0.0), "gcs", v.time_s)
        v.advance(DT)
        t = v.time_s - t0
        z = v.state[6]
        assert z >= 0.0
        if t < t_fall - DT:
            assert z == pytest.approx(z0 - 0.5 * G * t * t, abs=1e-9)
            assert not v.landed
        elif t > t_fall + DT:
            if touchdown is None:
                touchdown = t
            assert z == 0.0 and v.state[7] == 0.0  # no sinking, no bouncing
            assert v.landed
    assert touchdown is not None and touchdown == pytest.approx(t_fall, abs=2 * DT)
    ext = [
        m
        for f in v.telemetry_frames() + v.heartbeat_frames()
        for m in gcs.parse(f)
        if m.get_type() == "EXTENDED_SYS_STATE"
    ]
    assert ext and ext[-1].landed_state == 1  # MAV_LANDED_STATE_ON_GROUND


def test_ground_holds_a_vehicle_below_weight_and_releases_above(gcs: Gcs) -> None:
    """On the ground, thrust 0.45 (< weight) keeps z = 0; thrust 0.6 lifts off."""
    v = VehicleCore(VehicleConfig())
    v.receive(gcs.setpoint(thrust=0.45), "gcs", 0.0)
    v.receive(gcs.command(MAV_CMD_ARM, 1, 0), "gcs", 0.0)
    v.receive(gcs.command(MAV_CMD_DO_SET_MODE, 129, 6, 0), "gcs", 0.0)
    for _ in range(50):
        v.receive(gcs.setpoint(thrust=0.45), "gcs", v.time_s)
        v.advance(0.02)
        assert v.state[6] == 0.0 and v.landed
    for _ in range(25):
        v.receive(gcs.setpoint(thrust=0.6), "gcs", v.time_s)
        v.advance(0.02)
    # z'' = (2*0.6 - 1) g = 0.2 g over 0.5 s (lift-off within one step)
    assert v.state[6] == pytest.approx(0.5 * 0.2 * G * 0.25, abs=0.01)
    assert not v.landed


# ------------------------------------------------------------------ attitude inner loop
def analytic_roll(t: np.ndarray, phi_d: float, d1: float = 10.0, d2: float = 15.0) -> np.ndarray:
    """Continuous step response of phi'' + (d1+d2) phi' + d1 d2 (phi - phi_d) = 0 from rest."""
    return phi_d * (1.0 - (d2 * np.exp(-d1 * t) - d1 * np.exp(-d2 * t)) / (d2 - d1))


def test_attitude_step_response_matches_the_poles(gcs: Gcs) -> None:
    """Roll step of the 500 Hz inner loop follows phi_d (1 - (15 e^-10t - 10 e^-15t)/5) to the ZOH bound."""
    phi_d = math.radians(10.0)
    v = airborne_offboard(gcs, 20.0, gcs.setpoint(roll=phi_d, thrust=0.5))
    t0 = v.time_s
    ts, phis = [], []
    for k in range(1000):
        if k % 20 == 0:
            v.receive(gcs.setpoint(roll=phi_d, thrust=0.5), "gcs", v.time_s)
        v.advance(DT)
        ts.append(v.time_s - t0)
        phis.append(v.state[0])
    t = np.array(ts)
    phi = np.array(phis)
    ref = analytic_roll(t, phi_d)
    # A zero-order hold of period h acts like a delay of about h/2, so |phi - ref| <~ (h/2) max|phi'|;
    # max|phi'| = phi_d d1 d2 / (d2 - d1) (e^{-d1 t*} - e^{-d2 t*}) at t* = ln(d2/d1)/(d2-d1). Allow h (2x).
    h = 1.0 / 500.0
    ts_peak = math.log(15 / 10) / 5
    dphi_max = phi_d * 150 / 5 * (math.exp(-10 * ts_peak) - math.exp(-15 * ts_peak))
    err = np.max(np.abs(phi - ref))
    assert err < h * dphi_max, (err, h * dphi_max)
    assert err > 1e-6  # the hold is really there: the continuous law would match to RK4 accuracy
    assert phi[-1] == pytest.approx(phi_d, abs=1e-4)  # settled after 1 s (slowest pole e^-10)
    assert np.max(phi) <= phi_d * (1 + 1e-3)  # real distinct poles: no overshoot

    # exact discretisation of the sampled loop (ZOH at h + state feedback) matches to RK4 accuracy
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((1, 3))]]) * h)
    ad, bd = m[:2, :2], m[:2, 2:]
    k1, k2 = 150.0, 25.0
    x = np.array([0.0, 0.0])
    worst = 0.0
    for n in range(1, 500):
        u = -k1 * (x[0] - phi_d) - k2 * x[1]
        x = ad @ x + (bd * u).ravel()
        worst = max(worst, abs(x[0] - phi[2 * n - 1]))
    assert worst < 1e-7, worst


def test_attitude_control_cancels_gyroscopic_terms() -> None:
    """With the FL input, phi'', theta'', psi'' equal -K1 e - K2 rate for any rates (Omega_r nonzero)."""
    model = Model(Airframe(omega_r_radps=50.0))
    gains = AttitudeGains()
    s = (0.1, 0.4, -0.2, -0.6, 0.5, 0.9, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    u2, u3, u4 = attitude_control(model, s, 0.3, 0.1, -0.4, gains)
    d = model.derivative(s, 6.0, u2, u3, u4)
    assert d[1] == pytest.approx(-150 * (0.1 - 0.3) - 25 * 0.4, abs=1e-9)
    assert d[3] == pytest.approx(-150 * (-0.2 - 0.1) - 25 * -0.6, abs=1e-9)
    assert d[5] == pytest.approx(-150 * (0.5 + 0.4) - 25 * 0.9, abs=1e-9)


# --------------------------------------------------------------------------- frames
def test_yaw_90_quaternion_round_trip() -> None:
    """A 90 deg paper-frame yaw goes to NED yaw -90 deg, a quaternion, and back unchanged."""
    psi = math.pi / 2
    roll, pitch, yaw = frames.euler_nwu_to_ned(0.0, 0.0, psi)
    assert yaw == pytest.approx(-psi)
    q = frames.quat_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)], atol=1e-12)
    back = frames.euler_ned_to_nwu(*frames.euler_from_quat(q))
    np.testing.assert_allclose(back, (0.0, 0.0, psi), atol=1e-12)


def test_example_quaternion_roll_10_yaw_90() -> None:
    """roll 10 deg, yaw 90 deg (NED) -> q = [0.7044, 0.0616, 0.0616, 0.7044]."""
    q = frames.quat_from_euler(math.radians(10), 0.0, math.radians(90))
    np.testing.assert_allclose(q, [0.7044, 0.0616, 0.0616, 0.7044], atol=5e-5)
    np.testing.assert_allclose(
        frames.euler_from_quat(q), (math.radians(10), 0.0, math.radians(90)), atol=1e-12
    )


def test_ned_quaternion_is_the_paper_rotation_flipped_about_x() -> None:
    """R_ned(q) = F R_nwu F with F = diag(1, -1, -1) for random paper-frame attitudes."""
    rng = np.random.default_rng(3)
    f = np.diag([1.0, -1.0, -1.0])
    for _ in range(100):
        phi, theta, psi = rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)
        q = frames.quat_from_euler(*frames.euler_nwu_to_ned(phi, theta, psi))
        np.testing.assert_allclose(rot_from_quat(q), f @ rot_zyx(phi, theta, psi) @ f, atol=1e-12)
        np.testing.assert_allclose(
            frames.euler_ned_to_nwu(*frames.euler_from_quat(q)), (phi, theta, psi), atol=1e-9
        )


def test_vehicle_reports_and_accepts_yaw_through_the_frames(gcs: Gcs) -> None:
    """Spawned at paper yaw 90 deg it reports NED yaw -90 deg; a NED yaw 90 setpoint is paper -90."""
    v = VehicleCore(VehicleConfig(spawn_yaw_rad=math.pi / 2))
    msgs = {m.get_type(): m for f in v.telemetry_frames() for m in gcs.parse(f)}
    assert msgs["ATTITUDE"].yaw == pytest.approx(-math.pi / 2, abs=1e-6)
    q = (
        msgs["ATTITUDE_QUATERNION"].q1,
        msgs["ATTITUDE_QUATERNION"].q2,
        msgs["ATTITUDE_QUATERNION"].q3,
        msgs["ATTITUDE_QUATERNION"].q4,
    )
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0, 0, -math.sqrt(0.5)], atol=1e-6)
    v.receive(gcs.setpoint(roll=math.radians(10), yaw=math.pi / 2, thrust=0.5), "gcs", 0.0)
    assert v.setpoint.psi_rad == pytest.approx(-math.pi / 2, abs=1e-6)
    assert v.setpoint.phi_rad == pytest.approx(math.radians(10), abs=1e-6)

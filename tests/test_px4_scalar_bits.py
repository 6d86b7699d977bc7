"""The scalar (one vehicle, floats) shortcuts of PX4's chain against the general code they skip, bit for bit: the
allocator's unsaturated shortcut against its desaturation passes, the generic tick's held-command speeds against
recomputing them every tick."""

from __future__ import annotations

import random

from simlink.autopilot import allocation as AL
from simlink.autopilot.px4_loops import Px4Params, Px4RateState, px4_gyro_init, px4_gyro_step, px4_rate_step
from simlink.physics import motors as M
from simlink.physics.dynamics import Airframe
from simlink.physics.rotorcraft import Px4Rotorcraft


def _cases() -> list[tuple[float, tuple[float, float, float]]]:
    rng = random.Random(11)
    out = []
    for spread in (0.02, 0.1, 0.4, 1.0):
        for _ in range(4000):
            out.append((rng.uniform(-0.05, 1.05), (rng.gauss(0.0, spread), rng.gauss(0.0, spread),
                                                   rng.gauss(0.0, spread))))
    s = AL.S
    # outputs exactly at 0 and 1 (and -0.0) before and after yaw
    out += [(0.0, (0.0, 0.0, 0.0)), (1.0, (0.0, 0.0, 0.0)), (-0.0, (0.0, 0.0, 0.0)), (0.5, (0.5 / s, 0.0, 0.0)),
            (0.5, (0.0, 0.5 / s, 0.0)), (0.5, (0.0, 0.0, 0.5)), (0.5, (0.0, 0.0, -0.5)), (1.0, (0.0, 0.0, -0.25)),
            (0.25, (0.0, 0.0, 0.25)), (0.0, (1e-300, -1e-300, 0.0)), (0.5, (0.0, 0.0, float("nan")))]
    return out


def test_the_scalar_allocation_shortcut_is_the_passes() -> None:
    """On floats, airmode 0: the shortcut (outputs inside (0, 1] before and after yaw) gives the desaturation
    passes' outputs and unallocated torque, every bit (NaN and signed zeros included, by repr)."""
    for c, tq in _cases():
        assert repr(AL.px4_allocate_outputs(c, tq, 0)) == repr(AL.px4_allocate_outputs(c, tq, 0, shortcut=False))


def test_the_rate_gains_follow_the_parameters() -> None:
    """The rate law's gains are the parameter set's own (cached on it: a new set, new gains)."""
    p = Px4Params()
    q = Px4Params(MC_ROLLRATE_P=0.3, MC_YAWRATE_K=2.0)
    s = Px4RateState()
    args = ((0.3, -0.2, 0.1), (0.1, 0.05, -0.02), (1.0, -2.0, 0.5), 0.002)
    a = px4_rate_step(p, s, *args)
    b = px4_rate_step(q, s, *args)
    assert a != b and px4_rate_step(p, s, *args) == a and px4_rate_step(Px4Params(), s, *args) == a
    assert q._rate_gains[0][0] == 0.3 and q._rate_gains[0][2] == 2.0 * 0.2


def test_the_gyro_step_per_axis() -> None:
    """px4_gyro_step on floats: each axis the biquads of its own samples (the axes do not mix)."""
    p = Px4Params()
    g = px4_gyro_init(p, (0.1, -0.2, 0.3), 0.002)
    g1, r1, a1 = px4_gyro_step(p, g, (0.2, -0.1, 0.0), 0.002)
    g2, r2, a2 = px4_gyro_step(p, px4_gyro_init(p, (0.1, 0.1, 0.1), 0.002), (0.2, 0.2, 0.2), 0.002)
    assert r1[0] == r2[0] and a1[0] == a2[0] and g1.rate_lpf[0] == g2.rate_lpf[0] and g1.prev == (0.2, -0.1, 0.0)


def test_the_generic_tick_holds_the_command_speeds() -> None:
    """Px4Rotorcraft.step's rotors: the held commands' speeds kept between rate-loop steps are motor_step's."""
    rot = M.Rotors()
    rc = Px4Rotorcraft(Px4Params(), rot, Airframe(), 1000.0)
    w = (200.0, 210.0, 220.0, 230.0)
    cmd = (0.3, 0.9, 0.1, 0.6)
    assert rc._held_speeds(cmd) == M.per_motor(lambda s: M.omega_command(rot, s), M.SCALAR, cmd)
    assert M.motor_lag(rot, w, rc._held_speeds(cmd), 0.001) == M.motor_step(rot, w, cmd, 0.001)

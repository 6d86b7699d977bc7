"""MAVSDK's offboard attitude control flies the `px4` vehicle: PX4's attitude and rate loops, its allocator and
quadratic rotors below the setpoint (the ground station knows nothing of them, as with a real PX4).

With `THR_MDL_FAC` 0 a collective thrust s puts every motor at command s: rotor speed w = w_min + (w_max - w_min) s,
thrust 4 k w^2, so from rest the climb accelerates at a = 4 k w^2 / m - g (no torque asked, the attitude level).
The rotors' lag (12.5 ms) shifts the climb in time and leaves v^2 = 2 a h as it is; drag at < 3 m/s is < 1 %.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import pytest
from conftest import SitlProcess
from harness import mavsdk_autopilot, need_mavsdk, run_mavsdk_on_probed_port, until

from mission.api import load_mission
from simlink.physics.motors import Rotors, hover_command, omega_command

THRUST = 0.75  # normalized collective: above the px4 vehicle's hover (0.653), a slow climb


def paper_rotors() -> Rotors:
    """The rotors the simulator flies for the embedded mission (its `[rotors]`)."""
    return Rotors(**asdict(load_mission("paper").rotors))


def expected_climb_accel_mps2() -> float:
    """The climb's acceleration from the rotor model at collective THRUST (module docstring)."""
    r, a = paper_rotors(), load_mission("paper").airframe
    w = omega_command(r, THRUST)
    return 4.0 * r.k_thrust * w * w / a.mass_kg - a.g_mps2


async def px4_offboard_climb(port: int, report: dict[str, float]) -> None:
    """Discover, arm, OFFBOARD attitude (level, THRUST), read the climb's acceleration, stop, land, disarm."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        tel, act, off, par = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system), ParamAsync(system)
        await until(tel.health_all_ok, lambda ok: ok is True, 5.0, "health_all_ok")
        report["MPC_THR_HOVER"] = await par.get_param_float("MPC_THR_HOVER")
        report["MC_ROLL_P"] = await par.get_param_float("MC_ROLL_P")

        await act.arm()
        await until(tel.armed, lambda a: a is True, 3.0, "armed")
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, THRUST))
        await off.start()
        await until(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0, "flight_mode OFFBOARD")
        pv = await until(tel.position_velocity_ned, lambda p: p.position.down_m < -1.0, 10.0, "climb to 1 m")
        climb, v_up = -pv.position.down_m, -pv.velocity.down_m_s
        report.update(climb_m=climb, v_up_mps=v_up, accel_mps2=v_up * v_up / (2.0 * climb))
        att = await tel.attitude_euler()
        report.update(roll_deg=att.roll_deg, pitch_deg=att.pitch_deg, yaw_deg=att.yaw_deg)
        report["drift_m"] = max(abs(pv.position.north_m - 3.0), abs(pv.position.east_m - 4.0))

        await off.stop()
        await until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 3.0, "flight_mode HOLD after stop")
        await act.land()
        await until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 20.0, "landed_state ON_GROUND")
        await act.disarm()
        await until(tel.armed, lambda a: a is False, 3.0, "disarmed")


def test_mavsdk_offboard_attitude_flies_the_px4_loop(sitl: Callable[..., SitlProcess]) -> None:
    """MAVSDK reads the px4 vehicle's parameters by name and flies it in OFFBOARD attitude: the climb accelerates
    as the rotor model says (3 %), level within 0.5 deg, no drift; then it lands and disarms."""
    need_mavsdk()
    report: dict[str, float] = {}
    run_mavsdk_on_probed_port(sitl, lambda port: px4_offboard_climb(port, report), "--clock", "realtime",
                              "--spawn", "3,-4,0", "--inner-loop", "px4")
    print(f"MAVSDK px4 flight: {report}")
    a = load_mission("paper").airframe
    assert report["MPC_THR_HOVER"] == pytest.approx(hover_command(paper_rotors(), a.mass_kg, a.g_mps2), abs=1e-6)
    assert report["MC_ROLL_P"] == pytest.approx(6.5)
    expected = expected_climb_accel_mps2()
    assert expected > 0.5  # THRUST is well above hover: a climb the test can time
    assert report["accel_mps2"] == pytest.approx(expected, rel=0.03), (report, expected)
    assert abs(report["roll_deg"]) < 0.5 and abs(report["pitch_deg"]) < 0.5 and abs(report["yaw_deg"]) < 0.5
    assert report["drift_m"] < 0.05

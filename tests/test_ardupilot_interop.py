"""The ArduCopter personality over UDP: a mixed PX4 + ArduCopter mission on the full stack, MAVProxy and MAVSDK."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from conftest import LOGN, Flight, assert_clean_lockstep
from harness import mavproxy_on_gcs_port, mavsdk_autopilot, need_mavsdk, run_mavsdk_on_probed_port, until
from pymavlink import mavutil

from mission.spec.schema import load, to_toml
from simlink.autopilot.ardupilot import IDEAL_PARAMS, PARAM_NAMES

if TYPE_CHECKING:
    from collections.abc import Callable

    from conftest import SitlProcess


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _fly(tmp_path: Path, name: str, kinds: tuple[str, str]) -> dict:
    """`rendezvous run` (lockstep, full stack) of the paper scenario with these autopilots; its metrics."""
    m = load(None)
    m = replace(m, vehicles=tuple(replace(v, autopilot=k) for v, k in zip(m.vehicles, kinds, strict=True)))
    mission = tmp_path / f"{name}.toml"
    mission.write_text(to_toml(m))
    out = tmp_path / name
    proc = run_cli("run", str(mission), "--quiet", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert_clean_lockstep(metrics)
    return metrics | {"dir": str(out), "stdout": proc.stdout}


def test_mixed_px4_and_arducopter_stack_arrives_as_all_px4(tmp_path: Path, flight: Callable[..., Flight]) -> None:
    """Vehicle 1 PX4, vehicle 2 ArduCopter, over UDP in lockstep: the same arrivals as the all-PX4 run.

    Tolerance: none. The ArduCopter companion's thrust model comes from MOT_THST_HOVER = m g / (2 m g) = 0.5,
    exact in float32, so both companions command the same thrust for the same state; the only difference left is
    when each vehicle is armed (ArduCopter's set-up round trips against PX4's 5-setpoint stream), which happens
    held by the crane at rest and so cannot change the flight: a lockstep run is deterministic, so arrivals and
    spreads are equal to the last bit (measured so). The all-PX4 run is the embedded mission's (PX4 is every
    vehicle's default autopilot): the session's shared flight. `verify` regenerates every setpoint of both
    companions bitwise, the ArduCopter one included (its PARAM_VALUEs are in its vehicle-link log)."""
    assert {v.autopilot for v in load(None).vehicles} == {"px4"}
    px4 = flight(*LOGN).expect(0).metrics()
    assert_clean_lockstep(px4)
    mixed = _fly(tmp_path, "mixed", ("px4", "ardupilot"))
    assert mixed["arrived_all"] and not mixed["failures"]
    assert mixed["arrival_s"] == px4["arrival_s"]
    assert mixed["spread_s"] == px4["spread_s"]
    sitl2 = mavutil.mavlink_connection(str(Path(mixed["dir"]) / "sitl_v2.tlog"))
    hb = sitl2.recv_match(type="HEARTBEAT", condition="HEARTBEAT.custom_mode == 20")
    assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    proc = run_cli("verify", mixed["dir"])
    assert proc.returncode == 0 and "verify: OK" in proc.stdout, proc.stdout + proc.stderr


# ---------------------------------------------------------------------------------------------- MAVProxy
def test_mavproxy_shows_arducopter_mode_names(sitl: Callable[..., SitlProcess], tmp_path: Path) -> None:
    """MAVProxy on an ArduCopter-personality vehicle: it shows STABILIZE, loads the 8 parameters, switches
    modes with its own `mode` command (ArduCopter names), arms in GUIDED_NOGPS, and every name it prints is
    pymavlink's mode_string_v10 of the vehicle's HEARTBEAT as our own listener decodes it."""
    with mavproxy_on_gcs_port(sitl, tmp_path, "--clock", "realtime", "--autopilot", "ardupilot") as (sim, proc, out):
        out.wait_for("Mode STABILIZE", 5.0)
        out.wait_for(f"Received {len(PARAM_NAMES + IDEAL_PARAMS)} parameters", 10.0)  # 8: ATC_ANGLE_BOOST too
        assert proc.stdin is not None
        listener = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.ports[0]}", source_system=200)
        try:
            for name, arm in (("GUIDED_NOGPS", True), ("LOITER", False), ("ALT_HOLD", False), ("BRAKE", False),
                              ("LAND", False)):
                proc.stdin.write(f"mode {name}\n".encode())
                proc.stdin.flush()
                out.wait_for(f"Mode {name}", 5.0)
                deadline = time.monotonic() + 5.0
                shown = None
                while time.monotonic() < deadline and shown != name:
                    listener.mav.heartbeat_send(6, 8, 0, 0, 0)  # the vehicle answers whoever talks to it
                    hb = listener.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
                    if hb is not None and hb.get_srcSystem() == 1:
                        shown = mavutil.mode_string_v10(hb)
                assert shown == name
                if arm:
                    proc.stdin.write(b"arm throttle\n")
                    proc.stdin.flush()
                    out.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 5.0)
                    out.wait_for("ARMED", 5.0)
        finally:
            listener.close()


# ------------------------------------------------------------------------------------------------ MAVSDK
async def mavsdk_sees_ardupilot(port: int, report: dict) -> None:
    """Discover: autopilot type ArduPilot, quadrotor, version 4.x; flight modes decoded with ArduCopter's table
    (STABILIZE -> STABILIZED, MAVSDK's hold -> BRAKE -> HOLD, land -> LAND, RTL -> RETURN_TO_LAUNCH)."""
    from mavsdk.asyncio import Autopilot, Vehicle
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        report["autopilot"] = await system.autopilot_type()
        assert report["autopilot"] == Autopilot.ARDUPILOT
        assert await system.vehicle_type() == Vehicle.MULTICOPTER
        tel, act = TelemetryAsync(system), ActionAsync(system)
        version = await InfoAsync(system).get_version()
        report["version"] = (version.flight_sw_major, version.flight_sw_minor)
        assert version.flight_sw_major == 4
        await until(tel.flight_mode, lambda m: m == FlightMode.STABILIZED, 5.0, "flight_mode STABILIZED")
        await act.arm()
        await until(tel.armed, lambda a: a is True, 3.0, "armed")
        await act.hold()
        await until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 3.0, "flight_mode HOLD (BRAKE)")
        await act.return_to_launch()
        await until(tel.flight_mode, lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3.0, "flight_mode RTL")
        await act.land()
        await until(tel.flight_mode, lambda m: m == FlightMode.LAND, 3.0, "flight_mode LAND")
        await until(tel.armed, lambda a: a is False, 5.0, "disarmed after landing")


def test_mavsdk_discovers_an_arducopter(sitl: Callable[..., SitlProcess]) -> None:
    """MAVSDK-Python finds the vehicle as ArduPilot and maps its modes by ArduCopter's numbers."""
    need_mavsdk()
    report: dict = {}
    run_mavsdk_on_probed_port(sitl, lambda port: mavsdk_sees_ardupilot(port, report), "--clock", "realtime",
                              "--autopilot", "ardupilot")
    print(f"MAVSDK: {report}")

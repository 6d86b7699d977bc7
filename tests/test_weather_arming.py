"""Arming lands on a deterministic tick in lockstep, so a mission whose weather starts at t = 0 is the same run
every time.

The wobble this guards against: the companion answered the vehicle's ACK (or the HEARTBEAT showing OFFBOARD)
with ARM at once, and whether ARM reached the simulator before or after it stepped to the next tick depended on
the other companions' timing: one tick either way. Now, in lockstep, a command goes out only just before a
tick's setpoint, and the stream before OFFBOARD counts ticks, not the wall-paced repeats of a frozen t = 0.

Expected ticks (control period 20 ms): setpoints of ticks 0, 20, 40, 60, 80 ms are the 5-setpoint stream, so
DO_SET_MODE goes with tick 100's setpoint; its ACK comes back before the telemetry of tick 120, so ARM goes with
tick 120's setpoint: the vehicle is armed during tick 120 (before the step to 140).

A second wobble (found in CI): the companion answered every wall-paced repeat of the frozen t = 0 telemetry, and
an answer in flight when the world started reached the simulator after the step and released tick 20 in place
of the companion's own tick-20 setpoint (stamp 0 passes as "unstamped"): one setpoint tick lost, armed at 140.
Now a lockstep companion answers each tick once; before the start the simulator keeps it in the barrier by any
frame it hears (HEARTBEAT, TIMESYNC), not by repeated setpoints.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from conftest import assert_clean_lockstep
from test_weather_run import run_stack, streamed, write_mission

from companion.core import Companion, CompanionConfig
from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog
from mission.spec.schema import Environment, Sensors
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

ARM, SET_MODE = MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_CMD_DO_SET_MODE
ARMED_TICK_MS = 120  # see the module docstring


def _vehicle_msgs(out: list[tuple[str, bytes]]) -> list:
    codec = Codec(255, 0)
    return [m for dest, fr in out if dest == "vehicle" for m in codec.parse(fr) if m.get_type() != "HEARTBEAT"]


def _kinds(out: list[tuple[str, bytes]]) -> list[str]:
    """What went to the vehicle, TIMESYNC and PARAM_REQUEST_READ aside: the clock's link-level exchange
    (companion/clock.py) and the hover parameter's read (companion/vehicle/dialect.py) command nothing."""
    return [f"CMD{m.command}" if m.get_type() == "COMMAND_LONG" else m.get_type() for m in _vehicle_msgs(out)
            if m.get_type() not in ("TIMESYNC", "PARAM_REQUEST_READ")]


def _deliver(v: VehicleCore, out: list[tuple[str, bytes]]) -> None:
    for dest, fr in out:
        if dest == "vehicle":
            v.receive(fr, "c", v.time_s)


def _pair(lockstep: bool) -> tuple[VehicleCore, Companion]:
    v = VehicleCore(VehicleConfig(instance=0, spawn_pos_nwu_m=(5.0, 0.0, 2.0)))
    c = Companion(CompanionConfig(vehicle_id=1, altitude_m=2.0, start_s=0.0, lockstep=lockstep))
    return v, c


def test_lockstep_companion_sends_commands_only_with_a_ticks_setpoint() -> None:
    v, c = _pair(lockstep=True)
    wall = 0.0
    c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), wall)
    # the world is frozen at t = 0 until every companion streams: its telemetry repeats by the wall clock, and
    # tick 0 is answered once (an answer to a repeat could reach the simulator after it stepped, and pass for
    # the setpoint of tick 20: the wobble CI caught, a stale t = 0 setpoint releasing tick 20)
    for k in range(10):
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), wall)
        out = c.poll(wall)
        assert _kinds(out) == (["SET_ATTITUDE_TARGET"] if k == 0 else []), k
        if k == 0:
            _deliver(v, out)
        wall += 0.02
    for tick_ms in (20, 40, 60, 80, 100, 120):
        v.advance(0.02)
        assert v.time_boot_ms == tick_ms
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), wall)
        out = c.poll(wall)
        kinds = _kinds(out)
        if tick_ms == 100:
            assert kinds == [f"CMD{SET_MODE}", "SET_ATTITUDE_TARGET"]  # the command first: it lands on this tick
            _deliver(v, out)
            assert v.mode_name == "OFFBOARD"
            # the ACK arrives while the world still waits (e.g. for another companion): nothing is sent on it
            for fr, _ in v.take_outbox():
                c.on_vehicle_datagram(fr, wall)
            c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), wall)  # a HEARTBEAT showing OFFBOARD too
            assert _kinds(c.poll(wall + 0.001)) == []
            continue
        assert kinds == ([f"CMD{ARM}", "SET_ATTITUDE_TARGET"] if tick_ms == ARMED_TICK_MS
                         else ["SET_ATTITUDE_TARGET"]), tick_ms
        _deliver(v, out)
        assert v.armed == (tick_ms == ARMED_TICK_MS)
        wall += 0.02


def test_lockstep_companion_answers_tick_0_again_only_when_the_vehicle_shows_no_setpoint() -> None:
    """Its one answer to tick 0 lost (a lossy vehicle link): the world would wait for it forever. The vehicle's
    telemetry shows it holds no setpoint (no ATTITUDE_TARGET): after REPEATS_BEFORE_REANSWER repeats like that the
    companion answers tick 0 again, once; a vehicle that shows a setpoint is never answered twice."""
    from companion.gate import REPEATS_BEFORE_REANSWER

    v, c = _pair(lockstep=True)
    c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), 0.0)
    answers = []
    for k in range(12):
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), 0.02 * k)
        answers.append(_kinds(c.poll(0.02 * k)) == ["SET_ATTITUDE_TARGET"])  # never delivered: lost
    n = REPEATS_BEFORE_REANSWER
    assert answers == ([True] + ([False] * (n - 1) + [True]) * 3 + [False] * (11 - 3 * n))[:12], answers
    c.on_vehicle_datagram(b"".join(v.telemetry_frames()), 0.3)
    out = c.poll(0.3)
    assert _kinds(out) == ["SET_ATTITUDE_TARGET"]  # the re-answer due at this repeat
    _deliver(v, out)  # this one arrives: the vehicle now echoes it
    for k in range(10):
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), 0.32 + 0.02 * k)
        assert _kinds(c.poll(0.32 + 0.02 * k)) == [], k


def test_realtime_companion_still_answers_an_ack_at_once() -> None:
    """Without lockstep there is no tick to wait for: ARM follows the OFFBOARD ACK in the next poll, as before."""
    v, c = _pair(lockstep=False)
    c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), 0.0)
    for k in range(6):
        c.on_vehicle_datagram(b"".join(v.telemetry_frames()), k * 0.02)
        out = c.poll(k * 0.02)
        _deliver(v, out)
        v.advance(0.02)
    assert _kinds(out)[0] == f"CMD{SET_MODE}"
    for fr, _ in v.take_outbox():
        c.on_vehicle_datagram(fr, 0.2)
    assert _kinds(c.poll(0.2)) == [f"CMD{ARM}"]


def _armed_tick_ms(sitl_tlog: Path) -> int | None:
    """Vehicle time of the tick during which the simulator announced "armed": the last telemetry it sent
    before that STATUSTEXT (the announcement goes out before the step's telemetry)."""
    codec = Codec(255, 0)
    last = None
    for _, frame in read_tlog(sitl_tlog)[0]:
        for m in codec.parse(frame):
            if m.get_type() == "LOCAL_POSITION_NED":
                last = m.time_boot_ms
            elif m.get_type() == "STATUSTEXT" and m.text.rstrip("\x00") == "armed":
                return last
    return None


def test_windy_mission_starting_at_t0_is_the_same_run_twice(tmp_path: Path) -> None:
    """Wind, turbulence and rtk noise from t = 0 (start_s = 0): the vehicles are released into the air by the
    arming, so a one-tick wobble of the arming changes every later setpoint. Full stack twice: armed on the
    expected tick, and bitwise the same telemetry and setpoints."""
    env = Environment(wind_mps=6.0, wind_dir_deg=250.0, turbulence="light", seed=5)
    mission = write_mission(tmp_path / "t0.toml", start_s=0.0, time_limit_s=1.5, environment=env,
                            sensors=Sensors(preset="rtk"))
    for name in ("a", "b"):
        m = run_stack(tmp_path / name, str(mission), expect=1)  # 1: the 1.5 s time limit, far from the goal
        assert_clean_lockstep(m)
        for vid in (1, 2):
            assert _armed_tick_ms(tmp_path / name / f"sitl_v{vid}.tlog") == ARMED_TICK_MS
    for vid in (1, 2):
        a, b = (streamed(tmp_path / r / f"sitl_v{vid}.tlog", 1500 - 20) for r in ("a", "b"))
        setpoints = [x for x in a if x[0] == 82]
        assert len(setpoints) >= 70 and a == b  # 74 ticks of setpoints up to 1.48 s, telemetry alike


def test_the_expected_tick_is_the_batch_runs_tick() -> None:
    """Batch (the in-memory stack, deterministic by construction) arms on the same tick."""
    from mission.engines.batch import Batch
    from mission.spec.schema import load

    b = Batch(replace(load(), start_s=0.0, time_limit_s=0.3, environment=Environment(wind_mps=6.0)))
    b.run()
    for v in b.vehicles:
        assert (round(ARMED_TICK_MS / 1000.0, 3), "armed") in v.events

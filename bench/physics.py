"""Physics throughput of the simulator: RK4 steps per second for 1 and 10 vehicles (not a test).

Each vehicle flies OFFBOARD at hover thrust, so every step runs the supervisor, the 500 Hz attitude loop and
the RK4 model exactly as in `rendezvous sitl`; telemetry packing is measured separately.
Run: .venv/bin/python bench/physics.py
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink2

from companion.frames import quat_from_euler
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
from simlink.physics.dynamics import Airframe, Model
from simlink.world import ClockConfig, World


def flying_vehicles(n: int) -> list[VehicleCore]:
    """n vehicles airborne in OFFBOARD with a slightly tilted hover setpoint."""
    gcs = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    out = []
    for k in range(n):
        i = k % 250  # MAVLink system ids are one byte
        v = VehicleCore(VehicleConfig(instance=i, spawn_pos_nwu_m=(0.0, 2.0 * k, 10.0)))
        q = quat_from_euler(0.05, -0.03, 0.1)
        for msg in (
            gcs.set_attitude_target_encode(0, i + 1, 1, 0x07, q, 0, 0, 0, 0.52),
            gcs.command_long_encode(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            gcs.command_long_encode(i + 1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0),
        ):
            v.receive(bytes(msg.pack(gcs)), "bench", 0.0)
        out.append(v)
    return out


def bench_world(n: int, sim_seconds: float) -> tuple[float, float]:
    """(vehicle physics steps per wall second, simulated s per wall s) for a world of n vehicles."""
    w = World(flying_vehicles(n), ClockConfig(mode="lockstep", period_s=0.02))
    period = w.clock.period_s
    ticks = round(sim_seconds / period)
    t = time.perf_counter()
    for _ in range(ticks):
        for v in w.vehicles:
            v.last_setpoint_s = v.time_s  # keep OFFBOARD alive without paying for the codec
            v.advance(period)
    wall = time.perf_counter() - t
    steps = n * ticks * round(period * 1000)
    return steps / wall, sim_seconds / wall


def bench_model(steps: int) -> float:
    """Bare RK4 steps of the 12-state model per second."""
    m = Model(Airframe())
    s = (0.05, 0.0, -0.03, 0.0, 0.1, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    t = time.perf_counter()
    for _ in range(steps):
        s = m.rk4(s, 6.4, 0.001, -0.001, 0.0, 0.001)  # type: ignore[assignment]
    return steps / (time.perf_counter() - t)


def bench_telemetry(samples: int) -> float:
    """Telemetry samples (6 MAVLink frames each) packed per second."""
    (v,) = flying_vehicles(1)
    t = time.perf_counter()
    for _ in range(samples):
        v.telemetry_frames()
    return samples / (time.perf_counter() - t)


def main() -> None:
    """Print the measurements (best of 3 runs each: the machine is shared)."""
    print(f"model RK4 alone:        {max(bench_model(20000) for _ in range(3)):10.0f} steps/s")
    for n in (1, 10):
        sps, rtf = max(bench_world(n, 5.0 if n == 1 else 1.0) for _ in range(3))
        print(
            f"{n:2d} vehicle(s), full step: {sps:10.0f} vehicle-steps/s  ({sps / n:8.0f} per vehicle; "
            f"{rtf:5.1f}x real time at 1 kHz)"
        )
    tel = max(bench_telemetry(2000) for _ in range(3))
    print(f"telemetry packing:      {tel:10.0f} samples/s  ({1e6 / tel:.0f} us per 50 Hz sample)")


if __name__ == "__main__":
    main()

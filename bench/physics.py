"""Physics throughput of the simulator: RK4 steps per second for 1 and 10 vehicles (not a test).

Each vehicle flies OFFBOARD at hover thrust, so every step runs the supervisor, the 500 Hz attitude loop and
the RK4 model exactly as in `rendezvous sitl`; telemetry packing is measured separately. The same world on PX4's
own inner loop (`inner_loop="px4"`: its 250 Hz attitude and 500 Hz rate loops, allocator and rotors, the fused
path of simlink/physics/rotorcraft.py) is measured beside it, and its generic path (every tick through the pure
functions, as ArduCopter's loop always flies) for scale.
Run: .venv/bin/python bench/physics.py
"""

from __future__ import annotations

import statistics
import time

from pymavlink.dialects.v20 import common as mavlink2

from companion.frames import quat_from_euler
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
from simlink.physics.dynamics import Airframe, Model
from simlink.world import ClockConfig, World


def flying_vehicles(n: int, inner_loop: str = "ideal") -> list[VehicleCore]:
    """n vehicles airborne in OFFBOARD with a slightly tilted hover setpoint (the ideal loop's 0.52, PX4's own
    loop its airframe's hover command 0.653 plus the same 4 %)."""
    gcs = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    out = []
    thrust = 0.52 if inner_loop == "ideal" else 0.68
    for k in range(n):
        i = k % 250  # MAVLink system ids are one byte
        v = VehicleCore(VehicleConfig(instance=i, spawn_pos_nwu_m=(0.0, 2.0 * k, 10.0), inner_loop=inner_loop))
        q = quat_from_euler(0.05, -0.03, 0.1)
        for msg in (
            gcs.set_attitude_target_encode(0, i + 1, 1, 0x07, q, 0, 0, 0, thrust),
            gcs.command_long_encode(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            gcs.command_long_encode(i + 1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0),
        ):
            v.receive(bytes(msg.pack(gcs)), "bench", 0.0)
        out.append(v)
    return out


def bench_world(n: int, sim_seconds: float, inner_loop: str = "ideal", generic: bool = False) -> tuple[float, float]:
    """(vehicle physics steps per wall second, simulated s per wall s) for a world of n vehicles (`generic`: the
    fused path off, every tick through the personality's `control`)."""
    w = World(flying_vehicles(n, inner_loop), ClockConfig(mode="lockstep", period_s=0.02))
    if generic:
        for v in w.vehicles:
            v.personality.offboard_flying = lambda *a, **k: False  # type: ignore[method-assign]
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


def inner_loop_cost(rounds: int = 25, ticks: int = 400) -> tuple[float, float, float]:
    """(ideal, PX4's own loop: CPU us per vehicle-step, the median of their per-round ratios): one vehicle each,
    measured in alternation, in process CPU time (a shared machine's other load moves wall-clock ratios by 30 %)."""
    def cost(loop: str) -> float:
        (v,) = flying_vehicles(1, loop)
        t = time.process_time()
        for _ in range(ticks):
            v.last_setpoint_s = v.time_s
            v.advance(0.02)
        return (time.process_time() - t) / (ticks * 20) * 1e6

    pairs = [(cost("ideal"), cost("px4")) for _ in range(rounds)]
    return (statistics.median(a for a, _ in pairs), statistics.median(b for _, b in pairs),
            statistics.median(b / a for a, b in pairs))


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
    ideal_us, px4_us, ratio = inner_loop_cost()
    generic = max(bench_world(1, 1.0, "px4", generic=True)[0] for _ in range(3))
    print(f"per vehicle-step, 1 vehicle (CPU time, interleaved): ideal {ideal_us:.2f} us, PX4's own inner loop "
          f"{px4_us:.2f} us ({ratio:.2f}x the ideal's); PX4's generic path {1e6 / generic:.2f} us (wall)")
    tel = max(bench_telemetry(2000) for _ in range(3))
    print(f"telemetry packing:      {tel:10.0f} samples/s  ({1e6 / tel:.0f} us per 50 Hz sample)")


if __name__ == "__main__":
    main()

"""Arrival times, spreads and traces of a run, computed from its MAVLink logs alone.

Sources: the simulator's tlogs (`sitl_v{id}.tlog`: LOCAL_POSITION_NED of every tick, the ground truth without
weather; with weather the link carries the sensor model's estimate and `sitl_v{id}_truth.tlog` the truth, which
mission/analysis/report.py reads instead) or, for a flight without our simulator,
    the companions' vehicle-link tlogs; the
companions' monitor tlogs for K_r.
Arrival at radius R: `companion.arrival` (the first crossing below R after the start, interpolated), measured
from the mission start.
Time base: every trace is in mission time (UTC - the mission epoch, `Mission.epoch_utc_ms`), never a vehicle's
boot time: each vehicle's boot clock is mapped to UTC by the SYSTEM_TIME messages of its own log (the estimator
the companion uses, companion/clock.py), the companions' K_r frames are stamped in UTC already. A log without
SYSTEM_TIME (an autopilot without UTC, an old log) is read in its boot time, as before.

metrics.json (a documented interface, see README):
  protocol, law, clock, mission, uavs, start_s, radii_m, arrival_s {radius: {id: s | null}},
  spread_s {radius: s | null}, mean_arrival_s {radius: s | null}, final_altitude_m {id: m},
  sim_time_s, wall_time_s, arrived_all, failures [text], skipped_bytes,
  lockstep_timeouts {simulator: n, peer_wait: n} (bounded lockstep waits that fired; 0 in a reproducible run),
  peers_lost [{peer, by, lost_s, back_s | null}] (a companion `by` saw peer `peer`'s distance go stale, s after
  the start; from the monitor logs' "peer_lost"/"peer_back" NAMED_VALUE_FLOATs),
  min_separation {m, t_s, uavs}, and when the companions' distances are estimates (sensor errors or a distance
  filter) estimates {arrival_s, spread_s}: the same arrivals from each companion's own distance (the "rho" its
  monitor tlog records), beside the truth's.
  The inner loop, over the flight (`flight_window`: the mission start to the last arrival at the smallest
  radius, or to the end of the samples if no UAV arrived): attitude_error_rms_deg {id: deg | null} (the
  angle between the setpoint flown, ATTITUDE_TARGET, and the true attitude, ATTITUDE of the truth log or of the
  exact link, RMS over the samples of both), max_tilt_deg {id: deg | null} (the largest true tilt), hover_thrust
  {id: {"vehicle": v | null, "companion": c | null}} (the vehicle's true hover command at the end of the flight:
  its inner loop's record, else the MPC_THR_HOVER / MOT_THST_HOVER it last reported; the companion's estimate: the
  "hover" NAMED_VALUE_FLOAT of its monitor link, if it sends one), and with an autopilot's own inner loop
  (the truth log's DEBUG_VECT "motors": rate-loop steps with a motor at 0 or 1, rate-loop steps, true hover)
  motor_saturation_fraction {id: share of the rate-loop steps over the flight with a motor at 0 or 1}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.arrival import first_crossing
from companion.clock import SIM_EPOCH_UTC_MS, ClockEstimator, unwrap_ms
from companion.frames import euler_from_quat, ned_to_nwu, quat_from_euler
from companion.link.codec import MAV, Codec
from companion.link.texts import LOCKSTEP_TIMEOUT_TEXT, PEER_WAIT_TIMEOUT_TEXT
from companion.link.tlog import read_tlog

WIND_NAME = "wind_ned"  # the truth log's DEBUG_VECT (simlink/endpoint/telemetry.py WIND_NAME; tests keep them equal)
MOTORS_NAME = "motors"  # the truth log's inner-loop record (simlink/endpoint/vehicle.py MOTORS_NAME; tests keep them)
HOVER_NAME = "hover"  # a companion's hover-thrust estimate on its monitor link (NAMED_VALUE_FLOAT), when it sends one
HOVER_PARAMS = ("MPC_THR_HOVER", "MOT_THST_HOVER")  # what a vehicle reports its hover command as (PARAM_VALUE)
TILT_LIMIT_RAD = math.radians(30.0)  # the reference parameter set's per-angle clip


def tilt_deg(roll_rad: float, pitch_rad: float) -> float:
    """Angle between the body z axis and the vertical."""
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad)))))


@dataclass
class Trace:
    """One UAV's samples: times (mission s), positions (paper frame), distance to goal, and its gain."""

    t_s: list[float] = field(default_factory=list)
    pos_m: list[tuple[float, float, float]] = field(default_factory=list)
    rho_m: list[float] = field(default_factory=list)
    kr_t_s: list[float] = field(default_factory=list)
    kr: list[float] = field(default_factory=list)
    tilt_t_s: list[float] = field(default_factory=list)
    tilt_deg: list[float] = field(default_factory=list)  # measured tilt from the vertical
    limit_t_s: list[float] = field(default_factory=list)
    at_limit: list[bool] = field(default_factory=list)  # commanded roll or pitch at the tilt clip
    simulator_timeouts: int = 0  # lockstep barrier stepped without this vehicle's setpoint
    utc_minus_boot_us: int | None = None  # the vehicle's boot clock against UTC (its log's SYSTEM_TIME)
    peer_wait_timeouts: int = 0  # this companion's bounded wait for its peers' distances expired
    peer_events: list[tuple[float, str, int]] = field(default_factory=list)  # (mission s, "lost"|"back", peer id)
    est_t_s: list[float] = field(default_factory=list)  # the companion's own distance to the goal (its estimate)
    est_rho_m: list[float] = field(default_factory=list)
    wind_t_s: list[float] = field(default_factory=list)  # the wind at the vehicle (the truth log's DEBUG_VECT)
    wind_ned_mps: list[tuple[float, float, float]] = field(default_factory=list)
    att_rpy: list[tuple[float, float, float]] = field(default_factory=list)  # roll, pitch, yaw (NED) at tilt_t_s
    sp_q: list[tuple[float, float, float, float]] = field(default_factory=list)  # setpoint quaternion at limit_t_s
    motor_t_s: list[float] = field(default_factory=list)  # the inner loop's record (truth log's DEBUG_VECT "motors")
    motor: list[tuple[float, float, float]] = field(default_factory=list)  # (saturated steps, steps, true hover)
    hover_param: float | None = None  # the hover command the vehicle last reported (PARAM_VALUE)
    hover_companion: float | None = None  # the companion's estimate (its monitor link's "hover")


PEER_EVENTS = {"peer_lost": "lost", "peer_back": "back"}  # the monitor link's names (companion.autopilot)


def note_peer_event(trace: Trace, name: str, stamp_ms: int, value: float) -> bool:
    """Record a companion's peer lost/back event (a monitor NAMED_VALUE_FLOAT); False if `name` is not one."""
    kind = PEER_EVENTS.get(name)
    if kind is None:
        return False
    trace.peer_events.append((stamp_ms / 1000.0, kind, int(value)))
    return True


def peers_lost(traces: dict[int, Trace], start_s: float) -> list[dict]:
    """Every silence of a peer as its observers saw it: lost at, back at (null: never back), s after the start."""
    out: list[dict] = []
    for by, tr in sorted(traces.items()):
        open_at: dict[int, dict] = {}
        for t_s, kind, peer in tr.peer_events:
            if kind == "lost" and peer not in open_at:
                open_at[peer] = {"peer": peer, "by": by, "lost_s": round(t_s - start_s, 3), "back_s": None}
                out.append(open_at[peer])
            elif kind == "back" and peer in open_at:
                open_at.pop(peer)["back_s"] = round(t_s - start_s, 3)
    return sorted(out, key=lambda e: (e["lost_s"], e["peer"], e["by"]))


def peer_silence_text(e: dict) -> str:
    """"peer 2 lost at 8.1 s, back at 9.3 s (seen by 1)": one entry of `peers_lost`, as the table and the
    progress line say it."""
    back = "never back" if e["back_s"] is None else f"back at {e['back_s']:.1f} s"
    return f"peer {e['peer']} lost at {e['lost_s']:.1f} s, {back} (seen by {e['by']})"


def radius_key(r: float) -> str:
    """Radius as the JSON key, e.g. 0.1 -> "0.1"."""
    return f"{float(r):g}"


Records = list[tuple[int, bytes]]  # (tlog stamp us, raw frame)


def read_positions(path: Path, system_id: int, goal_xy_m: tuple[float, float], trace: Trace,
                   epoch_utc_ms: int = SIM_EPOCH_UTC_MS) -> int:
    """Append the LOCAL_POSITION_NED samples of `system_id` from a tlog (one per distinct stamp, mission time);
    returns the unreadable bytes skipped."""
    records, skipped = read_tlog(path)
    add_positions(records, system_id, goal_xy_m, trace, epoch_utc_ms)
    return skipped


def add_positions(records: Records, system_id: int, goal_xy_m: tuple[float, float], trace: Trace,
                  epoch_utc_ms: int = SIM_EPOCH_UTC_MS, utc_minus_boot_us: int | None = None) -> None:
    """Append `system_id`'s positions, measured tilt, tilt-limit flags, simulator lockstep timeouts and (a truth
    log) the wind from tlog records (one sample per distinct stamp), in mission time: the boot clock mapped by the
    log's own SYSTEM_TIME, else by `utc_minus_boot_us` (a truth log: its link log's), else boot time as it is (the
    wind's DEBUG_VECT carries simulation time, mission time already)."""
    codec = Codec(255, 0)
    clock = ClockEstimator(window=1 << 30)  # one mapping for the whole log (steps restart it: the newest wins)
    marks = (len(trace.t_s), len(trace.tilt_t_s), len(trace.limit_t_s))
    last_ms = None
    last_att_ms = last_tgt_ms = -1
    for _, frame in records:
        for m in codec.parse(frame):
            mid = m.get_msgId()
            if m.get_srcSystem() != system_id:
                continue
            if mid == MAV.MAVLINK_MSG_ID_STATUSTEXT:
                trace.simulator_timeouts += _text(m).startswith(LOCKSTEP_TIMEOUT_TEXT)
                continue
            if mid == MAV.MAVLINK_MSG_ID_SYSTEM_TIME and m.get_srcComponent() == 1:
                clock.on_system_time(int(m.time_unix_usec), int(m.time_boot_ms))
                continue
            if mid == MAV.MAVLINK_MSG_ID_ATTITUDE and m.time_boot_ms > last_att_ms:
                last_att_ms = m.time_boot_ms
                trace.tilt_t_s.append(m.time_boot_ms / 1000.0)
                trace.tilt_deg.append(tilt_deg(m.roll, m.pitch))
                trace.att_rpy.append((m.roll, m.pitch, m.yaw))
                continue
            if mid == MAV.MAVLINK_MSG_ID_DEBUG_VECT:
                name, t_s = _name(m), m.time_usec / 1e6
                if name == WIND_NAME and (not trace.wind_t_s or t_s > trace.wind_t_s[-1]):
                    trace.wind_t_s.append(t_s)
                    trace.wind_ned_mps.append((m.x, m.y, m.z))
                elif name == MOTORS_NAME and (not trace.motor_t_s or t_s > trace.motor_t_s[-1]):
                    trace.motor_t_s.append(t_s)
                    trace.motor.append((m.x, m.y, m.z))
                continue
            if mid == MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET and m.time_boot_ms > last_tgt_ms:
                last_tgt_ms = m.time_boot_ms
                roll, pitch, _ = euler_from_quat(m.q)
                trace.limit_t_s.append(m.time_boot_ms / 1000.0)
                trace.at_limit.append(max(abs(roll), abs(pitch)) >= TILT_LIMIT_RAD - 1e-4)
                trace.sp_q.append(tuple(m.q))
                continue
            if mid == MAV.MAVLINK_MSG_ID_PARAM_VALUE:
                if _param_name(m) in HOVER_PARAMS:
                    trace.hover_param = float(m.param_value)
                continue
            if mid != MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                continue
            if last_ms is not None and m.time_boot_ms <= last_ms:
                continue
            last_ms = m.time_boot_ms
            p = ned_to_nwu(m.x, m.y, m.z)
            trace.t_s.append(m.time_boot_ms / 1000.0)
            trace.pos_m.append(p)
            trace.rho_m.append(math.hypot(p[0] - goal_xy_m[0], p[1] - goal_xy_m[1]))
    if clock.utc_minus_boot_us is not None:
        trace.utc_minus_boot_us = clock.utc_minus_boot_us
    off_us = trace.utc_minus_boot_us if trace.utc_minus_boot_us is not None else utc_minus_boot_us
    if off_us is not None:
        shift_ms = (off_us + 500) // 1000 - epoch_utc_ms  # boot ms -> mission ms, in integers (exact)
        for times, start in zip((trace.t_s, trace.tilt_t_s, trace.limit_t_s), marks, strict=True):
            times[start:] = [(round(t * 1000) + shift_ms) / 1000.0 for t in times[start:]]


def read_gains(path: Path, system_id: int, trace: Trace, epoch_utc_ms: int = SIM_EPOCH_UTC_MS) -> int:
    """Append the K_r samples that companion `system_id` recorded in a monitor tlog; returns the unreadable bytes
    skipped."""
    records, skipped = read_tlog(path)
    add_gains(records, system_id, trace, epoch_utc_ms)
    return skipped


def add_gains(records: Records, system_id: int, trace: Trace, epoch_utc_ms: int = SIM_EPOCH_UTC_MS) -> None:
    """Append the K_r samples ('kr' NAMED_VALUE_FLOAT) and the companion's own distances ('rho', one per distinct
    stamp) of companion `system_id` from tlog records, in mission time (the companion stamps them in UTC), and
    count its expired peer waits."""
    codec = Codec(255, 0)
    for _, frame in records:
        for m in codec.parse(frame):
            if m.get_msgId() == MAV.MAVLINK_MSG_ID_STATUSTEXT and m.get_srcSystem() == system_id:
                trace.peer_wait_timeouts += PEER_WAIT_TIMEOUT_TEXT in _text(m)
                continue
            if m.get_msgId() != MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT or m.get_srcSystem() != system_id:
                continue
            name = _name(m)
            t_ms = unwrap_ms(m.time_boot_ms, epoch_utc_ms) - epoch_utc_ms  # stamped in UTC: mission time
            if name == "kr":
                trace.kr_t_s.append(t_ms / 1000.0)
                trace.kr.append(float(m.value))
            elif name == "rho":
                add_estimate(trace, t_ms, float(m.value))
            elif name == HOVER_NAME:
                trace.hover_companion = float(m.value)
            else:
                note_peer_event(trace, name, t_ms, m.value)


def add_estimate(trace: Trace, t_ms: int, rho_m: float) -> None:
    """One of the companion's own distances, kept if newer than the last (a wall-paced repeat at t = 0 is not)."""
    t_s = t_ms / 1000.0
    if not trace.est_t_s or t_s > trace.est_t_s[-1]:
        trace.est_t_s.append(t_s)
        trace.est_rho_m.append(rho_m)


def _text(m: Any) -> str:
    """A STATUSTEXT's text as str."""
    t = m.text
    return t.decode("ascii", "replace") if isinstance(t, bytes) else str(t)


def _name(m: Any) -> str:
    """A NAMED_VALUE_FLOAT's name as str, without its NUL padding."""
    n = m.name
    return (n.decode("ascii", "replace") if isinstance(n, bytes) else str(n)).rstrip("\x00")


def _param_name(m: Any) -> str:
    """A PARAM_VALUE's param_id as str."""
    n = m.param_id
    return (n.decode("ascii", "replace") if isinstance(n, bytes) else str(n)).rstrip("\x00").strip()


def arrivals(series: dict[int, tuple[list[float], list[float]]], radii_m: tuple[float, ...], start_s: float
             ) -> tuple[dict[str, dict[str, float | None]], dict[str, float | None], dict[str, float | None]]:
    """Arrival of each UAV at each radius from its (times, distances) after the start, and per radius the
    spread and mean (None unless every UAV arrived)."""
    arrival: dict[str, dict[str, float | None]] = {}
    spread: dict[str, float | None] = {}
    mean: dict[str, float | None] = {}
    for r in radii_m:
        key = radius_key(r)
        arr = {}
        for vid, (t_s, rho_m) in sorted(series.items()):
            t = first_crossing(t_s, rho_m, r, start_s)
            arr[str(vid)] = None if t is None else t - start_s
        arrival[key] = arr
        vals = [v for v in arr.values() if v is not None]
        complete = len(vals) == len(arr) and vals
        spread[key] = (max(vals) - min(vals)) if complete else None
        mean[key] = (sum(vals) / len(vals)) if complete else None
    return arrival, spread, mean


def compute(traces: dict[int, Trace], *, start_s: float, radii_m: tuple[float, ...], protocol: bool, law: str,
            clock: str, mission: str, altitudes_m: dict[int, float] | None = None,
            wall_time_s: float | None = None, failures: list[str] | None = None, skipped_bytes: int = 0,
            estimates: bool = False) -> dict:
    """The metrics dictionary written as metrics.json; `estimates`: the companions' distances are estimates
    (sensor errors or a filter), so their own arrivals are reported beside the truth's."""
    arrival, spread, mean = arrivals({v: (tr.t_s, tr.rho_m) for v, tr in traces.items()}, radii_m, start_s)
    sim_end = max((tr.t_s[-1] for tr in traces.values() if tr.t_s), default=start_s)
    smallest = radius_key(min(radii_m))
    return {
        "mission": mission,
        "protocol": protocol,
        "law": law,
        "clock": clock,
        "uavs": sorted(traces),
        "start_s": start_s,
        "radii_m": list(radii_m),
        "arrival_s": arrival,
        "spread_s": spread,
        "mean_arrival_s": mean,
        "final_altitude_m": {str(v): (tr.pos_m[-1][2] if tr.pos_m else None) for v, tr in sorted(traces.items())},
        "assigned_altitude_m": {str(k): v for k, v in (altitudes_m or {}).items()},
        "arrived_all": spread[smallest] is not None,
        "peak_tilt_deg": {str(v): _peak(tr, start_s) for v, tr in sorted(traces.items())},
        "time_at_tilt_limit_s": {str(v): _at_limit(tr, start_s) for v, tr in sorted(traces.items())},
        "sim_time_s": max(0.0, sim_end - start_s),
        "wall_time_s": wall_time_s,
        "failures": failures or [],
        "skipped_bytes": skipped_bytes,
        # bounded lockstep waits that fired: a run with any is not the reproducible lockstep run
        "lockstep_timeouts": {"simulator": sum(tr.simulator_timeouts for tr in traces.values()),
                              "peer_wait": sum(tr.peer_wait_timeouts for tr in traces.values())},
        "min_separation": min_separation(traces, start_s),
        "peers_lost": peers_lost(traces, start_s),
    } | ({"estimates": _estimates(traces, radii_m, start_s)} if estimates else {}) | inner_loop_metrics(
        traces, flight_window(arrival[smallest], start_s, sim_end))


def flight_window(arrival: dict[str, float | None], start_s: float, end_s: float) -> tuple[float, float]:
    """[from, to] of the inner-loop metrics (mission time): the start to the last UAV's arrival at the smallest
    radius among those that arrived (where every run of a mission ends the same: the stack stops some ticks later
    than batch, a race by design), or to the end of the samples if none arrived."""
    times = [t for t in arrival.values() if t is not None]
    if times:
        return start_s, start_s + max(times)
    return start_s, end_s


def attitude_error_deg(q_true: tuple[float, float, float, float], q_sp: tuple[float, float, float, float]) -> float:
    """The rotation angle between two attitude quaternions [deg] (either sign of either)."""
    d = abs(q_true[0] * q_sp[0] + q_true[1] * q_sp[1] + q_true[2] * q_sp[2] + q_true[3] * q_sp[3])
    n = math.sqrt((q_true[0] ** 2 + q_true[1] ** 2 + q_true[2] ** 2 + q_true[3] ** 2)
                  * (q_sp[0] ** 2 + q_sp[1] ** 2 + q_sp[2] ** 2 + q_sp[3] ** 2))
    return math.degrees(2.0 * math.acos(min(1.0, d / n)))


def _attitude_error_rms(tr: Trace, window: tuple[float, float]) -> float | None:
    """RMS of the setpoint's angle from the true attitude over the samples of both in the window."""
    lo, hi = window
    sp = {round(t * 1000): q for t, q in zip(tr.limit_t_s, tr.sp_q) if lo <= t <= hi}
    errs = [attitude_error_deg(quat_from_euler(*rpy), sp[ms]) for t, rpy in zip(tr.tilt_t_s, tr.att_rpy)
            if (ms := round(t * 1000)) in sp]
    return math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else None


def _max_tilt(tr: Trace, window: tuple[float, float]) -> float | None:
    vals = [d for t, d in zip(tr.tilt_t_s, tr.tilt_deg) if window[0] <= t <= window[1]]
    return max(vals) if vals else None


def _saturation(tr: Trace, window: tuple[float, float]) -> float | None:
    """The share of the rate-loop steps in the window with a motor at 0 or 1, from the cumulative counters of
    the records at (or just before) its ends."""
    lo, hi = window
    first = last = None
    for t, rec in zip(tr.motor_t_s, tr.motor):
        if t <= lo or first is None:
            first = rec
        if t <= hi:
            last = rec
    if first is None or last is None or last[1] <= first[1]:
        return None
    return (last[0] - first[0]) / (last[1] - first[1])


def _hover(tr: Trace) -> dict[str, float | None]:
    vehicle = tr.motor[-1][2] if tr.motor else tr.hover_param
    rnd = lambda x: None if x is None else round(x, 4)  # noqa: E731 (float32 on the wire: 4 decimals)
    return {"vehicle": rnd(vehicle), "companion": rnd(tr.hover_companion)}


def inner_loop_metrics(traces: dict[int, Trace], window: tuple[float, float]) -> dict:
    """What the inner loop did over the flight (the module docstring); motor_saturation_fraction only when some
    vehicle flies an autopilot's own inner loop (its records are in the truth log)."""
    ids = sorted(traces)
    out: dict[str, Any] = {
        "attitude_error_rms_deg": {str(v): _attitude_error_rms(traces[v], window) for v in ids},
        "max_tilt_deg": {str(v): _max_tilt(traces[v], window) for v in ids},
        "hover_thrust": {str(v): _hover(traces[v]) for v in ids},
    }
    if any(traces[v].motor for v in ids):
        out["motor_saturation_fraction"] = {str(v): _saturation(traces[v], window) for v in ids}
    return out


def _estimates(traces: dict[int, Trace], radii_m: tuple[float, ...], start_s: float) -> dict:
    """The arrivals and spreads each companion's own distance gives (what it believed, not what happened)."""
    arrival, spread, _ = arrivals({v: (tr.est_t_s, tr.est_rho_m) for v, tr in traces.items()}, radii_m, start_s)
    return {"arrival_s": arrival, "spread_s": spread}


def separation_series(traces: dict[int, Trace], start_s: float) -> list[tuple[float, float, int, int]]:
    """(t_s after the start, smallest 3-D distance between any two UAVs, that pair) at every instant sampled for
    all of them from the start on, in time order; empty with fewer than two UAVs."""
    ids = sorted(traces)
    if len(ids) < 2:
        return []
    by_ms = [{round(t * 1000): p for t, p in zip(traces[i].t_s, traces[i].pos_m) if t >= start_s} for i in ids]
    out = []
    for ms in sorted(set(by_ms[0]).intersection(*by_ms[1:])):
        best: tuple[float, int, int] | None = None
        for a in range(len(ids)):
            pa = by_ms[a][ms]
            for b in range(a + 1, len(ids)):
                d = math.dist(pa, by_ms[b][ms])
                if best is None or d < best[0]:
                    best = (d, ids[a], ids[b])
        assert best is not None
        out.append((ms / 1000.0 - start_s, *best))
    return out


def min_separation(traces: dict[int, Trace], start_s: float) -> dict | None:
    """The smallest 3-D distance between any two UAVs from the start on (every UAV converges to one point:
    this is the safety number), over the instants sampled for all of them: {"m", "t_s" (after the start),
    "uavs": [a, b]} (the earliest instant of a tie); None with fewer than two UAVs."""
    series = separation_series(traces, start_s)
    if not series:
        return None
    t_s, d, a, b = min(series, key=lambda x: x[1])  # min keeps the first of equal values: the earliest
    return {"m": d, "t_s": t_s, "uavs": [a, b]}


def _peak(tr: Trace, start_s: float) -> float | None:
    """The largest measured tilt after the start."""
    vals = [d for t, d in zip(tr.tilt_t_s, tr.tilt_deg) if t >= start_s]
    return max(vals) if vals else None


def _at_limit(tr: Trace, start_s: float) -> float | None:
    """Time the commanded roll or pitch sat at the clip (sample-and-hold over the setpoint samples)."""
    if len(tr.limit_t_s) < 2:
        return None
    total = 0.0
    for k in range(len(tr.limit_t_s) - 1):
        if tr.at_limit[k] and tr.limit_t_s[k] >= start_s:
            total += tr.limit_t_s[k + 1] - tr.limit_t_s[k]
    return total


def table(metrics: dict) -> str:
    """The human results table: arrival of each UAV at each radius, and the spread."""
    radii = [radius_key(r) for r in metrics["radii_m"]]
    head = "protocol" if metrics["protocol"] else "no protocol"
    lines = [f"{metrics['mission']} ({head}, law {metrics['law']}, {metrics['clock']})",
             "  UAV " + "".join(f"{'t(rho<' + r + ' m) [s]':>18}" for r in radii)]
    lines += _arrival_rows(metrics["uavs"], radii, metrics["arrival_s"], metrics["spread_s"])
    est = metrics.get("estimates")
    if est:
        lines.append("as each companion estimated it (its own distance):")
        lines += _arrival_rows(metrics["uavs"], radii, est["arrival_s"], est["spread_s"])
    sep = metrics.get("min_separation")
    if sep:
        a, b = sep["uavs"]
        lines.append(f"min separation {sep['m']:.3f} m (UAVs {a} and {b}, t={sep['t_s']:.2f} s)")
    lines += [peer_silence_text(e) for e in metrics.get("peers_lost", [])]
    if "motor_saturation_fraction" in metrics:
        lines.append(inner_loop_line(metrics))
    if metrics.get("wall_time_s") is not None:
        lines.append(f"sim {metrics['sim_time_s']:.1f} s in {metrics['wall_time_s']:.1f} s wall")
    for f in metrics.get("failures", []):
        lines.append(f"FAILURE: {f}")
    return "\n".join(lines)


def inner_loop_line(metrics: dict) -> str:
    """One line of the inner loop's numbers over the flight, the worst UAV of each: "inner loop: attitude error rms
    0.84 deg (UAV 1), max tilt 40.8 deg (UAV 2), motor saturation 0.27 % (UAV 1), hover 0.653 (companion -)"."""
    def worst(key: str) -> tuple[Any, str] | None:
        vals = [(v, k) for k, v in metrics.get(key, {}).items() if v is not None]
        return max(vals, key=lambda x: x[0]) if vals else None

    parts = []
    for key, label, fmt in (("attitude_error_rms_deg", "attitude error rms", "{:.2f} deg"),
                            ("max_tilt_deg", "max tilt", "{:.1f} deg"),
                            ("motor_saturation_fraction", "motor saturation", "{:.2%}")):
        w = worst(key)
        parts.append(f"{label} " + ("-" if w is None else fmt.format(w[0]).replace("%", " %") + f" (UAV {w[1]})"))
    hovers = metrics.get("hover_thrust", {}).values()
    def show(side: str) -> str:  # each distinct value, to 3 decimals
        vals = sorted({f"{h[side]:.3f}" for h in hovers if h[side] is not None})
        return "/".join(vals) if vals else "-"

    parts.append(f"hover {show('vehicle')} (companion {show('companion')})")
    return "inner loop: " + ", ".join(parts)


def _arrival_rows(uavs: list[int], radii: list[str], arrival: dict, spread: dict) -> list[str]:
    """One row per UAV (its arrival at each radius) and the spread row."""
    lines = []
    for vid in uavs:
        cells = []
        for r in radii:
            t = arrival[r][str(vid)]
            cells.append(f"{'-' if t is None else f'{t:.3f}':>18}")
        lines.append(f"  {vid:>3} " + "".join(cells))
    cells = []
    for r in radii:
        s = spread[r]
        cells.append(f"{'-' if s is None else f'{s * 1000:.1f} ms':>18}")
    lines.append("spread " + "".join(cells)[1:])
    return lines


def spread_line(with_p: dict, without_p: dict) -> str:
    """One line comparing the protocol run against the no-protocol baseline at the smallest radius."""
    key = radius_key(min(with_p["radii_m"]))
    a, b = with_p["spread_s"][key], without_p["spread_s"][key]
    fmt = lambda s: "-" if s is None else f"{s * 1000:.1f} ms"  # noqa: E731
    ratio = f" ({b / a:.0f}x smaller)" if a and b and math.isfinite(b / a) else ""
    return f"spread at {key} m: protocol {fmt(a)} vs no protocol {fmt(b)}{ratio}"

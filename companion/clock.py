"""One clock across vehicles: the autopilot's boot clock against UTC, from standard MAVLink only. Pure.

Every autopilot stamps its telemetry with its own `time_boot_ms`, which on a fleet differs from vehicle to vehicle.
The companion maps it to UTC (`ClockEstimator.boot_to_utc_us`), so the stamps it puts on its distances, the
aging of its peers' values and the mission start mean the same instant on every UAV. Two standard sources:

- SYSTEM_TIME (#2), sent by the autopilot (PX4: 1 Hz): `time_unix_usec` (its UTC, from GPS; 0 = unknown) and
  `time_boot_ms` sampled together. PX4 truncates the boot time to the millisecond, so one sample bounds the
  offset UTC - boot to (u - 1000 us, u] with u = time_unix_usec - 1000 time_boot_ms; the estimator intersects
  the bounds of the last `window` samples and uses the upper end (exact when the boot clock sits on a whole
  millisecond when sampled, as in our simulator; otherwise off by at most the intersection's width, < 1 ms).
  Bounds that no longer intersect (the autopilot's UTC stepped: GPS fix, a restart) restart the window.
- TIMESYNC (#111, v2), exchanged with the autopilot: we send tc1 = 0, ts1 = our clock [ns]; it answers tc1 =
  its boot clock [ns], ts1 echoed, targets = our ids. With `now` our clock at the answer, rtt = now - ts1 and
  the offset ours - its = (ts1 + now) / 2 - tc1, wrong by at most rtt / 2 whatever the asymmetry of the two
  ways. Answers with rtt above `max_rtt_ns` (10 ms, PX4's and mavros' bound) are rejected; of the accepted ones
  in the last `window` the one with the smallest round trip is used (NTP's clock filter): the estimate's error
  is at most that rtt / 2 (+ the clocks' drift over the window, ~20 ppm x 1.6 s = 32 us at 10 Hz).

Which one gives UTC: SYSTEM_TIME whenever the autopilot reports a UTC (the fleet's common reference, GPS time);
TIMESYNC with our own clock taken as UTC (a companion disciplined by NTP/chrony/PPS) only once the autopilot has
said it has none (time_unix_usec = 0) or answered none of `SYSTEM_TIME_REQUESTS` MAV_CMD_REQUEST_MESSAGE for it
(1 s apart; ArduPilot streams no SYSTEM_TIME by default). Until then nothing is stamped: in lockstep our clock
is the wall, unrelated to the vehicle's. Both estimates are kept and logged; their difference is the companion
clock's disagreement with the autopilot's UTC.

Wire stamps: MAVLink's `time_boot_ms` fields are 32-bit milliseconds; UTC milliseconds (~1.8e12) are carried
modulo 2^32 (49.7 days) and unwrapped by the receiver against its own UTC (`unwrap_ms`): unambiguous while
sender and receiver agree within 24.8 days.

Start rule "every peer ready, plus S" (`ReadyStart`), agreed with no wire content beyond the distance frames:
a companion in that mode publishes its distance to its peers only once its vehicle is armed and holding at its
start (READY). So the oldest stamp a receiver holds from peer j *is* j's ready instant in UTC, the same number
on every receiver; each computes start = max(own ready, every peer's ready) + S, the same instant everywhere.
A receiver that lost j's first k distances sees j ready k control periods late and starts that much later
(bounded, counted by nobody: the consensus law absorbs a start skew of a few ticks); a peer never heard keeps
everyone waiting (the mission's time limit ends the run).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.link.codec import MAV, MAVLinkMessage, TimesyncV2

WIRE_MS = 1 << 32  # a 32-bit millisecond stamp wraps after 49.7 days
TIMESYNC_MAX_RTT_NS = 10_000_000  # PX4 Timesync.hpp / mavros sys_time.cpp: longer round trips are dropped
FILTER_WINDOW = 16  # samples kept by each filter (1.6 s of TIMESYNC at 10 Hz, 16 s of SYSTEM_TIME at 1 Hz)
BOOT_MS_QUANTUM_US = 1000  # time_boot_ms truncates the boot clock to the millisecond
SYSTEM_TIME_REQUESTS = 5  # unanswered requests for SYSTEM_TIME before our own clock is taken as UTC
SIM_EPOCH_UTC_MS = 1_767_225_600_000  # 2026-01-01T00:00:00Z: mission time 0 of a simulated lockstep mission
# (simlink.config.LOCKSTEP_EPOCH_UTC_US says the same for the simulator; tests/test_clock.py keeps them equal)


def wire_ms(utc_ms: int) -> int:
    """A UTC millisecond stamp as a 32-bit time_boot_ms field."""
    return utc_ms % WIRE_MS


def unwrap_ms(stamp_ms: int, near_ms: int) -> int:
    """The millisecond instant congruent to the 32-bit `stamp_ms` that lies nearest `near_ms`."""
    return near_ms + (stamp_ms - near_ms + WIRE_MS // 2) % WIRE_MS - WIRE_MS // 2


@dataclass(frozen=True)
class TimesyncSample:
    """One accepted TIMESYNC answer: our clock minus the autopilot's [ns], the round trip [ns], when (ours)."""

    offset_ns: int
    rtt_ns: int
    at_ns: int


@dataclass
class ClockEstimator:
    """The autopilot's boot clock against UTC (SYSTEM_TIME) and against our clock (TIMESYNC)."""

    max_rtt_ns: int = TIMESYNC_MAX_RTT_NS
    window: int = FILTER_WINDOW
    jitter_us: int = 100  # tolerated disagreement of SYSTEM_TIME bounds before the window restarts
    timesync: deque[TimesyncSample] = field(default_factory=deque)
    system_time: deque[int] = field(default_factory=deque)  # upper bounds u = unix_us - 1000 boot_ms
    rejected: dict[str, int] = field(default_factory=dict)
    timesync_utc: bool = False  # the autopilot has no UTC: our clock (via TIMESYNC) is the reference

    def reset(self) -> None:
        """Forget everything (the autopilot restarted: its boot clock began again)."""
        self.timesync.clear()
        self.system_time.clear()

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return False

    # ---------------------------------------------------------------- TIMESYNC
    def on_timesync(self, tc1_ns: int, ts1_ns: int, now_ns: int) -> bool:
        """An answer to one of our requests (tc1 = its clock, ts1 = ours echoed) received at our `now_ns`;
        True if accepted."""
        rtt = now_ns - ts1_ns
        if tc1_ns <= 0 or rtt < 0:
            return self._reject("timesync_not_ours")
        if rtt > self.max_rtt_ns:
            return self._reject("timesync_slow")
        self.timesync.append(TimesyncSample((ts1_ns + now_ns) // 2 - tc1_ns, rtt, now_ns))
        while len(self.timesync) > self.window:
            self.timesync.popleft()
        return True

    def best_timesync(self) -> TimesyncSample | None:
        """The accepted answer with the smallest round trip in the window (its error is at most rtt / 2)."""
        return min(self.timesync, key=lambda s: (s.rtt_ns, -s.at_ns)) if self.timesync else None

    @property
    def local_minus_boot_ns(self) -> int | None:
        """Our clock minus the autopilot's boot clock [ns], from TIMESYNC; None before an accepted answer."""
        best = self.best_timesync()
        return None if best is None else best.offset_ns

    # ------------------------------------------------------------- SYSTEM_TIME
    def on_system_time(self, time_unix_usec: int, time_boot_ms: int) -> bool:
        """One SYSTEM_TIME of the autopilot; True if it carried a UTC (0 = the autopilot has none)."""
        if time_unix_usec <= 0:
            self.timesync_utc = True
            return self._reject("system_time_no_utc")
        u = time_unix_usec - BOOT_MS_QUANTUM_US * time_boot_ms
        st = self.system_time
        if st and (max(max(st), u) - BOOT_MS_QUANTUM_US >= min(min(st), u) + self.jitter_us):
            st.clear()  # the bounds no longer intersect: its UTC (or boot clock) stepped
            self._reject("system_time_step")
        st.append(u)
        while len(st) > self.window:
            st.popleft()
        return True

    @property
    def utc_minus_boot_us(self) -> int | None:
        """UTC minus the autopilot's boot clock [us], from SYSTEM_TIME (the upper end of the bounds)."""
        return min(self.system_time) if self.system_time else None

    @property
    def system_time_width_us(self) -> int | None:
        """Width of the SYSTEM_TIME bounds' intersection: how far below the estimate the truth may lie."""
        st = self.system_time
        return None if not st else max(0, min(st) - (max(st) - BOOT_MS_QUANTUM_US))

    # ------------------------------------------------------------------- UTC
    @property
    def source(self) -> str | None:
        """Where UTC comes from: "system_time", "timesync" (our clock taken as UTC) or None (not yet)."""
        if self.system_time:
            return "system_time"
        return "timesync" if self.timesync and self.timesync_utc else None

    @property
    def boot_to_utc_us(self) -> int | None:
        """What to add to the autopilot's boot time to get UTC [us], None while unknown."""
        if self.system_time:
            return self.utc_minus_boot_us
        ns = self.local_minus_boot_ns
        return None if ns is None or not self.timesync_utc else ns // 1000

    @property
    def boot_to_utc_ms(self) -> int | None:
        """`boot_to_utc_us` in whole milliseconds (the resolution of the stamps on the wire)."""
        us = self.boot_to_utc_us
        return None if us is None else (us + 500) // 1000


@dataclass
class ReadyStart:
    """The start rule "as soon as every peer is ready, plus `after_ms`" (module docstring): fixed once known."""

    peer_ids: frozenset[int]
    after_ms: int
    own_ready_ms: int | None = None
    first_ms: dict[int, int] = field(default_factory=dict)  # oldest stamp held from each peer: its ready instant
    start_ms: int | None = None

    def publish(self, utc_ms: int, ready_now: bool) -> bool:
        """Does our distance stamped `utc_ms` go to the peers? From our first one sent while READY (`ready_now`)
        on; that one's stamp is our ready instant (`note_own`, called here for each one sent)."""
        if not (ready_now or self.own_ready_ms is not None):
            return False
        self.note_own(utc_ms)
        return True

    def note_own(self, ready_ms: int) -> None:
        """Our vehicle is ready at UTC `ready_ms` (the stamp of our first distance sent to the peers)."""
        if self.own_ready_ms is None:
            self.own_ready_ms = ready_ms
        self._decide()

    def note_peer(self, peer_id: int, stamp_ms: int) -> None:
        """A distance of a peer, stamped `stamp_ms` (UTC, 32-bit on the wire): noted whether or not our own clock
        is known yet, so a peer that was ready before we knew UTC is not seen late."""
        if peer_id not in self.peer_ids:
            return
        held = self.first_ms.get(peer_id)
        t = stamp_ms if held is None else unwrap_ms(stamp_ms, held)
        if held is None or t < held:
            self.first_ms[peer_id] = t
        self._decide()

    def _decide(self) -> None:
        own = self.own_ready_ms
        if self.start_ms is None and own is not None and self.peer_ids <= set(self.first_ms):
            self.start_ms = max([own, *(unwrap_ms(t, own) for t in self.first_ms.values())]) + self.after_ms


@dataclass(frozen=True)
class TimeBase:
    """What the companion's configuration says about time: when the mission starts and how to sync."""

    epoch_utc_ms: int = SIM_EPOCH_UTC_MS  # UTC of mission time 0
    start_s: float = 2.0  # mission time of the start (unless `after_ready_s`)
    after_ready_s: float | None = None  # the start rule "every peer ready, plus this" instead
    timesync_period_s: float = 0.1  # TIMESYNC requests to the autopilot (PX4's and mavros' 10 Hz)
    boot_stamps: bool = False  # the old time base, for the tests that show it breaks: no UTC, boot time as is

    @property
    def start_utc_ms(self) -> int:
        """The absolute start instant (the default rule)."""
        return self.epoch_utc_ms + round(self.start_s * 1000)


class TimeKeeper:
    """The companion's side of the time base, I/O-free: the estimator fed from the vehicle link, TIMESYNC requests
    due on our clock, UTC of the vehicle's stamps, the start rule and the log of the estimates."""

    def __init__(self, base: TimeBase, vehicle_id: int, component_id: int, peer_ids: tuple[int, ...],
                 clock_utc: Callable[[], float] | None = None) -> None:
        self.base = base
        self.clock_utc = clock_utc  # our clock for TIMESYNC (UTC seconds, injected), else the shell's time
        self.ids = (vehicle_id, component_id)
        self.estimator = ClockEstimator()
        self.peer_ids = frozenset(peer_ids)
        self.ready = ReadyStart(self.peer_ids, round(base.after_ready_s * 1000)) \
            if base.after_ready_s is not None else None
        self._next_request_s = -float("inf")
        self._next_system_time_request_s = -float("inf")
        self.system_time_requests = 0

    def reset(self) -> None:
        """The vehicle restarted: its boot clock began again (the start rule's agreement stands)."""
        self.estimator.reset()
        self.system_time_requests = 0
        self._next_system_time_request_s = -float("inf")

    # --------------------------------------------------------------- inputs
    def on_vehicle_message(self, m: MAVLinkMessage, local_ns: int) -> MAVLinkMessage | None:
        """SYSTEM_TIME or TIMESYNC from our autopilot; returns our answer to its own TIMESYNC request, if any."""
        if m.get_msgId() == MAV.MAVLINK_MSG_ID_SYSTEM_TIME:
            self.estimator.on_system_time(int(m.time_unix_usec), int(m.time_boot_ms))
            return None
        if m.get_msgId() != MAV.MAVLINK_MSG_ID_TIMESYNC:
            return None
        target = (getattr(m, "target_system", 0), getattr(m, "target_component", 0))
        if m.tc1 == 0:  # its request (PX4 syncs to us too): answered as the protocol says
            return TimesyncV2(local_ns, m.ts1, m.get_srcSystem(), m.get_srcComponent())
        if target == self.ids or target == (0, 0):  # (0, 0): a v1 responder, which has no target fields
            self.estimator.on_timesync(int(m.tc1), int(m.ts1), local_ns)
        return None

    def local_ns(self, now_s: float) -> int:
        """Our clock for TIMESYNC [ns]: the injected UTC clock (the shell's wall UTC), else the shell's `now_s`."""
        return round((self.clock_utc() if self.clock_utc is not None else now_s) * 1e9)

    def on_clock_message(self, m: MAVLinkMessage, now_s: float) -> tuple[list[MAVLinkMessage], list[MAVLinkMessage]]:
        """SYSTEM_TIME or TIMESYNC from our autopilot at the shell's `now_s`: our answer to its TIMESYNC request
        (if any), and after a SYSTEM_TIME the estimates for the logs (`log_frames`)."""
        reply = self.on_vehicle_message(m, self.local_ns(now_s))
        system_time = m.get_msgId() == MAV.MAVLINK_MSG_ID_SYSTEM_TIME
        return [] if reply is None else [reply], (self.log_frames(int(m.time_boot_ms)) if system_time else [])

    def requests(self, now_s: float) -> list[MAVLinkMessage]:
        """What is due on our clock: the SYSTEM_TIME request, then the TIMESYNC request."""
        due = (self.system_time_request(now_s), self.request(now_s, self.local_ns(now_s)))
        return [m for m in due if m is not None]

    def request(self, now_s: float, local_ns: int) -> MAVLinkMessage | None:
        """A TIMESYNC request when one is due on our clock (`now_s`), stamped `local_ns`."""
        if now_s < self._next_request_s:
            return None
        self._next_request_s = now_s + self.base.timesync_period_s
        return TimesyncV2(0, local_ns, 0, 0)

    def system_time_request(self, now_s: float) -> MAVLinkMessage | None:
        """MAV_CMD_REQUEST_MESSAGE for SYSTEM_TIME, once a second while the autopilot's UTC is unknown (a vehicle
        that streams it at 1 Hz, or whose first one we missed, answers at once); after SYSTEM_TIME_REQUESTS
        unanswered ones our own clock is taken as UTC."""
        est = self.estimator
        if est.system_time or est.timesync_utc or self.base.boot_stamps or now_s < self._next_system_time_request_s:
            return None
        if self.system_time_requests >= SYSTEM_TIME_REQUESTS:
            est.timesync_utc = True
            return None
        self._next_system_time_request_s = now_s + 1.0
        self.system_time_requests += 1
        return MAV.MAVLink_command_long_message(self.ids[0], 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0,
                                                MAV.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)

    def next_request_s(self) -> float:
        """Our clock's next TIMESYNC or SYSTEM_TIME request."""
        st = self._next_system_time_request_s
        waiting = not (self.estimator.system_time or self.estimator.timesync_utc or self.base.boot_stamps)
        return min(self._next_request_s, st) if waiting else self._next_request_s

    # ----------------------------------------------------------------- time
    def utc_ms(self, boot_ms: int) -> int | None:
        """UTC [ms] of a vehicle stamp; None while unknown (or the stamp is, -1). The old time base: as is."""
        if boot_ms < 0:
            return None
        if self.base.boot_stamps:
            return boot_ms
        off = self.estimator.boot_to_utc_ms
        return None if off is None else boot_ms + off

    def start_ms(self) -> int | None:
        """The start instant on our time base (UTC), None while not agreed yet."""
        if self.base.boot_stamps:
            return round(self.base.start_s * 1000)
        if self.ready is not None:
            return self.ready.start_ms
        return self.base.start_utc_ms

    def due(self, boot_ms: int) -> bool:
        """The mission start has come at vehicle stamp `boot_ms`."""
        now, start = self.utc_ms(boot_ms), self.start_ms()
        return now is not None and start is not None and now >= start

    def log_frames(self, boot_ms: int) -> list[MAVLinkMessage]:
        """The estimates for the logs (sent on the monitor link once per SYSTEM_TIME): SYSTEM_TIME of the tick as
        we map it (time_unix_usec = boot + our offset; a standard reader sees our UTC), and NAMED_VALUE_FLOATs
        "ts_rtt_ms" (the best TIMESYNC round trip) and "ts_diff_ms" (our clock minus the autopilot's UTC)."""
        est = self.estimator
        off_us = est.boot_to_utc_us
        if off_us is None or self.base.boot_stamps:
            return []
        utc_ms = boot_ms + (off_us + 500) // 1000
        out: list[MAVLinkMessage] = [MAV.MAVLink_system_time_message(boot_ms * 1000 + off_us, boot_ms % WIRE_MS)]
        best = est.best_timesync()
        if best is not None:
            stamp = wire_ms(utc_ms)
            out.append(MAV.MAVLink_named_value_float_message(stamp, b"ts_rtt_ms", best.rtt_ns / 1e6))
            if est.utc_minus_boot_us is not None:
                diff_ms = (best.offset_ns / 1000 - est.utc_minus_boot_us) / 1000
                out.append(MAV.MAVLink_named_value_float_message(stamp, b"ts_diff_ms", diff_ms))
        return out

"""What the vehicle tells the world: one encoder per message, streamed by per-message intervals in simulation time.

Every message has one encoder, which returns its fields in wire order (`simlink.endpoint.wire` frames them fast;
signed links rebuild the pymavlink message from the same fields and let the codec sign it), and a default schedule:
- SAMPLE: in every telemetry sample, the datagram the World sends per control period: ATTITUDE,
  ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, ATTITUDE_TARGET (once a setpoint arrived), LOCAL_POSITION_NED last
  (the companion's tick); EXTENDED_SYS_STATE joins a sample, before LOCAL_POSITION_NED, when the landed state
  changed;
- HEARTBEAT: with HEARTBEAT, paced by the shell's wall clock at 1 Hz (SYS_STATUS, EXTENDED_SYS_STATE);
- REQUEST: only when asked (HOME_POSITION, AUTOPILOT_VERSION);
- SYSTEM_TIME: in the samples at 1 Hz of simulation time by default (PX4's rate), before LOCAL_POSITION_NED.
MAV_CMD_SET_MESSAGE_INTERVAL (interval in us; -1 disables, 0 restores the default) gives a message its own
interval on the simulation clock:
- exactly the sample period: in every sample (also the repeated ones of a frozen lockstep clock, which the
  companion's tick needs), as by default;
- any other interval: on the message's own grid, as PX4 keeps it (MavlinkStream::update): the first one in the
  next sample, then every `interval` after it (anchor + k * interval), each at its own instant, whether that is a
  sample or not. An instant between two samples is served by `substep`: the vehicle stops its physics at the
  first physics tick at or after the instant (simlink.endpoint.vehicle's `advance`), and the message carries the
  state and the time_boot_ms of that tick; its fields wait in `_pending` and are framed, in time order, at the
  head of the next sample (lockstep: the step's datagram(s)), or when the real-time World takes them at their
  paced wall time (`take_pending`). So 4000 us is 250 Hz (five per 20 ms sample), 33333 us is 30 Hz between the
  samples, 200 ms is exactly every 10th sample; a grid restarts only after a gap of two intervals;
- below the physics step (`min_interval_us`: nothing happens between two ticks): capped to it, ACCEPTED, and the
  capped interval is what GET_MESSAGE_INTERVAL reports and what the ACK's result_param2 carries (0 when the
  interval was taken as asked; PX4 accepts any interval and reports the one asked, which it may not meet).
MAV_CMD_REQUEST_MESSAGE sends one now, whatever its schedule. HEARTBEAT itself stays the shell's: it is the link's
liveness.

Time, as PX4 keeps it (docs/clock.md): every stamp is the vehicle's boot time, simulation time + the vehicle's
`boot_offset_ms` (VehicleConfig.boot_offset_s); SYSTEM_TIME carries time_unix_usec = `utc_epoch_us` + simulation
time (lockstep: a fixed epoch; realtime: the shell sets the wall UTC at its start) and time_boot_ms sampled at the
same instant; TIMESYNC v2 requests (tc1 = 0) are answered with tc1 = the boot clock in ns at reception, ts1
echoed and the requester's ids as target (`timesync_reply`); answers (tc1 != 0) are not ours to take.

What the messages carry: the exact state by default (`sensors` None: today's bytes, bit for bit); with a sensor
model (`simlink.environment.sensors`, the mission's [sensors]), ATTITUDE, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT and
LOCAL_POSITION_NED carry its estimate: position, velocity and attitude with noise, bias and latency. The estimate
is drawn once per simulation instant (repeated samples at one time, e.g. while the lockstep clock waits at 0,
reuse it), so a lockstep run draws the same noise whatever the wall clock did; time_boot_ms stays the send time
(the companion's tick), the values are `latency_s` old, as an estimator's output is; the body rates stay the
gyro's, exact and current. The errors begin at `sensors_from_s` (a mission's start; the exact state before it,
as the wind is calm before it: simlink/physics/plant.py's Air). Ground truth (`record_truth`): per sample time, ATTITUDE
and LOCAL_POSITION_NED of the true state and DEBUG_VECT "wind_ned" (time_usec = simulation time; x, y, z = the
wind of the last physics step, NED m/s), framed on a sequence of their own for the truth log (`take_truth`),
never sent on the link.

The encoders and the schedule read the vehicle through `VehicleView`, a Protocol naming exactly what they read
(its config, state, setpoint, home, identity, the personality's HEARTBEAT words, the drop count, the wind), so this
module imports no behaviour above it; simlink.endpoint.vehicle's VehicleCore satisfies it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

from companion.frames import quat_from_euler
from companion.link.codec import MAV, Codec, MAVLinkMessage, TimesyncV2
from simlink.config import LOCKSTEP_EPOCH_UTC_US
from simlink.endpoint import identity, wire
from simlink.environment.sensors import Sensors
from simlink.physics.dynamics import State, euler_rad, euler_rates_radps, position_m, velocity_mps

if TYPE_CHECKING:
    from simlink.autopilot.setpoint import Setpoint
    from simlink.config import Identity, VehicleConfig
    from simlink.endpoint.identity import Home
    from simlink.environment.weather import Vec3

SAMPLE, HEARTBEAT, REQUEST = "sample", "heartbeat", "request"
DISABLED = -1
CHANGE_ONLY = -2  # in a sample's plan: not by time, only when the landed state changed
NEVER = 1 << 62  # `next_due_us` when no message is due by its own interval
HEARTBEAT_INTERVAL_US = 1_000_000  # what GET_MESSAGE_INTERVAL reports for the wall-clock group
SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20  # gyro, accel, mag, baro, GPS
PREARM_CHECK = 0x10000000
EARTH_RADIUS_M = 6378137.0


class Ned(NamedTuple):
    """One sample of the state as the wire wants it: its time_boot_ms, NED/FRD angles [rad], body rates [rad/s],
    position [m] and velocity [m/s]."""

    t_ms: int
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float
    n: float
    e: float
    d: float
    vn: float
    ve: float
    vd: float


def ned_of(s: State, time_s: float, boot_ms: int = 0) -> Ned:
    """The state at `time_s` in MAVLink's frames, stamped with the boot clock (`boot_ms` ahead); the model's Euler
    rates are reported as body rates (small angles). NWU -> NED (and FLU -> FRD) is a half turn about x: y and z
    flip (`companion.frames`, inlined here: the per-sample hot path; tests check it against those functions)."""
    phi, theta, psi = euler_rad(s)
    p, q, r = euler_rates_radps(s)
    x, y, z = position_m(s)
    vx, vy, vz = velocity_mps(s)
    return _tuple_new(Ned, (round(time_s * 1000.0) + boot_ms, phi, -theta, -psi, p, -q, -r, x, -y, -z, vx, -vy, -vz))


_tuple_new = tuple.__new__  # builds the NamedTuple without its Python-level __new__ (a third of the cost)
Fields = tuple[Any, ...]


class HeartbeatState(Protocol):
    """What HEARTBEAT says of the autopilot (simlink.autopilot.personality.Personality)."""

    @property
    def autopilot(self) -> int: ...

    @property
    def custom_mode(self) -> int: ...

    @property
    def base_mode(self) -> int: ...

    @property
    def system_status(self) -> int: ...


class VehicleView(Protocol):
    """Everything the encoders and the schedule read of the vehicle, and nothing else (simlink.endpoint.vehicle's
    VehicleCore is one): this module needs no import of the vehicle."""

    @property
    def cfg(self) -> VehicleConfig: ...  # home_lat_deg, home_lon_deg, home_alt_m, system_id

    @property
    def telemetry(self) -> Telemetry: ...  # this schedule: east_radius_m, utc_epoch_us, boot_offset_ms

    @property
    def personality(self) -> HeartbeatState: ...

    @property
    def setpoint(self) -> Setpoint: ...

    @property
    def last_setpoint_s(self) -> float: ...

    @property
    def home(self) -> Home: ...

    @property
    def identity(self) -> Identity: ...

    @property
    def state(self) -> State: ...

    @property
    def time_s(self) -> float: ...

    @property
    def drop_count(self) -> int: ...

    @property
    def wind_ned_mps(self) -> Vec3: ...

    def landed_state(self) -> int: ...


Encoder = Callable[[VehicleView, Ned], Fields | None]


@dataclass(frozen=True)
class Message:
    """One message the vehicle can send: its encoder (fields in wire order) and its default schedule."""

    cls: Any  # the pymavlink message class
    encode: Encoder
    default: str  # SAMPLE, HEARTBEAT or REQUEST
    default_interval_us: int = 0  # SAMPLE: 0 = in every sample, else its default interval (SYSTEM_TIME: 1 s)

    @property
    def msg_id(self) -> int:
        return int(self.cls.id)

    def message(self, fields: Fields) -> MAVLinkMessage:
        """The pymavlink message of wire-order fields (for signed links: the codec signs what it packs)."""
        return self.cls(*[fields[i] if n == 1 else list(fields[i:i + n]) for i, n in _layout(self.cls)])


@functools.cache
def _layout(cls: Any) -> tuple[tuple[int, int], ...]:
    """(start, length) in the wire-order fields of each constructor argument of a pymavlink message class."""
    starts = [sum(cls.lengths[:w]) for w in range(len(cls.lengths))]
    return tuple((starts[w], cls.lengths[w]) for w in cls.orders)


# ------------------------------------------------------------------------------------------------ encoders
def _attitude(v: VehicleView, k: Ned) -> Fields:
    """ATTITUDE: time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed."""
    return k.t_ms, k.roll, k.pitch, k.yaw, k.p, k.q, k.r


def _attitude_quaternion(v: VehicleView, k: Ned) -> Fields:
    """ATTITUDE_QUATERNION: time_boot_ms, q1..q4 (w, x, y, z), body rates, repr_offset_q (none)."""
    return k.t_ms, *quat_from_euler(k.roll, k.pitch, k.yaw), k.p, k.q, k.r, 0, 0, 0, 0


def _global_position_int(v: VehicleView, k: Ned) -> Fields:
    """GLOBAL_POSITION_INT: time_boot_ms, lat, lon [degE7], alt, relative_alt [mm], vx, vy, vz [cm/s], hdg [cdeg].

    Flat-earth offset from home (agrees with LOCAL_POSITION_NED to well under 1 cm here)."""
    c, deg = v.cfg, math.degrees  # round() of a float is an int already
    lat = round((c.home_lat_deg + deg(k.n / EARTH_RADIUS_M)) * 1e7)
    lon = round((c.home_lon_deg + deg(k.e / v.telemetry.east_radius_m)) * 1e7)
    return (k.t_ms, lat, lon, round((c.home_alt_m - k.d) * 1000), round(-k.d * 1000), round(k.vn * 100),
            round(k.ve * 100), round(k.vd * 100), round(deg(k.yaw) % 360.0 * 100) % 36000)


def _attitude_target(v: VehicleView, k: Ned) -> Fields | None:
    """ATTITUDE_TARGET (the setpoint being flown): time_boot_ms, q, body rates (0), thrust, type_mask."""
    if v.last_setpoint_s == -math.inf:
        return None  # no setpoint yet: nothing to echo
    sp = v.setpoint
    return k.t_ms, *sp.q_wxyz, 0.0, 0.0, 0.0, sp.thrust_norm, sp.type_mask


def _local_position_ned(v: VehicleView, k: Ned) -> Fields:
    """LOCAL_POSITION_NED: time_boot_ms, x, y, z (north, east, down) [m], vx, vy, vz [m/s]."""
    return k.t_ms, k.n, k.e, k.d, k.vn, k.ve, k.vd


def _extended_sys_state(v: VehicleView, k: Ned) -> Fields:
    """EXTENDED_SYS_STATE: vtol_state, landed_state."""
    return MAV.MAV_VTOL_STATE_UNDEFINED, v.landed_state()


def _heartbeat(v: VehicleView, k: Ned) -> Fields:
    """HEARTBEAT: custom_mode (PX4 word or ArduCopter mode number), type, autopilot (the personality's),
    base_mode, system_status, mavlink_version."""
    c = v.personality
    return c.custom_mode, MAV.MAV_TYPE_QUADROTOR, c.autopilot, c.base_mode, c.system_status, 3


def _sys_status(v: VehicleView, k: Ned) -> Fields:
    """SYS_STATUS: healthy sensors + prearm check, full battery; errors_comm = every dropped input so far."""
    s = SENSORS | PREARM_CHECK
    errors = min(v.drop_count, 0xFFFF)
    # present, enabled, health, load, voltage, current, drop_rate, errors_comm, count1..4, battery, extended x3
    return s, s, s, 100, 12600, -1, 0, errors, 0, 0, 0, 0, 100, 0, 0, 0


def _home_position(v: VehicleView, k: Ned) -> Fields:
    """HOME_POSITION: simlink.endpoint.identity (home is set at arming, as PX4)."""
    tel = v.telemetry
    return identity.home_position_fields(v.cfg, v.home, tel.east_radius_m, v.time_s, tel.boot_offset_ms)


def _autopilot_version(v: VehicleView, k: Ned) -> Fields:
    """AUTOPILOT_VERSION: simlink.endpoint.identity (the vehicle's Identity: capabilities, versions, unique uid)."""
    return identity.autopilot_version_fields(v.identity, v.cfg.system_id)


def _system_time(v: VehicleView, k: Ned) -> Fields:
    """SYSTEM_TIME: time_unix_usec (the vehicle's UTC: its epoch + simulation time), time_boot_ms (same instant)."""
    return v.telemetry.utc_epoch_us + round(v.time_s * 1e6), k.t_ms


ATTITUDE = Message(MAV.MAVLink_attitude_message, _attitude, SAMPLE)
ATTITUDE_QUATERNION = Message(MAV.MAVLink_attitude_quaternion_message, _attitude_quaternion, SAMPLE)
GLOBAL_POSITION_INT = Message(MAV.MAVLink_global_position_int_message, _global_position_int, SAMPLE)
ATTITUDE_TARGET = Message(MAV.MAVLink_attitude_target_message, _attitude_target, SAMPLE)
LOCAL_POSITION_NED = Message(MAV.MAVLink_local_position_ned_message, _local_position_ned, SAMPLE)
EXTENDED_SYS_STATE = Message(MAV.MAVLink_extended_sys_state_message, _extended_sys_state, HEARTBEAT)
HEARTBEAT_MSG = Message(MAV.MAVLink_heartbeat_message, _heartbeat, HEARTBEAT)
SYS_STATUS = Message(MAV.MAVLink_sys_status_message, _sys_status, HEARTBEAT)
HOME_POSITION = Message(MAV.MAVLink_home_position_message, _home_position, REQUEST)
AUTOPILOT_VERSION = Message(MAV.MAVLink_autopilot_version_message, _autopilot_version, REQUEST)
SYSTEM_TIME = Message(MAV.MAVLink_system_time_message, _system_time, SAMPLE, 1_000_000)

# the order of a sample's messages; LOCAL_POSITION_NED closes it (the companion's control tick)
SAMPLE_ORDER = (ATTITUDE, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, ATTITUDE_TARGET, SYS_STATUS, HOME_POSITION,
                AUTOPILOT_VERSION, SYSTEM_TIME, EXTENDED_SYS_STATE, LOCAL_POSITION_NED)
HEARTBEAT_ORDER = (HEARTBEAT_MSG, SYS_STATUS, EXTENDED_SYS_STATE)
MESSAGES = {m.msg_id: m for m in (*SAMPLE_ORDER, HEARTBEAT_MSG)}
PACKERS = {m.msg_id: wire.Packer(m.cls) for m in MESSAGES.values()}


Plan = list[tuple[Message, Encoder, Callable[..., bytes], int, bool]]
DEBUG_VECT = wire.Packer(MAV.MAVLink_debug_vect_message)
WIND_NAME = b"wind_ned"  # the truth log's DEBUG_VECT: the wind at the vehicle, NED m/s


class _TruthSequence:
    """The truth log's own MAVLink sequence (the link's is untouched), with the vehicle's ids."""

    __slots__ = ("seq", "srcSystem", "srcComponent")

    def __init__(self, system_id: int, component_id: int) -> None:
        self.seq, self.srcSystem, self.srcComponent = 0, system_id, component_id


def estimate_of(truth: Ned, sensors: Sensors, time_s: float) -> Ned:
    """What the sensor model reports at `time_s` for the true sample `truth` (rates kept: the gyro's)."""
    r = sensors.measure(time_s, (truth.n, truth.e, truth.d), (truth.vn, truth.ve, truth.vd),
                        (truth.roll, truth.pitch, truth.yaw))
    (n, e, d), (vn, ve, vd), (roll, pitch, yaw) = r.pos_ned_m, r.vel_ned_mps, r.att_rad
    return _tuple_new(Ned, (truth.t_ms, roll, pitch, yaw, truth.p, truth.q, truth.r, n, e, d, vn, ve, vd))


class Telemetry:
    """The schedule of one vehicle's messages and their framing on its codec."""

    def __init__(self, codec: Codec, sample_period_us: int, home_lat_deg: float,
                 sensors: Sensors | None = None, sensors_from_s: float = 0.0, *, boot_offset_ms: int = 0,
                 utc_epoch_us: int = LOCKSTEP_EPOCH_UTC_US, physics_step_us: float = 0.0) -> None:
        self.codec = codec
        self.sensors = sensors  # None: the messages carry the exact state
        self.boot_offset_ms = boot_offset_ms  # the boot clock is simulation time + this
        self.utc_epoch_us = utc_epoch_us  # UTC of simulation time 0 (a realtime shell sets the wall clock's)
        # before it (the mission start, on the boot clock): the exact state
        self.sensors_from_ms = round(sensors_from_s * 1000.0) + boot_offset_ms
        self._estimate: Ned | None = None  # the newest sample's estimate (drawn once per simulation instant)
        self.record_truth = False  # the shell keeps a truth log: `take_truth`
        self._truth_seq = _TruthSequence(codec.mav.srcSystem, codec.mav.srcComponent)
        self._truth_out: list[bytes] = []
        self._truth_t_ms = -1
        self.sample_period_us = sample_period_us
        self.east_radius_m = EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))  # metres per radian east
        self.intervals_us: dict[int, int] = {}  # set by SET_MESSAGE_INTERVAL: DISABLED or > 0; else the default
        # the shortest interval served: the physics step (nothing changes between two ticks), whole us, rounded up
        self.min_interval_us = max(1, math.ceil(physics_step_us - 1e-6))
        self._last_sent_us: dict[int, int] = {}  # each message by interval: its grid's last instant (absent: the
        # next sample sends it and anchors its grid there)
        self._timed: list[tuple[int, int]] = []  # (message id, interval) of the plan's messages by interval
        self.next_due_us = NEVER  # their earliest next instant: the vehicle stops its physics there inside a step
        self._pending: list[tuple[Message, Fields]] = []  # fields due between two samples, framed at the next one
        self.last_landed_reported: int | None = None
        self.last_sample_s = 0.0
        self._plan = self._make_plan()

    # ------------------------------------------------------------------ schedule
    def _make_plan(self) -> Plan:
        """The messages a sample may hold, in order: (message, its encoder, its wire framing, interval, also on a
        landed-state change); interval 0 = in every sample, > 0 = every that many us, CHANGE_ONLY = only on a
        change."""
        plan: Plan = []
        for m in SAMPLE_ORDER:
            iv = self.intervals_us.get(m.msg_id)
            on_change = m is EXTENDED_SYS_STATE and iv != DISABLED
            if iv is None:
                plan_iv = m.default_interval_us if m.default == SAMPLE else CHANGE_ONLY
            else:  # the sample period: every sample (also the repeated ones of a frozen lockstep clock, which the
                # companion's tick needs); any other: on its own grid of that many us
                plan_iv = (0 if iv == self.sample_period_us else iv) if iv > 0 else CHANGE_ONLY
            if plan_iv != CHANGE_ONLY or on_change:
                plan.append((m, m.encode, PACKERS[m.msg_id].frame, plan_iv, on_change))
        self._timed = [(m.msg_id, iv) for m, _, _, iv, _ in plan if iv > 0]
        return plan

    def _refresh_next(self) -> None:
        """`next_due_us`: the earliest next instant of a message on its own grid (NEVER if none is anchored)."""
        last = self._last_sent_us
        self.next_due_us = min((last[mid] + iv for mid, iv in self._timed if mid in last), default=NEVER)

    def set_interval(self, msg_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the MAV_RESULT; the message's schedule changed if ACCEPTED."""
        return self.request_interval(msg_id, interval_us)[0]

    def request_interval(self, msg_id: float, interval_us: float) -> tuple[int, int]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: (the MAV_RESULT, the interval now in force when it is not the one asked:
        an interval below the physics step is capped to it, else 0)."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)) or (interval_us < 0 and interval_us != -1):
            return MAV.MAV_RESULT_DENIED, 0
        mid = int(msg_id)
        if mid == HEARTBEAT_MSG.msg_id:
            return MAV.MAV_RESULT_DENIED, 0  # the link's liveness: paced by the shell's wall clock at 1 Hz
        if mid not in MESSAGES:
            return MAV.MAV_RESULT_UNSUPPORTED, 0
        capped = 0
        if interval_us == 0:
            self.intervals_us.pop(mid, None)
        elif interval_us == -1:
            self.intervals_us[mid] = DISABLED
        else:
            asked = int(round(interval_us))
            iv = self.intervals_us[mid] = max(1, asked, self.min_interval_us)
            capped = iv if iv != asked else 0
        self._last_sent_us.pop(mid, None)  # a new interval starts at the next sample
        self._plan = self._make_plan()
        self._refresh_next()
        return MAV.MAV_RESULT_ACCEPTED, capped

    def interval_us(self, msg_id: int) -> int | None:
        """The interval GET_MESSAGE_INTERVAL reports (-1: not streamed), None for a message we cannot send."""
        m = MESSAGES.get(msg_id)
        if m is None:
            return None
        iv = self.intervals_us.get(msg_id)
        if iv is not None:
            return iv
        if m.default_interval_us:
            return m.default_interval_us
        return {SAMPLE: self.sample_period_us, HEARTBEAT: HEARTBEAT_INTERVAL_US}.get(m.default, DISABLED)

    def _due(self, msg_id: int, interval_us: int, now_us: int) -> bool:
        last = self._last_sent_us.get(msg_id)
        return last is None or now_us - last >= interval_us

    def _sent(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """Keep the message on its own grid; restart the grid after a gap (a frozen or stepped clock)."""
        last = self._last_sent_us.get(msg_id)
        on_grid = last is not None and now_us - last < 2 * interval_us
        self._last_sent_us[msg_id] = last + interval_us if on_grid else now_us  # type: ignore[operator]

    # ------------------------------------------------------------------- frames
    def _frame(self, m: Message, fields: Fields) -> bytes:
        if m is EXTENDED_SYS_STATE:
            self.last_landed_reported = fields[1]
        mav = self.codec.mav
        if mav.signing.sign_outgoing:
            return self.codec.pack(m.message(fields))
        return PACKERS[m.msg_id].frame(mav, *fields)

    def sample(self, v: VehicleView, *, pymavlink: bool = False) -> list[bytes]:
        """The messages due at this sample (simulation time), in SAMPLE_ORDER, framed by `simlink.endpoint.wire` (or by
        pymavlink: signed links, and the reference for simlink.endpoint.wire in tests); the ones due between the
        last sample and this one (`substep`) first, in time order."""
        self.last_sample_s = t = v.time_s
        k = ned_of(v.state, t, self.boot_offset_ms)
        if self.record_truth and k.t_ms > self._truth_t_ms:
            self._record_truth(v, k)
        if self.sensors is not None and k.t_ms >= self.sensors_from_ms:
            k = self._estimated(k, t)
        now_us = int(round(t * 1e6))
        mav = self.codec.mav
        pymavlink = pymavlink or mav.signing.sign_outgoing
        out = self.take_pending(pymavlink=pymavlink) if self._pending else []
        timed = False
        for m, encode, frame, iv, on_change in self._plan:
            if iv:  # by interval (> 0), or only on a landed-state change (< 0)
                due = iv > 0 and self._due(m.msg_id, iv, now_us)
                if not due and not (on_change and v.landed_state() != self.last_landed_reported):
                    continue
                if due:
                    self._sent(m.msg_id, iv, now_us)
                    timed = True
                fields = encode(v, k)
                if fields is None:
                    continue  # nothing to say at this instant (ATTITUDE_TARGET before a setpoint): it passes
                if on_change:  # EXTENDED_SYS_STATE
                    self.last_landed_reported = fields[1]
            else:
                fields = encode(v, k)
                if fields is None:
                    continue
            out.append(self.codec.pack(m.message(fields)) if pymavlink else frame(mav, *fields))
        if timed:
            self._refresh_next()
        return out

    def substep(self, v: VehicleView) -> None:
        """The messages due by their own interval at this instant between two samples (the vehicle stopped its
        physics here: v.time_s is the instant's physics tick): their fields now, the state and time_boot_ms of
        this instant, kept in `_pending` until the next sample or `take_pending` frames them."""
        t = v.time_s
        now_us = int(round(t * 1e6))
        last = self._last_sent_us
        k: Ned | None = None
        for m, encode, _frame, iv, _on_change in self._plan:
            if iv <= 0 or m.msg_id not in last or now_us - last[m.msg_id] < iv:
                continue  # not by interval, not anchored yet (the next sample sends it), or not due
            self._sent(m.msg_id, iv, now_us)
            if k is None:
                k = ned_of(v.state, t, self.boot_offset_ms)
                if self.sensors is not None and k.t_ms >= self.sensors_from_ms:
                    k = self._estimated(k, t)
            fields = encode(v, k)
            if fields is None:
                continue
            if m is EXTENDED_SYS_STATE:
                self.last_landed_reported = fields[1]
            self._pending.append((m, fields))
        self._refresh_next()

    def take_pending(self, *, pymavlink: bool = False) -> list[bytes]:
        """The frames of the messages `substep` kept since the last sample, in time order, framed now (so a signed
        link stamps them after every frame queued before; the real-time World sends them at their paced time)."""
        pending, self._pending = self._pending, []
        if pymavlink or self.codec.mav.signing.sign_outgoing:
            return [self.codec.pack(m.message(f)) for m, f in pending]
        mav = self.codec.mav
        return [PACKERS[m.msg_id].frame(mav, *f) for m, f in pending]

    def _estimated(self, truth: Ned, time_s: float) -> Ned:
        """The sensor model's estimate of this sample, drawn once per simulation instant."""
        est = self._estimate
        if est is None or est.t_ms != truth.t_ms:
            est = self._estimate = estimate_of(truth, self.sensors, time_s)  # type: ignore[arg-type]
        return est

    def _now(self, v: VehicleView) -> Ned:
        """The state a message sent now carries: the exact one, or the newest estimate re-stamped (a request
        draws no noise of its own, so it cannot shift the lockstep run's noise)."""
        k = ned_of(v.state, v.time_s, self.boot_offset_ms)
        if self.sensors is None or k.t_ms < self.sensors_from_ms:
            return k
        if self._estimate is None:
            return self._estimated(k, v.time_s)
        return self._estimate._replace(t_ms=k.t_ms)

    def _record_truth(self, v: VehicleView, k: Ned) -> None:
        """Queue the truth record of sample `k` (the true state) and the wind, on the truth log's sequence."""
        self._truth_t_ms = k.t_ms
        seq = self._truth_seq
        wn, we, wd = v.wind_ned_mps
        self._truth_out += [wire.ATTITUDE.frame(seq, *_attitude(v, k)),
                            wire.LOCAL_POSITION_NED.frame(seq, *_local_position_ned(v, k)),
                            DEBUG_VECT.frame(seq, round(v.time_s * 1e6), wn, we, wd, WIND_NAME)]

    def take_truth(self) -> list[bytes]:
        """The truth frames queued since the last call (empty unless `record_truth`)."""
        out, self._truth_out = self._truth_out, []
        return out

    def heartbeat_group(self, v: VehicleView) -> list[bytes]:
        """HEARTBEAT and the messages paced with it (by default SYS_STATUS, EXTENDED_SYS_STATE)."""
        k = ned_of(v.state, v.time_s, self.boot_offset_ms)
        return [self._frame(m, m.encode(v, k)) for m in HEARTBEAT_ORDER  # type: ignore[arg-type]
                if m is HEARTBEAT_MSG or (m.default == HEARTBEAT and m.msg_id not in self.intervals_us)]

    def heartbeat(self, v: VehicleView) -> bytes:
        """One HEARTBEAT now (state changes are announced with it)."""
        return self._frame(HEARTBEAT_MSG, _heartbeat(v, ned_of(v.state, v.time_s, self.boot_offset_ms)))

    def request(self, msg_id: float, v: VehicleView) -> bytes | int:
        """MAV_CMD_REQUEST_MESSAGE: the message framed now, or the MAV_RESULT refusing it."""
        if not math.isfinite(msg_id):
            return MAV.MAV_RESULT_DENIED
        m = MESSAGES.get(int(msg_id))
        if m is None:
            return MAV.MAV_RESULT_UNSUPPORTED
        fields = m.encode(v, self._now(v))
        if fields is None:
            return MAV.MAV_RESULT_FAILED  # nothing to report yet (ATTITUDE_TARGET before any setpoint)
        return self._frame(m, fields)

    def message_interval(self, msg_id: int) -> bytes | None:
        """MESSAGE_INTERVAL of a message we can send (the reply to MAV_CMD_GET_MESSAGE_INTERVAL), else None."""
        iv = self.interval_us(msg_id)
        if iv is None:
            return None
        return self.codec.pack(self.codec.mav.message_interval_encode(msg_id, iv))

    def timesync_reply(self, msg: MAVLinkMessage, clock_s: float) -> bytes | None:
        """The answer to a TIMESYNC request received at simulation time `clock_s`, as PX4 gives it (tc1 = our
        boot clock in ns, ts1 echoed, target = the requester); None for an answer (tc1 != 0: not a request)."""
        if msg.tc1 != 0:
            return None
        now_ns = round(clock_s * 1e9) + self.boot_offset_ms * 1_000_000
        return self.codec.pack(TimesyncV2(now_ns, msg.ts1, msg.get_srcSystem(), msg.get_srcComponent()))

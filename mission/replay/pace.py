"""When each frame of a tlog goes out on replay: at simulation pace (time_boot_ms) or at the recorded wall pace.

A lockstep run's wall stamps run at the lockstep pace (~10x faster than the flight), so its logs replay by
simulation time; a real-time run's by its tlog stamps. `choose_pace` decides for `--pace auto`.
"""

from __future__ import annotations

import math
from pathlib import Path

from companion.link import frame as wire
from companion.link.codec import MAV
from mission.spec.schema import MissionError, load
from mission.stack.rundir import InputError, RunDir

Records = list[tuple[int, bytes]]  # (tlog stamp us, raw frame)

PACES = ("auto", "sim", "wall")
CLOCK_JUMP_MS = 1000  # a time_boot_ms this far from the running clock is a jump (restart, gap) or an outlier
LOCKSTEP_RATIO = 1.5  # auto pace without mission.toml: simulation time ran this much faster than the tlog stamps


def _time_boot_ms_fields() -> dict[int, tuple[int, int]]:
    """msgid -> (byte offset of time_boot_ms in the payload, payload size) for every common message that has it."""
    sizes = {"int8_t": 1, "uint8_t": 1, "char": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4,
             "float": 4, "int64_t": 8, "uint64_t": 8, "double": 8}
    out: dict[int, tuple[int, int]] = {}
    for msgid, cls in MAV.mavlink_map.items():
        if "time_boot_ms" not in cls.fieldnames:
            continue
        offset = 0
        for name in cls.ordered_fieldnames:  # wire order
            if name == "time_boot_ms":
                out[msgid] = (offset, cls.unpacker.size)
                break
            k = cls.fieldnames.index(name)
            offset += sizes.get(cls.fieldtypes[k], 1) * max(1, cls.array_lengths[k])
    return out


_TBM = _time_boot_ms_fields()


def time_boot_ms(frame: bytes) -> int | None:
    """The time_boot_ms field of a raw MAVLink 1 or 2 frame, or None if its message has none (HEARTBEAT, ...)."""
    msgid = wire.msg_id(frame)
    where = _TBM.get(msgid)
    if where is None:
        return None
    offset, size = where
    payload = wire.payload(frame).ljust(size, b"\0")  # MAVLink 2 drops trailing zero bytes
    return int.from_bytes(payload[offset:offset + 4], "little")


def wall_schedule(records: Records) -> list[float]:
    """Send time of each record in seconds after the first, at speed 1: the recorded tlog stamps."""
    s0 = records[0][0] if records else 0
    return [(us - s0) / 1e6 for us, _ in records]


def sim_schedule(records: Records) -> list[float] | None:
    """Send time of each record in seconds after the first, at speed 1, from simulation time; None if no frame has
    time_boot_ms.

    Simulation time is the running maximum of time_boot_ms (reordered or lagging frames never hold it back);
    a frame without the field, or before the first stamped one, goes with the latest stamped frame before it.
    A value more than CLOCK_JUMP_MS away from the clock counts only if the next stamped frame confirms it
    (within CLOCK_JUMP_MS of it): forward, the flight's time really passed (a gap in the log); backward, the
    vehicle clock restarted and the schedule goes on from where it was. Unconfirmed, it is an outlier (a forged
    or corrupt stamp) and paced like an unstamped frame.
    """
    stamps = [time_boot_ms(f) for _, f in records]
    nxt: list[int | None] = [None] * len(stamps)
    following: int | None = None
    for k in range(len(stamps) - 1, -1, -1):
        nxt[k] = following
        if stamps[k] is not None:
            following = stamps[k]
    if following is None:
        return None
    done_ms = 0  # simulation time of the finished clock segments
    seg_start: int | None = None  # first and highest time_boot_ms of the current segment
    seg_max = 0
    out: list[float] = []
    for t, t_next in zip(stamps, nxt, strict=True):
        if t is not None:
            if seg_start is None:
                seg_start = seg_max = t
            elif abs(t - seg_max) <= CLOCK_JUMP_MS:
                seg_max = max(seg_max, t)
            elif t_next is not None and abs(t_next - t) <= CLOCK_JUMP_MS:  # a jump the next frame confirms
                if t > seg_max:
                    seg_max = t
                else:
                    done_ms += seg_max - seg_start
                    seg_start = seg_max = t
        out.append((done_ms + (seg_max - seg_start if seg_start is not None else 0)) / 1e3)
    return out


def _mission_clock(tlog: Path | None) -> str | None:
    """The `[clock] mode` of the run that wrote `tlog` (its directory's mission.toml), or None if unknown."""
    if tlog is None or not RunDir(tlog.parent).mission_toml.is_file():
        return None
    try:
        return load(RunDir(tlog.parent).mission_toml).clock
    except (MissionError, OSError):
        return None


def choose_pace(pace: str, records: Records, tlog: Path | None = None) -> tuple[str, list[float], str]:
    """("sim" or "wall", the send schedule at speed 1, why) for `--pace` auto / sim / wall.

    auto: sim when the log is from a lockstep run, i.e. mission.toml next to the tlog says `[clock] mode =
    "lockstep"`; without a readable mission.toml, when simulation time spans more than LOCKSTEP_RATIO x the tlog
    stamps (a lockstep run records at ~10x its flight; a real-time run at its --speedup). Wall for everything
    else, and for a log without any time_boot_ms. Raises InputError for `sim` on such a log.
    """
    if pace not in PACES:
        raise InputError(f"--pace {pace!r}: expected one of {', '.join(PACES)}")
    wall = wall_schedule(records)
    if pace == "wall":
        return "wall", wall, "--pace wall"
    sim = sim_schedule(records)
    if sim is None:
        if pace == "sim":
            raise InputError("--pace sim: no frame in the log carries time_boot_ms (use --pace wall)")
        return "wall", wall, "no time_boot_ms in the log"
    if pace == "sim":
        return "sim", sim, "--pace sim"
    clock = _mission_clock(tlog)
    if clock is not None:
        return ("sim", sim, "lockstep run (mission.toml)") if clock == "lockstep" else \
            ("wall", wall, f"{clock} run (mission.toml)")
    ratio = sim[-1] / wall[-1] if wall[-1] > 0 else (math.inf if sim[-1] > 0 else 1.0)
    if ratio > LOCKSTEP_RATIO:
        return "sim", sim, f"simulation time ran {ratio:.1f}x the wall stamps: lockstep"
    return "wall", wall, f"simulation time ran {ratio:.1f}x the wall stamps"

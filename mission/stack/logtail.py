"""The newest positions of a vehicle in a tlog another process is still writing: the launcher's view of the
simulator's truth during a run (what `rendezvous run` stops on when the companions' own distance is an estimate).

The writer appends whole records (8-byte stamp + frame) but flushes at any byte, so a read may end inside a
record: what is incomplete is kept for the next read. Garbage (never written by our simulator) is skipped by
resynchronising on the next MAVLink start byte, as the tolerant reader does.
"""

from __future__ import annotations

import math
from pathlib import Path

from companion.frames import ned_to_nwu
from companion.link import frame as wire
from companion.link.codec import MAV, Codec
from mission.spec.build import rho_filter_pole
from mission.spec.schema import Mission
from mission.stack.rundir import RunDir

_STAMP_LEN = 8


class PositionTail:
    """Horizontal distance to the goal of one vehicle's LOCAL_POSITION_NED samples, read as the log grows."""

    def __init__(self, path: Path, system_id: int, goal_xy_m: tuple[float, float], boot_offset_ms: int = 0) -> None:
        self.path = path
        self.system_id = system_id
        self.goal_xy_m = goal_xy_m
        self.boot_offset_ms = boot_offset_ms  # the vehicle's boot clock minus simulation (= mission) time
        self.last_ms = -1  # newest sample read so far (mission time)
        self._offset = 0
        self._buf = b""
        self._codec = Codec(255, 0)

    def new_samples(self) -> list[tuple[int, float]]:
        """(mission ms, rho m) of the samples written since the last call, oldest first (none if the log does not
        exist yet); mission time = the vehicle's time_boot_ms - its boot offset (docs/clock.md)."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        self._offset += len(data)
        buf = self._buf + data
        out: list[tuple[int, float]] = []
        i, n = 0, len(buf)
        while i + _STAMP_LEN + wire.MIN_LEN_V1 <= n:
            length = wire.length_at(buf, i + _STAMP_LEN)
            if length is None:  # not a record here: resynchronise on the next start byte
                m = wire.START_RE.search(buf, i + _STAMP_LEN + 1)
                i = n if m is None else max(i + 1, m.start() - _STAMP_LEN)
                continue
            if i + _STAMP_LEN + length > n:
                break  # the rest of this record is not flushed yet
            frame = buf[i + _STAMP_LEN:i + _STAMP_LEN + length]
            i += _STAMP_LEN + length
            if wire.msg_id(frame) == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                out += self._take(frame)
        self._buf = buf[i:]
        return out

    def _take(self, frame: bytes) -> list[tuple[int, float]]:
        out = []
        for m in self._codec.parse(frame):  # CRC checked: a damaged frame gives nothing
            t_ms = m.time_boot_ms - self.boot_offset_ms
            if m.get_srcSystem() == self.system_id and t_ms > self.last_ms:
                self.last_ms = t_ms
                x, y, _ = ned_to_nwu(m.x, m.y, m.z)
                out.append((t_ms, math.hypot(x - self.goal_xy_m[0], y - self.goal_xy_m[1])))
        return out


def distances_estimated(m: Mission) -> bool:
    """The companions' distances to the goal are estimates, not the exact state: the telemetry has sensor
    errors (noise, bias or latency), or the companions filter the distance ([gains] rho_filter_pole)."""
    from mission.spec.simbuild import sensor_model  # the simulator's presets: not loaded by `rendezvous companion`

    return not sensor_model(m).perfect or rho_filter_pole(m) > 0.0


def truth_tails(m: Mission, run: RunDir) -> dict[int, PositionTail]:
    """What `rendezvous run`'s stop rule reads when a companion's distance is not the exact state (sensor
    errors, or a distance filter): the simulator's truth log (kept with any weather), else its link log (the
    exact state then). Empty when the companions' own distances are the truth: the launcher reads them from its
    monitor link. Either way it stops on the truth, as `--batch` does."""
    if not distances_estimated(m):
        return {}
    from mission.spec.simbuild import drag_model, sensor_model

    weather = m.environment.windy or drag_model(m).active or not sensor_model(m).perfect  # VehicleConfig.weather
    return {v.id: PositionTail(run.truth_tlog(v.id) if weather else run.sitl_tlog(v.id), v.id, m.goal_xy_m,
                               round(v.boot_offset_s * 1000)) for v in m.vehicles}

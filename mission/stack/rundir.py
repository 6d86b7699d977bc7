"""A run directory: the one place that knows its file names, and what `report`, `verify` and `replay` read back.

`rendezvous run` writes, per run:
  mission.toml                      the mission exactly as flown (every process reads it)
  metrics.json                      the metrics (mission/analysis/metrics.py), recomputed by `report`
  pids.json, ports.json             the children's pids, the simulator's bound ports
  radio.json                        the simulator's peer radio: datagrams and frames in and out, releases
  {process}.log                     stdout/stderr of each child: `sitl.log`, `companion_v{id}.log`
  sitl_v{id}.tlog                   the simulator's end of vehicle {id}'s link
  sitl_v{id}_truth.tlog             with weather only: the simulator's ground truth (true ATTITUDE and
                                    LOCAL_POSITION_NED per sample, DEBUG_VECT "wind_ned"); metrics read it
  companion_v{id}_{link}.tlog       the companion's links: `vehicle`, `peers` (both directions), `monitor`
  trajectories.png, distance.png    Fig 6 and Fig 7
The simulator (simlink/server.py) and the companion (companion/app.py) name their tlogs the same way given
`--log-dir`; a test keeps the two in step (they may not import this module).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from companion.link.tlog import TlogScan, scan_tlog
from mission.spec.schema import Mission, MissionError, load

SITL_PROCESS = "sitl"
COMPANION_LINKS = ("vehicle", "peers", "monitor")

_SITL_TLOG = re.compile(r"sitl_v(\d+)\.tlog$")
_TRUTH_TLOG = re.compile(r"sitl_v(\d+)_truth\.tlog$")
_COMPANION_TLOG = re.compile(r"companion_v(\d+)_(vehicle|peers|monitor)\.tlog$")


class InputError(Exception):
    """Unusable input (a log, a run directory, an argument): printed as one `error:` line, exit code 2."""


def companion_process(vehicle_id: int) -> str:
    """The launcher's name of vehicle `vehicle_id`'s companion process (its log file, `--kill` target)."""
    return f"companion_v{vehicle_id}"


@dataclass(frozen=True)
class TlogName:
    """What a standard tlog name says: which end (`sitl` or a companion link) of which vehicle."""

    kind: str  # "sitl", "truth" or one of COMPANION_LINKS
    vehicle_id: int


def classify(path: Path) -> TlogName | None:
    """The standard meaning of a tlog's file name, or None for any other name."""
    if (mt := _SITL_TLOG.search(path.name)):
        return TlogName("sitl", int(mt.group(1)))
    if (mt := _TRUTH_TLOG.search(path.name)):
        return TlogName("truth", int(mt.group(1)))
    if (mt := _COMPANION_TLOG.search(path.name)):
        return TlogName(mt.group(2), int(mt.group(1)))
    return None


class RunDir:
    """The files of one run directory, by name (nothing is created until asked)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __str__(self) -> str:
        return str(self.path)

    @property
    def mission_toml(self) -> Path:
        """The mission as flown."""
        return self.path / "mission.toml"

    @property
    def metrics_json(self) -> Path:
        """The run's metrics."""
        return self.path / "metrics.json"

    @property
    def pids_json(self) -> Path:
        """{process name: pid} of the children, written whole (tmp file, then renamed)."""
        return self.path / "pids.json"

    @property
    def ports_json(self) -> Path:
        """The simulator's bound ports, written by it once it is up."""
        return self.path / "ports.json"

    @property
    def radio_json(self) -> Path:
        """The peer radio's counters (and its impairment's), written by the simulator when it stops."""
        return self.path / "radio.json"

    @property
    def comparison_json(self) -> Path:
        """`run --compare`: the spreads of both variants (in the parent of their two run directories)."""
        return self.path / "comparison.json"

    @property
    def trajectories_png(self) -> Path:
        """Fig 6: trajectories and altitudes."""
        return self.path / "trajectories.png"

    @property
    def distance_png(self) -> Path:
        """Fig 7: distances and gains."""
        return self.path / "distance.png"

    @property
    def separation_png(self) -> Path:
        """The safety plot: minimum pairwise separation, and the wind of a weather run."""
        return self.path / "separation.png"

    def process_log(self, process: str) -> Path:
        """stdout/stderr of a child process (`sitl`, `companion_v{id}`)."""
        return self.path / f"{process}.log"

    def sitl_tlog(self, vehicle_id: int) -> Path:
        """The simulator's end of a vehicle link."""
        return self.path / f"sitl_v{vehicle_id}.tlog"

    def truth_tlog(self, vehicle_id: int) -> Path:
        """The simulator's ground truth of a vehicle (written only when the mission has weather)."""
        return self.path / f"sitl_v{vehicle_id}_truth.tlog"

    def companion_tlog(self, vehicle_id: int, link: str) -> Path:
        """One of a companion's link logs: `vehicle`, `peers` or `monitor`."""
        if link not in COMPANION_LINKS:
            raise ValueError(f"link must be one of {', '.join(COMPANION_LINKS)}, got {link!r}")
        return self.path / f"companion_v{vehicle_id}_{link}.tlog"

    def tlogs(self) -> list[Path]:
        """Every tlog in the directory, sorted by name."""
        return sorted(self.path.glob("*.tlog"))

    def load_mission(self, mission_file: Path | None = None) -> Mission:
        """`mission_file` if given, else this run's mission.toml if present, else the embedded paper scenario."""
        path = mission_file
        if path is None and self.mission_toml.exists():
            path = self.mission_toml
        return load_mission(path)

    def recorded_protocol(self, m: Mission, choice: str = "auto") -> bool:
        """The protocol flag: `choice` on/off, else metrics.json's `protocol`, else the mission's."""
        if choice in ("on", "off"):
            return choice == "on"
        try:
            value = json.loads(self.metrics_json.read_text()).get("protocol")
            if isinstance(value, bool):
                return value
        except (OSError, ValueError, AttributeError):
            pass
        return m.protocol


def load_mission(path: Path | None) -> Mission:
    """A mission file (None: the embedded paper scenario); any problem is an InputError."""
    try:
        return load(path)
    except MissionError as exc:
        raise InputError(str(exc)) from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None


def scan_log(path: Path, warnings: list[str]) -> TlogScan:
    """Read one tlog; its problems become one warning line each; an unreadable file raises InputError."""
    try:
        scan = scan_tlog(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    problem = scan.problem()
    if problem:
        warnings.append(f"{path.name}: {problem}")
    return scan

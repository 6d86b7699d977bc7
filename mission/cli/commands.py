"""The command modules' names as they were before the split into one module per command (mission/cli/run.py,
companion.py, keygen.py, sitl.py): kept for code and tests that import them from here. Nothing imports this
module but them; `main` builds the parser from the command modules themselves."""

from __future__ import annotations

from mission.cli.companion import add_companion_args, cmd_companion, cmd_companion_host  # noqa: F401
from mission.cli.companion import companion_app as _companion_app  # noqa: F401
from mission.cli.companion import mission_of as _mission  # noqa: F401
from mission.cli.keygen import cmd_keygen  # noqa: F401
from mission.cli.run import _fly_batch, _impairments, _kills, _run_mission, _write_comparison, cmd_run  # noqa: F401
from mission.spec.overrides import parse_wind  # noqa: F401
from mission.spec.schema import Mission, MissionError  # noqa: F401

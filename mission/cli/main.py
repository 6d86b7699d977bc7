"""The `rendezvous` command line: the parser and the dispatch. One module per command, each registering its own
parser (mission/cli/sitl.py, companion.py, run.py, keygen.py; report, replay, verify and sweep live with their
code: mission/analysis/report.py, mission/replay/stream.py, mission/analysis/verify.py, mission/sweep/runner.py).
Nothing imports this module: a child of a run is started by its name (mission/stack/spawn.py's ENTRY)."""

from __future__ import annotations

import argparse
import os
import sys

# tests/test_ardupilot.py (and scripts) take the sitl command's pieces from here, as before the split
from mission.cli.sitl import SITL_DEFAULTS, _sitl_from_mission, _sitl_standalone, cmd_sitl  # noqa: F401

DESCRIPTION = "The `rendezvous` command line: the simulator, the flight software, runs, their logs, sweeps."


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The command line; for `rendezvous companion ...` (one process per UAV in every run) and `companion-host`
    those commands alone (the other commands' modules stay unloaded: start-up CPU per UAV)."""
    parser = argparse.ArgumentParser(prog="rendezvous", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    companion_only = (sys.argv[1:] if argv is None else argv)[:1] in (["companion"], ["companion-host"])
    # a broken import is a bug to see, not a reason to hide every other command: no try/except here
    from mission.cli import companion

    if companion_only:
        companion.add_parsers(sub)
        return parser
    from mission.analysis.report import add_report_parser
    from mission.analysis.verify import add_verify_parser
    from mission.cli import keygen, run, sitl
    from mission.replay.stream import add_replay_parser
    from mission.sweep.runner import add_sweep_parser

    sitl.add_sitl_parser(sub)  # the simulator alone
    companion.add_parsers(sub)  # one UAV's flight software; several in one process
    run.add_parser(sub)  # simulator + companions, or --batch
    add_report_parser(sub)  # metrics and plots from a run's logs alone
    add_replay_parser(sub)  # re-stream a tlog
    add_verify_parser(sub)  # re-run the companions' cores over their logs
    add_sweep_parser(sub)  # many missions over the cores, one table
    keygen.add_parser(sub)  # a signing key
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser(argv).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `rendezvous report RUN | head`: the reader left, not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0


if __name__ == "__main__":
    sys.exit(main())

"""The layout rules the README states, checked from the source: one owner of the wire format, pure cores that
touch no clock, socket, randomness or file, and flight software that does not load the simulator."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "simlink", "mission")
WIRE_OWNER = "companion/link/frame.py"
# the modules the README tags [pure]: time, randomness and files come in as arguments or injected objects
PURE = ("companion/control/rendezvous.py", "companion/control/translation.py", "companion/frames.py",
        "companion/core.py", "companion/control/flight.py", "companion/phase.py", "companion/arrival.py",
        "companion/peers.py", "companion/control/filters.py", "companion/control/airframe.py",
        "companion/link/codec.py", "companion/link/signing.py", "companion/link/frame.py",
        "simlink/physics/dynamics.py", "simlink/physics/attitude.py", "simlink/endpoint/vehicle.py",
        "simlink/endpoint/wire.py", "simlink/world.py")
FORBIDDEN_IMPORTS = {"socket", "time", "secrets", "threading", "selectors", "asyncio", "random", "os", "pathlib"}
FILE_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "unlink", "mkdir"}
MAGIC = re.compile(r"0x[fF][dDeE]\b|\\x[fF][dDeE]")


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def test_only_one_module_holds_mavlink_magic_bytes():
    holders = [str(p.relative_to(ROOT)) for p in _sources() if MAGIC.search(p.read_text())]
    assert holders == [WIRE_OWNER], holders


def _imports(tree: ast.AST) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def _file_calls(tree: ast.AST) -> set[str]:
    calls = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name in FILE_CALLS:
                calls.add(name)
    return calls


def test_pure_modules_touch_no_clock_socket_randomness_or_file():
    pure = list(PURE) + [str(p.relative_to(ROOT)) for p in (ROOT / "simlink").rglob("*.py")
                         if p.name not in ("server.py", "__init__.py") and str(p.relative_to(ROOT)) not in PURE]
    problems = {}
    for rel in pure:
        tree = ast.parse((ROOT / rel).read_text())
        bad = (_imports(tree) & FORBIDDEN_IMPORTS) | _file_calls(tree)
        if bad:
            problems[rel] = sorted(bad)
    assert not problems, problems


def test_companion_imports_nothing_from_simlink_or_mission():
    for p in (ROOT / "companion").rglob("*.py"):
        bad = _imports(ast.parse(p.read_text())) & {"simlink", "mission"}
        assert not bad, (p, bad)


def test_the_companion_command_does_not_load_the_simulator():
    """What `rendezvous companion` imports to parse its arguments, load the mission, build its config and run
    its shell: no simlink module (the flight software for a real PX4 must not load our physics)."""
    probe = ("import sys\n"
             "from mission.cli import commands, main as cli\n"
             "from mission.spec.build import companion_config\n"
             "from mission.spec.schema import load\n"
             "from companion.app import CompanionApp\n"
             "from companion.core import Companion\n"
             "cli.build_parser().parse_args(['companion', '--vehicle', 'udpout://127.0.0.1:9', '--id', '1'])\n"
             "Companion(companion_config(load(None), 1))\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] == 'simlink'))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout

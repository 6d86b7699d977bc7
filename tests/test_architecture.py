"""The layout rules docs/architecture.md states, checked from the source: one owner of the wire format, pure cores that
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
# the modules docs/architecture.md tags [pure]: time, randomness and files come in as arguments or injected objects
PURE = ("companion/control/rendezvous.py", "companion/control/translation.py", "companion/frames.py",
        "companion/core.py", "companion/control/flight.py", "companion/phase.py", "companion/arrival.py",
        "companion/peers.py", "companion/control/filters.py", "companion/control/airframe.py",
        "companion/control/hover.py", "companion/control/predict.py", "companion/vehicle/view.py",
        "companion/vehicle/acquire.py",
        "companion/gate.py", "companion/progress.py", "companion/outbox.py", "companion/conflicts.py",
        "companion/clock.py", "companion/vehicle/dialect.py",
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


# ------------------------------------------------------------------ import circles
CIRCLE_PACKAGES = ("companion", "simlink", "mission", "bench")
DYNAMIC_IMPORTS = {"__import__", "import_module"}  # __import__("x"), importlib.import_module("x") with a literal


def _module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the four trees (a package is its `__init__`)."""
    mods = {}
    for pkg in CIRCLE_PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = p
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The module `import name` loads last: `name` itself, else its longest known prefix (None: not ours)."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in mods:
            return ".".join(parts)
        parts.pop()
    return None


def _import_edges(module: str, path: Path, mods: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported module, line) for every import of `module`: module level, in functions, under TYPE_CHECKING,
    relative ones resolved, literal dynamic imports; `from pkg import x` is an edge to pkg.x when that is a
    module, else to pkg (so a package `__init__`'s re-exports count). A directory run as a script puts itself on
    sys.path: an absolute import of a sibling module of the file (`import run` in bench/) is an edge to it."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tops = {m.split(".")[0] for m in mods}

    def dotted(name: str, level: int = 0) -> str | None:
        """The dotted name an import means (None: not one of ours)."""
        if level:
            parts = package.split(".")
            return ".".join(parts[:len(parts) - (level - 1)] + ([name] if name else []))
        first = name.split(".")[0]
        if first in tops:
            return name
        if first not in sys.stdlib_module_names and f"{package}.{first}" in mods:
            return f"{package}.{name}"  # a sibling, found through the script directory on sys.path
        return None

    edges = []
    for node in ast.walk(tree):
        targets: list[str | None] = []
        if isinstance(node, ast.Import):
            targets = [_resolve(d, mods) for a in node.names if (d := dotted(a.name))]
        elif isinstance(node, ast.ImportFrom):
            base = dotted(node.module or "", node.level)
            if base is not None:
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else _resolve(base, mods)
                           for a in node.names]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name in DYNAMIC_IMPORTS and (d := dotted(node.args[0].value)):
                targets = [_resolve(d, mods)]
        edges += [(t, node.lineno) for t in dict.fromkeys(targets) if t is not None and t != module]
    return edges


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of more than one module, each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def import_circles() -> list[tuple[list[str], list[str]]]:
    """Every import circle among companion/, simlink/, mission/, bench/: (its modules, the imports inside it)."""
    mods = _module_files()
    edges = {m: _import_edges(m, p, mods) for m, p in mods.items()}
    graph = {m: {t for t, _ in es} for m, es in edges.items()}
    circles = []
    for comp in _strongly_connected(graph):
        members = set(comp)
        inside = [f"{m} -> {t} ({mods[m].relative_to(ROOT)}:{line})"
                  for m in comp for t, line in edges[m] if t in members]
        circles.append((comp, inside))
    return circles


def test_the_circle_finder_finds_circles(tmp_path):
    """The finder itself: strongly connected components of a made-up graph, and the import rules on made-up
    sources (relative imports, `from pkg import mod` against a name, imports in functions and under TYPE_CHECKING,
    re-exports of a package `__init__`, a literal dynamic import, a sibling found through a script's directory)."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"f"}, "f": {"e"}, "g": set()}
    assert _strongly_connected(graph) == [["a", "b", "c"], ["e", "f"]]
    sources = {
        "p/__init__.py": "from p.m import thing\n",  # a re-export: p -> p.m
        "p/m.py": "import os\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import n\n",
        "p/n.py": "def f():\n    from p import thing\n    from p import m\n",  # a name of p, then module p.m
        "p/q/__init__.py": "",
        "p/q/r.py": "from .. import n\nfrom ..m import thing\nimport p.q\n",
        "s/run.py": "import json\nimport hosts\n__import__('p.n')\n",
        "s/hosts.py": "from run import fmt\nimport numpy\n",
    }
    for rel, text in sources.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    mods = {".".join(Path(rel).with_suffix("").parts).removesuffix(".__init__"): tmp_path / rel for rel in sources}
    edges = {m: sorted({t for t, _ in _import_edges(m, p, mods)}) for m, p in mods.items()}
    assert edges == {"p": ["p.m"], "p.m": ["p.n"], "p.n": ["p", "p.m"], "p.q": [], "p.q.r": ["p.m", "p.n", "p.q"],
                     "s.run": ["p.n", "s.hosts"], "s.hosts": ["s.run"]}
    graph = {m: set(ts) for m, ts in edges.items()}
    assert _strongly_connected(graph) == [["p", "p.m", "p.n"], ["s.hosts", "s.run"]]
    real = _module_files()
    world = {t for t, _ in _import_edges("simlink.world", real["simlink.world"], real)}
    assert {"simlink.endpoint.vehicle", "companion.link.codec"} <= world


MAX_MODULES_PER_FOLDER = 15  # a folder is one concept: a sixteenth module asks for a subfolder


def test_no_folder_holds_more_than_15_modules():
    """Every folder of the code (companion/, simlink/, mission/, bench/ and their subfolders) holds at most 15
    modules, so the folder tree stays the architecture docs/architecture.md draws."""
    crowded = {}
    for pkg in (*PACKAGES, "bench"):
        for folder in [ROOT / pkg, *(d for d in (ROOT / pkg).rglob("*") if d.is_dir())]:
            n = len(list(folder.glob("*.py")))
            if n > MAX_MODULES_PER_FOLDER:
                crowded[str(folder.relative_to(ROOT))] = n
    assert not crowded, crowded


def test_no_import_circles():
    """No module of companion/, simlink/, mission/ or bench/ reaches itself through imports, counting every
    import (in functions and under TYPE_CHECKING too: a circle hidden from the interpreter is still one)."""
    circles = import_circles()
    assert not circles, "import circles:\n" + "\n".join(
        f"  {' '.join(comp)}\n" + "".join(f"      {e}\n" for e in inside) for comp, inside in circles)


# ------------------------------------------------------------------ the autopilot personality
def test_each_personality_implements_the_whole_protocol():
    """PX4's Commander and ArduCopter have every member VehicleCore calls (simlink/autopilot/personality.py), and
    the arming and mode bookkeeping is written once (ModeMachine), not in each."""
    from simlink.autopilot.ardupilot import ArduCopter
    from simlink.autopilot.commander import Commander
    from simlink.autopilot.personality import ModeMachine, Personality
    from simlink.config import VehicleConfig

    members = {n for n in vars(Personality) if not n.startswith("_")}
    assert {"command", "on_message", "supervise", "take_transitions", "configure", "offboard_flying", "fly",
            "control", "autopilot", "armed", "mode", "custom_mode", "base_mode", "system_status"} <= members
    for cls in (Commander, ArduCopter):
        assert issubclass(cls, ModeMachine)
        p = cls.from_config(VehicleConfig())
        assert all(hasattr(p, n) for n in members), (cls, sorted(n for n in members if not hasattr(p, n)))
        assert not {"_arm", "_disarm", "_enter", "take_transitions"} & set(vars(cls)), cls


def test_the_vehicle_keeps_one_personality_and_never_asks_which():
    """VehicleCore routes to its personality without branching on which it is: no `ardupilot` attribute, no test of
    the configured autopilot but the one table lookup (PERSONALITIES), no test of the personality's type."""
    tree = ast.parse((ROOT / "simlink/endpoint/vehicle.py").read_text())
    attrs = [n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)]
    assert "ardupilot" not in attrs and attrs.count("autopilot") == 1  # PERSONALITIES.get(cfg.autopilot, ...)
    classes = {"Commander", "ArduCopter", "ModeMachine"}
    type_tests = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
                  and n.func.id in ("isinstance", "type") and classes & {x.id for x in ast.walk(n) if
                                                                       isinstance(x, ast.Name)}]
    assert not type_tests, type_tests


def test_the_companion_is_a_router_of_at_most_300_lines():
    """`Companion` (companion/core.py) routes between its links and its parts; a job that grows it past 300 lines
    asks for a part of its own (vehicle/, estimates.py, gate.py, progress.py, outbox.py, ...)."""
    tree = ast.parse((ROOT / "companion" / "core.py").read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Companion"]
    assert cls.end_lineno - cls.lineno + 1 <= 300

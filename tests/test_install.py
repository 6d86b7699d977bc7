"""Installed outside the checkout: the project's wheel, built from its files with the venv's own setuptools (no
index: `--no-build-isolation --no-index`), installed into a fresh virtual environment (`--no-deps`), flies from
another directory: `rendezvous run`, `run --batch` and `sweep --engine fleet`, with every module of the project
imported from that environment and none from the checkout.

The fresh environment gets the dependencies (pymavlink, numpy, matplotlib, dask, ...) from this venv's
site-packages through a `.pth` file holding that directory as a plain path line: the directory is put on sys.path,
but the `.pth` files inside it are not run (only a site directory's are), so this venv's editable-install hook,
which maps `mission` to the checkout, never loads there."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("companion", "simlink", "mission")


def _run(argv: list[str], cwd: Path, timeout_s: float, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s,
                          stdin=subprocess.DEVNULL)


def _ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"{proc.args}\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The wheel (built from a copy of the project's files: a build in the checkout would leave build/ there,
    whose stale modules setuptools would ship in the next wheel) and a fresh venv with it installed."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp / "dist"
    _ok(_run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
              "-w", str(dist), str(src)], tmp, 180))
    wheels = list(dist.glob("rendezvous-*.whl"))
    assert len(wheels) == 1, wheels
    venv = tmp / "venv"
    _ok(_run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, 60))
    python = venv / "bin" / "python"
    _ok(_run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "-q",
              str(wheels[0])], tmp, 180))
    purelib = Path(_ok(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp,
                            30)).stdout.strip())
    ours = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}  # this venv's: the dependencies
    (purelib / "rendezvous-test-deps.pth").write_text("".join(f"{p}\n" for p in sorted(ours)))
    work = tmp / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return {"wheel": wheels[0], "venv": venv, "python": python, "work": work, "env": env}


def test_the_wheel_holds_the_three_packages_and_the_embedded_mission(installed: dict) -> None:
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    assert "mission/spec/paper.toml" in names  # package data: the embedded default mission
    assert {"mission/api.py", "mission/cli/main.py", "companion/core.py", "simlink/world.py"} <= names
    tops = {n.split("/")[0] for n in names}
    assert tops - set(PACKAGES) == {next(t for t in tops if t.endswith(".dist-info"))}, tops  # no tests/, bench/
    entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "rendezvous = mission.cli.main:main" in zipfile.ZipFile(installed["wheel"]).read(entry).decode()


def test_the_fresh_venv_imports_the_project_from_itself_not_the_checkout(installed: dict) -> None:
    probe = ("import json, sys\n"
             "import companion, mission, simlink\n"
             "from mission.spec.schema import load\n"
             "m = load(None)\n"  # the embedded mission, read as package data
             "print(json.dumps({'files': [p.__file__ for p in (companion, mission, simlink)], 'name': m.name,"
             " 'path': sys.path}))\n")
    out = json.loads(_ok(_run([str(installed["python"]), "-c", probe], installed["work"], 60,
                              installed["env"])).stdout)
    venv = installed["venv"].resolve()
    for f in out["files"]:
        assert Path(f).resolve().is_relative_to(venv), (f, venv)
    assert out["name"] == "paper"
    assert not any(Path(p).resolve() == REPO for p in out["path"] if p), out["path"]


def test_rendezvous_run_stack_and_batch_from_another_directory(installed: dict) -> None:
    """The console script of the fresh venv flies the paper scenario, whole stack then batch: every UAV arrives,
    tlogs, metrics and plots are written where asked, and both runs agree (tests/test_cli_runs.py's bound)."""
    exe, work, env = str(installed["venv"] / "bin" / "rendezvous"), installed["work"], installed["env"]
    _ok(_run([exe, "run", "--quiet", "--out", "stack"], work, 240, env))
    stack = json.loads((work / "stack" / "metrics.json").read_text())
    assert stack["arrived_all"] and stack["clock"] == "lockstep" and not stack["failures"]
    assert len(list((work / "stack").glob("*.tlog"))) >= 6 and (work / "stack" / "trajectories.png").exists()
    _ok(_run([exe, "run", "--batch", "--quiet", "--out", "batch"], work, 240, env))
    batch = json.loads((work / "batch" / "metrics.json").read_text())
    assert batch["arrived_all"] and batch["clock"] == "batch"
    for r, per in stack["arrival_s"].items():
        for uav, t in per.items():
            assert abs(batch["arrival_s"][r][uav] - t) <= 1e-6


def test_rendezvous_sweep_on_the_fleet_engine_from_another_directory(installed: dict) -> None:
    """A small fleet sweep on a local Dask cluster whose worker runs the fresh venv's interpreter."""
    exe, work, env = str(installed["venv"] / "bin" / "rendezvous"), installed["work"], installed["env"]
    _ok(_run([exe, "sweep", "--engine", "fleet", "--uavs", "2", "--seeds", "1-2", "--workers", "1", "--out",
              "sweep"], work, 240, env))
    rows = [json.loads(line) for line in (work / "sweep" / "sweep.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all(r["arrived_all"] and not r["error"] for r in rows)  # 2 laws x 2 seeds
    assert {r["law"] for r in rows} == {"paper", "logn"} and all(r["spread_s@1"] is not None for r in rows)

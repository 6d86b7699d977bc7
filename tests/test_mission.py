"""Mission files: the embedded default, validation with one clear line, round trip, and the dependency rule."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from mission.spec.schema import (
    TABLES,
    Gains,
    Mission,
    MissionError,
    Rates,
    load,
    parse,
    random_mission,
    table_keys,
    to_toml,
)

ROOT = Path(__file__).resolve().parents[1]


def test_default_is_the_paper_scenario():
    m = load()
    assert [v.start_m for v in m.vehicles] == [(4.0, -20.0, 0.1), (8.0, 20.0, 3.0)]
    assert [v.altitude_m for v in m.vehicles] == [1.0, 1.5]
    assert m.airframe.mass_kg == 0.65 and m.airframe.iz_kgm2 == 1.3e-2
    assert m.gains.attitude_poles == (10.0, 15.0) and m.gains.altitude_poles == (2.0, 3.0)
    assert (m.gains.k1, m.gains.k2, m.gains.k3) == (0.2, 1.0, 1.0)
    assert m.rates.physics_hz == 1000.0 and m.rates.control_hz == 50.0


def test_round_trip_through_toml(tmp_path):
    m = random_mission(load(), 7, seed=11)
    p = tmp_path / "m.toml"
    p.write_text(to_toml(m))
    assert load(p) == m


BASE = '[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\naltitude_m = 1.0\n'


@pytest.mark.parametrize("text, field", [
    ("[mission\n", "invalid TOML"),
    ("[mission]\nbogus = 1\n" + BASE, "mission.bogus: unknown key"),
    ("[clock]\nmode = 'fast'\n" + BASE, "clock.mode"),
    ("[gains]\nk1 = -0.2\n" + BASE, "gains.k1"),
    ("[gains]\nxy_poles = [2.0]\n" + BASE, "gains.xy_poles"),
    ("[rates]\ncontrol_hz = 3000\n" + BASE, "rates.control_hz"),
    ("[airframe]\nmass_kg = 'heavy'\n" + BASE, "airframe.mass_kg"),
    ("[mission]\nradii_m = []\n" + BASE, "mission.radii_m"),
    (BASE + BASE, "vehicles[1].id: 1 is used twice"),
    ('[[vehicles]]\nid = 0\nstart_m = [0, 0, 0]\naltitude_m = 1.0\n', "vehicles[0].id"),
    ('[[vehicles]]\nid = 1\nstart_m = [0, 0]\naltitude_m = 1.0\n', "vehicles[0].start_m"),
    ('[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\n', "vehicles[0].altitude_m: missing"),
    ("[ports]\nvehicle_base = 20000\npeer_base = 20001\n" + BASE + BASE.replace("id = 1", "id = 2"),
     "ports.peer_base"),
    ("", "vehicles: missing"),
    ("[clock]\npeer_wait_s = 2.0\n" + BASE, "clock.peer_wait_s: must be < clock.lockstep_timeout_s (2.0), got 2.0"),
    ("[clock]\nlockstep_timeout_s = 0\n" + BASE, "clock.lockstep_timeout_s: must be > 0.0"),
])
def test_bad_file_names_field_and_problem(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(MissionError) as err:
        load(p)
    msg = str(err.value)
    assert field in msg and "\n" not in msg


def test_cli_reports_one_line_and_exit_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[gains]\nk2 = 'x'\n" + BASE)
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "companion", "--mission", str(p), "--id", "1",
                           "--vehicle", "udpin://127.0.0.1:0"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "gains.k2" in proc.stderr


def test_parse_accepts_minimal_document():
    m = parse({"vehicles": [{"id": 3, "start_m": [1, 2, 0], "altitude_m": 2}]})
    assert m.ids == [3] and m.vehicles[0].heading_deg is None


def _imports(pkg: str) -> set[str]:
    found = set()
    for f in (ROOT / pkg).rglob("*.py"):
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module.split(".")[0])
    return found


def test_dependency_rule():
    """companion imports neither simlink nor mission; simlink only what it shares with the flight software:
    companion.link (the wire), companion.frames, companion.airframe, companion.translation (the vehicle's
    hold/land controller is the companion's translational feedback linearization, reused, not re-derived), and
    companion.control.arrays (the array namespace the simulator's formulas are written against, floats or a fleet's
    arrays)."""
    assert not _imports("companion") & {"simlink", "mission"}
    assert "mission" not in _imports("simlink")
    for f in (ROOT / "simlink").rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("companion"):
                assert node.module.startswith(("companion.link", "companion.frames", "companion.control.airframe",
                                               "companion.control.translation", "companion.control.arrays")), \
                    (f, node.module)


@pytest.mark.parametrize("key", ["a\nb", "tab\there", "x y", "\x00", 7])
def test_unknown_key_error_quotes_the_name_and_stays_one_line(key):
    """A key drawn by hypothesis once held a newline and made a two-line error: user-given names are quoted
    (repr) and the message is always one line."""
    with pytest.raises(MissionError) as exc:
        parse({"rendezvous": {key: 1}})
    text = str(exc.value)
    assert "\n" not in text and text.isprintable()
    assert text.startswith(f"rendezvous.{key!r}: unknown key")


# ------------------------------------------------------------------ the clock's two lockstep bounds
def test_clock_bounds_default_as_before_and_round_trip(tmp_path):
    """[clock] owns both lockstep bounds; paper.toml's are the former constants (2 s barrier, 1 s peer wait)."""
    m = load()
    assert (m.lockstep_timeout_s, m.peer_wait_s) == (2.0, 1.0)
    assert parse({"vehicles": [{"id": 1, "start_m": [0, 0, 0], "altitude_m": 1}]}).peer_wait_s == 1.0
    text = to_toml(replace(m, lockstep_timeout_s=0.05, peer_wait_s=0.025))
    assert "lockstep_timeout_s = 0.05\npeer_wait_s = 0.025\n" in text
    p = tmp_path / "m.toml"
    p.write_text(text)
    assert (load(p).lockstep_timeout_s, load(p).peer_wait_s) == (0.05, 0.025)


def test_inconsistent_clock_bounds_are_one_line_naming_both_fields(tmp_path):
    """peer_wait_s >= lockstep_timeout_s: one MissionError line that names both fields, exit 2 from `run`."""
    p = tmp_path / "bad.toml"
    p.write_text("[clock]\nlockstep_timeout_s = 0.5\npeer_wait_s = 0.75\n" + BASE)
    with pytest.raises(MissionError) as err:
        load(p)
    assert str(err.value) == f"{p}: clock.peer_wait_s: must be < clock.lockstep_timeout_s (0.5), got 0.75"
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", str(p), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stderr.strip() == f"error: {err.value}"
    assert not (tmp_path / "o").exists()  # nothing started


def test_simulator_clock_and_companions_share_the_missions_bounds():
    """build makes the simulator's ClockConfig and every companion's peer wait from the one [clock] pair, and
    ClockConfig itself refuses a pair where the companions would outwait the barrier."""
    from mission.spec.build import companion_config
    from mission.spec.simbuild import clock_config
    from simlink.world import ClockConfig

    m = replace(load(), lockstep_timeout_s=0.05, peer_wait_s=0.025)
    clock = clock_config(m, expect=2)
    assert (clock.lockstep_timeout_s, clock.peer_wait_s, clock.expect, clock.period_s) == (0.05, 0.025, 2, 0.02)
    assert {companion_config(m, i).peer_wait_s for i in m.ids} == {0.025}
    assert ClockConfig().peer_wait_s is None  # a simulator alone knows no companion
    for wait_s in (0.05, 0.5, 0.0):
        with pytest.raises(ValueError, match="peer_wait_s"):
            ClockConfig(lockstep_timeout_s=0.05, peer_wait_s=wait_s)
    with pytest.raises(ValueError, match="lockstep_timeout_s"):
        ClockConfig(lockstep_timeout_s=0.0)


def test_vehicle_impairment_writes_a_consistent_pair_into_the_run_mission():
    """`run --impair vehicle:...` shortens both bounds in the mission every process reads (no separate
    --lockstep-timeout for the simulator): 0.05 s barrier, 0.025 s peer wait, never longer than the mission's."""
    from mission.net.impair import Impairment
    from mission.stack.launch import mission_as_flown

    m = load()
    flown = mission_as_flown(m, {"vehicle": Impairment(loss=0.05)})
    assert (flown.lockstep_timeout_s, flown.peer_wait_s) == (0.05, 0.025)
    assert parse(tomllib.loads(to_toml(flown))) == flown  # valid: the peer wait ends first
    assert mission_as_flown(m, {"peers": Impairment(loss=0.3)}) is m
    tight = replace(m, lockstep_timeout_s=0.02, peer_wait_s=0.01)
    assert mission_as_flown(tight, {"vehicle": Impairment(loss=0.05)}) == tight


# ------------------------------------------------------------------ every default written once
def test_parse_defaults_are_the_dataclass_defaults():
    """A minimal document gets exactly the dataclasses' defaults (declared once, on the fields)."""
    m = parse({"vehicles": [{"id": 1, "start_m": [0, 0, 0], "altitude_m": 1}]})
    assert replace(m, vehicles=()) == Mission()
    assert m.rates == Rates() and m.gains == Gains()


def test_every_declared_key_is_read_and_written():
    """Each table's keys are what parse accepts and what to_toml writes, in that order."""
    m = replace(load(), key_file="/k", start_utc_ms=1_767_225_602_500, start_after_ready_s=3.0)  # optional keys set
    doc = tomllib.loads(to_toml(m))
    for t in TABLES:
        assert list(doc[t]) == [k.name for k in table_keys(t)], t
    assert parse(doc) == m

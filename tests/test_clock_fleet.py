"""One clock across vehicles (docs/clock.md), end to end: a fleet whose autopilots booted at different times
flies exactly the run of a fleet with one boot time, because the companions stamp, age and start in UTC; the old
boot-time stamping, forced by `CompanionConfig.boot_time_stamps`, breaks it. Batch (the very cores) and the full
multi-process stack, with `verify` and `report` on the latter."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import assert_clean_lockstep

import mission.engines.batch as batch_mod
from companion.arrival import first_crossing
from companion.link.codec import Codec
from companion.link.tlog import read_tlog
from mission.spec.schema import Mission, load, random_mission, to_toml

OFFSETS_N5_S = (0.0, 7.3, 123.4, 0.9, 40.0)  # five different boot offsets
OFFSETS_PAPER_S = (7.3, 123.4)


def _booted(m: Mission, offsets: tuple[float, ...]) -> Mission:
    return replace(m, vehicles=tuple(replace(v, boot_offset_s=o) for v, o in zip(m.vehicles, offsets, strict=True)))


def _n5() -> Mission:
    return random_mission(load(None), 5, 1)


@pytest.fixture(scope="module")
def equal_boot(batch_flight) -> dict[str, dict]:
    """Batch metrics of the paper scenario (both laws) and the N = 5 mission with every boot time equal (the
    session's shared batch flights, tests/conftest.py)."""
    paper = load(None)
    return {"paper": batch_flight(paper)[1], "paper-law": batch_flight(replace(paper, law="paper"))[1],
            "n5": batch_flight(_n5())[1]}


@pytest.mark.parametrize("name", ["paper", "paper-law", "n5"])
def test_batch_boot_offsets_change_nothing(equal_boot: dict[str, dict], name: str) -> None:
    """Lockstep, the same cores: arrivals and spreads bitwise equal to the equal-boot run (the UTC offset of
    every vehicle is exact: SYSTEM_TIME samples both clocks on whole milliseconds)."""
    base = {"paper": load(None), "paper-law": replace(load(None), law="paper"), "n5": _n5()}[name]
    offsets = OFFSETS_N5_S if name == "n5" else OFFSETS_PAPER_S
    got = batch_mod.Batch(_booted(base, offsets)).run()
    assert got["arrived_all"]
    assert got["arrival_s"] == equal_boot[name]["arrival_s"] and got["spread_s"] == equal_boot[name]["spread_s"]


def test_boot_time_stamping_would_have_broken_it(equal_boot: dict[str, dict], monkeypatch: pytest.MonkeyPatch
                                                 ) -> None:
    """The old time base (peer stamps, aging and the start in each vehicle's boot time) on the same N = 5 fleet:
    a vehicle 0.9-123.4 s ahead starts that much earlier on the common clock (clamped by its own readiness) and
    its peers' stamps fall outside the admission window (0.5 s ahead, 1 s old), so every companion rejects
    distances and nothing corrects the start skew: the spread at 0.1 m is the skew, seconds, against 0.6 us.
    Measured: 2.19 s; bound 0.5 s (>> the 1 us of the UTC run)."""
    real = batch_mod.companion_config
    monkeypatch.setattr(batch_mod, "companion_config",
                        lambda *a, **k: replace(real(*a, **k), boot_time_stamps=True))
    b = batch_mod.Batch(_booted(_n5(), OFFSETS_N5_S))
    got = b.run()
    assert equal_boot["n5"]["spread_s"]["0.1"] < 1e-6
    assert got["spread_s"]["0.1"] is not None and got["spread_s"]["0.1"] > 0.5
    rejected = [c.peers.dropped["future_stamp"] + c.peers.dropped["stale_stamp"] for c in b.companions]
    assert all(n > 1000 for n in rejected), rejected  # each companion: most of every peer's stream


def test_ready_rule_starts_every_companion_at_one_utc_instant(equal_boot: dict[str, dict]) -> None:
    """`start_after_ready_s = 1`: every companion starts at the same UTC instant, 1 s after the last one was
    ready, whatever its boot clock; from that start the flight is the default rule's run (the UAVs held at rest
    at their starts either way): arrivals after the start within 1 ns of it."""
    m = _booted(_n5(), OFFSETS_N5_S)
    b = batch_mod.Batch(replace(m, start_after_ready_s=1.0))
    b.run()
    starts = {c.time.utc_ms(c.start_ms) for c in b.companions}
    readies = [c.time.ready.own_ready_ms for c in b.companions]
    assert len(starts) == 1 and starts == {max(readies) + 1000}
    start_s = (starts.pop() - m.epoch_utc_ms) / 1000.0
    default = equal_boot["n5"]
    for r in m.radii_m:
        for v, tr in b.traces.items():
            t = first_crossing(tr.t_s, tr.rho_m, r, start_s)
            assert t is not None
            assert abs((t - start_s) - default["arrival_s"][f"{r:g}"][str(v)]) < 1e-9


# ------------------------------------------------------------------------------------------- full stack
def _run(tmp: Path, m: Mission) -> tuple[Path, dict]:
    out = tmp / m.name
    mission = tmp / f"{m.name}.toml"
    mission.write_text(to_toml(m))
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", str(mission), "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert_clean_lockstep(metrics)
    return out, metrics


@pytest.mark.parametrize("name", ["paper", "n5"])
def test_full_stack_with_boot_offsets_matches_equal_boot_verify_and_report(
        equal_boot: dict[str, dict], tmp_path: Path, name: str) -> None:
    """The processes over MAVLink, each vehicle with its own boot clock: arrivals within 1 us of the equal-boot
    run (the stack agrees with batch to float32 precision of the logged positions, ~0.2 us: README); `verify`
    regenerates every setpoint bitwise; `report` gives what `run` wrote; the logs hold the offset estimates
    (the companions' SYSTEM_TIME on the monitor link: UTC - boot = the epoch - that vehicle's boot offset)."""
    base, offsets = (load(None), OFFSETS_PAPER_S) if name == "paper" else (_n5(), OFFSETS_N5_S)
    m = replace(_booted(base, offsets), name=f"{name}-booted")
    out, got = _run(tmp_path, m)
    want = equal_boot[name]
    for r, arr in want["arrival_s"].items():
        for v, t in arr.items():
            assert abs(got["arrival_s"][r][v] - t) < 1e-6, (r, v)
        assert abs(got["spread_s"][r] - want["spread_s"][r]) < 1e-6
    verify = subprocess.run([sys.executable, "-m", "mission.cli", "verify", str(out)], capture_output=True,
                            text=True, timeout=300)
    assert verify.returncode == 0 and "verify: OK" in verify.stdout, verify.stdout + verify.stderr
    report = subprocess.run([sys.executable, "-m", "mission.cli", "report", str(out), "--no-plots",
                             "--out", str(tmp_path / "report")], capture_output=True, text=True, timeout=300)
    assert report.returncode == 0, report.stdout + report.stderr
    again = json.loads((tmp_path / "report" / "metrics.json").read_text())
    for key in ("arrival_s", "spread_s", "mean_arrival_s", "start_s", "peak_tilt_deg"):
        assert again[key] == got[key], key
    codec = Codec(255, 0)
    for v, off in zip(m.vehicles, offsets, strict=True):
        records, _ = read_tlog(out / f"companion_v{v.id}_monitor.tlog")
        est = {st.time_unix_usec - 1000 * st.time_boot_ms for _, f in records for st in codec.parse(f)
               if st.get_type() == "SYSTEM_TIME"}
        assert est == {m.epoch_utc_ms * 1000 - round(off * 1e6)}, (v.id, est)

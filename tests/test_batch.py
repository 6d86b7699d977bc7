"""Batch mode (the cores wired through the in-memory network) against the full stack, sample for sample."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

from conftest import assert_clean_lockstep

from mission.analysis import metrics as mx
from mission.engines.batch import Batch
from mission.spec.schema import load


def test_batch_k_r_trace_equals_the_stack_monitor_log(tmp_path: Path) -> None:
    """Same mission, same cores: batch records exactly the K_r samples (stamps and float32 values) that the
    lockstep stack's companions sent on their monitor links. (Batch used to peek at bytes and also take the
    "rho" frames, recording K_r twice per tick, once with the previous tick's value.)"""
    out = tmp_path / "stack"
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", "--law", "paper", "--quiet", "--out",
                           str(out)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert_clean_lockstep(json.loads((out / "metrics.json").read_text()))
    batch = Batch(replace(load(None), law="paper"))
    batch.run()
    for vid in (1, 2):
        stack = mx.Trace()
        mx.read_gains(out / f"companion_v{vid}_monitor.tlog", vid, stack)
        ours = batch.traces[vid]
        assert len(set(ours.kr_t_s)) == len(ours.kr_t_s)  # one sample per control tick
        # batch stops exactly TAIL_MS after the last arrival; the stack stops by the same rule but some ticks
        # later (the launcher's stop races the flight by design): it covers batch's whole trace but the tail
        n = min(len(ours.kr), len(stack.kr))
        assert n > 1000 and n >= len(ours.kr) - 2
        assert stack.kr_t_s[:n] == ours.kr_t_s[:n] and stack.kr[:n] == ours.kr[:n]

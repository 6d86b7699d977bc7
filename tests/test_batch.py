"""Batch mode (the cores wired through the in-memory network) against the full stack, sample for sample."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from conftest import PAPER_COMPARE, Flight, assert_clean_lockstep

from mission.analysis import metrics as mx
from mission.spec.schema import load


def test_batch_k_r_trace_equals_the_stack_monitor_log(flight: Callable[..., Flight],
                                                       batch_flight: Callable[..., tuple[Any, dict]]) -> None:
    """Same mission, same cores: batch records exactly the K_r samples (stamps and float32 values) that the
    lockstep stack's companions sent on their monitor links. (Batch used to peek at bytes and also take the
    "rho" frames, recording K_r twice per tick, once with the previous tick's value.) The stack run is the
    paper-law half of the session's `run --compare --law paper` (what `run --law paper` flies)."""
    run = flight(*PAPER_COMPARE).expect(0)
    out = run.out / "protocol"
    assert_clean_lockstep(run.metrics("protocol"))
    batch, _ = batch_flight(replace(load(None), law="paper"))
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

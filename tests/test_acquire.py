"""companion/vehicle/acquire.py: the vehicle stream's 8-bit sequence ordering and the retried command, alone."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.vehicle.acquire import PendingCommand, StreamOrder


@settings(max_examples=200, derandomize=True)
@given(start=st.integers(0, 255), steps=st.lists(st.integers(1, 127), min_size=1, max_size=40))
def test_positions_follow_the_stream_across_wraps(start: int, steps: list[int]) -> None:
    """Frames up to 127 apart are placed exactly, however often the 8-bit counter wraps."""
    order, pos = StreamOrder(), start
    assert order.position(start) == start
    for step in steps:
        pos += step
        assert order.position(pos % 256) == pos
    assert order.newest == pos


def test_a_late_frame_is_placed_behind_and_gives_no_mode() -> None:
    order = StreamOrder()
    assert order.position(250) == 250 and order.newer_mode(250)
    assert order.position(4) == 260  # wrapped: 10 ahead
    assert order.position(245) == 245  # 15 behind the newest: reordered on the way
    assert order.newest == 260
    assert not order.newer_mode(245) and not order.newer_mode(250)
    assert order.newer_mode(260) and order.mode_from == 260


def test_a_command_goes_out_at_once_then_every_retry_until_done() -> None:
    cmd = PendingCommand(retry_s=0.5)
    assert cmd.due(0.0) is None and cmd.next_wall == math.inf  # nothing asked: nothing to wake for
    cmd.ask(176, (1.0, 6.0))
    assert cmd.next_wall == -math.inf
    assert cmd.due(10.0) == (176, (1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert cmd.due(10.4) is None and cmd.next_wall == 10.5
    assert cmd.due(10.5) == (176, (1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    cmd.ask(400, (1.0,))  # a new command replaces the pending one and goes out at once
    assert cmd.due(10.6) == (400, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    cmd.done()
    assert cmd.command is None and cmd.due(99.0) is None and cmd.next_wall == math.inf

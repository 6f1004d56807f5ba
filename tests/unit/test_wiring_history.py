"""`History.context` before the context window is full: the pad is the episode's first frame,
the missing past actions come first and hold the first frame's state (hand-built frames)."""

from __future__ import annotations

import torch

from lerobot_feelworld.history import History
from lerobot_feelworld.world_model.model import Frames


def _frame(value: float) -> Frames:
    """A (B=1, T=1) frame whose latents and state all equal `value`."""
    return Frames(
        visual=torch.full((1, 1, 2, 3), value),
        tactile=None,
        state=torch.full((1, 1, 4), value),
        contact=torch.zeros(1, 1),
    )


def _history(c: int = 4) -> History:
    return History(c, 4, hold=lambda state: state + 100.0)  # the hold action: state + 100


def test_context_pads_with_the_first_frame_in_front():
    h = _history()
    for v in (1.0, 2.0):
        h.add_frame(_frame(v))
    context, _ = h.context()
    assert context.visual[0, :, 0, 0].tolist() == [1.0, 1.0, 1.0, 2.0]
    assert context.state[0, :, 0].tolist() == [1.0, 1.0, 1.0, 2.0]


def test_missing_past_actions_come_first_and_hold_the_first_frame():
    h = _history()
    h.add_frame(_frame(1.0))
    h.add_action(torch.full((1, 4), 7.0))
    h.add_frame(_frame(2.0))
    context, past = h.context()
    assert past.shape == (1, 3, 4)
    # Two pads, each the action holding frame 0's state (1 + 100), then the executed action.
    assert past[0, :, 0].tolist() == [101.0, 101.0, 7.0]


def test_full_history_keeps_the_latest_frames_and_actions_in_order():
    h = _history(c=3)
    for v in range(5):
        h.add_frame(_frame(float(v)))
        h.add_action(torch.full((1, 4), 10.0 + v))
    context, past = h.context()
    assert context.visual[0, :, 0, 0].tolist() == [2.0, 3.0, 4.0]
    assert past[0, :, 0].tolist() == [13.0, 14.0]

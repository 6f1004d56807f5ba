"""`History`: the observed frames and executed actions of the current episode, as the context
the world model plans from."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import torch
from torch import Tensor

from lerobot_feelworld.world_model.model import Frames


class History:
    """The last `n_context` frames (B, 1) and the actions executed between them (B, A).

    `hold(state)` maps a normalised state (B, state_dim) to the action that holds it, or None
    when the state and the action have different layouts."""

    def __init__(self, n_context: int, action_dim: int, hold: Callable[[Tensor], Tensor | None]):
        self.n_context = n_context
        self.action_dim = action_dim
        self.hold = hold
        self.clear()

    def clear(self) -> None:
        self.frames: deque[Frames] = deque(maxlen=self.n_context)
        self.actions: deque[Tensor] = deque(maxlen=max(self.n_context - 1, 1))

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def batch(self) -> int | None:
        return self.frames[-1].visual.shape[0] if self.frames else None

    @property
    def last_action(self) -> Tensor | None:
        return self.actions[-1] if self.actions else None

    def add_frame(self, frame: Frames) -> None:
        if self.frames and frame.visual.shape[0] != self.batch:
            raise ValueError(
                f"observation batch {frame.visual.shape[0]} differs from the history's {self.batch}: "
                "call reset() between episodes"
            )
        self.frames.append(frame)

    def add_action(self, action: Tensor) -> None:
        self.actions.append(action)

    def context(self) -> tuple[Frames, Tensor]:
        """The history as (B, C) frames and (B, C-1, A) actions.

        Until C frames have been seen, the first frame is repeated (as LeRobot pads the start
        of an episode) and missing past actions are the action that holds the first frame's
        state (zeros, the dataset's mean action, when the layouts differ).
        """
        frames = list(self.frames)
        c = self.n_context
        frames = [frames[0]] * (c - len(frames)) + frames
        context = Frames.cat(frames)
        b, a = context.visual.shape[0], self.action_dim
        past = list(self.actions)[-(c - 1) :] if c > 1 else []
        hold = self.hold(frames[0].state[:, -1])
        fill = (hold if hold is not None else context.visual.new_zeros(b, a)).unsqueeze(1)
        past = [fill] * (c - 1 - len(past)) + [p.unsqueeze(1) for p in past]
        past_actions = torch.cat(past, dim=1) if past else context.visual.new_zeros(b, 0, a)
        return context, past_actions

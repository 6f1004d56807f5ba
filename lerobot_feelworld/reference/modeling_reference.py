"""The reference policies: the twin's scripted expert and uniformly random actions."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from lerobot_feelworld import features as F

from .configuration_reference import (
    EXPERT_ACTION_KEY,
    TWIN_STATE_KEY,
    RandomActionsConfig,
    TwinExpertConfig,
    TwinOracleConfig,
)


class _ReferencePolicy(PreTrainedPolicy):
    # LeRobot requires both on every subclass; the concrete policies below set their own.
    config_class = PreTrainedConfig
    name = "reference"

    def __init__(self, config, dataset_stats: Any = None, dataset_meta: Any = None, **kwargs: Any):
        super().__init__(config)
        config.validate_features()
        self.config = config
        # A parameter-free module still needs a device to report; this buffer carries it.
        self.register_buffer("_anchor", torch.zeros(()), persistent=False)

    def get_optim_params(self) -> list:
        return []

    def reset(self) -> None:
        pass

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict | None]:
        raise NotImplementedError(f"{self.name} is a reference policy with nothing to train")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self.select_action(batch).unsqueeze(1)


class TwinExpertPolicy(_ReferencePolicy):
    config_class = TwinExpertConfig
    name = "twin_expert"

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        if EXPERT_ACTION_KEY not in batch:
            raise KeyError(
                f"observation has no '{EXPERT_ACTION_KEY}' (have {sorted(batch)}): run the env with "
                "--env.expert_action=true"
            )
        action = batch[EXPERT_ACTION_KEY].float()
        if not torch.isfinite(action).all():
            raise ValueError(f"'{EXPERT_ACTION_KEY}' holds non-finite values; refusing to act")
        return action.reshape(action.shape[0], -1)


class TwinOraclePolicy(_ReferencePolicy):
    """See `TwinOracleConfig`. Acts in the env's units (rad, mm); one episode at a time."""

    config_class = TwinOracleConfig
    name = "twin_oracle"

    def __init__(self, config: TwinOracleConfig, **kwargs: Any):
        super().__init__(config, **kwargs)
        from lerobot_feelworld.eval import oracle as O

        self.protocol = O.Protocol(
            **{f: getattr(config, f) for f in O.Protocol.__dataclass_fields__ if f != "episode_length"}
        )
        self.planner = None
        self._seed: int | None = None
        self.latent = None
        self.sim = None
        self.task: str | None = None  # the task its twin is built for
        if config.task is not None:
            self._build(config.task)

    def _build(self, task: str) -> None:
        """The private twin of `task` (and, for cost=latent, the checkpoint's setup on it)."""
        from lerobot_feelworld.eval import oracle as O
        from lerobot_feelworld.sim.core import TwinSim

        config = self.config
        if self.sim is not None:
            self.sim.close()
        self.task, self.planner, self._seed = task, None, None
        if config.cost == "latent":
            # The checkpoint plans with the protocol's knobs (those the latent cost takes),
            # rendering in a private env.
            self.latent = O.latent_setup(
                config.checkpoint, task, config.image_size, self.protocol.latent_knobs()
            )
            self.sim = self.latent.env.sim
            return
        self.weights = O.StateWeights(*config.state_weights)
        self.sim = TwinSim(task)  # the private twin the planner steps (no rendering)
        self.stats = O.action_stats(self.sim, list(config.stats_seeds))
        self.scale = O.expert_step_scale(self.sim, list(config.stats_seeds))

    def reset(self) -> None:
        self.planner = None  # the next observation starts an episode: a new goal schedule
        self._seed = None
        if self.latent is not None:
            self.latent.policy.planning_world = None

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        from lerobot_feelworld.eval.oracle import OraclePlanner
        from lerobot_feelworld.sim.snapshot import decode_channel

        if TWIN_STATE_KEY not in batch:
            raise KeyError(
                f"observation has no '{TWIN_STATE_KEY}' (have {sorted(batch)}): run the env with --env.twin_state=true"
            )
        words = batch[TWIN_STATE_KEY]
        if words.shape[0] != 1:
            raise ValueError(
                f"twin_oracle plans one episode at a time: --eval.batch_size=1, got a batch of {words.shape[0]}"
            )
        task = channel_task(words[0].cpu().numpy())
        if self.config.task is not None and task != self.config.task:
            raise ValueError(
                f"twin_oracle: --policy.task={self.config.task}, but the env's twin_state channel carries "
                f"task {task} (--env.task={task}): leave out --policy.task (the oracle takes the env's task) "
                "or give both the same task"
            )
        if task != self.task:
            self._build(task)
        seed, snapshot = decode_channel(words[0].cpu().numpy(), self.sim)
        if self.latent is not None:
            return self._latent_action(seed, snapshot).to(self._anchor.device)
        if self.planner is None or seed != self._seed:
            self.sim.reset(seed)
            self.planner = OraclePlanner(self.sim, seed, self.protocol, self.stats, self.weights, self.scale)
            self._seed = seed
        snapshot.restore(self.sim)  # the env's twin, bit for bit
        action = torch.from_numpy(self.planner.act()).float().view(1, -1)
        return action.to(self._anchor.device)

    def _latent_action(self, seed: int, snapshot) -> Tensor:
        """cost=latent: the checkpoint's planner, its dynamics the twin restored from the channel."""
        from lerobot_feelworld.eval.oracle import LatentTwinOracle, env_batch

        setup = self.latent
        policy, env = setup.policy, setup.env
        if seed != self._seed:  # an episode starts: the expert's goals on its seed, a fresh history
            env.reset(seed=seed)
            policy.reset()
            policy.planning_world = LatentTwinOracle(
                policy.world, env, setup.pre, policy.action_mean, policy.action_std
            )
            self._seed = seed
        snapshot.restore(env.sim)  # the env's twin, bit for bit
        batch = env_batch(env._observation(), setup.pre)  # its observation, goals included, rendered
        return setup.post(policy.select_action(batch)).reshape(1, -1).float()


def channel_task(words) -> str:
    """The task (`--env.task` name) whose twin wrote a `twin_state` channel, read from its header
    (`sim.snapshot.encode_channel`: float64 values as 16-bit words; header value 2 is the task's
    index in sorted task names). Words that are not such a channel raise ValueError."""
    import numpy as np

    from lerobot_feelworld.sim.snapshot import _HEADER, CHANNEL_VERSION
    from lerobot_feelworld.sim.tasks import TASKS

    w = np.asarray(words, dtype=np.float64).reshape(-1)
    head = w[: 4 * _HEADER]
    if (
        w.size % 4
        or head.size < 4 * _HEADER
        or not np.all((head >= 0) & (head <= 65535) & (head == np.round(head)))
    ):
        raise ValueError(
            "twin_state channel: expected 16-bit words (whole numbers in [0, 65535]), got other values"
        )
    version, _, index = head.astype(np.uint16).view(np.float64)[:3]
    names = sorted(TASKS)
    if version != CHANNEL_VERSION or not (index == int(index) and 0 <= index < len(names)):
        raise ValueError(
            f"twin_state channel: version {version:g} (this twin: {CHANNEL_VERSION}), task index {index:g} "
            f"(known tasks: {names}): not a channel of this twin"
        )
    return names[int(index)]


class RandomActionsPolicy(_ReferencePolicy):
    config_class = RandomActionsConfig
    name = "random_actions"

    def __init__(self, config: RandomActionsConfig, **kwargs: Any):
        super().__init__(config, **kwargs)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.low = torch.tensor(config.action_low, dtype=torch.float32)
        self.high = torch.tensor(config.action_high, dtype=torch.float32)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        b = batch[F.STATE_KEY].shape[0]
        u = torch.rand(b, self.low.shape[0], generator=self.generator)
        return (self.low + u * (self.high - self.low)).to(self._anchor.device)

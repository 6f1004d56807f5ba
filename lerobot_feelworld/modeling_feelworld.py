"""FeelWorldPolicy: the FeelWorld world model as a LeRobot policy (the glue).

`forward` returns the training loss (L_tf + lambda_roll L_rollout) and each of its terms;
`select_action` plans with contact-aware CEM toward a goal (`set_goal`) in receding horizon.
The world model's verbs (encode, imagine, cost) are on `policy.world` (`lerobot_feelworld.world`);
the observation checks, the goal and the history are their own small classes
(`observation_guard`, `goals.GoalStore`, `history`); checkpoint checks are in `checkpoint`.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from lerobot_feelworld import checkpoint, folded, latent_cache, plan_timing
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import REACH_FRACTION, FeelWorldConfig
from lerobot_feelworld.goals import GoalStore, resolve_budget
from lerobot_feelworld.history import History
from lerobot_feelworld.observation_guard import ObservationGuard
from lerobot_feelworld.planning import action_space, latent_planner
from lerobot_feelworld.planning.cem import CEMResult
from lerobot_feelworld.planning.latent_planner import PlannerSettings

# Registers the processor steps, so that a saved pipeline loads by registry name.
from lerobot_feelworld.processor_feelworld import FeelWorldBatchStep  # noqa: F401
from lerobot_feelworld.video import quiet_torchcodec_fallback
from lerobot_feelworld.world import LatentNorm, WorldModel, label
from lerobot_feelworld.world_model.encoders import TactileEncoder, VisionEncoder
from lerobot_feelworld.world_model.kernels import Kernels
from lerobot_feelworld.world_model.model import FeelWorldModel, Frames

logger = logging.getLogger(__name__)
quiet_torchcodec_fallback()

SAFETENSORS_FILE = checkpoint.SAFETENSORS_FILE


class FeelWorldPolicy(PreTrainedPolicy):
    config_class = FeelWorldConfig
    name = "feelworld"

    def __init__(
        self,
        config: FeelWorldConfig,
        dataset_stats: dict[str, dict[str, Tensor]] | None = None,
        dataset_meta: Any | None = None,
        **kwargs: Any,
    ):
        super().__init__(config)
        self._check_latent_cameras(config, dataset_meta)
        config.validate_features()
        self.config = config
        self.camera_keys = config.camera_keys
        self.sensors = config.tactile_sensors
        self._build_encoders()
        self._build_model()
        self._register_buffers()
        self.guard = ObservationGuard(config.input_features, self.camera_keys, self.sensors)
        action_dim = self.action_mean.shape[0]
        self.history = History(config.n_context, action_dim, self.state_as_action)
        self._world: WorldModel | None = None
        # What the planner plans through, when not the model: an object with the world model's
        # planning verbs (prepare_context, imagine, imagine_reference, cost, chunk), e.g. the twin
        # in the checkpoint's latent space (`eval.oracle.LatentTwinOracle`). Evaluation only.
        self.planning_world = None
        if dataset_stats is not None:
            state_dim = self.config.input_features[F.STATE_KEY].shape[0]
            if dataset_meta is not None and dataset_stats is dataset_meta.stats:
                self._contract_dataset_stats(dataset_meta, state_dim)
            self._set_stats(F.floor_stats(folded.contract_stats(dataset_stats, state_dim)))
        if dataset_meta is not None and getattr(dataset_meta, "root", None) is not None:
            self._measure_steps(Path(dataset_meta.root))
        if dataset_meta is not None and F.VISUAL_LATENT_KEY in config.input_features:
            self.check_latent_cache(Path(dataset_meta.root))
        self.latent_windows = None  # in_memory_latents: the cache's training windows
        if config.in_memory_latents and dataset_meta is not None:
            self.latent_windows = self._load_latent_windows(dataset_meta, dataset_stats)
        self.reset()

    def _measure_steps(self, root: Path) -> None:
        """The training dataset's per-step statistics (`step_stats`) into `tool_step_scale` and
        `data_step_bound`, where its action is an Imeta-Y1 layout of this policy's width."""
        from lerobot_feelworld.step_stats import dataset_step_statistics

        if F.robot_step_bound(self.action_mean.shape[0]) is None:
            return
        stats = dataset_step_statistics(root)
        if stats is None:
            return
        if stats.tool_scale is not None and self.action_mean.shape[0] == F.ACTION_DIM:
            scale = stats.tool_scale
            self.tool_step_scale.copy_(torch.tensor([scale.position_m, scale.yaw_rad, scale.gripper_mm]))
        if stats.bound is not None and stats.bound.shape == self.data_step_bound.shape:
            self.data_step_bound.copy_(torch.as_tensor(stats.bound, dtype=self.data_step_bound.dtype))

    @staticmethod
    def _contract_dataset_stats(dataset_meta, state_dim: int) -> None:
        """Cut a stock-recorded dataset's folded state statistics to the joints, in the dataset's
        own metadata. Fine-tuning (`lerobot-train --policy.path=...`, LeRobot 0.6.1) rebuilds the
        processors after the policy and overrides the normaliser's stats with `dataset.meta.stats`,
        the dict LeRobot passed here: without this its state stats are the folded width while the
        pre-processor has already split the state to the joints. Training from scratch and
        resuming cut them in the processor factory and keep the checkpoint's, as before."""
        stats = dataset_meta.stats
        # The joints' std floored, as the pre-processor factory floors them (after the cut: a
        # folded state's width is not the joints').
        cut = F.floor_stats(folded.contract_stats(stats, state_dim))
        if F.ACTION_KEY in stats:
            stats[F.ACTION_KEY] = cut[F.ACTION_KEY]
        if folded.dataset_layout(dataset_meta.features) is None:
            if F.STATE_KEY in stats:
                stats[F.STATE_KEY] = cut[F.STATE_KEY]
            return
        if cut is not None and F.STATE_KEY in stats:
            stats[F.STATE_KEY] = cut[F.STATE_KEY]
            logger.info(
                "dataset stats of '%s' cut to the %d joint values for the normaliser (stock folded layout)",
                F.STATE_KEY,
                state_dim,
            )

    # Construction
    def _build_encoders(self) -> None:
        """Frozen encoders. The visual one is needed whenever images come in (always at
        inference); a latent-only dataset still builds it so the policy can act."""
        cfg, sizes = self.config, self.config.sizes
        self.vision_encoder = VisionEncoder(
            source=sizes.vision_encoder,
            image_size=sizes.image_size,
            pool_grid=sizes.visual_pool_grid,
            arch=sizes.vision_encoder_arch,
            seed=cfg.encoder_seed,
        )
        self.tactile_encoder = None
        if self.sensors:
            self.tactile_encoder = TactileEncoder(
                latent_dim=sizes.tactile_dim,
                hidden=sizes.tactile_hidden,
                weights=cfg.tactile_encoder,
                seed=cfg.encoder_seed + 1,
            )
        n_views = len(self.camera_keys)
        self.n_visual_tokens = n_views * self.vision_encoder.tokens_per_view
        if F.VISUAL_LATENT_KEY in cfg.input_features:
            shape = tuple(cfg.input_features[F.VISUAL_LATENT_KEY].shape)
            expected = (self.n_visual_tokens, self.vision_encoder.dim)
            if shape != expected:
                raise ValueError(
                    f"'{F.VISUAL_LATENT_KEY}' has shape {shape}; the visual encoder gives {expected} "
                    f"({n_views} views x {self.vision_encoder.tokens_per_view} tokens, dim {self.vision_encoder.dim})"
                )

    def _build_model(self) -> None:
        """The dynamics and heads, sized by the config and the dataset's features."""
        cfg, sizes = self.config, self.config.sizes
        state_dim = cfg.input_features[F.STATE_KEY].shape[0]
        action_dim = cfg.output_features[F.ACTION_KEY].shape[0]
        if cfg.cem_init_mean == "state" and state_dim != action_dim:
            raise ValueError(
                f"cem_init_mean='state' centres the plan on the current state, which needs the state "
                f"and the action in one layout; got state {state_dim}, action {action_dim} "
                "(use cem_init_mean='last_action' or 'auto')"
            )
        cfg.step_bound(action_dim)  # refuses a bound of the wrong length here, not at the first plan
        self.model = FeelWorldModel(
            visual_dim=self.vision_encoder.dim,
            n_visual_tokens=self.n_visual_tokens,
            tactile_dim=sizes.tactile_dim,
            n_sensors=len(self.sensors),
            state_dim=state_dim,
            action_dim=action_dim,
            dim=sizes.dim,
            depth=sizes.depth,
            heads=sizes.heads,
            mlp_ratio=cfg.mlp_ratio,
            temporal_window=cfg.attention_window,
            attention=cfg.attention_mode,
            use_gate=cfg.use_gate,
            hierarchical=cfg.use_hierarchical,
            # The vision-only baseline keeps a contact head on its visual tokens where the
            # dataset has contact labels (Table II's visual-only contact-onset error).
            visual_contact=cfg.attention_mode == "visual" and F.CONTACT_KEY in cfg.input_features,
            gate_threshold=cfg.gate_threshold,
            slip_kernel=cfg.slip_kernel,
            imagined_proprio=cfg.imagined_proprio,
            dropout=cfg.dropout,
            residual=cfg.predict_residual,
            action_conditioning=cfg.action_conditioning,
            inverse_dynamics=cfg.lambda_idm > 0,
        )

    def _register_buffers(self) -> None:
        """State kept with the checkpoint besides the weights.

        The dataset's action statistics (set from dataset stats, restored from the checkpoint
        otherwise): the planner's default bounds, and the map from `action_low` / `action_high`
        / `action_max_delta` (dataset units) into normalised units. The planning goal (`goal`)."""
        action_dim = self.config.output_features[F.ACTION_KEY].shape[0]
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("dataset_action_min", torch.full((action_dim,), float("-inf")))
        self.register_buffer("dataset_action_max", torch.full((action_dim,), float("inf")))
        # The training data's per-step change of the tool point (m), its yaw (rad) and the gripper
        # (mm) (`step_stats`): the tool-space planner's unit. Zeros: not known (the defaults of
        # `action_space.ToolStepScale`).
        self.register_buffer("tool_step_scale", torch.zeros(3))
        # The training data's per-step bound of the commands (A,), dataset units (`step_stats.
        # action_step_bound`; `action_max_delta_source='data'`). Zeros: not known (the robot's).
        self.register_buffer("data_step_bound", torch.zeros(action_dim))
        # An untouched pad's tactile latent (M, d_tau), the mean over the training frames without
        # contact (`tactile_before_contact='free_pad'`), and how many frames it averages (0: none).
        self.register_buffer("free_pad_tactile", torch.zeros(max(len(self.sensors), 1), self.config.sizes.tactile_dim))
        self.register_buffer("free_pad_frames", torch.zeros(()))
        # The mean distance between consecutive training frames' visual latents (mean |v[t+1] -
        # v[t]|, the goal schedule's distance) and how many frame pairs it averages (0: none):
        # `goal_reach=-1` reaches an entry within `REACH_FRACTION` of it.
        self.register_buffer("visual_step_distance", torch.zeros(()))
        self.register_buffer("visual_step_pairs", torch.zeros(()))
        visual_shape = (self.n_visual_tokens, self.vision_encoder.dim)
        self.goal = GoalStore(
            visual_shape, self.sensors, self.config.sizes.tactile_dim, self.config.goal_capacity
        )
        # The latents' per-dimension statistics (`world.LatentNorm`), kept with the checkpoint.
        self.latent_norm = LatentNorm(
            self.vision_encoder.dim, self.config.sizes.tactile_dim, enabled=self.config.normalize_latents
        )

    @property
    def world(self) -> WorldModel:
        """The world model's face (`lerobot_feelworld.world`), with the config's kernels: built
        once, and again only when the config's kernel fields change."""
        kernels = Kernels.from_config(self.config)
        if self._world is None or self._world.kernels != kernels:
            points = {s: n for s in self.sensors if (n := self.guard.points(s)) is not None}
            self._world = WorldModel(
                model=self.model,
                vision_encoder=self.vision_encoder,
                tactile_encoder=self.tactile_encoder,
                camera_keys=self.camera_keys,
                sensors=self.sensors,
                tactile_points=points,
                n_context=self.config.n_context,
                kernels=kernels,
                norm=self.latent_norm,
            )
        return self._world

    # Set-up helpers
    def _set_stats(self, stats: dict[str, dict[str, Tensor]]) -> None:
        if self.latent_norm.set_from_dataset_stats(stats, self.sensors):
            logger.info("Latent statistics from the dataset's (cached latents)")
        a, q = stats.get(F.ACTION_KEY), stats.get(F.STATE_KEY)
        if a is None or q is None:
            return
        a_mean, a_std = (torch.as_tensor(a[k], dtype=torch.float32) for k in ("mean", "std"))
        q_mean, q_std = (torch.as_tensor(q[k], dtype=torch.float32) for k in ("mean", "std"))
        a_std, q_std = a_std.clamp(min=1e-8), q_std.clamp(min=1e-8)
        if a_mean.shape == q_mean.shape:
            # q_{t+1} - E[q] = a_t - E[a] in the dataset's units, mapped between the two
            # normalisations: the command plus the data's mean offset E[q] - E[a]. Not q_{t+1} =
            # a_t: while the gripper squeezes, the measured opening is wider than the command (on
            # usb the command is 0 mm and the plug holds the fingers 5.5 mm apart for the whole
            # episode), and a constant opening with a floored std would put the imagined state
            # about 70 sigma away in every imagined frame; the joints track their commands, so
            # for them the two agree. The shift stays a buffer for the checkpoints written with it.
            self.model.action_to_state_scale.copy_(a_std / q_std)
            self.model.action_to_state_shift.zero_()
        self.action_mean.copy_(a_mean)
        self.action_std.copy_(a_std)
        if a.get("min") is not None and a.get("max") is not None:
            self.dataset_action_min.copy_(torch.as_tensor(a["min"], dtype=torch.float32))
            self.dataset_action_max.copy_(torch.as_tensor(a["max"], dtype=torch.float32))

    @property
    def action_bounds(self) -> tuple[Tensor, Tensor]:
        """Planner bounds in normalised units: `action_low` / `action_high` from the config
        (dataset units) when given, else the dataset's min / max action."""
        cfg = self.config
        low, high = self.dataset_action_min, self.dataset_action_max
        if cfg.action_low is not None:
            n = low.shape[0]
            if len(cfg.action_low) != n or len(cfg.action_high) != n:
                raise ValueError(
                    f"action_low / action_high need {n} values, got {len(cfg.action_low)} / {len(cfg.action_high)}"
                )
            low = torch.tensor(cfg.action_low, dtype=low.dtype, device=low.device)
            high = torch.tensor(cfg.action_high, dtype=high.dtype, device=high.device)
        return (low - self.action_mean) / self.action_std, (high - self.action_mean) / self.action_std

    @staticmethod
    def _check_latent_cameras(config: FeelWorldConfig, dataset_meta: Any | None) -> None:
        """A latent-only dataset has no image features: the cameras must be named."""
        has_images = any(k.startswith(F.IMAGE_PREFIX) for k in config.input_features)
        if F.VISUAL_LATENT_KEY not in config.input_features or has_images or config.cameras:
            return
        recorded = "the cameras recorded in <cache>/meta/" + latent_cache.LATENT_CACHE_INFO
        if dataset_meta is not None and latent_cache.recorded_cameras(dataset_meta.root) is not None:
            recorded = json.dumps(latent_cache.recorded_cameras(dataset_meta.root))
        raise ValueError(
            f"the dataset holds precomputed '{F.VISUAL_LATENT_KEY}' and no images, so the policy cannot "
            f"tell which cameras it covers: pass --policy.cameras='{recorded}'"
        )

    @property
    def goal_keys(self) -> list[str]:
        """Observation keys a goal needs: every camera the model reads and every point cloud."""
        return [*self.camera_keys, *(F.tactile_key(s) for s in self.sensors)]

    def _load_latent_windows(self, dataset_meta: Any, stats: dict | None):
        from lerobot_feelworld.latent_windows import LatentWindows

        cfg = self.config
        modes = cfg.normalization_mapping
        if str(modes.get("STATE")) != str(modes.get("ACTION")) or "MEAN_STD" not in str(modes.get("STATE")):
            raise ValueError(
                f"in_memory_latents normalises state and action by mean / std; normalization_mapping is {modes}"
            )
        keys = [k for k in cfg.input_features if k in dataset_meta.features] + [F.ACTION_KEY]
        return LatentWindows.load(
            dataset_meta.root,
            keys,
            cfg.window_deltas,
            cfg.action_window_deltas,
            folded.contract_stats(stats, cfg.input_features[F.STATE_KEY].shape[0]),
        )

    def _training_windows(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """in_memory_latents: the batch's windows from the cache in memory (by its `index`)."""
        if self.latent_windows is None:
            raise RuntimeError(
                "in_memory_latents=true: the policy holds no latent cache; it loads one when built "
                "with the dataset (lerobot-train's make_policy passes it)"
            )
        if "index" not in batch:
            raise KeyError(f"in_memory_latents=true needs the batch's 'index' (have {sorted(batch)})")
        device = batch[F.ACTION_KEY].device if F.ACTION_KEY in batch else self.action_mean.device
        windows = self.latent_windows.gather(batch["index"])
        return {**batch, **{k: v.to(device) for k, v in windows.items()}}

    def check_latent_cache(self, root: Path) -> None:
        """Refuse a latent cache that other encoders made (see `latent_cache`)."""
        latent_cache.check_encoders(root, self.world.fingerprint())

    def get_optim_params(self) -> list:
        return [p for p in self.model.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Clear the action queue, the observation history and any warm start."""
        self._action_queue: deque[Tensor] = deque()
        self.history.clear()
        self._warm_mean: Tensor | None = None
        self.last_plan: CEMResult | None = None
        self.goal.restart()
        self._observed = self._observed_at_plan = 0  # observations this episode, and at the last replan
        self._commands = self._bound_hits = 0  # commands this episode, and those at the per-step bound
        if self.config.plan_trace_path is not None:
            if getattr(self, "_plan_trace", None) is None:
                from lerobot_feelworld.plan_trace import PlanTrace

                self._plan_trace = PlanTrace(self.config.plan_trace_path, self.config.n_action_steps)
            self._plan_trace.new_episode()

    # Save / load: frozen encoders loaded from a Hub id or a file are not copied into the
    # checkpoint (they load from their source again); random-initialised ones are. Deployment
    # settings are not saved in its config (`FeelWorldConfig.for_checkpoint`).
    def _external_prefixes(self) -> tuple[str, ...]:
        prefixes = []
        if self.vision_encoder.source is not None:
            prefixes.append("vision_encoder.")
        if self.tactile_encoder is not None and self.tactile_encoder.source is not None:
            prefixes.append("tactile_encoder.")
        return tuple(prefixes)

    def checkpoint_state_dict(self) -> dict[str, Tensor]:
        skip = self._external_prefixes()
        return {k: v for k, v in self.state_dict().items() if not k.startswith(skip)}

    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        self.config.for_checkpoint(goal_is_set=self.goal.is_set)._save_pretrained(save_directory)
        skip = self._external_prefixes()
        state = state_dict if state_dict is not None else self.state_dict()
        state = {k: v.detach().contiguous() for k, v in state.items() if not k.startswith(skip)}
        checkpoint.save(state, str(Path(save_directory) / SAFETENSORS_FILE))  # with its weights' digest

    # The dataset's action range may be unbounded (inf) where no statistics were given.
    _MAY_BE_INFINITE = ("dataset_action_min", "dataset_action_max")
    # Buffers that checkpoints written before them lack; loading one keeps the default and logs it.
    _OPTIONAL_BUFFERS = (
        "tool_step_scale", "data_step_bound", "free_pad_tactile", "free_pad_frames",
        "visual_step_distance", "visual_step_pairs",
    )  # fmt: skip

    @classmethod
    def _load_as_safetensor(cls, model: FeelWorldPolicy, model_file: str, map_location: str, strict: bool):
        """Load weights, refusing a checkpoint that cannot be read, has missing or unexpected
        weights, or holds NaN / inf weights (`checkpoint.load_checked`)."""
        expected = set(model.checkpoint_state_dict())
        checkpoint.load_checked(
            model, model_file, expected, map_location, cls._MAY_BE_INFINITE, optional=cls._OPTIONAL_BUFFERS
        )
        return model

    def non_finite_weights(self) -> list[str]:
        """Names of the floating-point weights and buffers holding NaN or inf."""
        return checkpoint.non_finite(self, self._MAY_BE_INFINITE)

    # Training
    def loss_weights(self) -> dict[str, float]:
        cfg = self.config
        return {
            "vis": 1.0,
            "tis": cfg.lambda_tactile,
            "contact": cfg.lambda_contact,
            "slip": cfg.lambda_slip,
            "rollout": cfg.lambda_rollout,
            "idm": cfg.lambda_idm,
        }

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if reduction != "mean":
            raise NotImplementedError(
                f"FeelWorld computes a batch-mean loss only, got reduction={reduction!r}"
            )
        cfg = self.config
        if cfg.in_memory_latents:
            batch = self._training_windows(batch)
        if self.training and cfg.normalize_latents and not bool(self.latent_norm.is_set):
            # No latent statistics in the dataset (images, not cached latents): from the first batch.
            with torch.no_grad():
                self.latent_norm.fit(self.world.raw_latents(batch), self.sensors)
            logger.info(
                "Latent statistics fitted on the first training batch (%d samples): the dataset has none",
                batch[F.STATE_KEY].shape[0],
            )
        frames = self.world.encode(batch)
        if self.training:
            self._measure_free_pad(frames)
            self._measure_visual_step(frames)
        b, w = frames.visual.shape[:2]
        if w != cfg.window:
            raise ValueError(
                f"expected {cfg.window} frames per sample (n_context + rollout_steps), got {w}: "
                "the dataset must be loaded with this policy's delta timestamps"
            )
        pad = batch.get(F.STATE_KEY + F.PAD_SUFFIX)
        valid = (
            torch.ones(b, w, dtype=torch.bool, device=frames.visual.device) if pad is None else ~pad.bool()
        )
        total, terms = self.model.losses(
            frames,
            batch[F.ACTION_KEY],
            valid,
            n_context=cfg.n_context,
            weights=self.loss_weights(),
            slip=label(batch, F.SLIP_KEY),
            noise_std=cfg.context_noise_std if self.training else 0.0,
            focal_alpha=cfg.focal_alpha,
            focal_gamma=cfg.focal_gamma,
        )
        return total, {name: float(value.detach()) for name, value in terms.items()}

    @torch.no_grad()
    def _measure_free_pad(self, frames: Frames) -> None:
        """Add the tactile latents of the frames without contact (B, W, M, d) to the running mean
        `free_pad_tactile` (an untouched pad, for `tactile_before_contact='free_pad'`)."""
        if frames.tactile is None or frames.contact is None:
            return
        free = frames.contact.reshape(-1) < 0.5
        n = int(free.sum())
        if not n:
            return
        latents = frames.tactile.reshape(-1, *frames.tactile.shape[2:])[free].double()  # (n, M, d)
        total = self.free_pad_frames + n
        mean = self.free_pad_tactile.double() * (self.free_pad_frames / total) + latents.sum(0) / total
        self.free_pad_tactile.copy_(mean.to(self.free_pad_tactile.dtype))
        self.free_pad_frames.copy_(total)

    def _measure_visual_step(self, frames: Frames) -> None:
        """Add the windows' consecutive-frame distances mean |v[t+1] - v[t]| (B, W-1) to the
        running mean `visual_step_distance` (`goal_reach=-1`)."""
        v = frames.visual.detach().double()
        if v.shape[1] < 2:
            return
        d = (v[:, 1:] - v[:, :-1]).abs().flatten(2).mean(-1)  # (B, W-1)
        total = self.visual_step_pairs + d.numel()
        mean = self.visual_step_distance.double() * (self.visual_step_pairs / total) + d.sum() / total
        self.visual_step_distance.copy_(mean.to(self.visual_step_distance.dtype))
        self.visual_step_pairs.copy_(total)

    def advance_goal(self, steps: int, budget: int | None = None) -> int:
        """Move the goal schedule on after `steps` control steps toward its current entry, with
        the last observed visual latent (by `budget`, default the config's, or by reach,
        `GoalStore.advance`), as each replan does; returns the entry to plan toward."""
        cfg = self.config
        if budget is None:
            budget = resolve_budget(cfg.goal_budget, cfg.goal_schedule)
        return self.goal.advance(self.history.frames[-1].visual[:, -1], steps, budget, self.goal_reach)

    @property
    def goal_reach(self) -> float:
        """The goal schedule's reach distance (`goal_reach`; -1 = `REACH_FRACTION` of the data's
        `visual_step_distance`, 0 where it was not measured)."""
        reach = self.config.goal_reach
        if reach >= 0:
            return reach
        return REACH_FRACTION * float(self.visual_step_distance) if float(self.visual_step_pairs) else 0.0

    # Goals
    @torch.no_grad()
    def set_goal(self, observation: dict[str, Tensor]) -> None:
        """Goal of planning from one observation (images and point clouds, no batch axis or
        a batch of one). The goal latents are computed once and kept in the checkpoint."""
        self.goal.set(self.world.goal(self.goal.observation(observation, self.camera_keys)))

    @torch.no_grad()
    def set_goal_schedule(self, observations: list[dict[str, Tensor]]) -> None:
        """Goals of planning in order (`goal_schedule`), each from one observation as `set_goal`."""
        self.goal.set_schedule(
            [self.world.goal(self.goal.observation(o, self.camera_keys)) for o in observations]
        )

    def _ensure_goal(self, batch: dict | None = None) -> None:
        if self.goal.is_set:
            return
        cfg = self.config
        if cfg.goal_image_dir is not None:
            from lerobot_feelworld.goals import goal_observations_from_files

            entries = goal_observations_from_files(cfg.goal_image_dir, self.camera_keys, self.sensors)
            if len(entries) == 1:
                self.set_goal(entries[0])
            else:
                self.set_goal_schedule(entries)
            logger.info(
                "planning goal from %s: %d entr%s",
                cfg.goal_image_dir,
                len(entries),
                "y" if len(entries) == 1 else "ies",
            )
            return
        from lerobot_feelworld.goals import goal_from_dataset, goal_schedule_from_dataset, goal_source

        # Without goal flags, the checkpoint's training dataset (its train_config.json) gives the goal.
        source = goal_source(cfg.goal_dataset_repo_id, cfg.goal_dataset_root, cfg.pretrained_path)
        where = dict(repo_id=source.repo_id, root=source.root, episode=cfg.goal_episode, keys=self.goal_keys)
        where |= dict(env_task=None if batch is None else batch.get("task"), source=source)
        if cfg.goal_schedule != "final":
            self.set_goal_schedule(goal_schedule_from_dataset(schedule=cfg.goal_schedule, **where))
            return
        self.set_goal(goal_from_dataset(frame=cfg.goal_frame, **where))

    def _goal_from_observation(self, batch: dict[str, Tensor]) -> None:
        """At an episode's start, a goal carried in the observation (`observation.goal_image.<camera>`
        for every camera and `observation.goal_tactile.<sensor>` for every sensor, e.g. from the
        twin's `--env.goal_from_expert`) replaces the stored goal for this episode; a stacked one
        (`--env.goal_schedule=every:K`: (E, 3, H, W) images) is a goal schedule."""
        wanted = {k: F.GOAL_IMAGE_PREFIX + F.camera_of(k) for k in self.camera_keys}
        wanted |= {F.tactile_key(s): F.GOAL_TACTILE_PREFIX + s for s in self.sensors}
        if not all(v in batch for v in wanted.values()):
            return
        goal = {k: batch[v] for k, v in wanted.items()}
        if goal[self.camera_keys[0]].ndim == 5:  # (B, E, 3, H, W): a schedule (`--env.goal_schedule`)
            n = goal[self.camera_keys[0]].shape[1]
            self.set_goal_schedule([{k: v[:, e] for k, v in goal.items()} for e in range(n)])
        else:
            self.set_goal(goal)

    # Planning
    def planner_settings(self) -> PlannerSettings:
        return PlannerSettings.from_config(self.config)

    def state_as_action(self, state: Tensor) -> Tensor | None:
        """The normalised state (B, state_dim) as the action that holds it (B, A), normalised;
        None when the state and the action have different layouts."""
        scale, shift = self.model.action_to_state_scale, self.model.action_to_state_shift
        if state.shape[-1] != self.action_mean.shape[0]:
            return None
        return (state - shift) / scale

    @property
    def action_space_kind(self) -> str:
        """`planner_action_space` resolved ("tool" or "joint")."""
        return action_space.resolve_kind(self.config.planner_action_space, self.action_mean.shape[0])

    @property
    def tool_scale(self) -> action_space.ToolStepScale:
        """The tool space's unit: the training data's per-step change (`tool_step_scale`), each part
        that is not known taken from `ToolStepScale`'s defaults."""
        default = action_space.ToolStepScale()
        values = self.tool_step_scale.tolist()
        parts = ("position_m", "yaw_rad", "gripper_mm")
        return action_space.ToolStepScale(
            **{k: (v if v > 0 else getattr(default, k)) for k, v in zip(parts, values, strict=True)}
        )

    @property
    def max_delta(self) -> Tensor | None:
        """`action_max_delta` (dataset units) in normalised units, (A,), or None."""
        data = self.data_step_bound.tolist() if bool((self.data_step_bound > 0).all()) else None
        bound = self.config.step_bound(self.action_std.shape[0], data)
        if bound is None:
            return None
        d = torch.tensor(bound, dtype=self.action_std.dtype, device=self.action_std.device)
        return d / self.action_std

    def initial_mean(self, pose: Tensor | None, last_action: Tensor | None, b: int) -> Tensor:
        """mu_0 (B, A) of Algorithm 1 for `cem_init_mean` (see the config)."""
        mode = self.config.cem_init_mean
        if mode == "auto":
            mode = "last_action"
        zeros = self.action_mean.new_zeros(b, self.action_mean.shape[0])
        if mode == "state":
            return pose
        if mode == "last_action":
            return last_action if last_action is not None else (pose if pose is not None else zeros)
        return zeros

    def search_space(self, context: Frames, last_action: Tensor | None):
        """What the CEM searches from the observed `context` (B, C) and the last executed action
        (B, A) or None: the action space (`planning.action_space`, with its bounds counting from
        the last command), mu_0 (B, H, D) in its variables, sigma_0 and the std floor. The ranking
        probe draws its candidates from the same."""
        cfg = self.config
        b = context.visual.shape[0]
        pose = self.state_as_action(context.state[:, -1])
        start = last_action if last_action is not None else pose
        mu0 = self.initial_mean(pose, last_action, b)
        max_delta = self.max_delta
        if max_delta is not None and start is None:
            logger.warning(
                "action_max_delta is set but neither a last action nor a state in the action's layout "
                "is known: the first plan's first step is not change-limited"
            )
            max_delta = None
        low, high = self.action_bounds
        init_std = cfg.cem_init_std
        if cfg.cem_init_std_unit == "step":  # sigma_0 in units of what one step can do
            init_std = cfg.cem_init_std * self.max_delta
        kind = self.action_space_kind
        if kind == "tool" and start is None:
            raise ValueError(
                "tool-space planning counts from the last command: neither a last action nor a state in "
                "the action's layout is known (use planner_action_space=joint)"
            )
        space, init_std, min_std = action_space.build_space(
            kind, start if kind == "tool" else mu0, self.action_mean, self.action_std,
            low=low, high=high, max_delta=max_delta, scale=self.tool_scale,
            tool=action_space.ToolSettings.from_config(cfg), joint_init_std=init_std, joint_min_std=cfg.cem_min_std,
        )  # fmt: skip
        if kind == "joint":  # the joint space's bounds count from the last command, its mean is mu_0
            space.start = start
        return space, space.hold(b, cfg.cem_horizon, mu0), init_std, min_std

    @torch.no_grad()
    def plan(
        self,
        context: Frames,
        past_actions: Tensor,
        generator: torch.Generator | None = None,
        last_action: Tensor | None = None,
    ) -> CEMResult:
        """Contact-aware CEM from observed frames (B, C) and past actions (B, C-1, A).

        `last_action` (B, A) is the last executed action (None before the first): with the
        current state it sets the first Gaussian's mean (`cem_init_mean`) and the start of the
        per-step change limit (`action_max_delta`). Returns the CEM result in normalised units.
        """
        cfg = self.config
        b = context.visual.shape[0]
        if generator is None:
            generator = torch.Generator(device=context.visual.device).manual_seed(cfg.cem_seed)
        space, init_mean, init_std, min_std = self.search_space(context, last_action)
        world, goal, settings = self.planning_world or self.world, self.goal.get(), self.planner_settings()
        if settings.tactile_before_contact == "free_pad":
            if not float(self.free_pad_frames):
                raise ValueError(
                    "tactile_before_contact='free_pad' needs an untouched pad's tactile latent, measured in "
                    "training: this checkpoint saw no frame without contact (use tactile_before_contact=zero)"
                )
            self.world.free_tactile = self.free_pad_tactile
        kind = self.action_space_kind
        if cfg.cem_warm_start and self._warm_mean is not None and self._warm_mean.shape[0] == b:
            init_mean = self._warm_mean
        result = latent_planner.plan(
            world,
            context,
            past_actions,
            goal,
            settings,
            generator=generator,
            init_mean=init_mean,
            init_std=init_std,
            min_std=min_std,
            space=space,  # with its bounds and per-step limit (`search_space`)
        )
        if cfg.cem_warm_start:
            # Departure from Algorithm 1 (option): next replan starts from this mean shifted by
            # the executed steps, the tail holding the mean's last step (in the space's variables:
            # in tool space the displacements, which count from the last command).
            mean = result.mean_variables
            shifted = mean[:, cfg.n_action_steps :]
            tail = mean[:, -1:].expand(-1, cfg.n_action_steps, -1)
            if kind == "tool":
                tail = torch.zeros_like(tail)  # hold: no further displacement
            self._warm_mean = torch.cat([shifted, tail], dim=1)
        self.last_plan = result
        if cfg.plan_trace_path is not None:
            self._plan_trace.record(
                world, context, past_actions, result, goal, settings, goal_index=self.goal.index
            )
        return result

    # Acting
    def observe(self, batch: dict[str, Tensor]) -> None:
        """Add one observation (B, ...) to the history, after the guard's checks."""
        obs = {k: v for k, v in batch.items() if k.startswith(F.OBS_PREFIX) and isinstance(v, Tensor)}
        self.guard.check(obs)
        b = obs[F.STATE_KEY].shape[0]
        for key in F.LABEL_KEYS:
            if key in obs:
                obs[key] = obs[key].reshape(b)  # () / (B,) / (B, 1) -> (B,)
        frame = self.world.encode({k: v.unsqueeze(1) for k, v in obs.items()})
        if frame.contact is None and self.model.dynamics.mode == "gated":
            raise KeyError(f"observation is missing '{F.CONTACT_KEY}', which gives the gate g_0")
        self.history.add_frame(frame)
        self._observed += 1

    def observed_context(self) -> tuple[Frames, Tensor, Tensor | None]:
        """What the planner plans from now: context frames (B, C), past actions (B, C-1, A) and
        the last executed action (B, A) or None (normalised)."""
        context, past = self.history.context()
        return context, past, self.history.last_action

    def record_action(self, action: Tensor) -> None:
        """An action (B, A, normalised) executed by someone else (an expert driving the robot
        while the policy watches), so that the history holds what was done."""
        self.history.add_action(action)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Add the observation `batch` (B, ...) to the history and plan from it: the first
        n_action_steps actions (B, n_action_steps, A), normalised. The wall time is recorded in
        `plan_timing` (the robot's deadline hint reads it) and logged for the first plan."""
        t0 = time.perf_counter()
        self.eval()
        if not len(self.history):
            self._goal_from_observation(batch)
        self._ensure_goal(batch)
        first = not len(self.history)
        self.observe(batch)
        cfg = self.config
        if not first:  # the control steps spent toward the current goal entry since the last replan
            self.advance_goal(self._observed - self._observed_at_plan)
        self._observed_at_plan = self._observed
        context, past_actions = self.history.context()
        result = self.plan(context, past_actions, last_action=self.history.last_action)
        executed = result.best if cfg.cem_return == "best" else result.mean
        timing = plan_timing.PlanTiming(
            seconds=time.perf_counter() - t0,
            samples=cfg.cem_samples,
            iterations=cfg.cem_iterations,
            elites=cfg.cem_elites,
            preset=cfg.preset,
            device=executed.device.type,
        )
        plan_timing.record(timing)
        if first:
            logger.info(
                "first plan: %.3f s (preset %s, cem_samples %d, cem_iterations %d, horizon %d, %s)",
                timing.seconds,
                cfg.preset,
                cfg.cem_samples,
                cfg.cem_iterations,
                cfg.cem_horizon,
                timing.device,
            )
        return executed[:, : cfg.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One observation (B, ...) -> one action (B, A) in normalised units; replans every
        n_action_steps calls (receding horizon). The sensor's contact gives g_0."""
        self.eval()
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)
            self._action_queue.extend(chunk.transpose(0, 1))
        else:
            self.observe(batch)
        action = self._action_queue.popleft()
        self._count_bound(action)
        self.history.add_action(action)
        return action

    def _count_bound(self, action: Tensor) -> None:
        """Count the executed commands whose change from the last one sits at the per-step bound
        on some dimension (the bound clipped the plan there), and warn when it first happens in an
        episode and at every doubling, saying how often."""
        last, bound = self.history.last_action, self.max_delta
        self._commands += 1
        if last is None or bound is None:
            return
        at_bound = (action - last).abs() >= bound * (1 - 1e-4)
        if not bool(at_bound.any()):
            return
        self._bound_hits += 1
        if self._bound_hits & (self._bound_hits - 1) == 0:  # 1, 2, 4, 8, ...
            dims = at_bound.any(dim=0).nonzero().flatten().tolist()
            logger.warning(
                "the per-step bound clipped %d of the %d commands of this episode so far (dimensions %s; "
                "bound %s in the dataset's units, %s): set --policy.action_max_delta to change it",
                self._bound_hits, self._commands, dims,
                [round(float(x), 4) for x in bound * self.action_std],
                "given" if self.config.action_max_delta is not None else f"source {self.config.action_max_delta_source!r}",
            )  # fmt: skip

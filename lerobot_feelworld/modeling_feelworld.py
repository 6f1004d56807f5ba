"""FeelWorldPolicy: the FeelWorld world model as a LeRobot policy.

`forward` returns the training loss (L_tf + lambda_roll L_rollout) and each of its terms;
`select_action` plans with contact-aware CEM toward a goal (`set_goal`) in receding horizon.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors import safe_open
from safetensors.torch import load_model as load_model_as_safetensor
from safetensors.torch import save_file
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.planning import latent_planner
from lerobot_feelworld.planning.cem import CEMResult
from lerobot_feelworld.planning.latent_planner import PlannerSettings

# Registers the processor steps, so that a saved pipeline loads by registry name.
from lerobot_feelworld.processor_feelworld import FeelWorldBatchStep  # noqa: F401
from lerobot_feelworld.video import quiet_torchcodec_fallback
from lerobot_feelworld.world_model.encoders import TactileEncoder, VisionEncoder
from lerobot_feelworld.world_model.model import FeelWorldModel, Frames

logger = logging.getLogger(__name__)
quiet_torchcodec_fallback()

SAFETENSORS_FILE = "model.safetensors"
# Written by `feelworld-cache-latents` into `<dataset root>/meta/`: the encoders that made it.
LATENT_CACHE_INFO = "feelworld_latents.json"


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
        cfg = config

        # Frozen encoders. The visual one is needed whenever images come in (always at
        # inference); a latent-only dataset still builds it so the policy can act.
        self.vision_encoder = VisionEncoder(
            source=cfg.vision_encoder_source,
            image_size=cfg.encoder_image_size,
            pool_grid=cfg.pool_grid,
            arch=cfg.vision_encoder_arch,
            seed=cfg.encoder_seed,
        )
        self.tactile_encoder = None
        if self.sensors:
            self.tactile_encoder = TactileEncoder(
                latent_dim=cfg.tactile_latent_dim,
                hidden=cfg.tactile_hidden_dim,
                weights=cfg.tactile_encoder,
                seed=cfg.encoder_seed + 1,
            )
        n_views = len(self.camera_keys)
        n_tokens = n_views * self.vision_encoder.tokens_per_view
        if F.VISUAL_LATENT_KEY in cfg.input_features:
            shape = tuple(cfg.input_features[F.VISUAL_LATENT_KEY].shape)
            expected = (n_tokens, self.vision_encoder.dim)
            if shape != expected:
                raise ValueError(
                    f"'{F.VISUAL_LATENT_KEY}' has shape {shape}; the visual encoder gives {expected} "
                    f"({n_views} views x {self.vision_encoder.tokens_per_view} tokens, dim {self.vision_encoder.dim})"
                )
        state_dim = cfg.input_features[F.STATE_KEY].shape[0]
        action_dim = cfg.output_features[F.ACTION_KEY].shape[0]
        self.model = FeelWorldModel(
            visual_dim=self.vision_encoder.dim,
            n_visual_tokens=n_tokens,
            tactile_dim=cfg.tactile_latent_dim,
            n_sensors=len(self.sensors),
            state_dim=state_dim,
            action_dim=action_dim,
            dim=cfg.model_dim,
            depth=cfg.model_depth,
            heads=cfg.model_heads,
            mlp_ratio=cfg.mlp_ratio,
            temporal_window=cfg.attention_window,
            ablation=cfg.ablation,
            gate_threshold=cfg.gate_threshold,
            slip_kernel=cfg.slip_kernel,
            imagined_proprio=cfg.imagined_proprio,
            dropout=cfg.dropout,
        )
        # The dataset's action statistics (set from dataset stats below, restored from the
        # checkpoint otherwise): the planner's default bounds, and the map from
        # `action_low` / `action_high` (dataset units) into normalised units.
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        self.register_buffer("dataset_action_min", torch.full((action_dim,), float("-inf")))
        self.register_buffer("dataset_action_max", torch.full((action_dim,), float("inf")))
        # The planning goal (set_goal), stored with the checkpoint.
        self.register_buffer("goal_visual", torch.zeros(n_tokens, self.vision_encoder.dim))
        self.register_buffer("goal_tactile", torch.zeros(len(self.sensors), cfg.tactile_latent_dim))
        self.register_buffer("goal_is_set", torch.zeros((), dtype=torch.bool))
        if dataset_stats is not None:
            self._set_stats(dataset_stats)
        if dataset_meta is not None and F.VISUAL_LATENT_KEY in cfg.input_features:
            self.check_latent_cache(Path(dataset_meta.root))
        self.reset()

    # Set-up helpers
    def _set_stats(self, stats: dict[str, dict[str, Tensor]]) -> None:
        a, q = stats.get(F.ACTION_KEY), stats.get(F.STATE_KEY)
        if a is None or q is None:
            return
        a_mean, a_std = (torch.as_tensor(a[k], dtype=torch.float32) for k in ("mean", "std"))
        q_mean, q_std = (torch.as_tensor(q[k], dtype=torch.float32) for k in ("mean", "std"))
        a_std, q_std = a_std.clamp(min=1e-8), q_std.clamp(min=1e-8)
        if a_mean.shape == q_mean.shape:
            # q_{t+1} = a_t in the dataset's units, mapped between the two normalisations.
            self.model.action_to_state_scale.copy_(a_std / q_std)
            self.model.action_to_state_shift.copy_((a_mean - q_mean) / q_std)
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
        recorded = "the cameras recorded in <cache>/meta/" + LATENT_CACHE_INFO
        if dataset_meta is not None:
            info = Path(dataset_meta.root) / "meta" / LATENT_CACHE_INFO
            if info.is_file():
                recorded = json.dumps(json.loads(info.read_text())["encoders"].get("cameras"))
        raise ValueError(
            f"the dataset holds precomputed '{F.VISUAL_LATENT_KEY}' and no images, so the policy cannot "
            f"tell which cameras it covers: pass --policy.cameras='{recorded}'"
        )

    @property
    def goal_keys(self) -> list[str]:
        """Observation keys a goal needs: every camera the model reads and every point cloud."""
        return [*self.camera_keys, *(F.tactile_key(s) for s in self.sensors)]

    def encoder_fingerprint(self) -> dict[str, Any]:
        """Which encoders (source and weight hash) this policy reads its latents with."""
        return {
            "visual": self.vision_encoder.fingerprint(),
            "tactile": None if self.tactile_encoder is None else self.tactile_encoder.fingerprint(),
            "cameras": [F.camera_of(k) for k in self.camera_keys],
            "sensors": list(self.sensors),
        }

    def check_latent_cache(self, root: Path) -> None:
        """Refuse a latent cache that another encoder made."""
        info_path = root / "meta" / LATENT_CACHE_INFO
        if not info_path.is_file():
            raise FileNotFoundError(
                f"{info_path} is missing: a dataset with '{F.VISUAL_LATENT_KEY}' must be written by "
                "feelworld-cache-latents, which records the encoders it used"
            )
        made_by = json.loads(info_path.read_text())["encoders"]
        ours = self.encoder_fingerprint()
        for part in ("visual", "tactile", "cameras", "sensors"):
            if made_by.get(part) != ours[part]:
                raise ValueError(
                    f"latent cache {root} was made with {part} = {made_by.get(part)}, "
                    f"but this policy uses {ours[part]}; rebuild the cache with feelworld-cache-latents"
                )

    def get_optim_params(self) -> list:
        return [p for p in self.model.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Clear the action queue, the observation history and any warm start."""
        self._action_queue: deque[Tensor] = deque()
        self._history: deque[Frames] = deque(maxlen=self.config.n_context)
        self._past_actions: deque[Tensor] = deque(maxlen=max(self.config.n_context - 1, 1))
        self._warm_mean: Tensor | None = None
        self.last_plan: CEMResult | None = None

    # Save / load: frozen encoders loaded from a Hub id or a file are not copied into the
    # checkpoint (they load from their source again); random-initialised ones are.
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
        self.config._save_pretrained(save_directory)
        skip = self._external_prefixes()
        state = state_dict if state_dict is not None else self.state_dict()
        state = {k: v.detach().contiguous() for k, v in state.items() if not k.startswith(skip)}
        save_file(state, str(Path(save_directory) / SAFETENSORS_FILE))

    @classmethod
    def _load_as_safetensor(cls, model: FeelWorldPolicy, model_file: str, map_location: str, strict: bool):
        """Load weights, refusing a checkpoint with missing or unexpected ones."""
        with safe_open(model_file, framework="pt") as f:
            found = set(f.keys())
        expected = set(model.checkpoint_state_dict())
        missing, unexpected = sorted(expected - found), sorted(found - expected)
        if missing or unexpected:
            raise ValueError(
                f"checkpoint {model_file} does not match the FeelWorld model built from its config: "
                f"missing weights {missing[:20]}{' ...' if len(missing) > 20 else ''} ({len(missing)}), "
                f"unexpected weights {unexpected[:20]}{' ...' if len(unexpected) > 20 else ''} ({len(unexpected)})"
            )
        load_model_as_safetensor(
            model, model_file, strict=False, device=resolve_safetensors_device(map_location)
        )
        return model

    # Encoding
    def encode_observations(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Latents of a batch: images (B, [T,] 3, H, W) and point clouds (B, [T,] N, 3) ->

        {"observation.latent.visual": (B, [T,] S, D_v),
         "observation.latent.tactile.<sensor>": (B, [T,] d_tau)}.
        Latents already in the batch are passed through.
        """
        out: dict[str, Tensor] = {}
        if F.VISUAL_LATENT_KEY in batch:
            out[F.VISUAL_LATENT_KEY] = batch[F.VISUAL_LATENT_KEY]
        else:
            views = []
            for key in self.camera_keys:
                if key not in batch:
                    raise KeyError(f"observation is missing camera '{key}' (have {sorted(batch)})")
                img = batch[key]
                lead = img.shape[:-3]
                tokens = self.vision_encoder(img.reshape(-1, *img.shape[-3:]))
                views.append(tokens.view(*lead, *tokens.shape[1:]))
            out[F.VISUAL_LATENT_KEY] = torch.cat(views, dim=-2)
        for sensor in self.sensors:
            lkey, pkey = F.tactile_latent_key(sensor), F.tactile_key(sensor)
            if lkey in batch:
                out[lkey] = batch[lkey]
            elif pkey in batch:
                pts = batch[pkey]
                lead = pts.shape[:-2]
                out[lkey] = self.tactile_encoder(pts.reshape(-1, *pts.shape[-2:])).view(*lead, -1)
            else:
                raise KeyError(f"observation is missing tactile '{pkey}' (or its latent '{lkey}')")
        return out

    def _frames(self, batch: dict[str, Tensor]) -> Frames:
        """A batch with a time axis (B, T, ...) -> Frames."""
        latents = self.encode_observations(batch)
        tactile = None
        if self.sensors:
            tactile = torch.stack([latents[F.tactile_latent_key(s)] for s in self.sensors], dim=-2)
        contact = _label(batch, F.CONTACT_KEY)
        return Frames(
            visual=latents[F.VISUAL_LATENT_KEY],
            tactile=tactile,
            state=batch[F.STATE_KEY],
            contact=contact,
        )

    # Training
    def loss_weights(self) -> dict[str, float]:
        cfg = self.config
        return {
            "vis": 1.0,
            "tis": cfg.lambda_tactile,
            "contact": cfg.lambda_contact,
            "slip": cfg.lambda_slip,
            "rollout": cfg.lambda_rollout,
        }

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if reduction != "mean":
            raise NotImplementedError(
                f"FeelWorld computes a batch-mean loss only, got reduction={reduction!r}"
            )
        cfg = self.config
        frames = self._frames(batch)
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
        slip = _label(batch, F.SLIP_KEY)
        total, terms = self.model.losses(
            frames,
            batch[F.ACTION_KEY],
            valid,
            n_context=cfg.n_context,
            weights=self.loss_weights(),
            slip=slip,
            noise_std=cfg.context_noise_std if self.training else 0.0,
            focal_alpha=cfg.focal_alpha,
            focal_gamma=cfg.focal_gamma,
        )
        return total, {name: float(value.detach()) for name, value in terms.items()}

    # Goals
    @torch.no_grad()
    def set_goal(self, observation: dict[str, Tensor]) -> None:
        """Goal of planning from one observation (images and point clouds, no batch axis or
        a batch of one). The goal latents are computed once and kept in the checkpoint."""
        obs = {k: (v if isinstance(v, Tensor) else torch.as_tensor(v)) for k, v in observation.items()}
        obs = {k: v.to(self.goal_visual.device) for k, v in obs.items()}
        for key in self.camera_keys:
            if key in obs and obs[key].ndim == 3:
                obs[key] = obs[key].unsqueeze(0)
        for sensor in self.sensors:
            key = F.tactile_key(sensor)
            if key in obs and obs[key].ndim == 2:
                obs[key] = obs[key].unsqueeze(0)
        latents = self.encode_observations(obs)
        if latents[F.VISUAL_LATENT_KEY].shape[0] != 1:
            raise ValueError(
                f"set_goal takes one observation, got a batch of {latents[F.VISUAL_LATENT_KEY].shape[0]}"
            )
        self.goal_visual.copy_(latents[F.VISUAL_LATENT_KEY].reshape(self.goal_visual.shape))
        if self.sensors:
            tac = torch.stack([latents[F.tactile_latent_key(s)].reshape(-1) for s in self.sensors])
            self.goal_tactile.copy_(tac)
        self.goal_is_set.fill_(True)

    def _ensure_goal(self) -> None:
        if bool(self.goal_is_set):
            return
        cfg = self.config
        if cfg.goal_dataset_root is None and cfg.goal_dataset_repo_id is None:
            raise RuntimeError(
                "FeelWorld has no planning goal: call policy.set_goal(observation), or set "
                "--policy.goal_dataset_root / --policy.goal_dataset_repo_id (with goal_episode, goal_frame)"
            )
        from lerobot_feelworld.goals import goal_from_dataset

        self.set_goal(
            goal_from_dataset(
                repo_id=cfg.goal_dataset_repo_id,
                root=cfg.goal_dataset_root,
                episode=cfg.goal_episode,
                frame=cfg.goal_frame,
                keys=self.goal_keys,
            )
        )

    # Planning
    def planner_settings(self) -> PlannerSettings:
        cfg = self.config
        return PlannerSettings(
            samples=cfg.cem_samples,
            horizon=cfg.cem_horizon,
            elites=cfg.cem_elites,
            iterations=cfg.cem_iterations,
            init_std=cfg.cem_init_std,
            min_std=cfg.cem_min_std,
            cost=cfg.planner_cost,
            w_tactile=cfg.w_tactile,
            w_slip=cfg.w_slip,
            threshold=cfg.gate_threshold,
        )

    @torch.no_grad()
    def plan(
        self, context: Frames, past_actions: Tensor, generator: torch.Generator | None = None
    ) -> CEMResult:
        """Contact-aware CEM from observed frames (B, C) and past actions (B, C-1, A).

        Returns the CEM result in normalised action units.
        """
        cfg = self.config
        b = context.visual.shape[0]
        if generator is None:
            generator = torch.Generator(device=context.visual.device).manual_seed(cfg.cem_seed)
        init_mean = None
        if cfg.cem_warm_start and self._warm_mean is not None and self._warm_mean.shape[0] == b:
            init_mean = self._warm_mean
        low, high = self.action_bounds
        result = latent_planner.plan(
            self.model,
            context,
            past_actions,
            self.goal_visual,
            self.goal_tactile if self.sensors else None,
            self.planner_settings(),
            low=low,
            high=high,
            generator=generator,
            init_mean=init_mean,
        )
        if cfg.cem_warm_start:
            # Departure from Algorithm 1 (option): next replan starts from this mean shifted by
            # the executed steps, the tail padded with zeros (the dataset's mean action).
            shifted = result.mean[:, cfg.n_action_steps :]
            self._warm_mean = torch.cat(
                [shifted, torch.zeros_like(result.mean[:, : cfg.n_action_steps])], dim=1
            )
        self.last_plan = result
        return result

    def _context(self) -> tuple[Frames, Tensor]:
        """The observed history as (B, C) frames and (B, C-1, A) actions.

        Until C frames have been seen, the first frame is repeated (as LeRobot pads the start
        of an episode) and missing past actions are zeros (the dataset's mean action).
        """
        frames = list(self._history)
        c = self.config.n_context
        frames = [frames[0]] * (c - len(frames)) + frames
        context = Frames.cat(frames)
        b, a = context.visual.shape[0], self.action_mean.shape[0]
        past = list(self._past_actions)[-(c - 1) :] if c > 1 else []
        zeros = context.visual.new_zeros(b, 1, a)
        past = [zeros] * (c - 1 - len(past)) + [p.unsqueeze(1) for p in past]
        past_actions = torch.cat(past, dim=1) if past else context.visual.new_zeros(b, 0, a)
        return context, past_actions

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Plan from the current history: the first n_action_steps actions (B, n, A), normalised."""
        self._ensure_goal()
        context, past_actions = self._context()
        result = self.plan(context, past_actions)
        return result.best[:, : self.config.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """One observation (B, ...) -> one action (B, A) in normalised units; replans every
        n_action_steps calls (receding horizon). The sensor's contact gives g_0."""
        self.eval()
        obs = {k: v for k, v in batch.items() if k.startswith(F.OBS_PREFIX) and isinstance(v, Tensor)}
        b = obs[F.STATE_KEY].shape[0]
        for key in F.LABEL_KEYS:
            if key in obs:
                obs[key] = obs[key].reshape(b)  # () / (B,) / (B, 1) -> (B,)
        frame = self._frames({k: v.unsqueeze(1) for k, v in obs.items()})
        if frame.contact is None and self.model.dynamics.mode == "gated":
            raise KeyError(f"observation is missing '{F.CONTACT_KEY}', which gives the gate g_0")
        self._history.append(frame)
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)
            self._action_queue.extend(chunk.transpose(0, 1))
        action = self._action_queue.popleft()
        self._past_actions.append(action)
        return action


def _label(batch: dict[str, Tensor], key: str) -> Tensor | None:
    """A (1,)-shaped label as (B, T) or (B,): LeRobot may or may not keep the trailing 1."""
    if key not in batch:
        return None
    x = batch[key]
    return x[..., 0] if x.ndim == batch[F.STATE_KEY].ndim else x

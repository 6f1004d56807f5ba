"""`WorldModel`: the FeelWorld world model behind one face, for every caller.

The policy, `feelworld-plan`, the plan trace, `feelworld-eval` and the planners use these verbs
and nothing inside the policy:

- `encode(batch)`: observations (images, point clouds or their cached latents, state, contact)
  with a time axis -> `Frames` of latents;
- `prepare_context(context, past_actions)`: the observed frames processed once per replan;
- `imagine(prepared, plan)`: candidate action sequences -> predicted frames;
- `cost(prediction, goal, settings)`: Eq. 15 (or a baseline cost) of each candidate.

The kernel choices (`Kernels`) are fixed when the world model is built and passed down to every
call; the modules (the frozen encoders and the dynamics network) stay owned by the policy, which
saves and loads them.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_feelworld import features as F
from lerobot_feelworld.planning.costs import planning_cost
from lerobot_feelworld.world_model.kernels import Kernels
from lerobot_feelworld.world_model.model import ContextState, FeelWorldModel, Frames, Prediction


class LatentNorm(nn.Module):
    """Per-dimension statistics of the frozen encoders' latents: every latent the world model
    reads (observed, cached, goal) is z-scored with them, so that the dynamics' inputs, the
    losses, the context noise of Eq. 13 and the planner's distances all work on a known scale
    (the paper's latents come from LayerNorm'd ViT features; a tactile autoencoder's latents
    can vary by 1e-4). Visual statistics (D_v,) pooled over tokens and frames, tactile (d_tau,)
    pooled over sensors and frames.

    Set from the dataset's statistics of a latent cache (`set_from_dataset_stats`), which LeRobot
    keeps per dimension (D,) (LeRobot 0.6.1 pools every axis but the last) or per token (S, D)
    (LeRobot's per-axis-0 statistics, as for a one-frame episode), both reduced to (D,) here;
    fitted on the first training batch (`fit`) only when the dataset has no latent statistics
    (images, not a cache). Identity until set, or when `enabled` is False."""

    def __init__(self, visual_dim: int, tactile_dim: int, enabled: bool = True):
        super().__init__()
        self.enabled = enabled
        self.register_buffer("visual_mean", torch.zeros(visual_dim))
        self.register_buffer("visual_std", torch.ones(visual_dim))
        self.register_buffer("tactile_mean", torch.zeros(tactile_dim))
        self.register_buffer("tactile_std", torch.ones(tactile_dim))
        self.register_buffer("is_set", torch.zeros((), dtype=torch.bool))

    MIN_STD = 1e-6

    def _store(self, v_mean, v_std, t_mean=None, t_std=None) -> None:
        self.visual_mean.copy_(v_mean)
        self.visual_std.copy_(v_std.clamp(min=self.MIN_STD))
        if t_mean is not None:
            self.tactile_mean.copy_(t_mean)
            self.tactile_std.copy_(t_std.clamp(min=self.MIN_STD))
        self.is_set.fill_(True)

    def set_from_dataset_stats(self, stats: dict, sensors: list[str]) -> bool:
        """From LeRobot's dataset statistics of the cached latents; False (nothing set) where the
        dataset has none. Statistics given per token (S, D) or per sensor are pooled with equal
        weights (`pool_statistics`: the cache's per-token and per-sensor counts are equal, one per
        frame). Raises where the dataset has latent statistics that do not fit this model (another
        width, or a sensor missing): fitting on a batch instead would hide it."""
        keys = [F.VISUAL_LATENT_KEY] + ([F.tactile_latent_key(s) for s in sensors] if sensors else [])
        have = [k for k in keys if (stats.get(k) or {}).get("mean") is not None]
        if not have:
            return False
        if len(have) < len(keys):
            missing = sorted(set(keys) - set(have))
            raise ValueError(
                f"the dataset's statistics have latent statistics for {have} but not for {missing}: "
                "recompute the latent cache's statistics (feelworld-cache-latents) or its meta/stats.json"
            )
        v_mean, v_std = self._pooled(stats, [F.VISUAL_LATENT_KEY], self.visual_mean.numel())
        if sensors:
            t_mean, t_std = self._pooled(stats, keys[1:], self.tactile_mean.numel())
            self._store(v_mean, v_std, t_mean, t_std)
        else:
            self._store(v_mean, v_std)
        return True

    @staticmethod
    def _pooled(stats: dict, keys: list[str], dim: int) -> tuple[Tensor, Tensor]:
        """The (dim,) mean and std of the rows of every key's statistics, pooled."""
        means, stds = [], []
        for key in keys:
            mean = torch.as_tensor(stats[key]["mean"], dtype=torch.float64)
            std = torch.as_tensor(stats[key]["std"], dtype=torch.float64)
            if mean.shape[-1:] != (dim,) or std.shape != mean.shape:
                raise ValueError(
                    f"dataset statistics of '{key}': expected a mean and std of width {dim} (the "
                    f"encoder's latent width), per dimension or per token, found mean "
                    f"{tuple(mean.shape)} and std {tuple(std.shape)}: the cache was written by "
                    "another encoder than this policy's"
                )
            means.append(mean.reshape(-1, dim))
            stds.append(std.reshape(-1, dim))
        mean, std = pool_statistics(torch.cat(means), torch.cat(stds))
        return mean.float(), std.float()

    @torch.no_grad()
    def fit(self, latents: dict[str, Tensor], sensors: list[str]) -> None:
        """From raw latents (any leading axes) of a batch."""
        v = latents[F.VISUAL_LATENT_KEY].float().reshape(-1, self.visual_mean.numel())
        if sensors:
            t = torch.cat([latents[F.tactile_latent_key(s)].float().reshape(-1, self.tactile_mean.numel()) for s in sensors])
            self._store(v.mean(0), v.std(0, unbiased=False), t.mean(0), t.std(0, unbiased=False))
        else:
            self._store(v.mean(0), v.std(0, unbiased=False))

    @property
    def active(self) -> bool:
        return self.enabled and bool(self.is_set)

    def normalise(self, latents: dict[str, Tensor], sensors: list[str]) -> dict[str, Tensor]:
        if not self.active:
            return latents
        out = dict(latents)
        out[F.VISUAL_LATENT_KEY] = (latents[F.VISUAL_LATENT_KEY] - self.visual_mean) / self.visual_std
        for s in sensors:
            key = F.tactile_latent_key(s)
            out[key] = (latents[key] - self.tactile_mean) / self.tactile_std
        return out

    def raw_visual(self, x: Tensor) -> Tensor:
        """Normalised visual latents (..., D_v) back to the encoder's scale (for decoders)."""
        return x * self.visual_std.to(x.device) + self.visual_mean.to(x.device) if self.active else x

    def raw_tactile(self, x: Tensor) -> Tensor:
        return x * self.tactile_std.to(x.device) + self.tactile_mean.to(x.device) if self.active else x


def pool_statistics(means: Tensor, stds: Tensor) -> tuple[Tensor, Tensor]:
    """Means and population stds (K, D) of K groups of equal size -> the mean and std (D,) of
    their union: mean of the means; variance = mean of the variances + variance of the means."""
    mean = means.mean(0)
    var = (stds**2).mean(0) + ((means - mean) ** 2).mean(0)
    return mean, var.clamp(min=0).sqrt()


@dataclass
class Goal:
    """Goal latents: visual (S, D_v) and tactile (M, d_tau) or None."""

    visual: Tensor
    tactile: Tensor | None = None


class WorldModel:
    """Encoders, dynamics and cost of one FeelWorld checkpoint (see the module notes)."""

    def __init__(
        self,
        *,
        model: FeelWorldModel,
        vision_encoder: nn.Module,
        tactile_encoder: nn.Module | None,
        camera_keys: list[str],
        sensors: list[str],
        tactile_points: dict[str, int],
        n_context: int,
        kernels: Kernels,
        norm: LatentNorm | None = None,
    ):
        self.model = model
        self.vision_encoder = vision_encoder
        self.tactile_encoder = tactile_encoder
        self.camera_keys = list(camera_keys)
        self.sensors = list(sensors)
        self.tactile_points = dict(tactile_points)  # N per sensor, where clouds were trained on
        self.n_context = n_context
        self.kernels = kernels
        self.norm = norm
        # An untouched pad's tactile latent (M, d_tau) for `tactile_before_contact='free_pad'`
        # (the policy's `free_pad_tactile`, measured on its training data), or None.
        self.free_tactile: Tensor | None = None

    # Sizes
    @property
    def tactile_dim(self) -> int:
        return self.model.dynamics.tactile_in.in_features if self.model.use_tactile else 0

    @property
    def visual_shape(self) -> tuple[int, int]:
        """(S, D_v): visual tokens per frame (all views) and their width."""
        return self.model.dynamics.visual_pos.shape[2], self.model.visual_head.out_features

    @property
    def state_dim(self) -> int:
        return self.model.action_to_state_scale.shape[0]

    @property
    def action_dim(self) -> int:
        return self.model.dynamics.condition[0].in_features - self.state_dim

    def fingerprint(self) -> dict:
        """Which encoders (source and weight hash) this world model reads its latents with."""
        return {
            "visual": self.vision_encoder.fingerprint(),
            "tactile": None if self.tactile_encoder is None else self.tactile_encoder.fingerprint(),
            "cameras": [F.camera_of(k) for k in self.camera_keys],
            "sensors": list(self.sensors),
        }

    # Encoding
    def encode_latents(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """`raw_latents` on the world model's scale (`LatentNorm`): what every verb reads."""
        raw = self.raw_latents(batch)
        return raw if self.norm is None else self.norm.normalise(raw, self.sensors)

    def raw_latents(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """The frozen encoders' latents of a batch: images (B, [T,] 3, H, W) and point clouds
        (B, [T,] N, 3) or flat (B, [T,] 3N) ->

        {"observation.latent.visual": (B, [T,] S, D_v),
         "observation.latent.tactile.<sensor>": (B, [T,] d_tau)}.
        Latents already in the batch (a latent cache's) are passed through.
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
                if pts.shape[-1] != 3:  # the flat (3N,) storage -> (N, 3)
                    # A checkpoint trained on a latent cache knows no N: the flat width gives it
                    # (a goal taken from the recorded dataset, whose clouds are flat, point-major).
                    n = self.tactile_points.get(sensor)
                    if n is None:
                        if pts.shape[-1] % 3:
                            raise ValueError(
                                f"tactile '{pkey}': expected (..., N, 3) points or a flat (..., 3N) cloud, "
                                f"found shape {tuple(pts.shape)}"
                            )
                        n = pts.shape[-1] // 3
                    pts = F.as_points(pts, n)
                lead = pts.shape[:-2]
                out[lkey] = self.tactile_encoder(pts.reshape(-1, *pts.shape[-2:])).view(*lead, -1)
            else:
                raise KeyError(f"observation is missing tactile '{pkey}' (or its latent '{lkey}')")
        return out

    def encode(self, batch: dict[str, Tensor]) -> Frames:
        """A batch with a time axis (B, T, ...) -> Frames of latents, state and contact."""
        latents = self.encode_latents(batch)
        tactile = None
        if self.sensors:
            tactile = torch.stack([latents[F.tactile_latent_key(s)] for s in self.sensors], dim=-2)
        return Frames(
            visual=latents[F.VISUAL_LATENT_KEY],
            tactile=tactile,
            state=batch[F.STATE_KEY],
            contact=label(batch, F.CONTACT_KEY),
        )

    def goal(self, observation: dict[str, Tensor]) -> Goal:
        """Goal latents of one observation (a batch of one, no time axis)."""
        latents = self.encode_latents(observation)
        visual = latents[F.VISUAL_LATENT_KEY]
        if visual.shape[0] != 1:
            raise ValueError(f"set_goal takes one observation, got a batch of {visual.shape[0]}")
        tactile = None
        if self.sensors:
            tactile = torch.stack([latents[F.tactile_latent_key(s)].reshape(-1) for s in self.sensors])
        return Goal(visual=visual[0], tactile=tactile)

    # Imagination (the kernels of this world model, under its precision)
    def _autocast(self, like: Tensor):
        return self.kernels.autocast(like.device.type) if self.kernels.precision != "float32" else nullcontext()

    def prepare_context(self, context: Frames, past_actions: Tensor) -> ContextState:
        """Process the context once per replan; every candidate then shares it."""
        with self._autocast(context.visual):
            return self.model.prepare_context(context, past_actions, self.kernels)

    def imagine(self, prepared: ContextState, plan: Tensor) -> Prediction:
        """plan (B*r, H, A), r candidates per context row (rows grouped) -> predictions (B*r, H)."""
        with self._autocast(plan):
            return self.model.imagine(prepared, plan, kernels=self.kernels)

    def imagine_reference(self, context: Frames, past_actions: Tensor, plan: Tensor) -> Prediction:
        """`imagine` without any cache (the whole sequence recomputed at every step)."""
        with self._autocast(plan):
            return self.model.rollout_reference(context, past_actions, plan, self.kernels)

    def rollout(
        self,
        context: Frames,
        past_actions: Tensor,
        plan: Tensor,
        *,
        noise_std: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> Prediction:
        """Open-loop rollout of `plan` (B*r, H, A) from the observed context (B, C)."""
        with self._autocast(plan):
            return self.model.rollout(
                context, past_actions, plan, noise_std=noise_std, generator=generator, kernels=self.kernels
            )

    def chunk(self, samples: int, device_type: str) -> int:
        """Candidates imagined at once per context row (`Kernels.chunk_for`)."""
        dyn = self.model.dynamics
        per_candidate = (dyn.visual_pos.shape[2] + dyn.n_sensors) * dyn.visual_pos.shape[3]
        return self.kernels.chunk_for(samples, per_candidate, device_type)

    # Cost
    def cost(self, pred: Prediction, rows: int, goal: Goal, settings) -> tuple[Tensor, dict[str, Tensor]]:
        """Predictions of (rows * N, H) candidates -> cost (rows, N) and its parts (Eq. 15 for
        `settings.planner_cost='contact_aware'`), summed in float32."""

        def shaped(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.float().view(rows, -1, *t.shape[1:])

        contact = None if pred.contact_logit is None else torch.sigmoid(pred.contact_logit.float())
        slip = None if pred.slip_logit is None else torch.sigmoid(pred.slip_logit.float())
        return planning_cost(
            shaped(pred.visual),
            goal.visual,
            mode=settings.planner_cost,
            tactile=shaped(pred.tactile),
            goal_tactile=goal.tactile if self.sensors else None,
            contact_prob=shaped(contact),
            slip_prob=shaped(slip),
            w_tactile=settings.w_tactile,
            w_slip=settings.w_slip,
            threshold=settings.gate_threshold,
            before_contact=settings.tactile_before_contact,
            free_tactile=self.free_tactile,
        )


def label(batch: dict[str, Tensor], key: str) -> Tensor | None:
    """A (1,)-shaped label as (B, T) or (B,): LeRobot may or may not keep the trailing 1."""
    if key not in batch:
        return None
    x = batch[key]
    return x[..., 0] if x.ndim == batch[F.STATE_KEY].ndim else x

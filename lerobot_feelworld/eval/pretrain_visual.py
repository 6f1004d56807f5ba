"""`feelworld-pretrain-visual`: self-supervised pretraining of the visual encoder on a dataset's frames.

The presets `tiny`, `small` and `realtime_cpu` random-initialise their V-JEPA 2 encoder (E_v,
Sec. III-A) from `vision_encoder_arch`. This trains that same architecture on the frames of any
LeRobot dataset, in the manner of V-JEPA (Bardes et al. 2024; V-JEPA 2, Assran et al. 2025):
masked prediction in latent space against an EMA target encoder.

Each step draws a batch of frames (every selected camera's view is a frame, as the policy
encodes each view separately) and, per frame, one rectangular block of the token grid as the
target; the other tokens are the context. The context encoder (the trained one) sees only the
context tokens (RoPE positions from their indices); V-JEPA 2's own predictor, given the context
tokens and mask tokens at the target positions, predicts the target encoder's layer-normalised
tokens there (L1, as V-JEPA). The target encoder is an exponential moving average of the
context encoder, momentum ramped linearly from `--ema` to 1 (no gradient reaches it).

Writes into `--out` a `VJEPA2Model` (`save_pretrained`: `config.json` and `model.safetensors`)
whose encoder is the EMA target encoder (as I-JEPA and V-JEPA evaluate), loadable with
`--policy.vision_encoder=OUT` (`VJEPA2Model.from_pretrained(OUT, crop_size=image_size)`), and
beside it `feelworld_pretraining.json`: the encoder weights' hash, the dataset, episodes,
cameras, objective, steps and settings. The policy's `VisionEncoder.fingerprint()` carries that
record, so latent caches and checkpoints say which pretraining made their encoder.

Objectives (`--objective`):

- `vjepa`: the masked prediction above, on single frames;
- `sigreg`: an action-free MLP predicts the next frame's pooled latents, plus SIGReg;
- `lewm`: LeWM's objective (Maes et al. 2026): the encoder trained jointly with an
  action-conditioned predictor (AdaLN-zero transformer over the pooled latents of 3 frames and
  their actions), teacher-forced next-embedding MSE + 0.09 SIGReg, no EMA, no stop-gradient
  (`NextEmbeddingPrediction`). Its windows of 4 consecutive frames stay inside an episode.

    feelworld-pretrain-visual --dataset-root DATASET [--repo-id ID] --out DIR
        [--episodes 0:36] [--cameras cam_high,cam_right_wrist] [--preset realtime_cpu]
        [--steps 2000] [--batch-size 64] [--lr 5e-4] [--seed 0]
        [--objective vjepa|sigreg|lewm] [--sigreg-weight W] [--history 3] [--predictor-depth 2]
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as TF
from torch import Tensor, nn

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import add_dataset_args, check_dataset_args, log_to_console, one_line_errors
from lerobot_feelworld.eval import data as D
from lerobot_feelworld.eval.fit import fit
from lerobot_feelworld.world_model.encoders import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    PRETRAINING_RECORD,
    pixel_values,
    seeded,
    state_fingerprint,
)

logger = logging.getLogger(__name__)

OBJECTIVES = ("vjepa", "sigreg", "lewm")
# The SIGReg weight when none is given: LeWM's lambda = 0.09 for `lewm`, 0.1 for `sigreg`.
DEFAULT_SIGREG_WEIGHT = {"vjepa": 0.1, "sigreg": 0.1, "lewm": 0.09}


@dataclass(frozen=True)
class PretrainSettings:
    """Settings of one pretraining run (recorded beside the weights)."""

    objective: str = "vjepa"
    steps: int = 2000
    batch_size: int = 64
    lr: float = 5e-4
    # Momentum of the EMA target encoder at the first step; ramped linearly to 1 at the last.
    ema: float = 0.99
    # Side of the target block, as a share of the token grid's side: drawn per batch in [min, max].
    mask_min: float = 0.25
    mask_max: float = 0.75
    # sigreg, lewm: weight of the regulariser (None: the objective's, `DEFAULT_SIGREG_WEIGHT`),
    # its random directions, and the pooled grid of the latents it shapes (the policy's
    # visual_pool_grid: the latents the world model reads).
    sigreg_weight: float | None = None
    sigreg_directions: int = 256
    pool_grid: int = 2
    # lewm: frames of context of the predictor (LeWM's history_size; a window holds history + 1
    # frames), its AdaLN-zero blocks and their MLP width over the latent width. LeWM has 6 blocks;
    # 2 here, sized for the 2-core CPU (6 doubles the step time at realtime_cpu, docs/training.md).
    history: int = 3
    predictor_depth: int = 2
    predictor_mlp_ratio: float = 4.0
    seed: int = 0

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got {self.steps}, {self.batch_size}")
        if not 0.0 <= self.ema <= 1.0:
            raise ValueError(f"ema must be in [0, 1], got {self.ema}")
        if not 0.0 < self.mask_min <= self.mask_max < 1.0:
            raise ValueError(f"need 0 < mask_min <= mask_max < 1, got {self.mask_min}, {self.mask_max}")
        if self.history < 1 or self.predictor_depth < 1:
            raise ValueError(
                f"history and predictor_depth must be >= 1, got {self.history}, {self.predictor_depth}"
            )
        if self.sigreg_weight is None:  # resolved once, so the record holds the weight used
            object.__setattr__(self, "sigreg_weight", DEFAULT_SIGREG_WEIGHT[self.objective])


def build_model(arch: dict[str, Any], image_size: int, seed: int):
    """The random-initialised `VJEPA2Model` a preset's `VisionEncoder` builds under `seed` (the
    same weights: pretraining starts from the preset's random encoder)."""
    from transformers import VJEPA2Config, VJEPA2Model

    with seeded(seed):
        return VJEPA2Model(VJEPA2Config(**{**arch, "crop_size": image_size}))


def encode_tokens(encoder: nn.Module, pixels: Tensor, keep: Tensor | None = None) -> Tensor:
    """V-JEPA 2's encoder on the tokens `keep` (B, K) indices only (all when None) ->
    (B, K, D). The positions (RoPE) come from the indices, as the V-JEPA context encoder."""
    h = encoder.embeddings(pixels)  # (B, N, D)
    if keep is not None:
        h = torch.gather(h, 1, keep.unsqueeze(-1).expand(-1, -1, h.shape[-1]))
    for layer in encoder.layer:
        h = layer(h, keep)[0]
    return encoder.layernorm(h)


def block_masks(b: int, grid: int, side: tuple[int, int], g: torch.Generator) -> tuple[Tensor, Tensor]:
    """Per frame one target block of `side` (rows, cols) tokens at a random place on the
    grid x grid tokens -> (context (B, N - n), target (B, n)) token indices, each sorted."""
    rows, cols = side
    top = torch.randint(grid - rows + 1, (b,), generator=g)
    left = torch.randint(grid - cols + 1, (b,), generator=g)
    r = torch.arange(grid).view(1, grid, 1)
    c = torch.arange(grid).view(1, 1, grid)
    inside = (
        (r >= top.view(b, 1, 1))
        & (r < (top + rows).view(b, 1, 1))
        & (c >= left.view(b, 1, 1))
        & (c < (left + cols).view(b, 1, 1))
    ).flatten(1)  # (B, N)
    order = torch.argsort(inside.to(torch.int8), dim=1, stable=True)  # context first, then target
    n_target = rows * cols
    ctx, tgt = order[:, : grid * grid - n_target], order[:, grid * grid - n_target :]
    return ctx.sort(1).values, tgt.sort(1).values


def ema_update(target: nn.Module, online: nn.Module, momentum: float) -> None:
    """target <- momentum * target + (1 - momentum) * online, in place, outside autograd."""
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters(), strict=True):
            t.mul_(momentum).add_(o.detach(), alpha=1.0 - momentum)


def momentum_at(step: int, steps: int, start: float) -> float:
    """EMA momentum after optimiser step `step` (0-based): linear from `start` to 1."""
    return start + (1.0 - start) * step / max(steps - 1, 1)


class MaskedLatentPrediction(nn.Module):
    """V-JEPA's objective on single frames: the context encoder and V-JEPA 2's predictor (both
    trained) predict the EMA target encoder's layer-normalised tokens of a masked block."""

    def __init__(self, model, settings: PretrainSettings):
        super().__init__()
        self.model = model  # VJEPA2Model: .encoder (context, trained) and .predictor
        self.target = copy.deepcopy(model.encoder)  # the EMA target encoder
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.settings = settings
        self.grid = model.config.crop_size // model.config.patch_size
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def trained_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.model.parameters() if p.requires_grad]

    def side(self, g: torch.Generator) -> tuple[int, int]:
        s = self.settings
        lo = max(1, round(s.mask_min * self.grid))
        hi = max(lo, min(self.grid - 1, round(s.mask_max * self.grid)))
        rows, cols = torch.randint(lo, hi + 1, (2,), generator=g).tolist()
        return rows, cols

    def loss(self, images: Tensor, g: torch.Generator) -> Tensor:
        """images (B, 3, H, W) in [0, 1] -> the L1 between predicted and target tokens."""
        x = pixel_values(images, self.model.config.crop_size, self.mean, self.std)
        b = x.shape[0]
        ctx, tgt = block_masks(b, self.grid, self.side(g), g)
        ctx, tgt = ctx.to(x.device), tgt.to(x.device)
        with torch.no_grad():
            target = self.target(pixel_values_videos=x).last_hidden_state  # (B, N, D)
            target = TF.layer_norm(target, target.shape[-1:])
            target = torch.gather(target, 1, tgt.unsqueeze(-1).expand(-1, -1, target.shape[-1]))
        context = encode_tokens(self.model.encoder, x, ctx)  # (B, N - n, D)
        # The predictor gathers the context tokens from a full-length sequence itself.
        full = context.new_zeros(b, self.grid * self.grid, context.shape[-1])
        full = full.scatter(1, ctx.unsqueeze(-1).expand_as(context), context)
        pred = self.model.predictor(encoder_hidden_states=full, context_mask=[ctx], target_mask=[tgt])
        return (pred.last_hidden_state - target).abs().mean()

    def after_step(self, step: int) -> None:
        ema_update(self.target, self.model.encoder, momentum_at(step, self.settings.steps, self.settings.ema))

    def trained_model(self):
        """The `VJEPA2Model` to save: its encoder replaced by (a copy of) the EMA target."""
        out = copy.deepcopy(self.model)
        out.encoder.load_state_dict(self.target.state_dict())
        return out


def sigreg(z: Tensor, g: torch.Generator, directions: int = 256, knots: int = 17) -> Tensor:
    """Sketched isotropic-Gaussian regulariser (SIGReg, LeJEPA / LeWM): z (B, D) is projected on
    `directions` random unit vectors and each projection's empirical characteristic function is
    compared with N(0, 1)'s (the Epps-Pulley statistic, Gaussian-weighted over t in [-5, 5]),
    averaged over directions. ~0 for z ~ N(0, I); large for collapsed or anisotropic z."""
    a = torch.randn(z.shape[1], directions, generator=g).to(z)
    proj = z @ (a / a.norm(dim=0, keepdim=True))  # (B, M)
    t = torch.linspace(-5.0, 5.0, knots, device=z.device, dtype=z.dtype)
    x = proj.unsqueeze(-1) * t  # (B, M, K)
    phi = torch.exp(-0.5 * t**2)  # N(0, 1)'s characteristic function, also the weight
    err = (x.cos().mean(0) - phi) ** 2 + x.sin().mean(0) ** 2  # (M, K)
    return (torch.trapezoid(err * phi, t, dim=-1) * z.shape[0]).mean()


def pooled_tokens(encoder: nn.Module, pixels: Tensor, grid: int, pool_grid: int) -> Tensor:
    """What `VisionEncoder` gives the world model, with gradients: layer-normalised tokens
    average-pooled to pool_grid x pool_grid -> (B, pool_grid^2, D), in `VisionEncoder`'s order."""
    tokens = encode_tokens(encoder, pixels)
    tokens = TF.layer_norm(tokens, tokens.shape[-1:])
    b, _, d = tokens.shape
    pooled = TF.adaptive_avg_pool2d(tokens.transpose(1, 2).reshape(b, d, grid, grid), pool_grid)
    return pooled.flatten(2).transpose(1, 2)


def pooled_latents(encoder: nn.Module, pixels: Tensor, grid: int, pool_grid: int) -> Tensor:
    """`pooled_tokens` flattened channel-major -> (B, D * pool_grid^2) (the `sigreg` objective's)."""
    return pooled_tokens(encoder, pixels, grid, pool_grid).transpose(1, 2).flatten(1)


class NextFramePrediction(nn.Module):
    """LeWM's objective (Maes et al. 2026) on the policy's latents: an MLP predicts the next
    frame's pooled latents from the current frame's, end to end (no EMA, no stop-gradient), and
    SIGReg on the latents keeps them from collapsing: the latents must be isotropic Gaussian,
    so what they keep is what makes the next frame predictable. The MLP is dropped after."""

    def __init__(self, model, settings: PretrainSettings):
        super().__init__()
        self.model = model
        self.settings = settings
        self.grid = model.config.crop_size // model.config.patch_size
        if self.grid % settings.pool_grid:
            raise ValueError(f"token grid {self.grid} is not divisible by pool_grid={settings.pool_grid}")
        width = settings.pool_grid**2 * model.config.hidden_size
        self.predictor = nn.Sequential(nn.Linear(width, 2 * width), nn.GELU(), nn.Linear(2 * width, width))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def trained_parameters(self) -> list[nn.Parameter]:
        return [*self.model.encoder.parameters(), *self.predictor.parameters()]

    def loss(self, now: Tensor, after: Tensor, g: torch.Generator) -> Tensor:
        """now, after (B, 3, H, W) in [0, 1], frame t and t + 1 of the same camera."""
        size = self.model.config.crop_size
        x = pixel_values(torch.cat([now, after]), size, self.mean, self.std)
        z = pooled_latents(self.model.encoder, x, self.grid, self.settings.pool_grid)
        z_now, z_after = z.chunk(2)
        prediction = (self.predictor(z_now) - z_after).pow(2).mean()
        return prediction + self.settings.sigreg_weight * sigreg(z, g, self.settings.sigreg_directions)

    def after_step(self, step: int) -> None:
        pass

    def trained_model(self):
        return copy.deepcopy(self.model)


class ActionConditionedPredictor(nn.Module):
    """LeWM's predictor on the policy's pooled latents: frames' tokens (B, T, P, D) and the
    frames' actions (B, T, A) -> the next frames' tokens (B, T, P, D), causal in time.

    The blocks are the world model's own `Block` in its `visual` mode with AdaLN-zero
    (`world_model/dynamics.py`, `--policy.action_conditioning=adaln`): spatial attention among a
    frame's tokens, causal temporal attention over the last `history` frames (RoPE), an MLP; each
    sublayer reads norm(x) * (1 + scale) + shift and adds gate * sublayer(...), with shift, scale
    and gate from the embedding of the frame's action a_t (zero-initialised: an untrained block
    is the identity, `stream`). As LeWM, only the action conditions (no state), and a linear head
    reads the final norm."""

    def __init__(
        self, dim: int, n_tokens: int, action_dim: int, depth: int, heads: int, mlp_ratio: float, history: int
    ):
        super().__init__()
        from lerobot_feelworld.world_model.dynamics import Block

        self.history = history
        self.pos = nn.Parameter(torch.randn(1, 1, n_tokens, dim) * 0.02)  # which pooled cell
        # LeWM's action encoder: an MLP embedding of a_t (as `Dynamics.condition`).
        self.action_embed = nn.Sequential(nn.Linear(action_dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.blocks = nn.ModuleList(Block(dim, heads, mlp_ratio, "visual", adaln=True) for _ in range(depth))
        self.norm_out = nn.LayerNorm(dim)
        self.head = nn.Linear(dim, dim)

    def stream(self, x: Tensor, actions: Tensor) -> Tensor:
        """The residual stream through the blocks: x (B, T, P, D), actions (B, T, A) -> (B, T, P, D)."""
        cond = self.action_embed(actions)  # (B, T, D)
        for block in self.blocks:
            x, _ = block(x, None, None, None, 0, self.history, cond=cond)
        return x

    def forward(self, z: Tensor, actions: Tensor) -> Tensor:
        """z (B, T, P, D) frames t-T+1 .. t, actions (B, T, A) a_{t-T+1} .. a_t -> (B, T, P, D):
        position i predicts frame i + 1 from frames <= i and actions <= i."""
        return self.head(self.norm_out(self.stream(z + self.pos, actions)))


class NextEmbeddingPrediction(nn.Module):
    """LeWM's objective (Maes et al. 2026) on the policy's pooled latents, end to end.

    A window holds history + 1 = 4 consecutive frames of one camera and the actions a_t of its
    first `history` frames (normalised as the policy normalises them). Every frame is encoded
    (pooled tokens z, `pooled_tokens`); the action-conditioned predictor, teacher-forced over
    frames 0 .. history-1 (causal), predicts frames 1 .. history:

        loss = mean ||P(z_{<=i}, a_{<=i}) - z_{i+1}||^2 + sigreg_weight * mean_t SIGReg(z_t)

    with SIGReg on each frame position's latents over the batch (flattened, as the `sigreg`
    objective does; LeWM's `sigreg(emb.transpose(0, 1))`). No EMA and no stop-gradient: the
    gradient reaches the encoder through the inputs and the targets; SIGReg keeps the latents
    from collapsing. The predictor is dropped after: the encoder is what is written."""

    def __init__(self, model, settings: PretrainSettings, action_dim: int):
        super().__init__()
        self.model = model
        self.settings = settings
        self.grid = model.config.crop_size // model.config.patch_size
        if self.grid % settings.pool_grid:
            raise ValueError(f"token grid {self.grid} is not divisible by pool_grid={settings.pool_grid}")
        c = model.config
        self.predictor = ActionConditionedPredictor(
            c.hidden_size,
            settings.pool_grid**2,
            action_dim,
            settings.predictor_depth,
            c.num_attention_heads,
            settings.predictor_mlp_ratio,
            settings.history,
        )
        self.terms: list[dict[str, float]] = []
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def trained_parameters(self) -> list[nn.Parameter]:
        return [*self.model.encoder.parameters(), *self.predictor.parameters()]

    def encode(self, frames: Tensor) -> Tensor:
        """frames (B, T, 3, H, W) in [0, 1] -> pooled tokens (B, T, P, D), with gradients."""
        b, t = frames.shape[:2]
        x = pixel_values(frames.flatten(0, 1), self.model.config.crop_size, self.mean, self.std)
        z = pooled_tokens(self.model.encoder, x, self.grid, self.settings.pool_grid)
        return z.view(b, t, *z.shape[1:])

    def prediction_loss(self, z: Tensor, actions: Tensor) -> Tensor:
        """z (B, history + 1, P, D), actions (B, history, A) -> teacher-forced next-embedding MSE."""
        h = self.settings.history
        return (self.predictor(z[:, :h], actions[:, :h]) - z[:, 1:]).pow(2).mean()

    def sigreg_loss(self, z: Tensor, g: torch.Generator) -> Tensor:
        """SIGReg of each frame position's latents z[:, t] (B, P * D) over the batch, averaged."""
        flat = z.transpose(2, 3).flatten(2)  # (B, T, D * P), `pooled_latents`' order
        return torch.stack(
            [sigreg(flat[:, t], g, self.settings.sigreg_directions) for t in range(z.shape[1])]
        ).mean()

    def loss_terms(self, frames: Tensor, actions: Tensor, g: torch.Generator) -> dict[str, Tensor]:
        """frames (B, history + 1, 3, H, W) in [0, 1], actions (B, history, A) normalised."""
        z = self.encode(frames)
        return {"prediction": self.prediction_loss(z, actions), "sigreg": self.sigreg_loss(z, g)}

    def loss(self, frames: Tensor, actions: Tensor, g: torch.Generator) -> Tensor:
        terms = self.loss_terms(frames, actions, g)
        self.terms.append({k: v.item() for k, v in terms.items()})  # per step, for the record
        return terms["prediction"] + self.settings.sigreg_weight * terms["sigreg"]

    def after_step(self, step: int) -> None:
        pass

    def trained_model(self):
        return copy.deepcopy(self.model)


def pretrain(
    frames: Tensor,
    pairs: Tensor,
    arch: dict[str, Any],
    image_size: int,
    settings: PretrainSettings,
    windows: Tensor | None = None,
    window_actions: Tensor | None = None,
):
    """`train_objective`'s trained encoder -> (VJEPA2Model, losses per step)."""
    objective, losses = train_objective(frames, pairs, arch, image_size, settings, windows, window_actions)
    return objective.trained_model().eval(), losses


def train_objective(
    frames: Tensor,
    pairs: Tensor,
    arch: dict[str, Any],
    image_size: int,
    settings: PretrainSettings,
    windows: Tensor | None = None,
    window_actions: Tensor | None = None,
):
    """Pretrain on `frames` (N, 3, H, W) uint8, with `pairs` (P, 2) the indices of (frame t,
    frame t + 1) of one camera (read by the `sigreg` objective), and for `lewm` `windows`
    (W, history + 1) the indices of consecutive frames of one camera within an episode and
    `window_actions` (W, history, A) their first frames' normalised actions (`lewm_windows`)
    -> (the trained objective, losses per step)."""
    if len(frames) < 2:
        raise ValueError(f"pretraining needs at least 2 frames, got {len(frames)}")
    model = build_model(arch, image_size, settings.seed)
    device = frames.device

    def images(idx: Tensor) -> Tensor:
        return frames[idx.to(device)].float() / 255.0

    if settings.objective == "vjepa":
        objective = MaskedLatentPrediction(model, settings).train()

        def batch_loss(g: torch.Generator) -> Tensor:
            idx = torch.randint(len(frames), (min(settings.batch_size, len(frames)),), generator=g)
            return objective.loss(images(idx), g)
    elif settings.objective == "lewm":
        n = 0 if windows is None else len(windows)
        if n < 2 or window_actions is None or window_actions.shape[:2] != (n, settings.history):
            raise ValueError(
                f"the lewm objective needs windows of {settings.history + 1} consecutive frames and the "
                f"actions of their first {settings.history}; got {n} windows"
                + ("" if window_actions is None else f", actions {tuple(window_actions.shape)}")
            )
        with seeded(settings.seed + 1):  # the predictor's initialisation, not the caller's RNG
            objective = NextEmbeddingPrediction(model, settings, window_actions.shape[-1]).to(device).train()
        window_actions = window_actions.to(device)

        def batch_loss(g: torch.Generator) -> Tensor:
            pick = torch.randint(n, (min(settings.batch_size, n),), generator=g)
            clip = images(windows[pick].flatten()).view(len(pick), windows.shape[1], *frames.shape[1:])
            return objective.loss(clip, window_actions[pick.to(device)], g)
    else:
        if len(pairs) < 2:
            raise ValueError(f"the sigreg objective needs consecutive frames; got {len(pairs)} pairs")
        with seeded(settings.seed + 1):  # the predictor's initialisation, not the caller's RNG
            objective = NextFramePrediction(model, settings).to(device).train()

        def batch_loss(g: torch.Generator) -> Tensor:
            pick = pairs[torch.randint(len(pairs), (min(settings.batch_size, len(pairs)),), generator=g)]
            return objective.loss(images(pick[:, 0]), images(pick[:, 1]), g)

    losses = fit(
        objective.trained_parameters(),
        batch_loss,
        steps=settings.steps,
        lr=settings.lr,
        seed=settings.seed,
        desc="pretrain visual",
        after_step=objective.after_step,
    )
    return objective, losses


# ---------------------------------------------------------------- data


def parse_episodes(text: str | None, available: list[int]) -> list[int]:
    """`None` (all), `a:b` (a <= e < b) or `a,b,c` -> sorted episode indices, each in the dataset."""
    if text is None:
        return sorted(available)
    try:
        if ":" in text:
            lo, hi = text.split(":")
            eps = list(range(int(lo or 0), int(hi) if hi else max(available) + 1))
        else:
            eps = [int(e) for e in text.split(",") if e.strip()]
    except ValueError:
        raise ValueError(f"--episodes must be a:b or a,b,c, got {text!r}") from None
    missing = sorted(set(eps) - set(available))
    if missing or not eps:
        raise ValueError(
            f"--episodes {text!r}: episodes {missing} are not in the dataset ({len(available)} episodes)"
        )
    return sorted(set(eps))


def camera_keys(ds, cameras: list[str] | None) -> list[str]:
    have = [k for k in ds.meta.video_keys if k.startswith(F.IMAGE_PREFIX)]
    if not have:
        raise ValueError(f"dataset {ds.root} has no video cameras ('{F.IMAGE_PREFIX}<name>')")
    if cameras is None:
        return have
    keys = [f"{F.IMAGE_PREFIX}{c}" for c in cameras]
    missing = [k for k in keys if k not in have]
    if missing:
        raise ValueError(f"dataset {ds.root} has no cameras {missing} (it has {have})")
    return keys


def load_frames(
    ds, episodes: list[int], keys: list[str], image_size: int, progress: bool = True
) -> tuple[Tensor, Tensor]:
    """Every frame of `episodes` from each camera of `keys`, resized to image_size ->
    frames (N, 3, S, S) uint8, episode by episode, the cameras of a frame in turn, and pairs
    (P, 2): the indices of each camera's frame t and t + 1 within an episode.

    Each camera's video is decoded once per episode, forward (`lerobot_feelworld.video.
    decode_episode`, as `feelworld-cache-latents`: no per-frame seeking)."""
    import numpy as np
    from tqdm import tqdm

    from lerobot_feelworld.video import decode_episode

    out, pairs, offset = [], [], 0
    for ep in tqdm(episodes, desc="decode frames", disable=not progress):
        meta = ds.meta.episodes[ep]
        lo, hi = int(meta["dataset_from_index"]), int(meta["dataset_to_index"])
        times = np.asarray([float(t) for t in ds.hf_dataset[lo:hi]["timestamp"]], np.float64)
        views = []
        for k in keys:
            path = ds.root / ds.meta.get_video_file_path(ep, k)
            rgb = np.stack(list(decode_episode(path, meta[f"videos/{k}/from_timestamp"], times, ds.fps)))
            x = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0  # (T, 3, H, W)
            if x.shape[-2:] != (image_size, image_size):
                x = TF.interpolate(x, size=(image_size, image_size), mode="bilinear", antialias=True)
            views.append((x.clamp(0, 1) * 255).round().to(torch.uint8))
        out.append(torch.stack(views, 1).flatten(0, 1))  # (T * V, 3, S, S): frame t, view v at t * V + v
        n_t, n_v = len(times), len(keys)
        now = offset + torch.arange(n_t - 1).view(-1, 1) * n_v + torch.arange(n_v).view(1, -1)
        pairs.append(torch.stack([now.flatten(), now.flatten() + n_v], 1))
        offset += n_t * n_v
    return torch.cat(out), torch.cat(pairs)


def lewm_windows(lengths: list[int], n_views: int, size: int) -> tuple[Tensor, Tensor]:
    """Every window of `size` consecutive time steps inside one episode, per camera, for frames
    laid out as `load_frames` lays them (episode by episode, frame t of view v at t * V + v) ->
    frame indices (W, size) and the windows' time steps (W, size), indices into the episodes'
    concatenated steps (`load_actions`' rows). Episodes shorter than `size` give none."""
    frames, steps, offset = [], [], 0
    for n in lengths:
        if n >= size:
            t = offset + torch.arange(n - size + 1).view(-1, 1, 1) + torch.arange(size).view(1, 1, -1)
            t = t.expand(-1, n_views, -1)  # (starts, V, size)
            frames.append((t * n_views + torch.arange(n_views).view(1, -1, 1)).flatten(0, 1))
            steps.append(t.flatten(0, 1))
        offset += n
    if not frames:
        return torch.zeros(0, size, dtype=torch.long), torch.zeros(0, size, dtype=torch.long)
    return torch.cat(frames), torch.cat(steps)


def load_actions(ds, episodes: list[int]) -> Tensor:
    """The actions of `episodes`' frames, episode by episode (`load_frames`' order), normalised
    with the dataset's statistics as the policy's MEAN_STD normaliser: (a - mean) / (std + 1e-8)
    -> (sum of lengths, A) float32."""
    stats = ds.meta.stats.get(F.ACTION_KEY) if ds.meta.stats else None
    if stats is None or "mean" not in stats or "std" not in stats:
        raise ValueError(f"dataset {ds.root} has no '{F.ACTION_KEY}' mean / std in meta/stats.json")
    mean = torch.as_tensor(stats["mean"], dtype=torch.float32).flatten()
    std = torch.as_tensor(stats["std"], dtype=torch.float32).flatten()
    out = []
    for ep in episodes:
        meta = ds.meta.episodes[ep]
        lo, hi = int(meta["dataset_from_index"]), int(meta["dataset_to_index"])
        a = torch.stack([torch.as_tensor(x, dtype=torch.float32) for x in ds.hf_dataset[lo:hi][F.ACTION_KEY]])
        out.append((a - mean) / (std + 1e-8))
    return torch.cat(out)


def resolve_arch(preset: str, arch_json: str | None) -> dict[str, Any]:
    from lerobot_feelworld.presets import PRESETS

    if preset not in PRESETS:
        raise ValueError(f"--preset must be one of {sorted(PRESETS)}, got {preset!r}")
    arch = PRESETS[preset]["vision_encoder_arch"]
    if arch is None and arch_json is None:
        raise ValueError(
            f"preset {preset!r} loads a pretrained V-JEPA 2 ({PRESETS[preset]['vision_encoder']}); "
            "pretrain a random-initialised architecture: --preset tiny/small/realtime_cpu or --arch JSON"
        )
    try:
        extra = json.loads(arch_json) if arch_json else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"--arch is not JSON: {e}") from None
    return {**(arch or {}), **extra}


# ---------------------------------------------------------------- command line


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="feelworld-pretrain-visual", description=__doc__.split("\n\n")[0])
    add_dataset_args(p)
    p.add_argument("--out", type=Path, required=True, help="folder to write (a VJEPA2Model checkpoint)")
    p.add_argument("--episodes", help="episodes to train on: a:b or a,b,c (default: all)")
    p.add_argument("--cameras", help="comma-separated camera names (default: every camera)")
    p.add_argument("--preset", default="realtime_cpu", help="preset whose vision_encoder_arch to train")
    p.add_argument("--arch", help="JSON overriding fields of the preset's vision_encoder_arch")
    p.add_argument("--image-size", type=int, help="encoder input size in px (default: the preset's)")
    p.add_argument("--objective", default="vjepa", choices=OBJECTIVES)
    p.add_argument("--steps", type=int, default=PretrainSettings.steps)
    p.add_argument("--batch-size", type=int, default=PretrainSettings.batch_size)
    p.add_argument("--lr", type=float, default=PretrainSettings.lr)
    p.add_argument("--ema", type=float, default=PretrainSettings.ema, help="EMA momentum at the start (-> 1)")
    p.add_argument(
        "--sigreg-weight",
        type=float,
        help=f"sigreg, lewm: weight of SIGReg (default: {DEFAULT_SIGREG_WEIGHT['sigreg']} for sigreg, "
        f"LeWM's {DEFAULT_SIGREG_WEIGHT['lewm']} for lewm)",
    )
    p.add_argument(
        "--history",
        type=int,
        default=PretrainSettings.history,
        help="lewm: frames of context of the action-conditioned predictor (windows of history + 1 frames)",
    )
    p.add_argument(
        "--predictor-depth",
        type=int,
        default=PretrainSettings.predictor_depth,
        help="lewm: AdaLN-zero blocks of the predictor (LeWM: 6; default sized for the CPU)",
    )
    p.add_argument(
        "--pool-grid",
        type=int,
        help="sigreg: pooled grid of the latents it shapes (default: the preset's visual_pool_grid)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the initialisation (the policy's encoder_seed) and batches",
    )
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    check_dataset_args(p, args)
    return args


def run(args: argparse.Namespace) -> dict[str, Any]:
    from lerobot_feelworld.presets import PRESETS

    if args.threads:
        torch.set_num_threads(args.threads)
    arch = resolve_arch(args.preset, args.arch)
    image_size = args.image_size or PRESETS[args.preset]["image_size"] or arch["crop_size"]
    settings = PretrainSettings(
        objective=args.objective,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        ema=args.ema,
        sigreg_weight=args.sigreg_weight,
        pool_grid=args.pool_grid or PRESETS[args.preset]["visual_pool_grid"],
        history=args.history,
        predictor_depth=args.predictor_depth,
        seed=args.seed,
    )
    if args.out.exists():
        raise ValueError(f"--out {args.out} exists; choose a new folder (nothing is overwritten)")
    ds = D.open_dataset(args.repo_id, args.dataset_root)
    episodes = parse_episodes(args.episodes, list(D.episode_lengths(ds)))
    keys = camera_keys(ds, args.cameras.split(",") if args.cameras else None)
    frames, pairs = load_frames(ds, episodes, keys, image_size)
    frames = frames.to(args.device)
    windows = window_actions = None
    if settings.objective == "lewm":
        lengths = list(D.episode_lengths(ds)[e] for e in episodes)
        windows, steps = lewm_windows(lengths, len(keys), settings.history + 1)
        window_actions = load_actions(ds, episodes)[steps[:, : settings.history]]
        logger.info(
            "lewm: %d windows of %d frames (none crosses an episode)", len(windows), settings.history + 1
        )
    logger.info(
        "Pretraining on %d frames (%d episodes, cameras %s) at %d px",
        len(frames),
        len(episodes),
        keys,
        image_size,
    )
    t0 = time.perf_counter()
    objective, losses = train_objective(frames, pairs, arch, image_size, settings, windows, window_actions)
    seconds = time.perf_counter() - t0
    model = objective.trained_model().eval().cpu()
    terms = getattr(objective, "terms", None)  # lewm: the loss terms of every step
    # Written as `<out>.tmp` and renamed when complete (as the closed-loop stages).
    out = Path(args.out)
    tmp = out.with_name(out.name + ".tmp")
    model.save_pretrained(tmp)  # a leftover .tmp of an interrupted run is overwritten
    record = {
        "tool": "feelworld-pretrain-visual",
        "weights_sha256_16": state_fingerprint(model.encoder),
        "objective": settings.objective,
        "steps": settings.steps,
        "settings": asdict(settings),
        "dataset": {
            "repo_id": args.repo_id or Path(args.dataset_root).name,
            "root": None if args.dataset_root is None else str(args.dataset_root),
            "episodes": episodes,
            "cameras": [F.camera_of(k) for k in keys],
            "frames": len(frames),
            **({} if windows is None else {"windows": len(windows)}),
        },
        "image_size": image_size,
        "preset": args.preset,
        "arch": arch,
        "final_loss": losses[-1],
        "loss_first_50": sum(losses[:50]) / len(losses[:50]),
        "loss_last_50": sum(losses[-50:]) / len(losses[-50:]),
        "train_seconds": round(seconds, 1),
        "seconds_per_step": round(seconds / settings.steps, 3),
    }
    if terms:
        for name in terms[0]:
            record[f"{name}_first_50"] = sum(t[name] for t in terms[:50]) / len(terms[:50])
            record[f"{name}_last_50"] = sum(t[name] for t in terms[-50:]) / len(terms[-50:])
    (tmp / PRETRAINING_RECORD).write_text(json.dumps(record, indent=1))
    tmp.rename(out)
    record["use_with"] = f"--policy.vision_encoder={out} --policy.image_size={image_size}"
    return record


def main(argv: list[str] | None = None) -> None:
    log_to_console()
    args = parse_args(argv)
    with one_line_errors("feelworld-pretrain-visual", ValueError, FileNotFoundError, KeyError):
        record = run(args)
    logger.info(
        "Loss %.4g -> %.4g over %d steps (%.0f s); wrote %s (weights %s); use with %s",
        record["loss_first_50"],
        record["loss_last_50"],
        record["steps"],
        record["train_seconds"],
        args.out,
        record["weights_sha256_16"],
        record["use_with"],
    )


if __name__ == "__main__":
    main()

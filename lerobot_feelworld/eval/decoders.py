"""Decoders used only for metrics and pictures: tactile latents -> point clouds, visual latents -> pixels.

- `PointCloudEncoder` is the trainable twin of `world_model.encoders.TactileEncoder` (same
  layers, same key names, same forward): its safetensors load with `--policy.tactile_encoder`.
- `TactileDecoder` maps a tactile latent h (d_tau,) back to a cloud (N, 3) in mm.
- `VisualDecoder` is a small ViT decoder from one view's frozen encoder tokens (P, D_v) to an
  RGB image in [0, 1]: learned queries, one per output patch, attend to the latent tokens.

Each decoder file is a safetensors file whose metadata holds its architecture (`config`) and
the fingerprint of the encoder whose latents it decodes (`encoder`), so that a decoder is
never applied to another encoder's latents.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import Tensor, nn

from lerobot_feelworld.world_model.encoders import TactileEncoder


class PointCloudEncoder(nn.Module):
    """Trainable PointNet with exactly `TactileEncoder`'s layers: (B, N, 3) mm -> (B, d_tau)."""

    def __init__(self, latent_dim: int, hidden: int):
        super().__init__()
        self.point_mlp, self.proj = TactileEncoder.layers(latent_dim, hidden)

    def forward(self, points: Tensor) -> Tensor:
        feats = self.point_mlp(points / TactileEncoder.POINT_SCALE_MM)  # (B, N, hidden)
        return self.proj(feats.amax(dim=1))


class TactileDecoder(nn.Module):
    """h (B, d_tau) -> cloud (B, N, 3) in mm: an MLP that emits all N points at once."""

    def __init__(self, latent_dim: int, n_points: int, hidden: int = 256):
        super().__init__()
        self.n_points = n_points
        self.net = nn.Sequential(
            nn.Linear(latent_dim, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, n_points * 3),
        )

    def forward(self, h: Tensor) -> Tensor:
        return self.net(h).view(*h.shape[:-1], self.n_points, 3) * TactileEncoder.POINT_SCALE_MM


class VisualDecoder(nn.Module):
    """One view's tokens (B, P, D_v) -> image (B, 3, H, W) in [0, 1] (ViT decoder).

    `image_hw` is the output size, a multiple of `patch`. A learned view embedding lets one
    decoder serve every camera.
    """

    def __init__(
        self,
        latent_dim: int,
        n_tokens: int,
        n_views: int,
        image_hw: tuple[int, int],
        patch: int = 8,
        dim: int = 128,
        depth: int = 2,
        heads: int = 4,
    ):
        super().__init__()
        h, w = image_hw
        if h % patch or w % patch:
            raise ValueError(f"decoder image size {image_hw} must be a multiple of the patch size {patch}")
        self.image_hw = (h, w)
        self.patch = patch
        self.grid = (h // patch, w // patch)
        n_queries = self.grid[0] * self.grid[1]
        self.latent_in = nn.Linear(latent_dim, dim)
        self.latent_pos = nn.Parameter(torch.randn(1, n_tokens, dim) * 0.02)
        self.queries = nn.Parameter(torch.randn(1, n_queries, dim) * 0.02)
        self.view_embed = nn.Embedding(n_views, dim)
        layer = nn.TransformerEncoderLayer(
            dim, heads, 4 * dim, dropout=0.0, batch_first=True, norm_first=True
        )
        self.blocks = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.to_pixels = nn.Linear(dim, patch * patch * 3)

    def forward(self, tokens: Tensor, view: Tensor) -> Tensor:
        """tokens (B, P, D_v), view (B,) camera index -> (B, 3, H, W)."""
        b, p, _ = tokens.shape
        v = self.view_embed(view).unsqueeze(1)  # (B, 1, dim)
        lat = self.latent_in(tokens) + self.latent_pos + v
        q = self.queries.expand(b, -1, -1) + v
        x = self.blocks(torch.cat([lat, q], dim=1))[:, p:]  # (B, Q, dim)
        x = torch.sigmoid(self.to_pixels(self.norm(x)))  # (B, Q, patch * patch * 3)
        gh, gw = self.grid
        x = x.view(b, gh, gw, self.patch, self.patch, 3).permute(0, 5, 1, 3, 2, 4)
        return x.reshape(b, 3, gh * self.patch, gw * self.patch)


# Files
def save_module(
    module: nn.Module, path: Path, kind: str, config: dict[str, Any], encoder: dict | None
) -> None:
    meta = {"kind": kind, "config": json.dumps(config), "encoder": json.dumps(encoder)}
    state = {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(state, str(path), metadata=meta)


def _read(path: Path, kind: str) -> tuple[dict[str, Tensor], dict[str, Any], dict | None]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{kind} file not found: {path}")
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        state = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    if meta.get("kind") != kind:
        raise ValueError(f"{path} is not a {kind} (its metadata says kind={meta.get('kind')!r})")
    return state, json.loads(meta["config"]), json.loads(meta["encoder"])


def load_tactile_decoder(path: Path) -> tuple[TactileDecoder, dict | None]:
    """-> (decoder, fingerprint of the tactile encoder it was trained with)."""
    state, config, encoder = _read(path, "feelworld_tactile_decoder")
    dec = TactileDecoder(**config)
    dec.load_state_dict(state)
    return dec.eval(), encoder


def load_visual_decoder(path: Path) -> tuple[VisualDecoder, dict[str, Any], dict | None]:
    """-> (decoder, its config incl. `cameras`, fingerprint of the visual encoder)."""
    state, config, encoder = _read(path, "feelworld_visual_decoder")
    arch = {k: v for k, v in config.items() if k != "cameras"}
    arch["image_hw"] = tuple(arch["image_hw"])
    dec = VisualDecoder(**arch)
    dec.load_state_dict(state)
    return dec.eval(), config, encoder

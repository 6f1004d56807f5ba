"""Frozen encoders: V-JEPA 2 for images (E_v) and a point-cloud encoder for touch (E_tau)."""

from __future__ import annotations

import hashlib
import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@contextmanager
def seeded(seed: int):
    """Run a block under a fixed global seed without disturbing the caller's RNG state."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def freeze(module: nn.Module) -> nn.Module:
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def state_fingerprint(module: nn.Module) -> str:
    """Short hash of a module's weights, to tell encoders apart."""
    h = hashlib.sha256()
    for name, t in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().float().numpy().tobytes())
    return h.hexdigest()[:16]


# Written by `feelworld-pretrain-visual` beside the weights it saves (`save_pretrained`).
PRETRAINING_RECORD = "feelworld_pretraining.json"


# Written by `feelworld-pretrain-tactile --out DIR` (`eval/pretrain_tactile.py`).
TACTILE_ENCODER_FILE = "tactile_encoder.safetensors"
WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth", ".json")  # a file, not a Hub id
VISION_EXPECTS = (
    "a V-JEPA 2 folder (config.json and model.safetensors, as feelworld-pretrain-visual --out writes it), "
    "the .safetensors file inside such a folder, or a Hub id (org/name)"
)


def resolve_vision_source(source: str | Path | None) -> str | None:
    """`--policy.vision_encoder` as `VJEPA2Model.from_pretrained` takes it: a local folder holding
    a `config.json` as it is, the `.safetensors` file inside such a folder as that folder, a Hub id
    (`org/name`, no such local path) as it is. Any other path raises, saying what is expected."""
    if source is None:
        return None
    path = Path(source)
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"vision_encoder={source}: the folder has no config.json; expected {VISION_EXPECTS}"
            )
        return str(source)
    if path.is_file():
        if path.suffix == ".safetensors" and (path.parent / "config.json").is_file():
            logger.info(
                "vision_encoder=%s: loading the V-JEPA 2 folder %s that holds it", source, path.parent
            )
            return str(path.parent)
        raise ValueError(
            f"vision_encoder={source}: a file with no config.json beside it; expected {VISION_EXPECTS}"
        )
    text = str(source)
    is_hub_id = (
        text.count("/") == 1 and not text.startswith((".", "/", "~")) and path.suffix not in WEIGHT_SUFFIXES
    )
    if not is_hub_id:
        raise FileNotFoundError(f"vision_encoder={source}: no such file or folder; expected {VISION_EXPECTS}")
    return text


def resolve_tactile_weights(weights: str | Path | None) -> Path | None:
    """`--policy.tactile_encoder` as a file: the safetensors file itself, or the folder
    `feelworld-pretrain-tactile --out` wrote (its `tactile_encoder.safetensors`). Any other path
    raises, saying what is expected."""
    if weights is None:
        return None
    path = Path(weights)
    expects = f"a {TACTILE_ENCODER_FILE} file or the folder holding it (feelworld-pretrain-tactile --out)"
    if path.is_dir():
        if not (path / TACTILE_ENCODER_FILE).is_file():
            raise FileNotFoundError(
                f"tactile_encoder={weights}: the folder has no {TACTILE_ENCODER_FILE}; expected {expects}"
            )
        return path / TACTILE_ENCODER_FILE
    if not path.is_file():
        raise FileNotFoundError(f"tactile encoder weights not found: {path}; expected {expects}")
    return path


def pixel_values(images: Tensor, image_size: int, mean: Tensor, std: Tensor) -> Tensor:
    """images (B, 3, H, W) in [0, 1] -> V-JEPA 2's input (B, 1, 3, S, S): resized to S, ImageNet
    normalised, one frame (V-JEPA 2 repeats it to fill its tubelet of 2 frames)."""
    x = images
    if x.shape[-2:] != (image_size, image_size):
        x = F.interpolate(x, size=(image_size, image_size), mode="bilinear", antialias=True)
    return ((x - mean) / std).unsqueeze(1)


def read_pretraining_record(source: str | None, backbone: nn.Module) -> dict[str, Any] | None:
    """The pretraining record beside a local checkpoint (None for a Hub id, a random init or a
    checkpoint without one). Refuses a record whose weights' hash is not the loaded weights'."""
    if source is None or not (Path(source) / PRETRAINING_RECORD).is_file():
        return None
    import json

    path = Path(source) / PRETRAINING_RECORD
    record = json.loads(path.read_text())
    loaded = state_fingerprint(backbone)
    if record.get("weights_sha256_16") != loaded:
        raise ValueError(
            f"{path} records encoder weights {record.get('weights_sha256_16')}, but {source} holds "
            f"weights {loaded}: the weights were changed after pretraining"
        )
    return record


class VisionEncoder(nn.Module):
    """Frozen V-JEPA 2 encoder applied to each camera view separately (Sec. IV-A).

    A single image is repeated to fill V-JEPA 2's tubelet of 2 frames. Token features are
    layer-normalised (without affine parameters, as V-JEPA 2-AC does with its targets) and
    average-pooled to a G x G grid per view; the views' tokens are concatenated.

    `source` is a Hub id or a local path of a `VJEPA2Model` checkpoint. With `source=None` the
    encoder is random-initialised from `arch` under `seed`: a stand-in for tests and demos
    that carries no pretrained features.
    """

    def __init__(
        self,
        source: str | None,
        image_size: int,
        pool_grid: int,
        arch: dict[str, Any] | None = None,
        seed: int = 0,
    ):
        super().__init__()
        from transformers import VJEPA2Config, VJEPA2Model

        source = resolve_vision_source(source)
        self.source = source
        self.image_size = image_size
        self.pool_grid = pool_grid
        if source is not None:
            logger.info("Loading V-JEPA 2 encoder from %s (crop size %d)", source, image_size)
            model = VJEPA2Model.from_pretrained(source, crop_size=image_size)
        else:
            if arch is None:
                raise ValueError("VisionEncoder needs `source` (Hub id or path) or a random-init `arch`")
            logger.info("V-JEPA 2 encoder is RANDOM-INITIALISED (seed %d): no pretrained features", seed)
            config = VJEPA2Config(**{**arch, "crop_size": image_size})
            with seeded(seed):
                model = VJEPA2Model(config)
        # Only the encoder is used; V-JEPA 2's own predictor is dropped.
        self.backbone = freeze(model.encoder)
        patch = model.config.patch_size
        if image_size % patch != 0:
            raise ValueError(f"image_size={image_size} must be a multiple of the patch size {patch}")
        self.grid = image_size // patch
        if self.grid % pool_grid != 0:
            raise ValueError(f"token grid {self.grid} is not divisible by visual_pool_grid={pool_grid}")
        self.dim = model.config.hidden_size
        self.pretraining = read_pretraining_record(source, self.backbone)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def tokens_per_view(self) -> int:
        return self.pool_grid * self.pool_grid

    def train(self, mode: bool = True) -> VisionEncoder:  # frozen: always in eval mode
        return super().train(False)

    @torch.no_grad()
    def forward(self, images: Tensor) -> Tensor:
        """images (B, 3, H, W) in [0, 1] -> tokens (B, G*G, D)."""
        x = pixel_values(images.to(self.mean.dtype), self.image_size, self.mean, self.std)
        tokens = self.backbone(pixel_values_videos=x).last_hidden_state  # (B, grid^2, D)
        tokens = F.layer_norm(tokens, tokens.shape[-1:])
        b = tokens.shape[0]
        grid = tokens.transpose(1, 2).reshape(b, self.dim, self.grid, self.grid)
        pooled = F.adaptive_avg_pool2d(grid, self.pool_grid)  # (B, D, G, G)
        return pooled.flatten(2).transpose(1, 2)

    def fingerprint(self) -> dict[str, Any]:
        """Identity (weights' hash and sizes) and provenance (`source`; `pretraining`, the record
        `feelworld-pretrain-visual` writes beside its weights, only where there is one: other
        encoders' fingerprints are as before it existed) of the encoder."""
        fp = {
            "name": "vjepa2",
            "source": self.source,
            "image_size": self.image_size,
            "pool_grid": self.pool_grid,
            "weights_sha256_16": state_fingerprint(self.backbone),
        }
        if self.pretraining is not None:
            fp["pretraining"] = self.pretraining
        return fp


class TactileEncoder(nn.Module):
    """Point-cloud encoder E_tau: (B, N, 3) points in mm -> h (B, d_tau) (Eq. 2).

    A PointNet: shared per-point MLP, max pool over points, linear projection. There is no
    LayerNorm on h: normalisation would remove the magnitude that carries contact intensity.
    The paper's FG-CLTP encoder is not public; weights of this encoder load from a
    safetensors file (`weights`), otherwise it is random-initialised under `seed` and says so.
    """

    # Points are divided by this scale (mm) before the MLP, so that coordinates are O(1).
    POINT_SCALE_MM = 10.0

    def __init__(self, latent_dim: int, hidden: int, weights: str | Path | None = None, seed: int = 0):
        super().__init__()
        self.latent_dim = latent_dim
        self.source = str(weights) if weights is not None else None
        with seeded(seed):
            self.point_mlp, self.proj = self.layers(latent_dim, hidden)
        if weights is not None:
            from safetensors.torch import load_file

            path = resolve_tactile_weights(weights)
            state = load_file(str(path))
            missing, unexpected = self.load_state_dict(state, strict=False)
            if missing or unexpected:
                raise ValueError(
                    f"tactile encoder weights {path}: missing keys {sorted(missing)}, "
                    f"unexpected keys {sorted(unexpected)}"
                )
            logger.info("Loaded tactile encoder weights from %s", path)
        else:
            logger.info("Tactile encoder is RANDOM-INITIALISED (seed %d): no pretrained features", seed)
        freeze(self)

    @staticmethod
    def layers(latent_dim: int, hidden: int) -> tuple[nn.Sequential, nn.Linear]:
        """The PointNet's layers: the per-point MLP and the projection. Also built, trainable,
        by the tactile pretraining (`eval.decoders.PointCloudEncoder`), whose weights this loads."""
        point_mlp = nn.Sequential(
            nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, hidden)
        )
        return point_mlp, nn.Linear(hidden, latent_dim)

    def train(self, mode: bool = True) -> TactileEncoder:  # frozen: always in eval mode
        return super().train(False)

    @torch.no_grad()
    def forward(self, points: Tensor) -> Tensor:
        """points (B, N, 3) in mm -> h (B, d_tau)."""
        feats = self.point_mlp(points.to(self.proj.weight.dtype) / self.POINT_SCALE_MM)  # (B, N, hidden)
        return self.proj(feats.amax(dim=1))

    def fingerprint(self) -> dict[str, Any]:
        return {
            "name": "pointnet",
            "source": self.source,
            "latent_dim": self.latent_dim,
            "weights_sha256_16": state_fingerprint(self),
        }

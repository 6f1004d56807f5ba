"""Size presets of the FeelWorld model, and the resolved sizes of a config.

Plain data, no LeRobot and no torch: the benchmarks' GPU path reads the presets without
LeRobot installed. `FeelWorldConfig.preset` picks one; `FeelWorldConfig.sizes` resolves it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# Size presets. `tiny` and `small` use random-initialised encoders (no download, no pretrained
# features): they exercise the code, they do not reproduce the paper. `base` is the paper's
# setting: V-JEPA 2 ViT-L at 224x224 (300M parameters, GPU).
# Random-initialised 2-layer V-JEPA 2 (64 px, patch 16 -> 16 tokens per view), sized for the
# 2-core CPU; shared by `realtime_cpu` and `small`.
SMALL_ENCODER: dict[str, Any] = {
    "crop_size": 64,
    "patch_size": 16,
    "hidden_size": 96,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "mlp_ratio": 4.0,
    "pred_hidden_size": 32,
    "pred_num_hidden_layers": 1,
    "pred_num_attention_heads": 2,
    "frames_per_clip": 2,
}

PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        # Random-initialised 1-layer V-JEPA 2 (32 px, patch 8 -> 16 tokens per view).
        "vision_encoder": None,
        "vision_encoder_arch": {
            "crop_size": 32,
            "patch_size": 8,
            "hidden_size": 32,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "mlp_ratio": 2.0,
            "pred_hidden_size": 16,
            "pred_num_hidden_layers": 1,
            "pred_num_attention_heads": 2,
            "frames_per_clip": 2,
        },
        "image_size": 32,
        "visual_pool_grid": 2,
        "tactile_dim": 16,
        "tactile_hidden": 32,
        "dim": 32,
        "depth": 2,
        "heads": 2,
    },
    "realtime_cpu": {
        # Replans within 333 ms (6 fps, 2 actions per plan) at H 6, K 8, I 8 with cem_samples=64 on
        # the 2-core benchmark CPU: 283-319 ms, one thread, quiet machine, 5 runs of
        # `benchmarks/bench_plan.py --presets realtime_cpu --threads 1 --sweep-samples 64 100 128`.
        # The widest of the sizes measured that fits (width 32 fits N 100; width 48 / 64, depth 3
        # and a 3x3 pool were timed too, see the issue 12 notes). The `small` encoder's 64 px
        # input with a 2-layer width-64 predictor, pooled to 2x2 tokens per view.
        # Random-initialised encoder, like `tiny` and `small`.
        "vision_encoder": None,
        "vision_encoder_arch": SMALL_ENCODER,
        "image_size": 64,
        "visual_pool_grid": 2,
        "tactile_dim": 32,
        "tactile_hidden": 64,
        "dim": 64,
        "depth": 2,
        "heads": 2,
    },
    "small": {
        # Random-initialised 2-layer V-JEPA 2 (64 px, patch 16 -> 16 tokens per view), sized for
        # the 2-core CPU demo; pass `vision_encoder` to use real weights.
        "vision_encoder": None,
        "vision_encoder_arch": SMALL_ENCODER,
        "image_size": 64,
        "visual_pool_grid": 4,
        "tactile_dim": 64,
        "tactile_hidden": 64,
        "dim": 128,
        "depth": 4,
        "heads": 4,
    },
    "base": {
        # The paper's encoder. 224 px, patch 16 -> 14x14 = 196 tokens per view; pooled to 7x7
        # (see `visual_pool_grid`) so that planning can reach the data rate.
        "vision_encoder": "facebook/vjepa2-vitl-fpc64-256",
        "vision_encoder_arch": None,
        "image_size": 224,
        "visual_pool_grid": 7,
        "tactile_dim": 256,
        "tactile_hidden": 256,
        "dim": 512,
        "depth": 8,
        "heads": 8,
    },
}


@dataclass(frozen=True)
class Sizes:
    """Resolved sizes of a config (`FeelWorldConfig.sizes`), named as the config's fields."""

    vision_encoder: str | None  # Hub id or local path of V-JEPA 2; None = random initialised
    vision_encoder_arch: dict[str, Any] | None  # architecture of the random-initialised encoder
    image_size: int
    visual_pool_grid: int
    tactile_dim: int
    tactile_hidden: int
    dim: int
    depth: int
    heads: int

"""`ObservationGuard`: what a checkpoint refuses to plan on, named by key.

Code that drives a robot never turns bad input into a normal-looking action: every observation
the policy is given passes `check` first, and a refusal raises (no action; the arm holds).
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_feelworld import features as F


def check_finite(key: str, value: Tensor) -> None:
    """Refuse NaN / inf in an observation, naming the key and the first bad index."""
    if value.is_floating_point() and not torch.isfinite(value).all():
        idx = tuple((~torch.isfinite(value)).nonzero()[0].tolist())
        raise ValueError(
            f"observation '{key}' holds {value[idx].item()} at index {idx}: FeelWorld plans only on "
            "finite inputs (no action is returned; the arm must hold)"
        )


class ObservationGuard:
    """The checks of one checkpoint's inputs: its features, cameras and tactile sensors."""

    def __init__(self, input_features: dict, camera_keys: list[str], sensors: list[str]):
        self.input_features = input_features
        self.camera_keys = list(camera_keys)
        self.sensors = list(sensors)

    def points(self, sensor: str) -> int | None:
        """N, the points per cloud of `sensor` in the training data; None where only latents were."""
        key = F.tactile_key(sensor)
        if key not in self.input_features:
            return None
        return F.tactile_points_of({"shape": self.input_features[key].shape})

    def check(self, obs: dict[str, Tensor]) -> None:
        """Refuse an observation (B, ...) this checkpoint cannot plan on, naming the key: non-finite
        values, another state size or point count, images outside [0, 1] or of another aspect
        ratio (other sizes of the same aspect ratio are resized by the encoder, as every
        training image is), contact / slip other than 0 or 1. Flat (3N,) clouds become (N, 3)."""
        if F.STATE_KEY not in obs:
            raise KeyError(f"observation is missing '{F.STATE_KEY}' (have {sorted(obs)})")
        for key, value in obs.items():
            check_finite(key, value)
        b = obs[F.STATE_KEY].shape[0]
        expected = {F.STATE_KEY: tuple(self.input_features[F.STATE_KEY].shape)}
        for sensor in self.sensors:
            key, n = F.tactile_key(sensor), self.points(sensor)
            if n is not None:
                expected[key] = (n, 3)
                if key in obs and obs[key].ndim == 2 and obs[key].shape[-1] == 3 * n:
                    obs[key] = F.as_points(obs[key], n)  # the flat (3N,) storage form
        for key, shape in expected.items():
            if key in obs and tuple(obs[key].shape[1:]) != shape:
                raise ValueError(
                    f"observation '{key}' has shape {tuple(obs[key].shape[1:])} per sample; this checkpoint "
                    f"was trained on {shape}"
                )
        for key in self.camera_keys:
            if key in obs:
                self._check_image(key, obs[key])
        for key in F.LABEL_KEYS:
            if key in obs:
                flags = obs[key].reshape(b, -1)
                if not ((flags == 0) | (flags == 1)).all():
                    raise ValueError(
                        f"observation '{key}' must be 0 or 1 (the sensor API's flag), found "
                        f"{sorted(set(flags.flatten().tolist()))[:8]}"
                    )

    def _check_image(self, key: str, img: Tensor) -> None:
        if img.dtype == torch.uint8 or img.ndim != 4 or img.shape[1] != 3:
            raise ValueError(
                f"observation '{key}' must be float (B, 3, H, W) in [0, 1] (LeRobot's convention), "
                f"found {img.dtype} {tuple(img.shape)}"
            )
        lo, hi = float(img.min()), float(img.max())
        if lo < -1e-3 or hi > 1.0 + 1e-3:
            raise ValueError(
                f"observation '{key}' must hold values in [0, 1] (LeRobot's convention), found "
                f"[{lo:g}, {hi:g}] (0..255 images must be divided by 255)"
            )
        if key in self.input_features:
            th, tw = self.input_features[key].shape[-2:]
            h, w = img.shape[-2:]
            if abs(h * tw - w * th) > 0.01 * th * w:
                raise ValueError(
                    f"observation '{key}' is {h}x{w}; this checkpoint was trained on {th}x{tw} images "
                    "and resizes only images of the same aspect ratio: send that size "
                    f"(--env.image_height={th} --env.image_width={tw} for lerobot-eval on the twin, "
                    f"--robot.image_height={th} --robot.image_width={tw} for the imeta_y1 sim "
                    "backend, or the cameras' width / height in --robot.cameras)"
                )

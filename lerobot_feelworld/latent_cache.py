"""Provenance of a latent cache: which frozen encoders made a dataset of precomputed latents.

`feelworld-cache-latents` writes `<cache root>/meta/feelworld_latents.json` with the encoders'
fingerprints (`FeelWorldPolicy.encoder_fingerprint()`); the policy refuses to train on a cache
that other encoders made. Both read the file's name and layout from here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

LATENT_CACHE_INFO = "feelworld_latents.json"
FINGERPRINT_PARTS = ("visual", "tactile", "cameras", "sensors")
# Fields of an encoder's fingerprint that say where it came from, not which encoder it is.
PROVENANCE = ("source", "pretraining")


def info_path(root: str | Path) -> Path:
    return Path(root) / "meta" / LATENT_CACHE_INFO


def read_info(root: str | Path) -> dict[str, Any]:
    """The cache's provenance record; FileNotFoundError names the file when it is missing."""
    path = info_path(root)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: a dataset of precomputed latents must be written by "
            "feelworld-cache-latents, which records the encoders it used"
        )
    return json.loads(path.read_text())


def write_info(root: str | Path, info: dict[str, Any]) -> None:
    info_path(root).write_text(json.dumps(info, indent=1))


def same_encoder(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Whether two encoder fingerprints (`VisionEncoder.fingerprint()`, `TactileEncoder.fingerprint()`)
    name the same encoder: every field but the provenance ones (`PROVENANCE`) must match, the
    weights' hash included. `source` is where the weights were loaded from and `pretraining` how
    they were made (both provenance, not identity: the hash is the identity), so a cache or a
    decoder still applies after its encoder's file has moved."""
    if a is None or b is None:
        return a is None and b is None

    def identity(fp: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in fp.items() if k not in PROVENANCE}

    return identity(a) == identity(b)


def check_encoders(root: str | Path, fingerprint: dict[str, Any]) -> None:
    """Refuse a cache whose recorded encoders differ from `fingerprint` in any part the policy
    reads (`same_encoder` for the encoders). A policy without tactile input (no tactile
    encoder, no sensors: the visual_only ablation) reads only the visual latents, so the
    cache's tactile parts do not concern it."""
    made_by = read_info(root)["encoders"]
    vision_only = fingerprint.get("tactile") is None and not fingerprint.get("sensors")
    for part in FINGERPRINT_PARTS:
        if vision_only and part in ("tactile", "sensors"):
            continue
        same = (
            same_encoder(made_by.get(part), fingerprint[part])
            if part in ("visual", "tactile")
            else made_by.get(part) == fingerprint[part]
        )
        if not same:
            raise ValueError(
                f"latent cache {root} was made with {part} = {made_by.get(part)}, but this policy uses "
                f"{fingerprint[part]}; rebuild the cache with feelworld-cache-latents"
            )


def recorded_cameras(root: str | Path) -> list[str] | None:
    """The cameras a cache covers, or None when it has no provenance record."""
    path = info_path(root)
    return json.loads(path.read_text())["encoders"].get("cameras") if path.is_file() else None

"""Strict saving and loading of FeelWorld checkpoints: a file that cannot be read, weights that do
not match the model its config builds, weights whose digest differs from the one saved with them
(a flipped bit), or NaN / inf weights are refused, naming the file."""

from __future__ import annotations

import hashlib
import logging

import torch
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors import safe_open
from safetensors.torch import load_model as load_model_as_safetensor
from torch import Tensor, nn

logger = logging.getLogger(__name__)

SAFETENSORS_FILE = "model.safetensors"
DIGEST_KEY = "feelworld_weights_sha256"  # in the safetensors header's metadata


def digest(tensors: dict[str, Tensor]) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of `tensors`, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save(tensors: dict[str, Tensor], path: str) -> None:
    """safetensors file with the tensors' digest in its metadata."""
    from safetensors.torch import save_file

    save_file(tensors, path, metadata={DIGEST_KEY: digest(tensors)})


def non_finite(module: nn.Module, may_be_infinite: tuple[str, ...] = ()) -> list[str]:
    """Names of the floating-point weights and buffers holding NaN or inf (only NaN for the
    names in `may_be_infinite`)."""
    bad = []
    for name, t in module.state_dict().items():
        if not t.is_floating_point():
            continue
        ok = ~t.isnan().any() if name in may_be_infinite else t.isfinite().all()
        if not ok:
            bad.append(name)
    return bad


def _listed(names: list[str]) -> str:
    return f"{names[:20]}{' ...' if len(names) > 20 else ''} ({len(names)})"


def load_checked(
    module: nn.Module,
    model_file: str,
    expected: set[str],
    map_location: str,
    may_be_infinite: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> None:
    """Load `model_file` into `module` (whose checkpoint holds exactly the keys `expected`; those
    in `optional`, buffers newer than some checkpoints, may be missing: they keep their value)."""
    try:
        with safe_open(model_file, framework="pt") as f:
            found = set(f.keys())
            saved = (f.metadata() or {}).get(DIGEST_KEY)
            now = digest({k: f.get_tensor(k) for k in found}) if saved is not None else None
    except Exception as err:  # safetensors raises its own error types, without the file name
        raise ValueError(f"cannot read checkpoint {model_file}: {err} (a truncated or corrupt safetensors file?)") from err
    if saved is not None and now != saved:
        raise ValueError(
            f"checkpoint {model_file}: its weights' digest {now[:16]}... differs from the one saved with "
            f"them ({saved[:16]}...): the file was changed or corrupted after saving; refusing to load it"
        )
    missing, unexpected = sorted(expected - found), sorted(found - expected)
    absent = [k for k in missing if k in optional]
    if absent:
        logger.warning("checkpoint %s predates %s: kept at their defaults", model_file, ", ".join(absent))
        missing = [k for k in missing if k not in optional]
    if missing or unexpected:
        raise ValueError(
            f"checkpoint {model_file} does not match the FeelWorld model built from its config: "
            f"missing weights {_listed(missing)}, unexpected weights {_listed(unexpected)}"
        )
    try:
        load_model_as_safetensor(module, model_file, strict=False, device=resolve_safetensors_device(map_location))
    except Exception as err:
        raise ValueError(f"cannot load checkpoint {model_file}: {err}") from err
    bad = non_finite(module, may_be_infinite)
    if bad:
        raise ValueError(
            f"checkpoint {model_file} holds NaN or inf in {len(bad)} tensors: {bad[:20]}"
            f"{' ...' if len(bad) > 20 else ''}; refusing to plan with it"
        )

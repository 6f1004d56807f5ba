"""Strict loading of FeelWorld checkpoints: a file that cannot be read, weights that do not match
the model its config builds, or NaN / inf weights are refused, naming the file."""

from __future__ import annotations

from torch import nn
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors import safe_open
from safetensors.torch import load_model as load_model_as_safetensor

SAFETENSORS_FILE = "model.safetensors"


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
    module: nn.Module, model_file: str, expected: set[str], map_location: str, may_be_infinite: tuple[str, ...]
) -> None:
    """Load `model_file` into `module` (whose checkpoint holds exactly the keys `expected`)."""
    try:
        with safe_open(model_file, framework="pt") as f:
            found = set(f.keys())
    except Exception as err:  # safetensors raises its own error types, without the file name
        raise ValueError(f"cannot read checkpoint {model_file}: {err} (a truncated or corrupt safetensors file?)") from err
    missing, unexpected = sorted(expected - found), sorted(found - expected)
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

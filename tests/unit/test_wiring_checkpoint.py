"""Strict checkpoint loading (`checkpoint.py`) on a hand-built module: inf is refused except in the
names allowed to be unbounded, NaN everywhere; the saved digest catches a changed tensor."""

from __future__ import annotations

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from lerobot_feelworld import checkpoint


class _Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.register_buffer("dataset_action_max", torch.ones(2))


def test_inf_is_refused_outside_the_names_allowed_to_be_unbounded():
    m = _Tiny()
    with torch.no_grad():
        m.lin.weight[0, 0] = float("inf")
        m.dataset_action_max.fill_(float("inf"))
    assert checkpoint.non_finite(m, ("dataset_action_max",)) == ["lin.weight"]
    with torch.no_grad():
        m.dataset_action_max[0] = float("nan")
    assert sorted(checkpoint.non_finite(m, ("dataset_action_max",))) == ["dataset_action_max", "lin.weight"]


def test_load_refuses_inf_weights_naming_the_file(tmp_path):
    m = _Tiny()
    state = {k: v.clone() for k, v in m.state_dict().items()}
    state["lin.bias"][1] = float("-inf")
    path = tmp_path / "model.safetensors"
    checkpoint.save(state, str(path))
    with pytest.raises(ValueError, match="NaN or inf.*lin.bias"):
        checkpoint.load_checked(_Tiny(), str(path), set(state), "cpu", ("dataset_action_max",))


def test_saved_digest_is_in_the_header_and_catches_a_changed_tensor(tmp_path):
    state = {k: v.clone() for k, v in _Tiny().state_dict().items()}
    path = tmp_path / "model.safetensors"
    checkpoint.save(state, str(path))
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    assert meta.get(checkpoint.DIGEST_KEY) == checkpoint.digest(state)
    # The same header over other weights (a file changed after saving) is refused.
    changed = {k: v.clone() for k, v in state.items()}
    changed["lin.weight"][0, 0] += 1.0
    save_file(changed, str(path), metadata=meta)
    with pytest.raises(ValueError, match="digest"):
        checkpoint.load_checked(_Tiny(), str(path), set(state), "cpu", ())

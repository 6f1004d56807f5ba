"""Encoder flags take what the pretraining tools write: `--policy.vision_encoder` the folder of
`feelworld-pretrain-visual --out` or the `.safetensors` file inside it, `--policy.tactile_encoder`
the file of `feelworld-pretrain-tactile --out` or that folder; any other path is refused with a
message that says what is expected. The V-JEPA 2 here is the tiny preset's random one, saved."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import save_file

from lerobot_feelworld.eval import pretrain_tactile
from lerobot_feelworld.presets import PRESETS
from lerobot_feelworld.world_model.encoders import (
    TACTILE_ENCODER_FILE,
    TactileEncoder,
    VisionEncoder,
    resolve_tactile_weights,
    resolve_vision_source,
)


@pytest.fixture(scope="module")
def vjepa_folder(tmp_path_factory):
    from transformers import VJEPA2Config, VJEPA2Model

    out = tmp_path_factory.mktemp("visual")
    torch.manual_seed(3)
    VJEPA2Model(VJEPA2Config(**PRESETS["tiny"]["vision_encoder_arch"])).save_pretrained(out)
    return out


def test_the_vision_encoder_loads_from_the_folder_or_the_safetensors_inside(vjepa_folder):
    weights = vjepa_folder / "model.safetensors"
    assert weights.is_file()
    assert resolve_vision_source(weights) == str(vjepa_folder)
    by_file = VisionEncoder(str(weights), image_size=32, pool_grid=2)
    by_folder = VisionEncoder(str(vjepa_folder), image_size=32, pool_grid=2)
    random = VisionEncoder(None, image_size=32, pool_grid=2, arch=PRESETS["tiny"]["vision_encoder_arch"])
    assert by_file.source == by_folder.source == str(vjepa_folder)
    assert by_file.fingerprint() == by_folder.fingerprint() != random.fingerprint()


def test_other_vision_encoder_paths_say_what_is_expected(vjepa_folder, tmp_path):
    assert resolve_vision_source("facebook/vjepa2-vitl-fpc64-256") == "facebook/vjepa2-vitl-fpc64-256"
    assert resolve_vision_source(None) is None
    stray = tmp_path / "alone" / "encoder.safetensors"
    stray.parent.mkdir()
    save_file({"w": torch.zeros(1)}, str(stray))
    cases = {
        stray: "no config.json beside it",  # a file outside a V-JEPA 2 folder
        tmp_path / "alone": "the folder has no config.json",
        tmp_path / "missing" / "model.safetensors": "no such file or folder",
        "./visual": "no such file or folder",
    }
    for path, why in cases.items():
        with pytest.raises((FileNotFoundError, ValueError)) as err:
            resolve_vision_source(path)
        msg = str(err.value)
        assert why in msg and "feelworld-pretrain-visual --out" in msg and ".safetensors file" in msg, msg
        assert "\n" not in msg


def test_the_tactile_encoder_loads_from_the_file_or_the_folder(tmp_path):
    assert pretrain_tactile.ENCODER_FILE == TACTILE_ENCODER_FILE  # what the pretraining writes
    trained = TactileEncoder(16, 32, seed=5)
    save_file(trained.state_dict(), str(tmp_path / TACTILE_ENCODER_FILE))
    by_folder = TactileEncoder(16, 32, weights=tmp_path)
    by_file = TactileEncoder(16, 32, weights=tmp_path / TACTILE_ENCODER_FILE)
    for a, b in zip(by_folder.state_dict().values(), trained.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(by_file.state_dict().values(), trained.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(
        FileNotFoundError, match=f"has no {TACTILE_ENCODER_FILE}.*feelworld-pretrain-tactile --out"
    ):
        resolve_tactile_weights(empty)
    with pytest.raises(FileNotFoundError, match="not found"):
        resolve_tactile_weights(tmp_path / "nope.safetensors")

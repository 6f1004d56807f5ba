"""`feelworld-pretrain-visual`: pretraining helps a linear probe; the saved encoder reaches the
policy through `--policy.vision_encoder=PATH` and its pretraining record reaches the policy's
and a latent cache's encoder fingerprints."""

from __future__ import annotations

import json

import pytest
import torch

from lerobot_feelworld import latent_cache
from lerobot_feelworld.eval.pretrain_visual import PretrainSettings, build_model, main, pretrain
from lerobot_feelworld.presets import PRESETS
from lerobot_feelworld.world_model.encoders import PRETRAINING_RECORD, VisionEncoder

from helpers import CAMERAS, tiny_policy
from tiny_dataset import write_tiny_dataset

ARCH = PRESETS["tiny"]["vision_encoder_arch"]  # 32 px, patch 8
VELOCITY = torch.tensor([1.5, 1.0])  # px per frame


def moving_squares(n_seq: int, steps: int, g: torch.Generator, size: int = 32, side: int = 8):
    """Videos of a square moving at one velocity (`VELOCITY`, so that the next frame follows from
    the square's position; bouncing off the edges) from random starts: frames (N, 3,
    S, S) uint8, the square's centre (N, 2) in [0, 1], and the (t, t + 1) pairs of each video."""
    frames, centres, pairs = [], [], []
    for _ in range(n_seq):
        p, v = torch.rand(2, generator=g) * (size - side), VELOCITY
        for t in range(steps):
            q = (p + v * t).abs()
            q = torch.where(q > size - side, 2 * (size - side) - q, q)
            y, x = q.round().long().tolist()
            img = torch.full((3, size, size), 30, dtype=torch.uint8)
            img[0, y : y + side, x : x + side], img[1, y : y + side, x : x + side] = 230, 200
            frames.append(img)
            centres.append((q + side / 2) / size)
            if t + 1 < steps:
                pairs.append((len(frames) - 1, len(frames)))
    return torch.stack(frames), torch.stack(centres), torch.tensor(pairs)


def probe_r2(x_tr, y_tr, x_te, y_te, ridge: float = 1e-2) -> float:
    """Held-out R^2 (mean over targets) of a ridge regression on standardised features."""
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    a = torch.cat([(x_tr - mu) / sd, torch.ones(len(x_tr), 1)], 1)
    b = torch.cat([(x_te - mu) / sd, torch.ones(len(x_te), 1)], 1)
    w = torch.linalg.solve(a.T @ a + ridge * len(a) * torch.eye(a.shape[1]), a.T @ y_tr)
    res, tot = ((b @ w - y_te) ** 2).sum(0), ((y_te - y_te.mean(0)) ** 2).sum(0)
    return float((1 - res / tot).mean())


def _latents(source, frames, pool_grid):
    enc = VisionEncoder(str(source), 32, pool_grid)
    with torch.no_grad():
        return enc(frames.float() / 255).flatten(1)


@pytest.mark.e2e
def test_pretraining_improves_a_linear_probe_of_a_moving_square(tmp_path):
    """From globally pooled frozen latents (one token per frame, what a visual_pool_grid=1
    policy reads) a linear probe reads the square's position at chance from the random
    encoder (V-JEPA 2 has no absolute position embedding: position lives only in which token
    holds the square, which pooling erases) and well from the pretrained one."""
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    train, y_train, pairs = moving_squares(32, 16, g)
    test, y_test, _ = moving_squares(16, 16, g)
    build_model(ARCH, 32, 0).save_pretrained(tmp_path / "random")
    model, losses = pretrain(
        train, pairs, ARCH, 32, PretrainSettings(objective="sigreg", steps=200, lr=1e-3, pool_grid=1)
    )
    model.save_pretrained(tmp_path / "pretrained")
    r2 = {
        name: probe_r2(
            _latents(tmp_path / name, train, 1), y_train, _latents(tmp_path / name, test, 1), y_test
        )
        for name in ("random", "pretrained")
    }
    assert r2["random"] < 0.15, r2
    # Measured (seed 0): random -0.01, pretrained 0.27; seeds 1-4 give margins 0.16-0.40.
    assert r2["pretrained"] > r2["random"] + 0.15, r2


@pytest.mark.e2e
def test_saved_encoder_loads_through_policy_vision_encoder_and_is_recorded(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from safetensors.torch import load_file
    from transformers import VJEPA2Model

    from dataset_tools.cache_latents import cache_latents

    root = write_tiny_dataset(tmp_path / "ds", episodes=2, frames=8)
    out = tmp_path / "encoder"
    main(
        [
            "--dataset-root",
            str(root),
            "--repo-id",
            "local/tiny_feelworld",
            "--out",
            str(out),
            "--preset",
            "tiny",
        ]
        + ["--episodes", "0:1", "--steps", "3", "--batch-size", "4", "--seed", "0", "--threads", "1"]
    )
    record = json.loads((out / PRETRAINING_RECORD).read_text())
    assert record["objective"] == "vjepa" and record["steps"] == 3 and record["dataset"]["episodes"] == [0]
    assert record["dataset"]["cameras"] == list(CAMERAS) and record["dataset"]["frames"] == 8 * len(CAMERAS)
    assert (out / "model.safetensors").is_file() and not (tmp_path / "encoder.tmp").exists()

    pol = tiny_policy(vision_encoder=str(out))  # the config value --policy.vision_encoder=PATH sets
    saved = VJEPA2Model.from_pretrained(out).encoder.state_dict()
    loaded = pol.vision_encoder.backbone.state_dict()
    assert saved.keys() == loaded.keys() and all(torch.equal(saved[k], loaded[k]) for k in saved)
    # The weights that were saved are the pretrained ones, not the random initialisation.
    random_pol = tiny_policy()
    random_weights = random_pol.vision_encoder.backbone.state_dict()
    assert any(not torch.equal(saved[k], random_weights[k]) for k in saved)
    fp = pol.world.fingerprint()["visual"]
    assert fp["weights_sha256_16"] == record["weights_sha256_16"]
    assert fp["weights_sha256_16"] != random_pol.world.fingerprint()["visual"]["weights_sha256_16"]
    assert fp["source"] == str(out) and fp["pretraining"] == record
    assert "pretraining" not in random_pol.world.fingerprint()["visual"]  # as before for other encoders
    assert not latent_cache.same_encoder(fp, random_pol.world.fingerprint()["visual"])

    cache = tmp_path / "cache"
    cache_latents("local/tiny_feelworld", root, cache, pol, batch_size=4, progress=False)
    made = latent_cache.read_info(cache)["encoders"]["visual"]
    assert made["source"] == str(out) and made["weights_sha256_16"] == record["weights_sha256_16"]
    assert made["pretraining"]["objective"] == "vjepa" and made["pretraining"]["dataset"]["episodes"] == [0]
    latent_cache.check_encoders(cache, pol.world.fingerprint())  # this policy may train on it
    with pytest.raises(ValueError, match="visual"):
        latent_cache.check_encoders(cache, random_pol.world.fingerprint())
    assert LeRobotDataset("local/tiny_feelworld_latents", root=cache).num_frames == 16

    # The policy checkpoint does not copy the encoder: it loads from PATH again.
    pol.save_pretrained(tmp_path / "ckpt")
    assert not any(
        k.startswith("vision_encoder.") for k in load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    )


def test_a_pretraining_record_of_other_weights_is_refused(tmp_path):
    build_model(ARCH, 32, 0).save_pretrained(tmp_path / "enc")
    (tmp_path / "enc" / PRETRAINING_RECORD).write_text(json.dumps({"weights_sha256_16": "0123456789abcdef"}))
    with pytest.raises(ValueError, match="changed after pretraining"):
        VisionEncoder(str(tmp_path / "enc"), 32, 2)


def test_command_line_errors_are_one_line(tmp_path):
    root = write_tiny_dataset(tmp_path / "ds", episodes=1, frames=4)
    base = ["--dataset-root", str(root), "--steps", "1"]
    with pytest.raises(SystemExit, match=r"^feelworld-pretrain-visual: preset 'base' loads a pretrained"):
        main([*base, "--out", str(tmp_path / "a"), "--preset", "base"])
    with pytest.raises(SystemExit, match=r"^feelworld-pretrain-visual: --episodes '5:7'"):
        main([*base, "--out", str(tmp_path / "b"), "--preset", "tiny", "--episodes", "5:7"])
    (tmp_path / "c").mkdir()
    with pytest.raises(SystemExit, match=r"^feelworld-pretrain-visual: --out .* exists"):
        main([*base, "--out", str(tmp_path / "c"), "--preset", "tiny"])

"""`--policy.in_memory_latents=true`: training on a latent cache from windows the policy builds
in memory (`latent_windows.LatentWindows`) must give what LeRobot's delta-timestamp loading and the
pre-processor give: the same frames, the same padding at episode ends, the same normalisation,
the same loss. A tiny random-initialised cache (synthetic recordings, `tiny` preset)."""

from __future__ import annotations

import pytest
import torch

import lerobot_policy_feelworld  # noqa: F401
from dataset_tools import convert as conv
from dataset_tools.cache_latents import build_policy, cache_latents
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

CAMS = ["cam_high", "cam_left_wrist"]
FRAMES = 12  # per episode at 6 fps (60 raw frames)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    work = tmp_path_factory.mktemp("mem")
    raw, root, out = work / "raw", work / "ds", work / "cache"
    generate(raw, 3, SynthConfig(frames=60, height=48, width=64, points=64, cameras=tuple(CAMS)))
    conv.main(
        ["--raw-dir", str(raw), "--repo-id", "t/ds", "--root", str(root), "--vcodec", "h264", "--no-progress"]
    )
    meta = LeRobotDatasetMetadata("t/ds", root=root)
    policy = build_policy(meta.features, preset="tiny", cameras=CAMS)
    cache_latents("t/ds", root, out, policy, out_repo_id="t/ds_latents", progress=False)
    return out


def _policy(cache, **kw):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    meta = LeRobotDatasetMetadata("t/ds_latents", root=cache)
    cfg = FeelWorldConfig(
        preset="tiny", device="cpu", cameras=CAMS, n_context=3, rollout_steps=2, push_to_hub=False, **kw
    )
    torch.manual_seed(0)
    policy = make_policy(cfg, ds_meta=meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    return policy, pre, meta


def _batch(cache, cfg, meta, index):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("t/ds_latents", root=cache, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    return torch.utils.data.default_collate([ds[i] for i in index])


# First frames (padded before), an inner frame, last frames (padded after), across episodes.
INDEX = [0, 1, 5, FRAMES - 1, FRAMES, 2 * FRAMES + 3, 3 * FRAMES - 1]


@pytest.mark.e2e
def test_in_memory_windows_are_lerobots_windows_and_give_the_same_loss(cache):
    std, pre_std, meta = _policy(cache)
    mem, pre_mem, _ = _policy(cache, in_memory_latents=True)
    assert mem.config.observation_delta_indices is None and mem.config.action_delta_indices is None
    assert mem.latent_windows is not None and len(mem.latent_windows) == 3 * FRAMES
    mem.load_state_dict(std.state_dict())
    want = pre_std(_batch(cache, std.config, meta, INDEX))
    single = pre_mem(_batch(cache, mem.config, meta, INDEX))
    assert single[F.VISUAL_LATENT_KEY].dim() == 3  # LeRobot loaded single frames
    got = mem.latent_windows.gather(single["index"])
    keys = [k for k in got if not k.endswith(F.PAD_SUFFIX)]
    assert set(keys) >= {F.VISUAL_LATENT_KEY, F.STATE_KEY, F.ACTION_KEY, F.CONTACT_KEY, F.SLIP_KEY}
    for key in keys:
        torch.testing.assert_close(got[key], want[key].float(), rtol=1e-5, atol=1e-5, msg=key)
        torch.testing.assert_close(got[key + F.PAD_SUFFIX], want[key + F.PAD_SUFFIX], msg=key)
    assert got[F.STATE_KEY + F.PAD_SUFFIX].any() and got[F.ACTION_KEY + F.PAD_SUFFIX].any()  # ends were hit
    std.eval(), mem.eval()
    with torch.no_grad():
        loss_std, terms_std = std.forward(want)
        loss_mem, terms_mem = mem.forward(single)
    torch.testing.assert_close(loss_mem, loss_std, rtol=1e-5, atol=1e-6)
    assert terms_mem.keys() == terms_std.keys()


@pytest.mark.e2e
def test_in_memory_latents_refuses_what_it_cannot_use(cache):
    mem, pre, meta = _policy(cache, in_memory_latents=True)
    batch = pre(_batch(cache, mem.config, meta, [3]))
    with pytest.raises(KeyError, match="'index'"):
        mem.forward({k: v for k, v in batch.items() if k != "index"})
    mem.latent_windows = None  # as a policy built without the dataset
    with pytest.raises(RuntimeError, match="holds no latent cache"):
        mem.forward(batch)
    with pytest.raises(IndexError, match="out of the cache"):
        _policy(cache, in_memory_latents=True)[0].latent_windows.gather(torch.tensor([3 * FRAMES]))
    inputs, outputs = F.policy_features({c: (24, 32) for c in CAMS}, {"left_finger": 16})
    cfg = FeelWorldConfig(
        preset="tiny", in_memory_latents=True, input_features=inputs, output_features=outputs
    )
    with pytest.raises(ValueError, match="in_memory_latents=true trains on a latent cache"):
        cfg.validate_features()


@pytest.mark.e2e  # about half a minute: the stock lerobot-train for two steps
def test_stock_lerobot_train_with_in_memory_latents(cache, tmp_path):
    import json

    from helpers import BIN, run_logged, tiny_train_flags

    out = tmp_path / "train"
    flags = tiny_train_flags("t/ds_latents", cache, out)
    log = run_logged(
        [
            str(BIN / "lerobot-train"),
            *flags,
            f"--policy.cameras={json.dumps(CAMS)}",
            "--policy.in_memory_latents=true",
        ],
        tmp_path / "train.log",
    )
    assert "in memory: 36 frames" in log
    saved = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert saved["in_memory_latents"] is True

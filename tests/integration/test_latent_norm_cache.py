"""`LatentNorm` from a latent cache's statistics: a cache written by `feelworld-cache-latents`
(`dataset_tools.cache_latents`, synthetic recordings, `tiny` preset, random-initialised encoders)
gives the policy that `lerobot-train` builds (`make_policy` with the dataset's metadata) the
per-dimension mean and std of the cached latents, pooled over frames and tokens (visual) and over
frames and sensors (tactile), computed here independently from the cache's parquet values; a
training step does not refit them; statistics given per token (S, D) pool to the same values;
the first batch is fitted only where the dataset has no latent statistics."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

import lerobot_policy_feelworld  # noqa: F401
from dataset_tools import convert as conv
from dataset_tools.cache_latents import build_policy, cache_latents
from dataset_tools.synth import SynthConfig, generate
from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.world import LatentNorm

from helpers import SENSORS, tiny_policy, training_batch

CAMS = ["cam_high", "cam_left_wrist"]
REPO = "t/ds_latents"
pytestmark = pytest.mark.e2e  # writes a dataset and its cache (seconds)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    work = tmp_path_factory.mktemp("norm")
    raw, root, out = work / "raw", work / "ds", work / "cache"
    generate(raw, 3, SynthConfig(frames=36, height=48, width=64, points=64, cameras=tuple(CAMS)))
    conv.main(
        ["--raw-dir", str(raw), "--repo-id", "t/ds", "--root", str(root), "--vcodec", "h264", "--no-progress"]
    )
    meta = LeRobotDatasetMetadata("t/ds", root=root)
    policy = build_policy(meta.features, preset="tiny", cameras=CAMS)
    cache_latents("t/ds", root, out, policy, out_repo_id=REPO, progress=False)
    return out


def _cached_values(cache) -> dict[str, np.ndarray]:
    """Every cached latent, read from the parquet files: key -> (frames, ..., D) float64."""
    import pyarrow.parquet as pq

    files = sorted(cache.glob("data/**/*.parquet"))
    assert files, f"no parquet files under {cache}"
    tables = [pq.read_table(f).to_pydict() for f in files]
    out = {}
    for key in tables[0]:
        if key.startswith("observation.latent."):
            out[key] = np.concatenate([np.asarray(t[key], dtype=np.float64) for t in tables])
    return out


def _sensors(cache):
    return sorted(k.removeprefix(F.tactile_latent_key("")) for k in _cached_values(cache) if "tactile" in k)


def _policy(cache, caplog):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    meta = LeRobotDatasetMetadata(REPO, root=cache)
    cfg = FeelWorldConfig(
        preset="tiny", device="cpu", cameras=CAMS, n_context=3, rollout_steps=2, push_to_hub=False
    )
    torch.manual_seed(0)
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld"):
        policy = make_policy(cfg, ds_meta=meta)
    return policy, meta


def test_the_policy_takes_the_caches_statistics(cache, caplog):
    values = _cached_values(cache)
    pol, meta = _policy(cache, caplog)
    norm = pol.latent_norm
    assert bool(norm.is_set)
    assert "Latent statistics from the dataset's" in caplog.text
    sensors = pol.sensors
    assert sorted(sensors) == _sensors(cache) and len(sensors) == 2
    v = values[F.VISUAL_LATENT_KEY]
    assert v.ndim == 3 and v.shape[1] > 1  # (frames, S tokens, D): several tokens to pool over
    v = v.reshape(-1, v.shape[-1])
    t = np.concatenate(
        [values[F.tactile_latent_key(s)].reshape(-1, norm.tactile_mean.numel()) for s in sensors]
    )
    for got, want in (
        (norm.visual_mean, v.mean(0)),
        (norm.visual_std, v.std(0)),
        (norm.tactile_mean, t.mean(0)),
        (norm.tactile_std, t.std(0)),
    ):
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-7)
    # Not the first batch's: a training step keeps them.
    before = {k: b.clone() for k, b in norm.named_buffers()}
    fitted = []
    inner = norm.fit
    norm.fit = lambda *a, **k: fitted.append(1) or inner(*a, **k)
    batch = _window_batch(pol, cache)
    pol.train()
    pol.forward(batch)
    assert not fitted
    for k, b in norm.named_buffers():
        assert torch.equal(b, before[k]), k


def _window_batch(pol, cache):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    meta = LeRobotDatasetMetadata(REPO, root=cache)
    ds = LeRobotDataset(REPO, root=cache, delta_timestamps=resolve_delta_timestamps(pol.config, meta))
    pre, _ = make_pre_post_processors(pol.config, dataset_stats=meta.stats)
    return pre(torch.utils.data.default_collate([ds[i] for i in (0, 3, 7)]))


def test_the_caches_stats_file_holds_the_exact_statistics_and_a_rerun_keeps_them(cache):
    """LeRobot's float32 sqrt(E[x^2] - E[x]^2) loses the tactile latents' spread (their mean is
    thousands of times their std): the cache rewrites the latents' mean and std exactly, and a
    rerun (nothing left to cache, the journal rolled back to its last commit) keeps them."""
    import json

    values = _cached_values(cache)
    path = cache / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    for key, x in values.items():
        x = x.reshape(-1, x.shape[-1])
        np.testing.assert_allclose(stats[key]["mean"], x.mean(0), rtol=1e-9, atol=1e-12, err_msg=key)
        np.testing.assert_allclose(stats[key]["std"], x.std(0), rtol=1e-9, atol=1e-12, err_msg=key)
    t = values[F.tactile_latent_key(_sensors(cache)[0])]
    assert (np.abs(t.mean(0)) / t.std(0)).max() > 100  # the case that float32 one-pass loses
    before = path.read_bytes()
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    policy = build_policy(
        LeRobotDatasetMetadata("t/ds", root=cache.parent / "ds").features, preset="tiny", cameras=CAMS
    )
    res = cache_latents("t/ds", cache.parent / "ds", cache, policy, out_repo_id=REPO, progress=False)
    assert res["cached_now"] == 0
    assert path.read_bytes() == before


def test_per_token_statistics_pool_to_the_caches(cache):
    """The same cache's statistics given per token (S, D) and per sensor, as LeRobot's per-axis-0
    statistics keep them: pooled, they are the statistics of all the cached values."""
    values = _cached_values(cache)
    sensors = _sensors(cache)
    v = values[F.VISUAL_LATENT_KEY]  # (frames, S, D)
    stats = {F.VISUAL_LATENT_KEY: {"mean": v.mean(0), "std": v.std(0)}}  # (S, D)
    for s in sensors:
        x = values[F.tactile_latent_key(s)]
        stats[F.tactile_latent_key(s)] = {"mean": x.mean(0), "std": x.std(0)}
    d_v, d_t = v.shape[-1], values[F.tactile_latent_key(sensors[0])].shape[-1]
    norm = LatentNorm(d_v, d_t)
    assert norm.set_from_dataset_stats(stats, sensors)
    flat_t = np.concatenate([values[F.tactile_latent_key(s)] for s in sensors])
    np.testing.assert_allclose(norm.visual_mean.numpy(), v.reshape(-1, d_v).mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.visual_std.numpy(), v.reshape(-1, d_v).std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.tactile_mean.numpy(), flat_t.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.tactile_std.numpy(), flat_t.std(0), rtol=1e-5, atol=1e-6)
    # The mean of the per-token stds alone (no spread of the means) would be smaller: the check
    # above tells the two apart.
    assert (v.std(0).mean(0) < v.reshape(-1, d_v).std(0) - 1e-4).any()


def test_statistics_of_another_width_or_a_missing_sensor_are_refused():
    norm = tiny_policy().latent_norm
    d_v, d_t = norm.visual_mean.numel(), norm.tactile_mean.numel()
    good = {"mean": torch.zeros(d_t), "std": torch.ones(d_t)}
    wide = {F.VISUAL_LATENT_KEY: {"mean": torch.zeros(4, d_v + 1), "std": torch.ones(4, d_v + 1)}}
    with pytest.raises(ValueError, match="width"):
        norm.set_from_dataset_stats(
            {**wide, **{F.tactile_latent_key(s): good for s in SENSORS}}, list(SENSORS)
        )
    visual = {F.VISUAL_LATENT_KEY: {"mean": torch.zeros(d_v), "std": torch.ones(d_v)}}
    with pytest.raises(ValueError, match=SENSORS[1]):
        norm.set_from_dataset_stats({**visual, F.tactile_latent_key(SENSORS[0]): good}, list(SENSORS))
    assert not bool(norm.is_set)


def test_without_latent_statistics_the_first_batch_is_fitted_and_logged(caplog):
    pol = tiny_policy(stats={})  # a dataset of images: no latent statistics
    assert not bool(pol.latent_norm.is_set)
    batch = training_batch(pol.config, batch=3)
    pol.train()
    with caplog.at_level(logging.INFO, logger="lerobot_feelworld"):
        pol.forward(batch)
    assert bool(pol.latent_norm.is_set)
    assert "fitted on the first training batch (3 samples): the dataset has none" in caplog.text

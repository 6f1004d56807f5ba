"""Latents on a known scale (`world.LatentNorm`, `normalize_latents`): statistics from the
dataset or the first training batch, applied to every latent the model reads, saved with the
checkpoint, undone for the decoders. Tiny random-initialised models."""

from __future__ import annotations

import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.eval.evaluate import OnRawLatents
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from helpers import SENSORS, observation, tiny_policy, training_batch


def _trained_once(**kw):
    pol = tiny_policy(**kw)
    batch = training_batch(pol.config, batch=4)
    pol.train()
    pol.forward(batch)
    pol.eval()
    return pol, batch


def test_the_first_training_batch_sets_the_statistics_and_the_model_reads_z_scores(monkeypatch):
    pol, batch = _trained_once()
    assert bool(pol.latent_norm.is_set)
    raw = pol.world.raw_latents(batch)
    v = raw[F.VISUAL_LATENT_KEY].reshape(-1, raw[F.VISUAL_LATENT_KEY].shape[-1])
    torch.testing.assert_close(pol.latent_norm.visual_mean, v.mean(0))
    seen = []
    inner = pol.model.dynamics.visual_in.forward
    monkeypatch.setattr(pol.model.dynamics.visual_in, "forward", lambda x: seen.append(x) or inner(x))
    monkeypatch.setattr(
        pol.model.dynamics.tactile_in, "forward",
        lambda x, f=pol.model.dynamics.tactile_in.forward: seen.append(x) or f(x),
    )  # fmt: skip
    with torch.no_grad():
        pol.forward(batch)
    vis, tac = seen[0], seen[1]  # teacher forcing's inputs: frames 0 .. W-2
    norm = pol.latent_norm
    want_v = (raw[F.VISUAL_LATENT_KEY][:, :-1] - norm.visual_mean) / norm.visual_std
    torch.testing.assert_close(vis, want_v)
    raw_t = torch.stack([raw[F.tactile_latent_key(s)] for s in SENSORS], dim=-2)[:, :-1]
    torch.testing.assert_close(tac, (raw_t - norm.tactile_mean) / norm.tactile_std)
    assert (norm.tactile_std < 0.5).all()  # raw tactile latents are far from unit scale: it matters


def test_normalize_latents_false_reads_the_raw_latents(monkeypatch):
    pol, batch = _trained_once(normalize_latents=False)
    with torch.no_grad():
        got = pol.world.encode_latents(batch)
        raw = pol.world.raw_latents(batch)
    torch.testing.assert_close(got[F.VISUAL_LATENT_KEY], raw[F.VISUAL_LATENT_KEY])


def test_statistics_from_a_latent_caches_dataset_stats():
    pol = tiny_policy()
    d_v, d_t = pol.latent_norm.visual_mean.numel(), pol.latent_norm.tactile_mean.numel()
    stats = {
        F.VISUAL_LATENT_KEY: {"mean": torch.full((d_v,), 2.0), "std": torch.full((d_v,), 0.5)},
        F.tactile_latent_key(SENSORS[0]): {"mean": torch.full((d_t,), 1.0), "std": torch.full((d_t,), 0.0)},
        F.tactile_latent_key(SENSORS[1]): {"mean": torch.full((d_t,), 3.0), "std": torch.full((d_t,), 0.0)},
    }
    assert pol.latent_norm.set_from_dataset_stats(stats, SENSORS)
    torch.testing.assert_close(pol.latent_norm.visual_std, torch.full((d_v,), 0.5))
    # The two sensors pooled: values 1 and 3 in equal parts -> mean 2, std 1.
    torch.testing.assert_close(pol.latent_norm.tactile_mean, torch.full((d_t,), 2.0))
    torch.testing.assert_close(pol.latent_norm.tactile_std, torch.full((d_t,), 1.0))
    assert not tiny_policy().latent_norm.set_from_dataset_stats({}, SENSORS)  # none given: not set


def test_goals_are_on_the_same_scale_and_the_statistics_are_saved(tmp_path):
    pol, batch = _trained_once()
    obs = {k: v[0] for k, v in observation(batch, 2).items()}
    pol.set_goal(obs)
    with torch.no_grad():
        raw = pol.world.raw_latents({k: v.unsqueeze(0) for k, v in obs.items() if k in pol.goal_keys})
    want = (raw[F.VISUAL_LATENT_KEY][0] - pol.latent_norm.visual_mean) / pol.latent_norm.visual_std
    torch.testing.assert_close(pol.goal.get().visual, want)
    pol.save_pretrained(tmp_path)
    loaded = FeelWorldPolicy.from_pretrained(tmp_path)
    assert bool(loaded.latent_norm.is_set)
    for name in ("visual_mean", "visual_std", "tactile_mean", "tactile_std"):
        assert torch.equal(getattr(loaded.latent_norm, name), getattr(pol.latent_norm, name)), name


def test_decoders_get_the_encoders_scale_back():
    pol, batch = _trained_once()
    decoder = torch.nn.Identity()
    wrapped = OnRawLatents(decoder, pol.latent_norm.raw_visual)
    with torch.no_grad():
        raw = pol.world.raw_latents(batch)[F.VISUAL_LATENT_KEY]
        normed = pol.world.encode_latents(batch)[F.VISUAL_LATENT_KEY]
    torch.testing.assert_close(wrapped(normed), raw, rtol=1e-5, atol=1e-5)

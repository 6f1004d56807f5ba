"""A ranking probe that sees what the planner sees (issue 32): candidates from every iteration of the
policy's own CEM, the twin rendered at the training frames' size (read from the checkpoint or its
latent cache's provenance, refused where unknown), goals from the planner's own schedule as it
advances them, and the spread of predicted latents over the true spread."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import ranking as R

from helpers import observation, tiny_policy, training_batch


def _observed_policy(**kw):
    pol = tiny_policy(cem_horizon=3, **kw)
    batch = training_batch(pol.config, batch=1)
    pol.set_goal({k: v[0] for k, v in observation(batch, 3).items()})
    pol.observe(observation(batch, 0))
    return pol


def test_candidates_come_from_every_iteration_of_the_policys_cem(monkeypatch):
    pol = _observed_policy(cem_samples=16, cem_iterations=3, cem_elites=4, planner_action_space="joint")
    imagined = []
    real = pol.world.imagine

    def spy(context, plan):
        imagined.append(plan.clone())
        return real(context, plan)

    monkeypatch.setattr(pol.world, "imagine", spy)
    cand, context, past, it = R.cem_candidates(pol, 7, torch.Generator().manual_seed(0))
    assert cand.shape == (1, 7, 3, 7) and it.tolist() == [0, 0, 0, 1, 1, 2, 2]
    by_iteration = torch.cat(imagined).view(3, 16, 3, 7)  # what the planner imagined, iteration by iteration
    for c, i in zip(cand[0], it, strict=True):
        assert any(torch.equal(c, x) for x in by_iteration[i]), i
    # The later iterations are where the elites led: narrower than the first draw.
    first, last = by_iteration[0].std(0).mean(), by_iteration[2].std(0).mean()
    assert last < first
    # Candidates that all predict one future have no spread.
    assert R.candidate_spread(torch.ones(7, 3, 4, 8)) == 0.0


@pytest.mark.e2e  # about a second: imagines through the tiny model
def test_spread_ratio_is_the_models_spread_over_the_twins(monkeypatch):
    from lerobot_feelworld.eval import oracle as O

    pol = _observed_policy()
    n = 6
    cand, context, past = R.draw_candidates(pol, n, torch.Generator().manual_seed(0))
    with torch.no_grad():
        model = pol.world.imagine(pol.world.prepare_context(context, past), cand[0]).visual
    true_visual = torch.randn(n, *model.shape[1:], generator=torch.Generator().manual_seed(1)) * 3.0

    class FakeTwin:
        def __init__(self, *a, **k):
            pass

        def prepare_context(self, context, past):
            return None

        def imagine(self, snap, plan):
            return SimpleNamespace(visual=true_visual, contact=torch.zeros(n, plan.shape[1]))

        def cost(self, pred, r, goal, settings):
            c = torch.arange(n, dtype=torch.float32)[None]
            return c, {"visual": c}

    monkeypatch.setattr(O, "LatentTwinOracle", FakeTwin)
    it = np.array([0, 0, 0, 1, 1, 1])
    row = R.probe_state(pol, None, None, cand, context, past, pol.planner_settings(), 2, iteration=it)
    assert row["true_spread"] == pytest.approx(float(true_visual.std(0, unbiased=False).mean()))
    assert row["predicted_spread"] == pytest.approx(
        float(model.float().std(0, unbiased=False).mean()), rel=1e-5
    )
    assert row["spread_ratio"] == pytest.approx(row["predicted_spread"] / row["true_spread"])
    assert "spearman_first_iteration" in row and "spearman_last_iteration" in row


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def test_training_image_size_from_the_checkpoint_or_its_caches_provenance(tmp_path):
    key = F.image_key("cam_high")
    on_frames = SimpleNamespace(
        camera_keys=[key], config=SimpleNamespace(input_features={key: SimpleNamespace(shape=(3, 96, 80))})
    )
    assert R.training_image_hw(on_frames, tmp_path)[0] == (96, 80)
    on_cache = SimpleNamespace(camera_keys=[key], config=SimpleNamespace(input_features={}))
    ckpt, cache, src = tmp_path / "ckpt", tmp_path / "cache", tmp_path / "src"
    ckpt.mkdir()
    with pytest.raises(ValueError, match="train_config.json"):
        R.training_image_hw(on_cache, ckpt)
    _write(ckpt / "train_config.json", {"dataset": {"repo_id": "t/c", "root": str(cache)}})
    with pytest.raises(ValueError, match="feelworld_latents.json"):
        R.training_image_hw(on_cache, ckpt)
    _write(cache / "meta" / "feelworld_latents.json", {"encoders": {}, "source": {"root": str(src)}})
    with pytest.raises(ValueError, match="not on this machine"):
        R.training_image_hw(on_cache, ckpt)
    feature = {"dtype": "video", "shape": [96, 112, 3], "names": ["height", "width", "channels"]}
    _write(src / "meta" / "info.json", {"features": {key: feature}})
    hw, where = R.training_image_hw(on_cache, ckpt)
    assert hw == (96, 112) and str(src) in where
    _write(src / "meta" / "info.json", {"features": {F.image_key("cam_left"): feature}})
    with pytest.raises(ValueError, match=f"no feature {key}"):
        R.training_image_hw(on_cache, ckpt)


@pytest.mark.e2e  # seconds: the expert's run is rendered, every candidate's true frames encoded
def test_goals_follow_the_planners_schedule_as_it_advances(monkeypatch):
    """every:3 with replans every 2 steps and a budget of 3: the schedule's entries are the expert's
    frames 3, 6, ...; the planner advances at steps 4 (4 >= 3, overshoot 1) and 6 (1 + 2 >= 3), so
    the probed state 2 plans toward frame 3, 5 toward frame 6."""
    pytest.importorskip("mujoco")
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.eval import oracle as O
    from lerobot_feelworld.reference import configuration_reference  # noqa: F401 (registers the env's types)
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    from helpers import tiny_config

    inputs, outputs = F.policy_features({"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(cem_horizon=2, cem_samples=6, cem_iterations=2, cem_elites=2, input_features=inputs,
              output_features=outputs)  # fmt: skip
    pol = tiny_policy(**kw)
    assert pol.config.n_action_steps == 2
    pre, _ = make_pre_post_processors(tiny_config(**kw), dataset_stats=None)
    seen = []
    real = R.probe_state

    def spy(policy, pre_, env, cand, context, past, settings, k, goal_state=None, iteration=None):
        seen.append((policy.goal.get().visual.clone(), goal_state.clone(), iteration))
        return real(policy, pre_, env, cand, context, past, settings, k, goal_state, iteration)

    monkeypatch.setattr(R, "probe_state", spy)
    rep = R.run(pol, pre, "chip", [500000], [2, 5], n=4, k=2, image_hw=(24, 24), cameras=["cam_high"],
                taxels=(4, 4), goal_schedule="every:3")  # fmt: skip
    assert [(r["goal_entry"], r["goal_frame"]) for r in rep["per_state"]] == [(0, 3), (1, 6)]
    assert (
        rep["goal"] == {"schedule": "every:3", "budget": 3, "goal_ahead": None} and rep["iterations"] == "all"
    )
    assert rep["image_hw"] == [24, 24] and "spread_ratio" in rep["overall"]
    assert all(it.tolist() == [0, 0, 1, 1] for _, _, it in seen)  # 4 candidates over the 2 iterations
    env = ImetaY1SimEnv("chip", image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4))
    try:
        obs, _ = env.reset(seed=500000)
        expert = Expert(env.sim, None, np.random.default_rng(500000))
        want = {}
        for t in range(7):
            if t in (3, 6):
                pol.set_goal(R.env_batch(obs, pre))
                want[t] = (pol.goal.get().visual.clone(), torch.from_numpy(O.privileged(env.sim)))
            obs, *_ = env.step(expert.act())
    finally:
        env.close()
    for (visual, state, _), f in zip(seen, (3, 6), strict=True):
        assert torch.equal(visual, want[f][0]), f
        assert torch.equal(state, want[f][1]), f
    with pytest.raises(ValueError, match="choose one"):
        R.run(pol, pre, "chip", [500000], [2], n=4, k=2, image_hw=(24, 24), cameras=["cam_high"],
              goal_ahead=3, goal_schedule="every:3")  # fmt: skip

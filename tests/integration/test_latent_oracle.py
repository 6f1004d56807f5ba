"""The latent-cost oracle (`eval.oracle.LatentTwinOracle`): the twin as a perfect model in a
checkpoint's latent space. Its imagined latents must be the checkpoint's encoding of the twin's
true frames after each candidate's actions, its cost the checkpoint's Eq. 15 with the true contact
as the gate, and the policy's own planner must plan through it when it is set as
`policy.planning_world`. A tiny random-initialised checkpoint: mechanics, not features."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot_feelworld import features as F  # noqa: E402
from lerobot_feelworld.eval import oracle as O  # noqa: E402
from lerobot_feelworld.eval.ranking import env_batch  # noqa: E402
from lerobot_feelworld.planning.costs import planning_cost  # noqa: E402
from lerobot_feelworld.sim.snapshot import TwinSnapshot  # noqa: E402

from helpers import tiny_config, tiny_policy  # noqa: E402


@pytest.fixture
def setup():
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_feelworld.sim.env import ImetaY1SimEnv

    inputs, outputs = F.policy_features({"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(cem_horizon=2, cem_samples=6, cem_elites=2, cem_iterations=1, input_features=inputs,
              output_features=outputs, goal_schedule="every:3")  # fmt: skip
    pol = tiny_policy(**kw)
    pre, post = make_pre_post_processors(tiny_config(**kw), dataset_stats=None)
    env = ImetaY1SimEnv("chip", image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4),
                        goal_from_expert=True, goal_schedule="every:3")  # fmt: skip
    obs, _ = env.reset(seed=500000)
    for _ in range(3):
        obs, *_ = env.step(env.sim.command.copy())
    yield pol, pre, post, env, obs
    env.close()


@pytest.mark.e2e
def test_imagined_latents_are_the_encoded_true_frames_and_the_twin_is_left_as_it_was(setup):
    pol, pre, _, env, _ = setup
    twin = O.LatentTwinOracle(pol.world, env, pre, pol.action_mean, pol.action_std)
    plan = torch.randn(2, 2, 7, generator=torch.Generator().manual_seed(0)) * 0.3
    before = TwinSnapshot.take(env.sim)
    pred = twin.imagine(twin.prepare_context(None, None), plan)
    after = TwinSnapshot.take(env.sim)
    assert np.array_equal(before.state, after.state) and twin.n_imagined == 4
    for i in range(2):
        before.restore(env.sim)
        frames = []
        for k, a in enumerate(plan[i] * pol.action_std + pol.action_mean):
            env.sim.step(a.double().numpy())
            assert np.array_equal(
                pred.privileged[i, k].numpy(), O.privileged(env.sim)
            )  # the task progress read
            frames.append(env_batch(env._observation(), pre))
        batch = {
            k: torch.cat([f[k] for f in frames]).unsqueeze(0)
            for k in frames[0]
            if isinstance(frames[0][k], torch.Tensor)
        }
        enc = pol.world.encode(batch)
        assert torch.equal(pred.visual[i], enc.visual[0]) and torch.equal(pred.tactile[i], enc.tactile[0])
        assert torch.equal(pred.contact[i], batch[F.CONTACT_KEY].reshape(-1).float())
    before.restore(env.sim)
    # The cost is Eq. 15 on those latents, gated by the true contact.
    pol.set_goal({k: v for k, v in env_batch(env._observation(), pre).items()})
    from lerobot_feelworld.world import Goal

    goal, settings = pol.goal.get(), pol.planner_settings()
    goal = Goal(goal.visual, goal.tactile + 1.0)  # a touch goal other than the free pads
    assert settings.planner_cost == "contact_aware"
    # Contact on some imagined steps (the twin's are all free space here), slip on none: the
    # gate must follow the contact.
    pred.contact = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    pred.slip = torch.zeros(2, 2)
    cost, _ = twin.cost(pred, 1, goal, settings)
    want, _ = planning_cost(pred.visual[None], goal.visual, mode=settings.planner_cost, tactile=pred.tactile[None],
                            goal_tactile=goal.tactile, contact_prob=pred.contact[None], slip_prob=pred.slip[None],
                            w_tactile=settings.w_tactile, w_slip=settings.w_slip, threshold=settings.gate_threshold)  # fmt: skip
    assert torch.equal(cost, want)
    ungated, _ = planning_cost(pred.visual[None], goal.visual, mode="visual_only")
    assert not torch.equal(cost, ungated)  # the gated tactile term counts where contact is on


def _count_model_imagines(monkeypatch, world) -> list:
    """A list that grows by one at every call of the model's own dynamics (`world.imagine`)."""
    calls = []
    real = type(world).imagine
    monkeypatch.setattr(type(world), "imagine", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    return calls


@pytest.mark.e2e
def test_the_policy_plans_through_the_latent_twin_and_lets_it_go(setup, monkeypatch):
    pol, pre, post, env, _ = setup
    calls = []
    imagine = O.LatentTwinOracle.imagine

    def spy(self, snapshot, plan):
        calls.append(plan.shape)
        return imagine(self, snapshot, plan)

    monkeypatch.setattr(O.LatentTwinOracle, "imagine", spy)
    model_calls = _count_model_imagines(monkeypatch, pol.world)
    seen = []
    row = O.run_latent_episode(pol, pre, post, env, seed=500001, episode_length=3,
                               on_step=lambda step, info: seen.append((step, info["outcome"], env.sim.data.time)))  # fmt: skip
    assert row["steps"] == 3 and row["imagined_steps"] == 2 * 6 * 2  # 2 replans x N 6 x H 2 (I 1)
    assert [s for s, _, _ in seen] == [1, 2, 3] and seen[-1][1] == row["outcome"]
    assert seen[0][2] < seen[1][2] < seen[2][2]  # called after each executed step, not the imagined ones
    assert calls and all(s == (6, 2, 7) for s in calls)
    assert not model_calls  # the model's dynamics were not used
    assert pol.planning_world is None  # and the policy plans with its model again


def _tiny_checkpoint(tmp_path):
    """A tiny random-initialised feelworld checkpoint for the twin's cam_high at 24 px, 4 x 4 taxels."""
    from lerobot.policies.factory import make_pre_post_processors

    inputs, outputs = F.policy_features({"cam_high": (24, 24)}, {s: 16 for s in F.DEFAULT_TACTILE_SENSORS})
    kw = dict(cem_horizon=2, cem_samples=6, cem_elites=2, cem_iterations=1, input_features=inputs,
              output_features=outputs, goal_schedule="every:3")  # fmt: skip
    pol = tiny_policy(**kw)
    pre, post = make_pre_post_processors(tiny_config(**kw), dataset_stats=None)
    ck = tmp_path / "ck"
    pol.save_pretrained(ck)
    pre.save_pretrained(ck)
    post.save_pretrained(ck)
    return ck


@pytest.mark.e2e
def test_twin_oracle_with_the_latent_cost_plans_as_feelworld_oracle_does(tmp_path, monkeypatch):
    """`--policy.type=twin_oracle --policy.cost=latent --policy.checkpoint=CK` under LeRobot's
    factory: the protocol's knobs reach the checkpoint's planner, it plans through the twin restored
    from the env's channel (never through the model's dynamics), and its actions are those of
    `feelworld-oracle --cost latent`'s loop (`run_latent_episode`) on the same seed."""
    from lerobot.envs.configs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_policy_feelworld
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    ck = _tiny_checkpoint(tmp_path)
    env_cfg = EnvConfig.get_choice_class("imeta_y1_sim")(
        task="chip", image_height=24, image_width=24, cameras=["cam_high"], taxels=[4, 4], twin_state=True
    )
    knobs = dict(
        cem_samples=5, cem_elites=2, cem_iterations=1, cem_horizon=2, goal_schedule="every:3", goal_budget=3
    )
    cfg = lerobot_policy_feelworld.TwinOracleConfig(
        device="cpu", cost="latent", checkpoint=str(ck), task="chip", **knobs
    )  # the task given: the checkpoint's setup is built now, not at the first observation
    policy = make_policy(cfg, env_cfg=env_cfg)
    pre, post = make_pre_post_processors(cfg)
    inner = policy.latent.policy
    assert inner.config.cem_samples == 5 and inner.config.goal_budget == 3  # the knobs reached it
    # the protocol's Eq. 15 mode replaced the checkpoint's; the state cost's goal_reach (0.25 cm of
    # the weighted state) did not: the checkpoint keeps its own, in its latents' units
    own = FeelWorldConfig.from_pretrained(ck)
    assert own.planner_cost == "contact_aware" and inner.config.planner_cost == "visual_only"
    assert inner.config.goal_reach == own.goal_reach != O.Protocol.goal_reach
    model_calls = _count_model_imagines(monkeypatch, inner.world)
    vec = make_env(env_cfg, n_envs=1)["imeta_y1_sim"][0]
    steps, got = 4, []
    try:
        obs, _ = vec.reset(seed=[500000])
        policy.reset()
        for _ in range(steps):
            action = post(policy.select_action(pre(preprocess_observation(obs))))
            twin = vec.envs[0].unwrapped.sim
            assert np.array_equal(TwinSnapshot.take(policy.sim).state, TwinSnapshot.take(twin).state)
            got.append(action.numpy()[0])
            obs, *_ = vec.step(action.numpy())
    finally:
        vec.close()
    assert not model_calls and isinstance(inner.planning_world, O.LatentTwinOracle)
    assert inner.planning_world.n_imagined == 2 * 5 * 2  # 2 replans x N 5 x H 2
    ref = O.latent_setup(ck, "chip", None, policy.protocol.latent_knobs())
    try:
        row = O.run_latent_episode(ref.policy, ref.pre, ref.post, ref.env, 500000, steps)
    finally:
        ref.close()
    np.testing.assert_array_equal(np.stack(got), np.float32(np.stack(row["actions"])))
    policy.reset()
    assert inner.planning_world is None


@pytest.mark.e2e
def test_feelworld_oracle_with_the_latent_cost_writes_its_report(tmp_path):
    import json

    ck = _tiny_checkpoint(tmp_path)
    out = tmp_path / "oracle.json"
    O.main(["--task", "chip", "--seeds", "500000", "--cost", "latent", "--policy-path", str(ck),
            "--episode-length", "2", "--out", str(out), "--policy.cem_samples=4", "--policy.cem_elites=2"])  # fmt: skip
    rep = json.loads(out.read_text())
    assert rep["cost"] == "latent" and rep["n"] == 1 and rep["episodes"][0]["steps"] == 2
    assert rep["protocol"]["cem_samples"] == 4 and rep["protocol"]["policy_path"] == str(ck)
    assert rep["protocol"]["planner_cost"] == "visual_only"  # the protocol's, not the checkpoint's
    # one replan (2 actions executed) x N 4 x the protocol's I and H (the checkpoint's are 1 and 2)
    assert rep["episodes"][0]["imagined_steps"] == 4 * O.Protocol.cem_iterations * O.Protocol.cem_horizon
    with pytest.raises(SystemExit, match="needs --policy-path"):
        O.main(["--task", "chip", "--seeds", "500000", "--cost", "latent", "--out", str(out)])

"""Wiring of the closed-loop benchmark: the env's episode log and privileged expert action, the
reference policies built by LeRobot's own factory, and the policy's opt-in per-replan trace.

Tiny random-initialised feelworld configs (preset `tiny`): these check mechanics, not features.
"""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
import torch

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot.envs.configs import EnvConfig  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401  (registers env and policies, as LeRobot's plugin import does)
from lerobot_feelworld import features as F  # noqa: E402

from helpers import observation, tiny_config, tiny_policy, training_batch  # noqa: E402


def _env_cfg(**kw):
    return EnvConfig.get_choice_class("imeta_y1_sim")(
        task="chip", image_height=24, image_width=24, cameras=["cam_high"], taxels=[4, 4], **kw
    )


def _vec(cfg):
    from lerobot.envs.factory import make_env

    return make_env(cfg, n_envs=1)["imeta_y1_sim"][0]


def test_episode_log_reaches_the_file_with_seed_step_and_outcome(tmp_path):
    log = tmp_path / "ep" / "episodes.jsonl"
    log.parent.mkdir()
    vec = _vec(_env_cfg(episode_log=str(log), episode_length=3))
    try:
        obs, _ = vec.reset(seed=[4242])
        for _ in range(3):
            obs, *_ = vec.step(obs["agent_pos"])  # hold still
        sim = vec.envs[0].unwrapped.sim
        lines = [json.loads(x) for x in log.read_text().splitlines()]
        assert [x["seed"] for x in lines] == [4242] * 3
        assert [x["step"] for x in lines] == [1, 2, 3]
        assert {x["outcome"] for x in lines} == {"missed"} and not any(x["terminated"] for x in lines)
        assert lines[-1]["contact"] == sim.contact()
    finally:
        vec.close()
    # Off by default: no file is written.
    quiet = tmp_path / "off.jsonl"
    vec = _vec(_env_cfg())
    try:
        obs, _ = vec.reset(seed=[1])
        vec.step(obs["agent_pos"])
    finally:
        vec.close()
    assert not quiet.exists() and "expert_action" not in obs


def test_episode_log_records_a_terminal_failure(tmp_path):
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    log = tmp_path / "episodes.jsonl"
    env = ImetaY1SimEnv(
        "chip", image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4), episode_log=str(log)
    )
    try:
        env.reset(seed=0)
        expert = Expert(env.sim, "strong")  # squeezes the chip past its breaking force
        for _ in range(60):
            *_, terminated, _, info = env.step(expert.act())
            if terminated:
                break
    finally:
        env.close()
    last = json.loads(log.read_text().splitlines()[-1])
    assert last["terminated"] and last["outcome"] == "broken" == info["outcome"]


def test_twin_expert_through_the_lerobot_factory_and_the_env_succeeds():
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = _env_cfg(expert_action=True)
    policy_cfg = lerobot_policy_feelworld.TwinExpertConfig(device="cpu")
    policy = make_policy(policy_cfg, env_cfg=cfg)
    pre, post = make_pre_post_processors(policy_cfg)
    vec = _vec(cfg)
    try:
        obs, info = vec.reset(seed=[3])
        for _ in range(50):
            batch = pre(preprocess_observation(obs))
            assert F.CONTACT_KEY in batch and "observation.expert_action" in batch
            action = post(policy.select_action(batch))
            obs, _, terminated, _, info = vec.step(action.numpy())
            if terminated[0]:
                break
        # The vector env resets a finished env in the same step; the episode's end is in final_info.
        assert terminated[0] and info["final_info"]["outcome"][0] == "success"
    finally:
        vec.close()


def test_twin_expert_refuses_an_env_without_the_privileged_action():
    from lerobot.policies.factory import make_policy

    with pytest.raises(ValueError, match="expert_action=true"):
        make_policy(lerobot_policy_feelworld.TwinExpertConfig(device="cpu"), env_cfg=_env_cfg())


@contextlib.contextmanager
def _twin_and_reference(seed: int, **options):
    """A small chip twin with `options` and a plain one, both reset on `seed`, and the scripted
    expert of the plain one: yields (env, its first observation, ref, ref's, expert)."""
    from lerobot_feelworld.sim.env import ImetaY1SimEnv
    from lerobot_feelworld.sim.expert import Expert

    kw = dict(image_height=24, image_width=24, cameras=("cam_high",), taxels=(4, 4))
    env = ImetaY1SimEnv("chip", **options, **kw)
    ref = ImetaY1SimEnv("chip", **kw)
    try:
        obs, _ = env.reset(seed=seed)
        start, _ = ref.reset(seed=seed)
        yield env, obs, ref, start, Expert(ref.sim, None, np.random.default_rng(seed))
    finally:
        env.close()
        ref.close()


def test_expert_action_is_the_scripted_expert_of_the_same_seed():
    with _twin_and_reference(9, expert_action=True) as (env, obs, ref, _, expert):
        for _ in range(6):
            a = expert.act()
            np.testing.assert_allclose(obs["expert_action"], a, rtol=1e-5, atol=1e-5)
            obs, *_ = env.step(obs["expert_action"])
            ref.step(a)


def test_random_actions_are_uniform_in_the_bounds_and_seeded():
    from lerobot.policies.factory import make_policy

    cfg = _env_cfg()
    low, high = np.array(F.IMETA_Y1_ACTION_LOW), np.array(F.IMETA_Y1_ACTION_HIGH)

    def draws(seed):
        pol = make_policy(lerobot_policy_feelworld.RandomActionsConfig(device="cpu", seed=seed), env_cfg=cfg)
        batch = {F.STATE_KEY: torch.zeros(1, 7)}
        return np.stack([pol.select_action(batch)[0].numpy() for _ in range(400)])

    a = draws(0)
    assert (a >= low - 1e-6).all() and (a <= high + 1e-6).all()
    # Uniform: the mean of each dimension is near the middle of its range, its spread covers it.
    np.testing.assert_allclose(a.mean(0), (low + high) / 2, atol=0.08 * (high - low).max())
    assert ((a.max(0) - a.min(0)) > 0.9 * (high - low)).all()
    np.testing.assert_array_equal(draws(0), a)
    assert not np.array_equal(draws(1), a)


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_plan_trace_option_reaches_the_file(tmp_path, precision):
    path = tmp_path / "trace" / "plan_trace.jsonl"
    cfg = tiny_config(plan_trace_path=str(path), planner_precision=precision)
    pol = tiny_policy(plan_trace_path=str(path), planner_precision=precision)
    batch = training_batch(cfg, batch=1)
    pol.set_goal(observation(batch, cfg.window - 1))
    for t in range(5):  # n_action_steps = 2: replans at steps 0, 2, 4
        pol.select_action(observation(batch, t % cfg.window))
        if t % 2 == 0:
            best_cost = float(pol.last_plan.best_cost[0])
            last = json.loads(path.read_text().splitlines()[-1])
            # The trace re-imagines the executed plan: its cost is the planner's best cost.
            assert last["cost"] == pytest.approx(best_cost, rel=1e-5, abs=1e-6)
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [x["step"] for x in lines] == [0, 2, 4] and [x["replan"] for x in lines] == [0, 1, 2]
    for x in lines:
        assert len(x["contact_prob"]) == cfg.cem_horizon == len(x["gate"])
        assert x["gate"] == [int(c >= cfg.gate_threshold) for c in x["contact_prob"]]
        parts = x["visual_cost"] + x["tactile_cost"] + x["slip_cost"]
        assert x["cost"] == pytest.approx(parts, rel=1e-5)
        assert x["episode"] == 0
    pol.reset()  # lerobot-eval resets between episodes
    pol.select_action(observation(batch, 0))
    again = json.loads(path.read_text().splitlines()[-1])
    assert again["episode"] == 1 and again["replan"] == 0


def test_plan_trace_is_off_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tiny_config()
    assert cfg.plan_trace_path is None
    pol = tiny_policy()
    batch = training_batch(cfg, batch=1)
    pol.set_goal(observation(batch, cfg.window - 1))
    pol.select_action(observation(batch, 0))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.e2e
def test_goal_from_expert_is_the_experts_final_observation_of_the_same_seed():
    from lerobot.envs.utils import preprocess_observation

    with _twin_and_reference(5, goal_from_expert=True) as (env, obs, ref, start, expert):
        # The episode itself starts where an unconditioned reset of the same seed starts.
        np.testing.assert_array_equal(obs["pixels"]["cam_high"], start["pixels"]["cam_high"])
        np.testing.assert_allclose(obs["agent_pos"], start["agent_pos"])
        for _ in range(80):
            *_, terminated, _, info = ref.step(expert.act())
            if terminated:
                break
        assert info["outcome"] == "success"
        want = ref.sim.render("cam_high").transpose(2, 0, 1) / 255.0
        np.testing.assert_allclose(obs["goal_image.cam_high"], want, atol=1e-6)
        np.testing.assert_allclose(obs["goal_tactile.left_finger"], ref.sim.tactile()["left_finger"].points)
        obs2, *_ = env.step(obs["agent_pos"])
        np.testing.assert_array_equal(
            obs2["goal_image.cam_high"], obs["goal_image.cam_high"]
        )  # held all episode
        batch = preprocess_observation(
            {
                k: np.asarray(v)[None] if not isinstance(v, dict) else v
                for k, v in obs.items()
                if k != "pixels"
            }
        )
        assert batch[F.GOAL_IMAGE_PREFIX + "cam_high"].shape == (1, 3, 24, 24)


def test_policy_takes_the_goal_carried_in_the_first_observation_of_each_episode():
    cfg = tiny_config()
    pol = tiny_policy()
    batch = training_batch(cfg, batch=1)
    goal_a, goal_b = observation(batch, cfg.window - 1), observation(batch, 0)
    direct = tiny_policy()
    direct.set_goal(goal_a)

    def carrying(obs, goal):
        out = dict(obs)
        for cam in ("cam_high", "cam_left_wrist"):
            out[F.GOAL_IMAGE_PREFIX + cam] = goal[F.image_key(cam)]
        for s in pol.sensors:
            out[F.GOAL_TACTILE_PREFIX + s] = goal[F.tactile_key(s)]
        return out

    pol.select_action(carrying(observation(batch, 1), goal_a))
    torch.testing.assert_close(pol.goal.get().visual, direct.goal.get().visual)
    torch.testing.assert_close(pol.goal.get().tactile, direct.goal.get().tactile)
    # Mid-episode goals are ignored; the next episode's first observation sets a new one.
    pol.select_action(carrying(observation(batch, 2), goal_b))
    pol.select_action(carrying(observation(batch, 3), goal_b))  # a replan (n_action_steps = 2)
    assert len(pol.history) == 3  # not an episode start
    torch.testing.assert_close(pol.goal.get().visual, direct.goal.get().visual)
    pol.reset()
    pol.select_action(carrying(observation(batch, 1), goal_b))
    direct.set_goal(goal_b)
    torch.testing.assert_close(pol.goal.get().visual, direct.goal.get().visual)

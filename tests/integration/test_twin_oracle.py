"""The `twin_oracle` reference policy: the project's CEM planner with the twin itself as the world
model, under stock `lerobot-eval`. The env's `twin_state` channel must carry the physics state bit
for bit through LeRobot's observation path (which casts to float32), and the policy must plan as
`feelworld-oracle` does (`eval.oracle.run_episode`) with the settings of its config.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from lerobot.envs.configs import EnvConfig  # noqa: E402

import lerobot_policy_feelworld  # noqa: E402,F401  (registers env and policies)
from lerobot_feelworld.eval import oracle as O  # noqa: E402
from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import Expert  # noqa: E402
from lerobot_feelworld.sim.snapshot import TwinSnapshot, channel_size, decode_channel, encode_channel  # noqa: E402

from helpers import run_logged  # noqa: E402

SMALL = dict(image_height=24, image_width=24, cameras=["cam_high"], taxels=[4, 4])
# A protocol small enough for a test (the defaults are feelworld-oracle's measured protocol).
FAST = dict(cem_samples=12, cem_iterations=2, cem_horizon=3, cem_elites=3, stats_seeds=[0, 1])


def _env_cfg(**kw):
    return EnvConfig.get_choice_class("imeta_y1_sim")(task="chip", **SMALL, **kw)


def _states_equal(a, b) -> bool:
    sa, sb = TwinSnapshot.take(a), TwinSnapshot.take(b)
    return (
        np.array_equal(sa.state, sb.state)
        and np.array_equal(sa.eq_data, sb.eq_data)
        and sa.events == sb.events
        and np.array_equal(sa.command, sb.command)
        and sa.time_ticks == sb.time_ticks
    )


def test_the_channel_survives_float32_and_restores_bit_for_bit():
    sim, copy = TwinSim("chip"), TwinSim("chip")
    try:
        sim.reset(500001)
        expert = Expert(sim, None, np.random.default_rng(500001))
        for _ in range(28):  # near the grasp: contact and welds in play
            sim.step(expert.act())
        words = torch.from_numpy(encode_channel(sim, 500001)).float()  # LeRobot's cast
        assert words.shape == (channel_size(sim),)
        seed, snap = decode_channel(words.numpy(), copy)
        assert seed == 500001
        copy.reset(seed)  # the hidden properties (masses, friction: model fields) are the seed's
        snap.restore(copy)
        assert _states_equal(sim, copy)
        for _ in range(4):  # and they stay equal when both step on
            a = expert.act()
            sim.step(a)
            copy.step(a)
            assert _states_equal(sim, copy)
    finally:
        sim.close()
        copy.close()


def test_the_channel_refuses_damage_and_another_task():
    chip, usb = TwinSim("chip"), TwinSim("usb")
    try:
        words = encode_channel(chip, 3)
        with pytest.raises(ValueError, match="of another twin"):
            decode_channel(words[: channel_size(usb)] if channel_size(usb) <= words.size else words, usb)
        bad = words.copy()
        bad[5] = 0.5
        with pytest.raises(ValueError, match="16-bit words"):
            decode_channel(bad, chip)
    finally:
        chip.close()
        usb.close()


@pytest.mark.e2e
def test_twin_oracle_under_lerobots_factory_plans_as_feelworld_oracle():
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    env_cfg = _env_cfg(twin_state=True)
    policy_cfg = lerobot_policy_feelworld.TwinOracleConfig(device="cpu", goal_budget=3, **FAST)
    policy = make_policy(policy_cfg, env_cfg=env_cfg)
    pre, post = make_pre_post_processors(policy_cfg)
    assert policy.protocol.cem_samples == 12 and policy.protocol.goal_budget == 3  # the config reached it
    vec = make_env(env_cfg, n_envs=1)["imeta_y1_sim"][0]
    steps = 6
    try:
        obs, _ = vec.reset(seed=[500000])
        policy.reset()
        got = []
        for _ in range(steps):
            batch = pre(preprocess_observation(obs))
            action = post(policy.select_action(batch))
            # The policy planned from the env's own twin, restored from the channel.
            assert _states_equal(policy.sim, vec.envs[0].unwrapped.sim)
            got.append(action.numpy()[0].astype(np.float64))
            obs, *_ = vec.step(action.numpy())
    finally:
        vec.close()
    # feelworld-oracle's own loop, in process, with the same protocol and statistics.
    p = O.Protocol(**{**{f: getattr(policy_cfg, f) for f in O.Protocol.__dataclass_fields__ if f != "episode_length"},
                      "episode_length": steps})  # fmt: skip
    sim = TwinSim("chip")
    try:
        ref = O.run_episode("chip", 500000, p, sim, O.action_stats(sim, [0, 1]), scale=O.expert_step_scale(sim, [0, 1]))
    finally:
        sim.close()
    # The env's action space is float32: the policy's actions are the planner's, rounded to it.
    np.testing.assert_array_equal(np.stack(got), np.float32(np.stack(ref["actions"])))


def test_twin_oracle_defaults_are_feelworld_oracles_measured_protocol():
    cfg = lerobot_policy_feelworld.TwinOracleConfig()
    p = O.Protocol()
    for name in O.Protocol.__dataclass_fields__:
        if name != "episode_length":  # the env's, under lerobot-eval
            assert getattr(cfg, name) == getattr(p, name), name
    assert cfg.state_weights == list(O.StateWeights().__dict__.values())


def test_twin_oracle_refuses_what_it_cannot_plan_with():
    from lerobot.policies.factory import make_policy

    cfg = lerobot_policy_feelworld.TwinOracleConfig(device="cpu", **FAST)
    with pytest.raises(ValueError, match="twin_state=true"):
        make_policy(cfg, env_cfg=_env_cfg())
    cfg = lerobot_policy_feelworld.TwinOracleConfig(device="cpu", **FAST)
    policy = make_policy(cfg, env_cfg=_env_cfg(twin_state=True))
    with pytest.raises(KeyError, match="twin_state"):
        policy.select_action({"observation.state": torch.zeros(1, 7)})
    with pytest.raises(ValueError, match="one episode at a time"):
        policy.select_action({"observation.twin_state": torch.zeros(2, 8)})
    with pytest.raises(ValueError, match="cost=latent needs --policy.checkpoint"):
        lerobot_policy_feelworld.TwinOracleConfig(cost="latent")
    with pytest.raises(ValueError, match="final or every:K"):
        lerobot_policy_feelworld.TwinOracleConfig(cost="latent", checkpoint="ck", goal_schedule="phases")
    with pytest.raises(ValueError, match="'state' or 'latent'"):
        lerobot_policy_feelworld.TwinOracleConfig(cost="pixels")


@pytest.mark.e2e  # about two minutes: the protocol's full CEM on a 50-step episode
def test_lerobot_eval_with_twin_oracle_lifts_the_chip(tmp_path):
    out = tmp_path / "eval"
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", "--policy.type=twin_oracle",
           "--policy.device=cpu", "--env.type=imeta_y1_sim", "--env.task=chip", "--env.twin_state=true",
           "--env.image_height=48", "--env.image_width=48", "--env.episode_length=50",
           f"--env.episode_log={tmp_path / 'episodes.jsonl'}", "--eval.n_episodes=1", "--eval.batch_size=1",
           "--seed=500000", f"--output_dir={out}"]  # fmt: skip
    run_logged(cmd, tmp_path / "eval.log", timeout=900)
    lines = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert lines[-1]["seed"] == 500000 and lines[-1]["outcome"] == "success", lines[-1]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["pc_success"] == 100.0


def test_twin_oracle_takes_its_task_from_the_channel():
    from lerobot.policies.factory import make_policy

    from lerobot_feelworld.reference.modeling_reference import channel_task

    sims = {task: TwinSim(task) for task in ("chip", "usb")}
    try:
        words = {}
        for task, sim in sims.items():
            sim.reset(7)
            words[task] = torch.from_numpy(encode_channel(sim, 7)).float()  # LeRobot's cast
            assert channel_task(words[task].numpy()) == task
        with pytest.raises(ValueError, match="16-bit words"):
            channel_task(np.full(64, 0.5))
        usb_env = EnvConfig.get_choice_class("imeta_y1_sim")(task="usb", twin_state=True, **SMALL)
        # Without --policy.task nothing task-specific is built before the env's channel is seen.
        policy = make_policy(lerobot_policy_feelworld.TwinOracleConfig(device="cpu", **FAST), env_cfg=usb_env)
        assert policy.config.task is None and policy.sim is None
        # A given task that differs from the channel's is refused, naming both flags.
        given = make_policy(
            lerobot_policy_feelworld.TwinOracleConfig(device="cpu", task="chip", **FAST), env_cfg=usb_env
        )
        assert given.task == "chip"
        with pytest.raises(
            ValueError, match=r"--policy\.task=chip, but .* carries task usb \(--env\.task=usb\)"
        ):
            given.select_action({"observation.twin_state": words["usb"].view(1, -1)})
    finally:
        for sim in sims.values():
            sim.close()

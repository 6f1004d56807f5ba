"""The policy's structure: callers use the world-model facade, kernels are per world model,
one name per knob, deployment settings stay out of checkpoints. Tiny random-initialised models."""

from __future__ import annotations

import ast
import copy
import json
from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.cli_common import policy_overrides
from lerobot_feelworld.configuration_feelworld import DEPLOYMENT_FIELDS, GOAL_SOURCE_FIELDS, FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.planning.latent_planner import PlannerSettings
from lerobot_feelworld.world_model.kernels import Kernels

from helpers import observation, plan_latents, tiny_config, tiny_policy, training_batch

ROOT = Path(__file__).resolve().parents[2]
# The policy's parts that only the policy itself touches (callers use `policy.world`).
INTERNALS = {
    "model", "vision_encoder", "tactile_encoder", "encode_observations", "frames_from_batch",
    "history", "guard", "_history", "_past_actions", "goal_visual", "goal_tactile",
}  # fmt: skip


def _reaches_inside(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in ("policy", "pol")
            and node.attr in INTERNALS
        ):
            found.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.value.id}.{node.attr}")
    return found


def test_no_caller_reaches_inside_the_policy():
    files = [
        f
        for pkg in ("lerobot_feelworld", "dataset_tools", "benchmarks", "diagnostics")
        for f in sorted((ROOT / pkg).rglob("*.py"))
        if f.name != "modeling_feelworld.py"
    ]
    assert len(files) > 40
    assert [hit for f in files for hit in _reaches_inside(f)] == []


def test_the_boundary_check_finds_a_reach_inside(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f(policy):\n    return policy.model.dynamics, policy.world.model\n")
    (tmp_path / "ok.py").write_text("def f(policy):\n    return policy.world.encode, policy.config\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        assert _reaches_inside(bad) == ["bad.py:2 policy.model"]
        assert _reaches_inside(tmp_path / "ok.py") == []
    finally:
        ROOT = old


# One name per knob
def test_planner_settings_are_the_configs_fields_by_name():
    cfg = tiny_config(cem_samples=24, cem_init_std=0.3, gate_threshold=0.7, w_slip=2.0, planner_cost="naive")
    s = PlannerSettings.from_config(cfg)
    for f in fields(PlannerSettings):
        assert getattr(s, f.name) == getattr(cfg, f.name), f.name
    assert (s.cem_samples, s.cem_init_std, s.gate_threshold, s.w_slip) == (24, 0.3, 0.7, 2.0)


def test_kernels_are_the_configs_planner_fields():
    cfg = tiny_config(planner_fast_paths=False, planner_chunk=3, planner_precision="bfloat16")
    assert Kernels.from_config(cfg) == Kernels(fast_paths=False, precision="bfloat16", compile=False, chunk=3)
    pol = tiny_policy(planner_chunk=3)
    assert pol.world.kernels.chunk == 3 and pol.world.chunk(100, "cpu") == 3
    first = pol.world
    assert pol.world is first  # built once ...
    pol.config = replace(pol.config, planner_chunk=5)
    assert pol.world is not first and pol.world.kernels.chunk == 5  # ... and again on a change


def test_policy_overrides_parse_config_names_and_refuse_unknown_ones():
    cfg = tiny_config()
    got = policy_overrides(
        ["--policy.cem_samples=32", "--policy.planner_cost=naive", "--policy.cem_warm_start=true",
         "--policy.cem_init_std=0.25", "--policy.action_max_delta=[0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2.0]"],
        cfg,
    )  # fmt: skip
    assert got == {
        "cem_samples": 32,
        "planner_cost": "naive",
        "cem_warm_start": True,
        "cem_init_std": 0.25,
        "action_max_delta": [0.1] * 6 + [2.0],
    }
    with pytest.raises(ValueError, match="no field 'cem_sample'"):
        policy_overrides(["--policy.cem_sample=3"], cfg)
    with pytest.raises(ValueError, match="cem_samples=lots"):
        policy_overrides(["--policy.cem_samples=lots"], cfg)
    with pytest.raises(ValueError, match="true or false"):
        policy_overrides(["--policy.cem_warm_start=yes"], cfg)


def test_feelworld_plan_refuses_its_old_flags():
    from lerobot_feelworld.plan_cli import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--policy-path", "x", "--dataset-root", "d", "--out", "o", "--samples", "8"])
    args = parse_args(["--policy-path", "x", "--dataset-root", "d", "--out", "o", "--policy.cem_samples=8"])
    assert args.policy_args == ["--policy.cem_samples=8"]


# Deployment settings stay out of checkpoints
def test_deployment_settings_are_not_saved_with_the_checkpoint(tmp_path):
    deploy = dict(
        plan_trace_path=str(tmp_path / "trace.jsonl"),
        planner_fast_paths=False,
        planner_chunk=7,
        planner_compile=True,
        goal_dataset_root=str(tmp_path / "goals"),
        goal_episode=3,
    )
    pol = tiny_policy(**deploy, cem_samples=24)
    pol.save_pretrained(tmp_path / "no_goal")
    saved = json.loads((tmp_path / "no_goal" / "config.json").read_text())
    defaults = FeelWorldConfig()
    for name in DEPLOYMENT_FIELDS:
        assert saved[name] == getattr(defaults, name), name
    # Without goal latents in the checkpoint, the goal's source is what finds the goal.
    assert saved["goal_dataset_root"] == str(tmp_path / "goals") and saved["goal_episode"] == 3
    assert saved["cem_samples"] == 24  # a model setting travels
    batch = training_batch(pol.config)
    pol.set_goal({k: v[:1] for k, v in observation(batch, 4).items()})
    pol.save_pretrained(tmp_path / "goal")
    saved = json.loads((tmp_path / "goal" / "config.json").read_text())
    for name in GOAL_SOURCE_FIELDS:
        assert saved[name] == getattr(defaults, name), name
    loaded = FeelWorldPolicy.from_pretrained(tmp_path / "goal")
    assert loaded.config.plan_trace_path is None and loaded.world.kernels == Kernels()
    assert torch.equal(loaded.goal.get().visual, pol.goal.get().visual)
    assert pol.config.plan_trace_path == deploy["plan_trace_path"]  # the running policy is untouched


# Kernels belong to a world model: no module state is switched
def test_two_world_models_over_one_network_do_not_disturb_each_other():
    pol = tiny_policy(cem_samples=16, cem_iterations=2)
    fast = plan_latents(pol)
    plain_world = copy.copy(pol.world)
    plain_world.kernels = Kernels(fast_paths=False)
    state = {k: v.clone() for k, v in pol.state_dict().items()}
    plain = plan_latents(pol, fast_paths=False)
    again = plan_latents(pol)
    assert torch.equal(again.best, fast.best)  # the plain plan left nothing behind
    assert torch.allclose(plain.best, fast.best, atol=1e-5)
    assert all(torch.equal(v, pol.state_dict()[k]) for k, v in state.items())
    assert not hasattr(pol.model.dynamics, "set_fast") and not hasattr(pol.model.dynamics, "set_compiled")


def test_the_world_model_encodes_what_the_policy_plans_on():
    pol = tiny_policy()
    batch = training_batch(pol.config)
    with torch.no_grad():
        frames = pol.world.encode(batch)
        latents = pol.world.encode_latents(batch)
    assert torch.equal(frames.visual, latents[F.VISUAL_LATENT_KEY])
    assert frames.tactile.shape[-2:] == (len(pol.sensors), pol.world.tactile_dim)
    assert pol.world.visual_shape == tuple(frames.visual.shape[-2:])
    assert (pol.world.state_dim, pol.world.action_dim) == (7, 7)

"""The std floor under the state's and the action's normalisation (`features.floor_stats`): a
dimension the demonstrations never move must not put every other command tens of sigma away, in
the policy and in its pre-processor alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.planning.action_space import ToolSpace, ToolStepScale
from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

from helpers import tiny_config, tiny_policy

# Demonstration-like statistics: joint 5 constant (as the twin's expert leaves it).
MEAN = torch.tensor([0.0, -1.6, 1.4, -1.1, 0.0, -1.57, 40.0])
STD = torch.tensor([0.06, 0.10, 0.09, 0.16, 1.7e-8, 0.25, 13.9])


def _stats():
    lo, hi = MEAN - 3 * STD, MEAN + 3 * STD
    return {
        F.STATE_KEY: {"mean": MEAN.clone(), "std": STD.clone(), "min": lo, "max": hi},
        F.ACTION_KEY: {"mean": MEAN.clone(), "std": STD.clone(), "min": lo, "max": hi},
    }


def test_floor_stats_floors_only_what_is_below_a_thousandth_of_the_range():
    out = F.floor_stats(_stats())
    expected = STD.clone()
    expected[4] = 1e-3 * 4.0  # joint 5's range is -2 .. 2 rad
    for key in (F.STATE_KEY, F.ACTION_KEY):
        torch.testing.assert_close(out[key]["std"], expected)
        torch.testing.assert_close(out[key]["mean"], MEAN)
    two_arm = F.floor_stats({F.ACTION_KEY: {"std": np.zeros(14)}})[F.ACTION_KEY]["std"]
    np.testing.assert_allclose(
        two_arm, np.tile(1e-3 * (np.array(F.IMETA_Y1_ACTION_HIGH) - F.IMETA_Y1_ACTION_LOW), 2)
    )
    assert F.floor_stats({F.ACTION_KEY: {"std": np.zeros(5)}})[F.ACTION_KEY]["std"].tolist() == [0.0] * 5


def test_the_policy_and_its_preprocessor_normalise_with_the_same_floored_std():
    cfg = tiny_config()
    pol = tiny_policy(0, stats=_stats())
    assert abs(float(pol.action_std[4]) - 4e-3) < 1e-9
    pre, post = make_feelworld_pre_post_processors(cfg, dataset_stats=_stats())
    state = MEAN.clone()
    state[4] = 0.004  # one floored sigma from the mean
    obs = pre({F.STATE_KEY: state.view(1, 7)})
    assert abs(float(obs[F.STATE_KEY][0, 4]) - 1.0) < 1e-4
    action = post(torch.zeros(1, 7))
    torch.testing.assert_close(action[0], MEAN, atol=1e-5, rtol=0)


def test_a_constant_joint_stays_within_a_few_sigma_under_tool_space_commands():
    """The tool-space planner's candidates (bounded displacements through the IK) leave joint 5
    within a few floored sigma of the data, over a whole horizon of the widest steps."""
    from lerobot_feelworld.sim.core import READY_Q

    stats = F.floor_stats(_stats())[F.ACTION_KEY]
    start = torch.tensor([*READY_Q, 40.0], dtype=torch.float32).view(1, 7)  # the tool pointing down
    space = ToolSpace(start, torch.zeros(7), torch.ones(7), scale=ToolStepScale(0.012, 0.05, 4.0), bound=1.5)
    z = space.clip(torch.randn(1, 128, 6, space.dim, generator=torch.Generator().manual_seed(0)) * 3.0)
    command = space.to_command(z)
    normalised = (command - start) / stats["std"]  # from the data's (constant) joint 5
    assert normalised[..., 4].abs().max() < 3.0
    raw = (command - start) / (STD + 1e-8)  # unfloored, as LeRobot would divide
    assert raw[..., 4].abs().max() > 3.0  # the IK's rounding alone is many unfloored sigma


@pytest.mark.e2e  # seconds: runs the twin's experts
@pytest.mark.parametrize("task", ["chip", "usb"])
def test_the_imagined_proprioception_stays_near_the_measured_state_on_the_experts_data(task):
    """The world model imagines q[t+1] from the command a[t] (`imagined_proprio='action'`). While
    the gripper squeezes, the measured opening is wider than the command (on usb the command is
    0 mm and the plug holds the fingers about 5.5 mm apart): checked against the expert's data,
    with the statistics a dataset of those episodes gives, the offset stays within a few sigma."""
    pytest.importorskip("mujoco")
    import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)
    from lerobot_feelworld.sim.core import TwinSim
    from lerobot_feelworld.sim.expert import Expert

    sim = TwinSim(task)
    states, commands = [], []
    try:
        for seed in (0, 1):
            sim.reset(seed)
            expert = Expert(sim, None, np.random.default_rng(seed))
            q, a = [sim.state()], []
            for _ in range(48):
                a.append(np.asarray(expert.act(), dtype=np.float32))
                sim.step(a[-1])
                q.append(sim.state())
            states.append(np.stack(q)), commands.append(np.stack(a))
    finally:
        sim.close()
    q_all, a_all = np.concatenate(states), np.concatenate(commands)
    stats = {
        F.STATE_KEY: {"mean": q_all.mean(0), "std": q_all.std(0), "min": q_all.min(0), "max": q_all.max(0)},
        F.ACTION_KEY: {"mean": a_all.mean(0), "std": a_all.std(0), "min": a_all.min(0), "max": a_all.max(0)},
    }
    stats = {k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in d.items()} for k, d in stats.items()}
    pol = tiny_policy(stats=F.floor_stats(stats))
    q_std = F.floor_stats(stats)[F.STATE_KEY]["std"]
    worst = torch.zeros(7)
    squeeze_mm = 0.0
    for q, a in zip(states, commands, strict=True):
        a_norm = (torch.as_tensor(a) - pol.action_mean) / pol.action_std
        imagined = pol.model._imagined_state(None, a_norm)  # q[t+1] as the model imagines it
        measured = (torch.as_tensor(q[1:]) - stats[F.STATE_KEY]["mean"]) / q_std
        worst = torch.maximum(worst, (imagined - measured).abs().amax(0))
        squeeze_mm = max(squeeze_mm, float((q[1:, 6] - a[:, 6]).max()))
    assert squeeze_mm > 1.0  # the expert's data does hold a squeeze (opening wider than the command)
    assert worst.max() < 3.0, worst

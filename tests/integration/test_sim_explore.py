"""Exploration episodes (`feelworld-sim-demos --explore-share`, `lerobot_feelworld.sim.explore`):
the mix, the planner's own sampler reaching the bursts, commands inside the limits and the step
bound, more contact changes than the expert's, outcomes recorded, never a goal."""

import json

import h5py
import numpy as np
import pytest

import lerobot_feelworld.sim  # noqa: F401  (chooses the GL backend before mujoco loads)

pytest.importorskip("mujoco")

from dataset_tools import sim_demos  # noqa: E402
from lerobot_feelworld import goals  # noqa: E402
from lerobot_feelworld.features import (  # noqa: E402
    IMETA_Y1_ACTION_HIGH,
    IMETA_Y1_ACTION_LOW,
    IMETA_Y1_MAX_STEP_DELTA,
)
from lerobot_feelworld.planning import action_space  # noqa: E402
from lerobot_feelworld.sim import explore as X  # noqa: E402
from lerobot_feelworld.sim.core import TwinSim  # noqa: E402
from lerobot_feelworld.sim.expert import Expert  # noqa: E402
from lerobot_feelworld.sim.model import RenderSize  # noqa: E402
from lerobot_feelworld.sim.play import PLAY  # noqa: E402


def test_explore_share_zero_is_the_old_choice_and_the_share_is_honoured():
    for args in (("chip", 20, 0.3, 3, 0.5), ("usb", 12, 0.3, 5, 0.5), ("fruit", 7, 0.5, 1, 0.5)):
        base = sim_demos.perturbations(*args)
        assert sim_demos.perturbations(*args, explore_share=0.0) == base
        with_play = sim_demos.perturbations(*args, play_share=0.25)
        assert sim_demos.perturbations(*args, play_share=0.25, explore_share=0.0) == with_play
    for episodes, play, share in ((20, 0.25, 0.3), (7, 0.0, 0.5), (10, 0.5, 0.5), (3, 0.0, 0.1)):
        kinds = sim_demos.perturbations("chip", episodes, 0.3, 4, 0.5, play_share=play, explore_share=share)
        assert kinds.count(X.EXPLORE) == round(share * episodes), (episodes, share, kinds)
        assert kinds.count(PLAY) == round(play * episodes)  # play is chosen as before
        others = [k for k in kinds if k not in (PLAY, X.EXPLORE)]
        assert sum(k not in (None, "slip_recover") for k in others) == round(0.3 * len(others))
    with pytest.raises(ValueError, match="explore_share"):
        sim_demos.DemoConfig(explore_share=1.5)
    with pytest.raises(ValueError, match="play_share \\+ explore_share"):
        sim_demos.DemoConfig(play_share=0.6, explore_share=0.6)


def test_an_explore_episode_is_never_chosen_as_the_goal():
    records = [
        {"episode_index": 0, "outcome": "success", "perturbation": X.EXPLORE},
        {"episode_index": 1, "outcome": "success", "perturbation": PLAY},
        {"episode_index": 2, "outcome": "success", "perturbation": "none"},
    ]
    assert goals.EXPLORE == X.EXPLORE
    assert goals.choose_goal_episode(records, 3).episode == 2


@pytest.mark.e2e  # seconds: runs the twin
@pytest.mark.parametrize("task", ["chip", "usb"])
def test_bursts_are_the_planners_candidates_inside_the_limits_and_the_step_bound(task, monkeypatch):
    """Every burst step goes through the planner's `ToolSpace` (clip, then to_command) with its
    ball of `tool_step_bound` in units of the data's step; the commands stay inside the limits and
    one step's bound of the held command, so the safety module never bounds them."""
    calls = []
    real = action_space.ToolSpace.to_command

    def spy(self, z):
        calls.append((float(z[..., :3].norm()), self.bound, self.scale.position_m))
        return real(self, z)

    monkeypatch.setattr(action_space.ToolSpace, "to_command", spy)
    low, high = np.asarray(IMETA_Y1_ACTION_LOW), np.asarray(IMETA_Y1_ACTION_HIGH)
    bound = np.asarray(IMETA_Y1_MAX_STEP_DELTA)
    sim = TwinSim(task, image_size=RenderSize(16, 16), taxels=(4, 4))
    try:
        for seed in (1, 2):
            sim.reset(seed)
            policy = X.ExploreExpert(sim, np.random.default_rng(seed))
            bound_before = sim.safety.n_bound
            for _ in range(60):
                held = sim.command.copy()
                a = policy.act()
                assert a.shape == (7,) and np.all(np.isfinite(a))
                assert np.all(a >= low - 1e-9) and np.all(a <= high + 1e-9), a
                assert np.all(np.abs(a - held) <= bound + 1e-9), (a - held, bound)
                sim.step(a)
            assert sim.safety.n_bound == bound_before
            assert policy.events, "no burst in 60 steps: the test relies on some"
            burst_steps = sum(e["steps"] for e in policy.events)
            assert burst_steps > 0
    finally:
        sim.close()
    assert calls
    tool = action_space.ToolSettings()
    for norm, ball, unit in calls:
        assert ball == tool.step_bound and unit == action_space.ToolStepScale().position_m
        assert norm <= ball + 1e-9  # clipped into the planner's ball before the IK


def _changes(sim, policy, steps=72):
    contact = []
    for _ in range(steps):
        sim.step(policy.act())
        contact.append(bool(sim.contact()))
    return sim_demos.contact_changes(np.asarray(contact)), sim.outcome()


@pytest.mark.e2e  # seconds: runs the twin
def test_explore_episodes_change_contact_more_often_than_the_expert_and_are_deterministic():
    sim = TwinSim("chip", image_size=RenderSize(16, 16), taxels=(4, 4))
    try:
        explore, expert = [], []
        for seed in (0, 1, 2, 3):
            sim.reset(seed)
            explore.append(_changes(sim, X.ExploreExpert(sim, np.random.default_rng(seed)))[0])
            sim.reset(seed)
            expert.append(_changes(sim, Expert(sim, None, np.random.default_rng(seed)))[0])
        sim.reset(0)
        again = _changes(sim, X.ExploreExpert(sim, np.random.default_rng(0)))[0]
    finally:
        sim.close()
    assert again == explore[0]
    assert sum(explore) >= 2 * sum(expert), (explore, expert)


@pytest.mark.e2e  # seconds: runs the twin and writes files
def test_the_cli_writes_explore_episodes_with_their_events_and_a_table_row(tmp_path, capsys):
    out = tmp_path / "raw"
    sim_demos.main(
        ["--task", "chip", "--episodes", "2", "--out", str(out), "--steps", "30", "--explore-share", "0.5",
         "--failure-share", "0", "--height", "16", "--width", "16", "--taxels", "4x4", "--no-progress"]
    )  # fmt: skip
    printed = capsys.readouterr().out
    rows = {r.split(" | ")[0]: r for r in printed.splitlines() if " | " in r}
    assert rows["explore"].startswith("explore | 1 | ") and "contact changes" in printed
    written = json.loads((out / "sim_demos.json").read_text())
    assert written["config"]["explore_share"] == 0.5
    for s in written["episodes"]:
        with h5py.File(out / f"episode_{s['episode']}.hdf5") as f:
            assert f.attrs["perturbation"] == s["perturbation"] and f.attrs["outcome"] == s["outcome"]
            assert (sim_demos.ATTR_EXPLORE_EVENTS in f.attrs) == (s["perturbation"] == X.EXPLORE)
            assert sim_demos.ATTR_PLAY_EVENTS not in f.attrs
            if s["perturbation"] == X.EXPLORE:
                events = json.loads(f.attrs[sim_demos.ATTR_EXPLORE_EVENTS])
                assert all(e["kind"] == "burst" and 0 <= e["step"] < 30 for e in events)
        assert "contact_changes_6fps" in s

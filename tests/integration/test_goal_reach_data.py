"""`goal_reach=-1` (the default): a goal entry is reached within `REACH_FRACTION` of the training
data's mean per-step change of the visual latent, measured during training and saved with the
checkpoint; an explicit `goal_reach` overrides it."""

from __future__ import annotations

import pytest
import torch

from lerobot_feelworld.configuration_feelworld import REACH_FRACTION
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy

from helpers import tiny_config, tiny_policy, training_batch


def test_training_measures_the_mean_step_distance_of_the_visual_latents(tmp_path):
    pol = tiny_policy().train()
    assert pol.goal_reach == 0.0  # not measured: the budget alone
    batches = [training_batch(pol.config, batch=2, seed=s) for s in (0, 1)]
    dists = []
    for b in batches:
        pol.forward(b)
        with torch.no_grad():
            v = pol.world.encode(b).visual.double()
        dists.append((v[:, 1:] - v[:, :-1]).abs().flatten(2).mean(-1).flatten())  # per frame pair
    expected = torch.cat(dists).mean()
    assert float(pol.visual_step_pairs) == 2 * (pol.config.window - 1) * 2
    assert float(pol.visual_step_distance) == pytest.approx(float(expected), rel=1e-5)
    assert pol.goal_reach == pytest.approx(REACH_FRACTION * float(expected), rel=1e-5)
    pol.eval()
    pol.forward(batches[0])  # evaluation passes do not count
    assert float(pol.visual_step_pairs) == 2 * (pol.config.window - 1) * 2
    pol.save_pretrained(tmp_path)
    back = FeelWorldPolicy.from_pretrained(tmp_path)
    assert back.goal_reach == pytest.approx(pol.goal_reach)


def test_a_negative_reach_other_than_minus_one_is_refused():
    with pytest.raises(ValueError, match="goal_reach"):
        tiny_config(goal_reach=-0.5)

"""`ObservationGuard.check` on a batch of several observations: one bad row is enough to refuse."""

from __future__ import annotations

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.observation_guard import ObservationGuard

from helpers import CAMERAS, IMAGE_HW, N_POINTS, SENSORS


def _guard() -> ObservationGuard:
    inputs, _ = F.policy_features({c: IMAGE_HW for c in CAMERAS}, {s: N_POINTS for s in SENSORS})
    return ObservationGuard(inputs, [F.image_key(c) for c in CAMERAS], list(SENSORS))


def _obs(b: int = 2) -> dict:
    return {F.STATE_KEY: torch.zeros(b, 7), F.CONTACT_KEY: torch.zeros(b), F.SLIP_KEY: torch.ones(b, 1)}


def test_a_good_batch_passes():
    _guard().check(_obs())


@pytest.mark.parametrize("key", [F.CONTACT_KEY, F.SLIP_KEY])
def test_one_flag_other_than_0_or_1_in_a_batch_is_refused(key):
    obs = _obs()
    obs[key] = torch.tensor([0.0, 0.5]).reshape(obs[key].shape)  # row 0 fine, row 1 not
    with pytest.raises(ValueError, match=key):
        _guard().check(obs)

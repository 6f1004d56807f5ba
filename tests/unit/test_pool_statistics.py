"""Pooling per-token latent statistics (`world.pool_statistics`), by hand: fast, so the fast lane
holds it (the cache tests beside it in tests/integration write a dataset and carry the e2e mark)."""

from __future__ import annotations

import torch

from lerobot_feelworld.world import pool_statistics


def test_pool_statistics_by_hand():
    # Token 0 holds {0, 2} (mean 1, std 1), token 1 holds {4, 6} (mean 5, std 1): the union
    # {0, 2, 4, 6} has mean 3 and variance (9 + 1 + 1 + 9) / 4 = 5 = 1 + 4.
    mean, std = pool_statistics(torch.tensor([[1.0], [5.0]]), torch.tensor([[1.0], [1.0]]))
    torch.testing.assert_close(mean, torch.tensor([3.0]))
    torch.testing.assert_close(std, torch.tensor([5.0]).sqrt())

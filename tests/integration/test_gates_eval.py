"""The new gate figures reach `evaluate_checkpoint` (issue 32): the action-sensitivity pass on a tiny
random-initialised checkpoint (its rollouts fed the true, held, mean and shuffled actions, its
true-action error recomputed here) and copy-last-contact beside the contact head."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.eval import evaluate as E
from lerobot_feelworld.eval import metrics as M

from helpers import CAMERAS, IMAGE_HW, N_POINTS, SENSORS, tiny_policy

pytestmark = pytest.mark.e2e  # seconds: every pass of the evaluation on a tiny checkpoint
T = 14
CONTACT = np.array([0] * 6 + [1] * 5 + [0] * 3)  # an onset at 6, a release at 11


def _episodes(n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        raw = {F.image_key(c): torch.rand(T, 3, *IMAGE_HW, generator=g) for c in CAMERAS}
        raw[F.STATE_KEY] = torch.randn(T, 7, generator=g)
        raw[F.ACTION_KEY] = torch.randn(T, 7, generator=g)
        for s in SENSORS:
            raw[F.tactile_key(s)] = torch.randn(T, N_POINTS, 3, generator=g) * 5
        raw[F.CONTACT_KEY] = torch.from_numpy(CONTACT).float()
        raw[F.SLIP_KEY] = torch.zeros(T)
        out.append(E.Episode(i, raw, CONTACT.copy(), np.zeros(T, int)))
    return out


@pytest.fixture(scope="module")
def evaluated():
    from lerobot.policies.factory import make_pre_post_processors

    pol = tiny_policy(predict_residual=False)  # a random model that does read its actions
    pre, _ = make_pre_post_processors(pol.config, dataset_stats=None)
    eps = _episodes()
    fed = []
    rollout = pol.world.rollout

    def spy(ctx, past, plan, **kw):
        fed.append(plan.clone())
        return rollout(ctx, past, plan, **kw)

    pol.world.rollout = spy
    settings = E.Settings(horizons=(1, 2), table_horizon=2, sensitivity_horizon=4, batch_size=32)
    res = E.evaluate_checkpoint(pol, pre, "tiny", eps, settings, E.Backbones(), None, None, progress=False)
    pol.world.rollout = rollout
    return pol, pre, eps, res, fed


def test_action_sensitivity_reaches_the_evaluation(evaluated):
    pol, pre, eps, res, fed = evaluated
    sens = res["action_sensitivity"]
    c = pol.config.n_context
    assert sens["horizon"] == 4 and sens["windows"] == 2 * (T - c - 4 + 1)
    # The sensitivity pass: per episode (one batch each), four rollouts of 4 steps: true, hold, mean, shuffled.
    four = [p for p in fed if p.shape[1] == 4]
    assert len(four) == 2 * 4
    true, hold, mean, shuffled = four[:4]
    assert torch.equal(mean, torch.zeros_like(true)) and not torch.equal(shuffled, true)
    # The true-action error recomputed from the encoded episodes and the model's own rollout.
    errs = []
    with torch.no_grad():
        for ep in eps:
            frames, actions = E.episode_frames(pol, pre, ep, "cpu")
            starts = list(range(T - c - 4 + 1))
            ctx, past, plan = E.windows(frames, actions, starts, c, 4)
            if ep.index == 0:  # the first batch's plans: the true ones, and the last executed action held
                assert torch.equal(true, plan) and torch.equal(hold, past[:, -1:].expand_as(plan))
            pred = pol.world.rollout(ctx, past, plan)
            tgt = torch.tensor(starts)[:, None] + c + torch.arange(4)[None]
            errs.append((pred.visual - frames.visual[0][tgt]).abs().mean(dim=(1, 2, 3)))
    assert sens["latent_l1"]["true"] == pytest.approx(float(torch.cat(errs).mean()), rel=1e-5)
    ratios = sens["ratio_to_true"]
    assert sens["ratio"] == pytest.approx(min(ratios["hold"], ratios["shuffled"]))


def test_an_untrained_residual_model_ignores_the_actions_and_fails_the_gate():
    """Residual heads start at zero: the untrained model copies the last frame whatever the actions,
    the errors under every plan are equal and the sensitivity gate fails on its error ratio."""
    from lerobot.policies.factory import make_pre_post_processors

    pol = tiny_policy(predict_residual=True)
    pre, _ = make_pre_post_processors(pol.config, dataset_stats=None)
    settings = E.Settings(horizons=(1,), table_horizon=1, sensitivity_horizon=3, batch_size=32)
    res = E.evaluate_checkpoint(
        pol, pre, "tiny", _episodes(), settings, E.Backbones(), None, None, progress=False
    )
    err = res["action_sensitivity"]["latent_l1"]
    assert err["hold"] == pytest.approx(err["true"]) and err["shuffled"] == pytest.approx(err["true"])
    gate = E.quality_gates(res, {"overall": {"spread_ratio": {"mean": 1.0}}})["action_sensitivity"]
    assert gate["pass"] is False and gate["error_ratio"] == pytest.approx(1.0)


def test_copy_last_contact_beside_the_contact_head(evaluated):
    pol, _, eps, res, _ = evaluated
    c = pol.config.n_context
    con = res["contact"]
    want = M.binary_classification(
        np.concatenate([CONTACT[c:]] * 2), np.concatenate([CONTACT[c - 1 : -1]] * 2)
    )
    assert con["copy_last"] == want and con["copy_last_f1"] == want["f1"]
    assert con["changes"] == 2 * 2 and con["change_copy_last_f1"] == 0.0
    pred = [np.array(res["timelines"][str(e)]["contact_pred"]) >= pol.config.gate_threshold for e in (0, 1)]
    predicted_changes = sum(int((p != CONTACT[c - 1 : -1]).sum()) for p in pred)
    assert con["change"]["tp"] + con["change"]["fp"] == predicted_changes

"""`lambda_idm`: the inverse-dynamics loss (a_t from the observed z_t and the predicted z_{t+1})
enters the training loss with its weight and reaches the dynamics through the predictions."""

from __future__ import annotations

import pytest

from helpers import tiny_policy, training_batch


def test_off_by_default_no_head_no_term():
    pol = tiny_policy().train()
    assert not hasattr(pol.model, "idm_head")
    _, terms = pol.forward(training_batch(pol.config))
    assert "idm" not in terms


def test_the_term_enters_the_loss_with_its_weight_and_its_gradient_reaches_the_dynamics():
    pol = tiny_policy(lambda_idm=0.5, rollout_steps=0).train()
    batch = training_batch(pol.config)
    loss, terms = pol.forward(batch)
    assert terms["idm"] > 0
    assert float(loss.detach()) == pytest.approx(terms["tf"] + 0.5 * terms["idm"], rel=1e-5)
    # by hand: the head on the observed frames and the teacher-forced predictions
    frames = pol.world.encode(batch)
    pred = pol.model.teacher_forcing(frames, batch["action"])
    a_hat = pol.model.inverse_dynamics(frames, pred)
    w = frames.visual.shape[1]
    by_hand = (a_hat - batch["action"][:, : w - 1]).pow(2).mean()
    assert terms["idm"] == pytest.approx(float(by_hand), rel=1e-4)
    # its gradient flows into the dynamics (through the predicted frame), not only into the head
    pol.zero_grad()
    by_hand.backward()
    dyn = [
        p.grad for n, p in pol.model.named_parameters() if n.startswith("dynamics.") and p.grad is not None
    ]
    assert dyn and any(float(g.abs().sum()) > 0 for g in dyn)
    assert any(float(p.grad.abs().sum()) > 0 for p in pol.model.idm_head.parameters())


def test_a_negative_weight_is_refused():
    from helpers import tiny_config

    with pytest.raises(ValueError, match="lambda_idm"):
        tiny_config(lambda_idm=-0.1)

"""World-model behaviour: the contact gate, the causal slip head, rollout training, caching.

Tiny random-initialised configs (preset `tiny`): these tests check the mechanics, not features.
"""

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.world_model.heads import SlipHead
from lerobot_feelworld.world_model.model import Frames

from helpers import tiny_config, training_batch


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return FeelWorldPolicy(tiny_config()).eval()


def _frames(policy, batch):
    with torch.no_grad():
        return policy.world.encode(batch)


def _with_tactile(frames: Frames, tactile: torch.Tensor) -> Frames:
    return Frames(visual=frames.visual, tactile=tactile, state=frames.state, contact=frames.contact)


@pytest.mark.parametrize("gate", [0.0, 1.0])
def test_gate_controls_touch_into_vision(policy, gate):
    batch = training_batch(policy.config, contact=gate)
    frames = _frames(policy, batch)
    other = _with_tactile(frames, frames.tactile + torch.randn_like(frames.tactile) * 3)
    actions = batch[F.ACTION_KEY]
    with torch.no_grad():
        a = policy.model.teacher_forcing(frames, actions)
        b = policy.model.teacher_forcing(other, actions)
    # The tactile stream itself always sees the change.
    assert not torch.allclose(a.tactile, b.tactile)
    if gate == 0.0:
        assert torch.equal(a.visual, b.visual)
    else:
        assert (a.visual - b.visual).abs().max() > 1e-4


def test_gate_is_per_frame(policy):
    """g_t = c_t: with contact only from frame 2 on, touch reaches vision only from there."""
    batch = training_batch(policy.config, contact=0.0)
    batch[F.CONTACT_KEY][:, 2:] = 1.0
    frames = _frames(policy, batch)
    other = _with_tactile(frames, frames.tactile + 5.0)
    with torch.no_grad():
        a = policy.model.teacher_forcing(frames, batch[F.ACTION_KEY])
        b = policy.model.teacher_forcing(other, batch[F.ACTION_KEY])
    assert torch.equal(a.visual[:, :2], b.visual[:, :2])
    assert (a.visual[:, 2:] - b.visual[:, 2:]).abs().max() > 1e-4


def test_no_gate_ablation_always_fuses():
    torch.manual_seed(0)
    pol = FeelWorldPolicy(tiny_config(ablation="no_gate")).eval()
    batch = training_batch(pol.config, contact=0.0)
    frames = _frames(pol, batch)
    other = _with_tactile(frames, frames.tactile + 5.0)
    with torch.no_grad():
        a = pol.model.teacher_forcing(frames, batch[F.ACTION_KEY])
        b = pol.model.teacher_forcing(other, batch[F.ACTION_KEY])
    assert (a.visual - b.visual).abs().max() > 1e-4


def test_visual_only_ablation_ignores_touch():
    torch.manual_seed(0)
    pol = FeelWorldPolicy(tiny_config(ablation="visual_only", planner_cost="visual_only")).eval()
    assert pol.tactile_encoder is None and not hasattr(pol.model, "slip_head")
    loss, terms = pol.forward(training_batch(pol.config))
    # A contact head on the visual tokens (Table II's visual-only contact-onset error), no slip.
    assert set(terms) == {"tf_vis", "tf_contact", "tf", "roll_vis", "roll_contact", "rollout"}


def test_visual_only_contact_head_reads_vision_and_leaves_the_dynamics_alone():
    """The baseline's contact head is trained through a stop-gradient: its loss changes the head
    and nothing else, so the V-JEPA 2 baseline's dynamics is trained on vision alone."""
    batch = training_batch(tiny_config(), contact=None)
    grads = {}
    for lam in (0.0, 5.0):
        torch.manual_seed(0)
        pol = FeelWorldPolicy(
            tiny_config(ablation="visual_only", planner_cost="visual_only", lambda_contact=lam)
        ).train()
        pol.forward(batch)[0].backward()
        grads[lam] = {n: p.grad.clone() for n, p in pol.model.named_parameters() if p.grad is not None}
    head = [n for n in grads[5.0] if n.startswith("contact_head.")]
    assert head and all(grads[5.0][n].abs().sum() > 0 for n in head)
    for name, g in grads[5.0].items():
        if not name.startswith("contact_head."):
            assert torch.allclose(g, grads[0.0][name], atol=1e-7), name
    vision_only = FeelWorldPolicy(
        tiny_config(
            ablation="visual_only",
            planner_cost="visual_only",
            input_features={
                k: v for k, v in tiny_config().input_features.items() if k not in (F.CONTACT_KEY, F.SLIP_KEY)
            },
        )
    )
    assert not hasattr(vision_only.model, "contact_head")  # no labels, no head


def test_no_hierarchical_has_no_contact_or_slip_heads():
    torch.manual_seed(0)
    pol = FeelWorldPolicy(tiny_config(ablation="no_hierarchical", planner_cost="visual_only"))
    assert not hasattr(pol.model, "contact_head") and not hasattr(pol.model, "slip_head")
    _, terms = pol.forward(training_batch(pol.config))
    assert "tf_tis" in terms and "tf_contact" not in terms and "tf_slip" not in terms


def test_slip_head_is_causal():
    torch.manual_seed(0)
    head = SlipHead(dim=8, kernel=3)
    x = torch.randn(2, 7, 8)
    y = head(x)
    x2 = x.clone()
    x2[:, 4:] += torch.randn(2, 3, 8)
    y2 = head(x2)
    assert torch.equal(y[:, :4], y2[:, :4])
    assert not torch.allclose(y[:, 4:], y2[:, 4:])
    # Window of K = 3: step 6 does not see step 3.
    x3 = x.clone()
    x3[:, 3] += 10.0
    assert torch.equal(head(x3)[:, 6], y[:, 6])
    # Step by step with the carried window equals one pass.
    step = torch.cat(
        [head(x[:, t : t + 1], past=x[:, max(0, t - 2) : t] if t else None) for t in range(7)], 1
    )
    assert torch.allclose(step, y, atol=1e-6)


def test_rollout_feeds_own_predictions(policy):
    """Step-2 inputs are the step-1 predictions: changing ground-truth future frames does not
    change them (it changes the rollout loss, whose targets they are)."""
    cfg = policy.config
    c = cfg.n_context
    batch = training_batch(cfg)
    changed = {k: v.clone() for k, v in batch.items()}
    for key in (F.image_key("cam_high"), F.tactile_key("left_finger")):
        changed[key][:, c:] = torch.rand_like(changed[key][:, c:]) * 7
    calls = {}

    def record(tag):
        inner = policy.model.step

        def wrapper(frames, actions, cache=None, slip_past=None, **kw):
            calls.setdefault(tag, []).append(frames)
            out = inner(frames, actions, cache, slip_past, **kw)
            calls.setdefault(tag + "_out", []).append(out)
            return out

        return wrapper

    results = {}
    for tag, b in (("orig", batch), ("changed", changed)):
        policy.model.step = record(tag)
        try:
            with torch.no_grad():
                results[tag] = policy.forward(b)[1]
        finally:
            del policy.model.step
    # Calls: teacher forcing, context prefix, then R single-frame rollout steps.
    assert len(calls["orig"]) == 2 + cfg.rollout_steps
    step1_out, step2_in = calls["orig_out"][2], calls["orig"][3]
    assert torch.equal(step2_in.visual, step1_out.visual)
    assert torch.equal(step2_in.tactile, step1_out.tactile)
    assert torch.equal(step2_in.contact, policy.model.gate_from_logits(step1_out.contact_logit))
    assert torch.equal(calls["changed"][3].visual, step2_in.visual)
    assert torch.equal(calls["changed"][3].tactile, step2_in.tactile)
    assert results["orig"]["roll_vis"] != results["changed"]["roll_vis"]


def test_context_noise_only_in_training(policy):
    batch = training_batch(policy.config)
    policy.latent_norm.fit(policy.world.raw_latents(batch), policy.sensors)  # as the first training batch does
    policy.eval()
    with torch.no_grad():
        a, b = policy.forward(batch)[1], policy.forward(batch)[1]
    assert a == b
    policy.train()
    try:
        with torch.no_grad():
            c, d = policy.forward(batch)[1], policy.forward(batch)[1]
    finally:
        policy.eval()
    assert c["rollout"] != d["rollout"]
    # Teacher forcing reads clean ground truth.
    assert c["tf"] == d["tf"] == a["tf"]


def test_cached_rollout_equals_full_recompute(policy):
    batch = training_batch(policy.config)
    frames = _frames(policy, batch)
    c = policy.config.n_context
    ctx = frames.slice(slice(0, c))
    past = batch[F.ACTION_KEY][:, : c - 1]
    plan = torch.randn(2 * 5, 6, 7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        cached = policy.model.rollout(ctx, past, plan)
        reference = policy.model.rollout_reference(ctx, past, plan)
    for name in ("visual", "tactile", "contact_logit", "slip_logit"):
        assert torch.allclose(getattr(cached, name), getattr(reference, name), atol=1e-5), name


def test_rollout_loss_uses_lambda_roll(policy):
    batch = training_batch(policy.config)
    with torch.no_grad():
        total, terms = policy.forward(batch)
    assert abs(total.item() - (terms["tf"] + 0.5 * terms["rollout"])) < 1e-5
    w = policy.loss_weights()
    tf = (
        terms["tf_vis"]
        + w["tis"] * terms["tf_tis"]
        + w["contact"] * terms["tf_contact"]
        + w["slip"] * terms["tf_slip"]
    )
    assert abs(tf - terms["tf"]) < 1e-5


def test_padded_frames_are_ignored(policy):
    batch = training_batch(policy.config)
    padded = {k: v.clone() for k, v in batch.items()}
    padded[F.STATE_KEY + F.PAD_SUFFIX][:, -1] = True
    changed = {k: v.clone() for k, v in padded.items()}
    changed[F.image_key("cam_high")][:, -1] = 0.0
    with torch.no_grad():
        a = policy.forward(padded)[1]
        b = policy.forward(changed)[1]
        c = policy.forward({**batch, F.image_key("cam_high"): changed[F.image_key("cam_high")]})[1]
    assert a == b
    assert a["tf_vis"] != c["tf_vis"]


def test_residual_heads_start_as_copy_last_and_add_their_change_to_the_frame_read():
    """`predict_residual` (config -> model): an untrained residual model copies the last frame
    at every imagined step; a trained head's output is added to the frame it read, the same in
    the cached rollout and the full recompute. The default (the paper's absolute heads) does not
    copy."""
    torch.manual_seed(0)
    pol = FeelWorldPolicy(tiny_config(predict_residual=True)).eval()
    assert pol.model.residual
    batch = training_batch(pol.config)
    frames = _frames(pol, batch)
    c = pol.config.n_context
    ctx, past = frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]
    plan = torch.randn(2 * 3, 4, 7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        pred = pol.model.rollout(ctx, past, plan)
    last = ctx.slice(slice(c - 1, c)).repeat(3)
    for k in range(4):
        torch.testing.assert_close(pred.visual[:, k], last.visual[:, 0])
        torch.testing.assert_close(pred.tactile[:, k], last.tactile[:, 0])
    with torch.no_grad():
        for head in (pol.model.visual_head, pol.model.tactile_head):
            head.bias.normal_(0, 0.1)
            head.weight.normal_(0, 0.1)
        one = pol.model.step(last, plan[:, :1])
        zo, zt = pol.model.dynamics(last.visual, last.tactile, last.state, plan[:, :1], last.contact.to(last.visual.dtype))
        cached = pol.model.rollout(ctx, past, plan)
        reference = pol.model.rollout_reference(ctx, past, plan)
    torch.testing.assert_close(one.visual, last.visual + pol.model.visual_head(zo))
    torch.testing.assert_close(one.tactile, last.tactile + pol.model.tactile_head(zt))
    for name in ("visual", "tactile", "contact_logit"):
        torch.testing.assert_close(getattr(cached, name), getattr(reference, name), atol=1e-5, rtol=1e-4)
    torch.manual_seed(0)
    absolute = FeelWorldPolicy(tiny_config()).eval()
    assert not absolute.model.residual
    with torch.no_grad():
        a = absolute.model.rollout(ctx, past, plan)
    assert (a.visual[:, 0] - last.visual[:, 0]).abs().mean() > 0.1

"""`action_conditioning`: the frame's state-and-action embedding c_t added to the input tokens
("add", the default, the goldens') or modulating every sublayer of every block (AdaLN-zero,
"adaln"; `world_model.dynamics`). The config reaches the blocks, an untrained AdaLN-zero block is
the identity, a trained one reads the action in every block (teacher forcing, rollouts, plans on
a cached context), and save / load keeps it. Tiny random-initialised models (`helpers.adaln_policy`
draws the zero-initialised modulation at random where a test needs blocks that compute)."""

from __future__ import annotations

import pytest
import torch

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.world_model.dynamics import Block

from helpers import adaln_policy, tiny_policy, training_batch


def _inputs(pol, seed=0):
    batch = training_batch(pol.config, batch=2, seed=seed)
    with torch.no_grad():
        frames = pol.world.encode(batch)
    return frames, batch[F.ACTION_KEY]


def _block_outputs(pol, frames, actions):
    """Each block's (input, output) on one teacher-forcing pass."""
    seen = []
    hooks = [
        b.register_forward_hook(lambda m, args, out: seen.append((args[:2], out)))
        for b in pol.model.dynamics.blocks
    ]
    try:
        with torch.no_grad():
            pol.model.teacher_forcing(frames, actions)
    finally:
        for h in hooks:
            h.remove()
    assert len(seen) == pol.model.depth
    return seen


def test_action_conditioning_is_validated():
    with pytest.raises(ValueError, match="action_conditioning.*'film'"):
        FeelWorldConfig(action_conditioning="film")


@pytest.mark.parametrize(
    "ablation,cost", [("full", "contact_aware"), ("no_hierarchical", "naive"), ("visual_only", "visual_only")]
)
def test_the_config_builds_zero_initialised_modulation_in_every_block(ablation, cost):
    pol = tiny_policy(ablation=ablation, planner_cost=cost, action_conditioning="adaln")
    dyn = pol.model.dynamics
    assert dyn.conditioning == "adaln" and len(dyn.blocks) == pol.config.sizes.depth >= 2
    for block in dyn.blocks:
        # shift, scale, gate of each sublayer: spatial, [Eq. 11, Eq. 12,] temporal, mlp.
        n = 5 if block.mode == "gated" else 3
        lin = block.modulation[1]
        assert lin.out_features == 3 * n * pol.config.sizes.dim
        assert not lin.weight.any() and not lin.bias.any()
    # "add" builds none: its weights (and the goldens) are those of before the option existed.
    add = tiny_policy(ablation=ablation, planner_cost=cost)
    assert add.model.dynamics.conditioning == "add"
    assert all(b.modulation is None for b in add.model.dynamics.blocks)
    assert not any("modulation" in k for k in add.state_dict())


def test_an_untrained_adaln_block_is_the_identity():
    pol = tiny_policy(action_conditioning="adaln")
    frames, actions = _inputs(pol)
    for (zo, zt), (out_o, out_t) in _block_outputs(pol, frames, actions):
        assert torch.equal(out_o, zo) and torch.equal(out_t, zt)
    # The same check fails where the blocks compute (add's blocks, or AdaLN's once trained).
    for pol in (tiny_policy(), adaln_policy()):
        (zo, _), (out_o, _) = _block_outputs(pol, *_inputs(pol))[0]
        assert not torch.allclose(out_o, zo, atol=1e-3)


def test_changing_only_the_action_changes_every_blocks_output():
    pol = adaln_policy()
    frames, actions = _inputs(pol)
    other = actions + torch.randn(actions.shape, generator=torch.Generator().manual_seed(5))
    before, after = _block_outputs(pol, frames, actions), _block_outputs(pol, frames, other)
    for k, ((_, (o1, t1)), (_, (o2, t2))) in enumerate(zip(before, after, strict=True)):
        assert (o1 - o2).abs().amax() > 1e-3, f"block {k} visual"
        assert (t1 - t2).abs().amax() > 1e-3, f"block {k} tactile"
    # Inside each block, not only through the residual stream: the same input tokens under two
    # actions' embeddings give two outputs with AdaLN; a block of "add" has no such input.
    dyn = pol.model.dynamics
    (zo, zt), _ = before[1]
    gate = frames.contact[:, :-1]
    with torch.no_grad():
        conds = [dyn.condition(torch.cat([frames.state[:, :-1], a], -1)) for a in (actions, other)]
        for k, block in enumerate(dyn.blocks):
            y1, y2 = (block(zo, zt, gate, None, 0, dyn.window, cond=c)[0] for c in conds)
            assert (y1 - y2).abs().amax() > 1e-3, f"block {k} ignores the action"
            saved = [p.clone() for p in block.modulation.parameters()]
            for p in block.modulation.parameters():
                p.zero_()
            y1, y2 = (block(zo, zt, gate, None, 0, dyn.window, cond=c)[0] for c in conds)
            for p, v in zip(block.modulation.parameters(), saved, strict=True):
                p.copy_(v)
            assert torch.equal(y1, y2)  # zeroed modulation: the check above would fail


@pytest.mark.e2e
def test_the_frames_embedding_modulates_every_block_in_training_and_planning(monkeypatch):
    """Every block's modulation reads c_t of its own frames: teacher forcing (W-1 frames), the
    rollout loss's context prefix and its imagined steps, and a plan's cached context and each
    imagined candidate step."""
    pol = adaln_policy()
    dyn = pol.model.dynamics
    conds, reads = [], {k: [] for k in range(len(dyn.blocks))}
    inner = dyn.condition.forward
    monkeypatch.setattr(dyn.condition, "forward", lambda x: conds.append(inner(x)) or conds[-1])
    for k, block in enumerate(dyn.blocks):
        block.modulation.register_forward_hook(lambda m, args, out, k=k: reads[k].append(args[0]))
    pol.train()
    pol.forward(training_batch(pol.config, batch=2))
    w, c = pol.config.window, pol.config.n_context
    # teacher forcing, the rollout's prefix (C-1 frames), then R single imagined steps
    want = [w - 1, c - 1] + [1] * pol.config.rollout_steps
    for k in reads:
        assert [x.shape[1] for x in reads[k]] == want, k
        for got, cond in zip(reads[k], conds, strict=True):
            assert got is cond  # the frame's own embedding, not a copy of another frame's
    conds.clear()
    for k in reads:
        reads[k].clear()
    pol.eval()
    frames, actions = _inputs(pol)
    pol.goal.get().visual.copy_(frames.visual[0, -1])
    pol.goal.get().tactile.copy_(frames.tactile[0, -1])
    with torch.no_grad():
        pol.plan(frames.slice(slice(0, c)), actions[:, : c - 1])
    steps = pol.config.cem_iterations * pol.config.cem_horizon
    for k in reads:
        shapes = [tuple(x.shape[:2]) for x in reads[k]]
        assert shapes[0] == (2, c - 1)  # the context, once per replan
        assert shapes[1:] == [(2 * pol.config.cem_samples, 1)] * steps, k  # every candidate step


def test_save_and_load_keep_adaln_and_its_predictions(tmp_path):
    pol = adaln_policy()
    frames, actions = _inputs(pol)
    pol.save_pretrained(tmp_path)
    loaded = FeelWorldPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.action_conditioning == "adaln"
    for a, b in zip(pol.model.dynamics.blocks, loaded.model.dynamics.blocks, strict=True):
        assert torch.equal(a.modulation[1].weight, b.modulation[1].weight)
        assert a.modulation[1].weight.any()
    with torch.no_grad():
        want = pol.model.teacher_forcing(frames, actions)
        got = loaded.model.teacher_forcing(frames, actions)
    assert torch.equal(got.visual, want.visual) and torch.equal(got.contact_logit, want.contact_logit)


def test_block_forward_without_an_embedding_is_refused_under_adaln():
    """A caller that forgets c_t must not run an unmodulated block silently."""
    block = Block(16, 2, 2.0, "visual", adaln=True)
    with pytest.raises(ValueError, match="cond"):
        block(torch.zeros(1, 2, 3, 16), None, None, None, 0, 2)


@pytest.mark.e2e
def test_cached_rollout_equals_full_recompute_under_adaln():
    """A plan's imagined steps on the cached context (keys of frames modulated by their own
    actions) equal the whole sequence recomputed at every step, on both kernel paths."""
    from lerobot_feelworld.world_model.kernels import Kernels

    pol = adaln_policy()
    frames, actions = _inputs(pol)
    c = pol.config.n_context
    ctx, past = frames.slice(slice(0, c)), actions[:, : c - 1]
    plan = torch.randn(2 * 3, pol.model.dynamics.window + 2, 7, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        reference = pol.model.rollout_reference(ctx, past, plan)
        for fast in (True, False):
            cached = pol.model.rollout(ctx, past, plan, kernels=Kernels(fast_paths=fast))
            for name in ("visual", "tactile", "contact_logit", "slip_logit"):
                got, want = getattr(cached, name), getattr(reference, name)
                assert torch.allclose(got, want, atol=1e-4), (fast, name)
        # and the plan matters: another plan, other predictions
        other = pol.model.rollout(ctx, past, plan.flip(0))
    assert not torch.allclose(other.visual, cached.visual, atol=1e-3)

"""The policy's planning wiring: where the search starts, what bounds it, what it costs, and
what it refuses. Dataset statistics have mean != 0 and std != 1 throughout, so that a value
left in the wrong units shows. Expected values are computed by hand in this file.

Tiny random-initialised configs (preset `tiny`): these tests check the mechanics, not features.
"""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_feelworld import features as F
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.planning import latent_planner
from lerobot_feelworld.planning.cem import clip_sequences
from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

from helpers import IMAGE_HW, N_POINTS, observation, tiny_config, tiny_policy, training_batch

Q_MEAN = torch.tensor([0.5, -1.0, 1.5, 0.2, -0.3, 0.1, 40.0])
Q_STD = torch.tensor([0.4, 0.6, 0.5, 0.3, 0.7, 0.9, 15.0])
A_MEAN = Q_MEAN + torch.tensor([0.1, -0.2, 0.05, 0.0, 0.1, -0.1, 5.0])
A_STD = Q_STD * 1.3
A_MIN, A_MAX = A_MEAN - 2.5 * A_STD, A_MEAN + 2.0 * A_STD


def stats(cfg) -> dict:
    out = {
        F.STATE_KEY: {"mean": Q_MEAN, "std": Q_STD, "min": Q_MEAN - 3 * Q_STD, "max": Q_MEAN + 3 * Q_STD},
        F.ACTION_KEY: {"mean": A_MEAN, "std": A_STD, "min": A_MIN, "max": A_MAX},
    }
    return out


def make(seed: int = 0, goal: bool = True, **kw):
    cfg = tiny_config(**kw)
    pol = tiny_policy(seed, stats=stats(cfg), **kw)
    batch = training_batch(cfg, batch=1, seed=seed)
    if goal:
        pol.set_goal(observation(batch, cfg.window - 1))
    return pol, batch


class CEMSpy:
    """Wraps `latent_planner.cem`: keeps its keyword arguments and every candidate batch."""

    def __init__(self, monkeypatch):
        self.kwargs, self.candidates = [], []
        inner = latent_planner.cem

        def spy(objective, **kw):
            self.kwargs.append(kw)

            def recording(cand):
                self.candidates.append(cand.clone())
                return objective(cand)

            return inner(recording, **kw)

        monkeypatch.setattr(latent_planner, "cem", spy)


def _pose_in_action_units(state_norm: torch.Tensor) -> torch.Tensor:
    """Normalised state -> the action that holds it, in normalised action units (by hand): the
    state plus the data's mean offset E[a] - E[q], a = q - Q_MEAN + A_MEAN (the imagined
    proprioception's inverse)."""
    return state_norm * Q_STD / A_STD


# Where the search starts
@pytest.mark.e2e
def test_first_iteration_samples_are_centred_on_the_current_pose(monkeypatch):
    pol, batch = make(
        cem_samples=4000, cem_elites=4, cem_iterations=1, cem_init_std=0.05, planner_action_space="joint"
    )
    spy = CEMSpy(monkeypatch)
    obs = observation(batch, 0)
    obs[F.STATE_KEY] = torch.tensor([[0.8, -1.2, 0.3, 1.1, -0.4, 0.6, -0.9]])  # normalised
    pol.select_action(obs)
    pose = _pose_in_action_units(obs[F.STATE_KEY][0])
    first = spy.candidates[0][0]  # (N, H, A)
    assert torch.allclose(spy.kwargs[0]["init_mean"][0], pose.expand(pol.config.cem_horizon, -1), atol=1e-5)
    assert torch.allclose(first.mean(dim=0), pose.expand_as(first[0]), atol=0.01)
    assert (first.mean(dim=0) - pose).abs().max() < 0.01 < pose.abs().min()  # far from the dataset mean


def test_init_mean_choices(monkeypatch):
    spy = CEMSpy(monkeypatch)
    pol, batch = make(cem_init_mean="dataset_mean", planner_action_space="joint")
    pol.select_action(observation(batch, 0))
    assert torch.equal(spy.kwargs[-1]["init_mean"], torch.zeros(1, pol.config.cem_horizon, 7))
    pol, batch = make(cem_init_mean="last_action", n_action_steps=1, planner_action_space="joint")
    obs = observation(batch, 0)
    first = pol.select_action(obs)
    assert torch.allclose(
        spy.kwargs[-1]["init_mean"][0, 0], _pose_in_action_units(obs[F.STATE_KEY][0]), atol=1e-5
    )
    pol.select_action(observation(batch, 1))  # replans: centred on the action just executed
    assert torch.equal(spy.kwargs[-1]["init_mean"][0, 0], first[0])
    with pytest.raises(ValueError, match="cem_init_mean"):
        tiny_config(cem_init_mean="nope")


# What bounds it
def test_clip_sequences_by_hand():
    cand = torch.tensor([[[[0.0], [3.0], [-3.0], [0.5]]]])  # (1, 1, 4, 1)
    out = clip_sequences(
        cand,
        low=torch.tensor([-1.0]),
        high=torch.tensor([2.0]),
        start=torch.tensor([[1.0]]),
        max_delta=torch.tensor([0.75]),
    )
    assert out.flatten().tolist() == [0.25, 1.0, 0.25, 0.5]


@pytest.mark.parametrize("space", ["joint", "tool"])
def test_samples_respect_normalised_bounds_and_the_per_step_limit(monkeypatch, space):
    delta = [0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 2.0]  # dataset units per control step
    pol, batch = make(
        action_max_delta=delta, cem_samples=64, cem_init_std=3.0, tool_init_std=3.0, tool_step_bound=20.0,
        planner_action_space=space,
    )  # fmt: skip
    spy = CEMSpy(monkeypatch)
    obs = observation(batch, 0)
    pol.select_action(obs)
    low, high = (A_MIN - A_MEAN) / A_STD, (A_MAX - A_MEAN) / A_STD
    assert torch.allclose(pol.action_bounds[0], low) and torch.allclose(pol.action_bounds[1], high)
    d = torch.tensor(delta) / A_STD
    start = _pose_in_action_units(obs[F.STATE_KEY][0]).clamp(low, high)
    for cand in spy.candidates:
        assert (cand >= low - 1e-6).all() and (cand <= high + 1e-6).all()
        steps = torch.cat([start.expand(*cand.shape[:2], 1, 7), cand], dim=2).diff(dim=2)
        assert (steps.abs() <= d + 1e-5).all()
        assert (steps.abs() > 0.99 * d).any()  # the limit binds (in tool space: a 20-unit step bound)
    # In dataset units, after the post-processor: within the dataset's range.
    _, post = make_feelworld_pre_post_processors(pol.config, dataset_stats=stats(pol.config))
    pol.reset()
    action = post(pol.select_action(obs))
    assert (action >= A_MIN - 1e-4).all() and (action <= A_MAX + 1e-4).all()


# What it costs, by an independent path
def _hand_cost(pol, pred, goal_visual, goal_tactile, w_tactile, w_slip, threshold, mode):
    d_v = (pred.visual - goal_visual).abs().mean(dim=(-1, -2))  # (B, H)
    d_t = (pred.tactile - goal_tactile).abs().mean(dim=(-1, -2))
    p_contact = 1 / (1 + torch.exp(-pred.contact_logit))
    p_slip = 1 / (1 + torch.exp(-pred.slip_logit))
    gate = torch.ones_like(d_v) if mode == "naive" else (p_contact >= threshold).float()
    return (d_v + gate * (w_tactile * d_t + w_slip * p_slip)).sum(-1), gate


@pytest.mark.parametrize("mode", ["contact_aware", "naive"])
def test_best_cost_equals_a_hand_computed_eq15_on_the_full_recompute(mode):
    pol, batch = make(planner_cost=mode, w_tactile=0.7, w_slip=2.5, cem_samples=24, cem_iterations=2)
    # Centre the contact head so that the gate is open on some steps and shut on others.
    with torch.no_grad():
        frames = pol.world.encode(batch)
        c = pol.config.n_context
        ctx, past = frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]
        probe = pol.model.rollout(
            ctx, past, torch.randn(16, 3, 7, generator=torch.Generator().manual_seed(0))
        )
        pol.model.contact_head.net[-1].bias -= probe.contact_logit.median()
        result = pol.plan(ctx, past, generator=torch.Generator().manual_seed(0))
        args = (pol.world, ctx, past, pol.goal.get(), pol.planner_settings())
        fast = latent_planner.plan(*args, generator=torch.Generator().manual_seed(5))
        slow = latent_planner.plan(*args, generator=torch.Generator().manual_seed(5), reference=True)
        ref = pol.model.rollout_reference(ctx, past, result.best)
        cost, _ = _hand_cost(pol, ref, pol.goal.get().visual, pol.goal.get().tactile, 0.7, 2.5, 0.5, mode)
        probe = pol.model.rollout(
            ctx, past, torch.randn(16, 3, 7, generator=torch.Generator().manual_seed(0))
        )
        probe_cost, gate = _hand_cost(pol, probe, pol.goal.get().visual, pol.goal.get().tactile, 0.7, 2.5, 0.5, mode)
        planner_cost, _ = pol.world.cost(probe, 1, pol.goal.get(), pol.planner_settings())
    assert result.best_cost.item() == pytest.approx(cost.item(), rel=1e-4)
    assert torch.allclose(planner_cost[0], probe_cost, rtol=1e-4)
    if mode == "contact_aware":
        assert 0 < gate.mean() < 1  # the gate does switch on this model
    assert torch.allclose(fast.best, slow.best, atol=1e-5)
    assert torch.allclose(fast.best_cost, slow.best_cost, atol=1e-4)


# LeRobot's calls
def test_predict_action_chunk_plans_from_its_batch():
    pol, _ = make(goal=False)
    batch = training_batch(pol.config, batch=2, seed=3)
    pol.set_goal(observation(training_batch(pol.config, batch=1), 4))
    chunk = pol.predict_action_chunk(observation(batch, 0))
    assert chunk.shape == (2, pol.config.n_action_steps, 7)
    pol.reset()
    other = observation(batch, 0)
    other[F.STATE_KEY] = other[F.STATE_KEY] + 1.0
    assert not torch.equal(chunk, pol.predict_action_chunk(other))


def test_set_goal_takes_what_the_preprocessor_returns():
    pol, batch = make(goal=False)
    pre, _ = make_feelworld_pre_post_processors(pol.config, dataset_stats=stats(pol.config))
    raw = {k: v[0] for k, v in observation(batch, 4).items()}
    processed = pre(raw)
    assert any(v is None for v in processed.values())  # LeRobot's `action: None` beside the observations
    pol.set_goal(processed)
    direct, _ = make(goal=False)
    direct.set_goal({k: v for k, v in observation(batch, 4).items()})
    assert torch.allclose(pol.goal.get().visual, direct.goal.get().visual, atol=1e-6)
    assert bool(pol.goal.is_set)


# What it refuses
@pytest.mark.parametrize(
    "key, index",
    [
        (F.image_key("cam_high"), (0, 1, 5, 7)),
        (F.STATE_KEY, (0, 3)),
        (F.tactile_key("right_finger"), (0, 9, 2)),
    ],
)
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_observation_is_refused_naming_key_and_index(key, index, value):
    pol, batch = make()
    obs = observation(batch, 0)
    obs[key] = obs[key].clone()
    obs[key][index] = value
    with pytest.raises(ValueError, match=rf"'{key}'.*{value}.*index \({', '.join(map(str, index))}\)"):
        pol.select_action(obs)


def test_all_non_finite_costs_are_refused():
    pol, batch = make()
    pol.goal.get().visual.fill_(float("nan"))
    with pytest.raises(ValueError, match="non-finite cost"):
        pol.select_action(observation(batch, 0))


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda o: o.update({F.tactile_key("left_finger"): torch.zeros(1, N_POINTS + 4, 3)}), "trained on"),
        (lambda o: o.update({F.image_key("cam_high"): o[F.image_key("cam_high")] * 255}), r"\[0, 1\]"),
        # The refusal names the flags that send the trained size (IMAGE_HW = 24 x 32).
        (
            lambda o: o.update({F.image_key("cam_high"): torch.rand(1, 3, 30, 30)}),
            "aspect ratio.*--env.image_height=24 --env.image_width=32.*--robot.image_height=24",
        ),
        (lambda o: o.update({F.CONTACT_KEY: torch.full((1, 1), 0.5)}), "0 or 1"),
        (lambda o: o.update({F.STATE_KEY: torch.zeros(1, 6)}), "trained on"),
    ],
)
def test_mismatched_observations_are_refused(change, match):
    pol, batch = make()
    obs = observation(batch, 0)
    change(obs)
    with pytest.raises(ValueError, match=match):
        pol.select_action(obs)


def test_images_of_another_size_with_the_same_aspect_ratio_are_resized():
    pol, batch = make()
    obs = observation(batch, 0)
    h, w = IMAGE_HW
    obs[F.image_key("cam_high")] = torch.nn.functional.interpolate(
        obs[F.image_key("cam_high")], size=(2 * h, 2 * w)
    )
    assert pol.select_action(obs).shape == (1, 7)


def test_checkpoint_with_non_finite_weights_is_refused(tmp_path):
    pol, _ = make()
    pol.save_pretrained(tmp_path)
    path = tmp_path / "model.safetensors"
    state = load_file(str(path))
    name = next(k for k in state if k.startswith("model.contact_head."))
    state[name][0] = float("nan")
    save_file(state, str(path))
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        FeelWorldPolicy.from_pretrained(tmp_path)


def test_checkpoint_with_a_flipped_bit_is_refused(tmp_path):
    """One flipped exponent bit in a weight loads silently without the digest; with it, refused."""
    import json
    import struct

    pol, _ = make()
    pol.save_pretrained(tmp_path)
    path = tmp_path / "model.safetensors"
    raw = bytearray(path.read_bytes())
    header_len = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + header_len])
    name = next(k for k in header if k.startswith("model.visual_head.weight"))
    start = 8 + header_len + header[name]["data_offsets"][0]
    raw[start + 3] ^= 0x40  # the top exponent bit of the first float32 (little-endian)
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"digest.*differs") as e:
        FeelWorldPolicy.from_pretrained(tmp_path)
    assert str(path) in str(e.value)


def test_truncated_checkpoint_names_the_file(tmp_path):
    pol, _ = make()
    pol.save_pretrained(tmp_path)
    path = tmp_path / "model.safetensors"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=str(path)):
        FeelWorldPolicy.from_pretrained(tmp_path)


def test_feelworld_plan_names_a_missing_camera(tmp_path):
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_feelworld import plan_cli

    from tiny_dataset import write_tiny_dataset

    root = write_tiny_dataset(tmp_path / "ds", episodes=1, frames=8, use_videos=False)
    inputs = dict(tiny_config().input_features)
    inputs[F.image_key("cam_right_wrist")] = PolicyFeature(FeatureType.VISUAL, (3, *IMAGE_HW))
    torch.manual_seed(0)
    FeelWorldPolicy(tiny_config(input_features=inputs)).save_pretrained(tmp_path / "ckpt")
    argv = ["--policy-path", str(tmp_path / "ckpt"), "--dataset-root", str(root), "--repo-id", "local/tiny"]
    with pytest.raises(SystemExit) as err:
        plan_cli.main([*argv, "--out", str(tmp_path / "out")])
    msg = str(err.value)
    assert "cam_right_wrist" in msg and "'cam_high', 'cam_left_wrist'" in msg and "\n" not in msg


def test_flat_tactile_storage_plans_and_sets_goals_like_points():
    """A dataset that stores clouds flat (3N,) (for lerobot-edit-dataset) gives the same plan."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = dict(tiny_config().input_features)
    for s in ("left_finger", "right_finger"):
        inputs[F.tactile_key(s)] = PolicyFeature(FeatureType.STATE, (3 * N_POINTS,))
    flat, batch = make(goal=False, input_features=inputs)
    points, _ = make(goal=False)
    goal, obs = observation(batch, 4), observation(batch, 0)
    flat_goal = {k: (v.flatten(1) if F.is_tactile_key(k) else v) for k, v in goal.items()}
    flat_obs = {k: (v.flatten(1) if F.is_tactile_key(k) else v) for k, v in obs.items()}
    points.set_goal(goal)
    flat.set_goal(flat_goal)
    assert torch.equal(points.goal.get().tactile, flat.goal.get().tactile)
    assert torch.equal(points.select_action(obs), flat.select_action(flat_obs))

"""Wiring that a plausible one-line slip would break while every other test stays green: a
gradient cut before the contact head, a hard-coded gate threshold, a CEM that forgets its best
sequence, the executed action, where the per-step bound starts, the goal's sensor order, the
flat tactile layout and the episode order of the converter.

Each test fails on the behaviour, not on the text of the code; expected values are computed by
hand in this file. Tiny random-initialised configs (preset `tiny`): mechanics, not features.
"""

from __future__ import annotations

import math
import random

import h5py
import numpy as np
import pytest
import torch

from dataset_tools.convert import ConvertConfig, convert
from dataset_tools.imeta_hdf5 import ImetaHdf5Reader
from lerobot_feelworld import features as F
from lerobot_feelworld.planning.cem import cem
from lerobot_feelworld.world_model.model import Frames

from helpers import CAMERAS, SENSORS, observation, tiny_policy, training_batch
from raw_files import write_official


def _spy_step_inputs(model) -> list[Frames]:
    """Record the frames fed to every `model.step` call (undo with `del model.step`)."""
    seen: list[Frames] = []
    inner = model.step

    def spy(frames, actions, cache=None, slip_past=None, **kw):
        seen.append(frames)
        return inner(frames, actions, cache, slip_past, **kw)

    model.step = spy
    return seen


def _context(pol, batch):
    """The first n_context frames of a training batch and the actions between them."""
    c = pol.config.n_context
    with torch.no_grad():
        frames = pol.world.encode(batch)
    return frames.slice(slice(0, c)), batch[F.ACTION_KEY][:, : c - 1]


# 1. The contact loss trains the dynamics (no stop-gradient before H_c)
@pytest.mark.parametrize("term", ["tf_contact", "roll_contact"])
def test_contact_loss_gradient_reaches_the_dynamics(term):
    pol = tiny_policy()
    cfg = pol.config
    batch = training_batch(cfg, batch=2, seed=3)
    with torch.no_grad():
        frames = pol.world.encode(batch)
    _, terms = pol.model.losses(
        frames,
        batch[F.ACTION_KEY],
        torch.ones(frames.visual.shape[:2], dtype=torch.bool),
        n_context=cfg.n_context,
        weights=pol.loss_weights(),
        slip=batch[F.SLIP_KEY][..., 0],
        noise_std=0.0,
        focal_alpha=cfg.focal_alpha,
        focal_gamma=cfg.focal_gamma,
    )
    dyn = pol.model.dynamics
    watched = {
        "tactile_in.weight": dyn.tactile_in.weight,  # the first layer the tactile tokens meet
        "blocks.0.temporal.qkv.weight": dyn.blocks[0].temporal.qkv.weight,
        f"blocks.{dyn.depth - 1}.mlp.3.weight": dyn.blocks[-1].mlp[3].weight,
    }
    head = pol.model.contact_head.net[0].weight
    *grads, head_grad = torch.autograd.grad(terms[term], [*watched.values(), head], allow_unused=True)
    assert head_grad is not None and head_grad.abs().sum() > 0  # the term trains the head itself
    dead = [n for n, g in zip(watched, grads, strict=True) if g is None or not g.abs().sum() > 0]
    assert not dead, f"{term} sends no gradient to dynamics.{dead}: the contact head reads detached features"


# 2. The gate threshold comes from the config, in the rollout and in the cost
P_CONTACT = 0.45  # every predicted contact probability, set through the head's last layer


def _policy_with_contact_prob(threshold: float):
    pol = tiny_policy(gate_threshold=threshold)
    last = pol.model.contact_head.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(math.log(P_CONTACT / (1 - P_CONTACT)))
    return pol


@pytest.mark.parametrize(("threshold", "gate"), [(0.4, 1.0), (0.6, 0.0)])
def test_imagined_gate_uses_the_configured_threshold(threshold, gate):
    """g = 1[c_hat >= gate_threshold] (Eq. 12) for every imagined frame fed back."""
    pol = _policy_with_contact_prob(threshold)
    batch = training_batch(pol.config, batch=2, contact=1.0 - gate)  # observed gates the other way
    ctx, past = _context(pol, batch)
    plan = torch.randn(2, 4, 7, generator=torch.Generator().manual_seed(0))
    seen = _spy_step_inputs(pol.model)
    try:
        with torch.no_grad():
            pred = pol.model.rollout(ctx, past, plan)
    finally:
        del pol.model.step
    assert torch.allclose(torch.sigmoid(pred.contact_logit), torch.tensor(P_CONTACT))
    imagined = seen[2:]  # [prefix, step 0 (last observed frame), steps 1.. (imagined)]
    assert len(imagined) == plan.shape[1] - 1
    for k, frame in enumerate(imagined, start=1):
        assert frame.contact.tolist() == [[gate], [gate]], (
            f"step {k}: gate {frame.contact.tolist()} for c_hat = {P_CONTACT} and "
            f"gate_threshold = {threshold}, expected {gate}"
        )


@pytest.mark.parametrize(("threshold", "gated"), [(0.4, True), (0.6, False)])
def test_planning_cost_gate_uses_the_configured_threshold(threshold, gated):
    """Eq. 15's gate counts the steps with c_hat >= gate_threshold: all or none of them here."""
    pol = _policy_with_contact_prob(threshold)
    batch = training_batch(pol.config, batch=1, seed=2)
    pol.set_goal(observation(batch, pol.config.window - 1))
    ctx, past = _context(pol, batch)
    result = pol.plan(ctx, past)
    h = pol.config.cem_horizon
    for i, it in enumerate(result.history):
        assert it["gate"].tolist() == [float(h if gated else 0)], (
            f"iteration {i}: {it['gate'].tolist()} gated steps of {h} for c_hat = {P_CONTACT} "
            f"and gate_threshold = {threshold}"
        )
        assert (it["tactile"] > 0).tolist() == [gated]


# 3. CEM returns the best sequence over all iterations
def test_cem_returns_the_best_sequence_of_all_iterations_when_a_later_one_is_worse():
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []

    def rising(cand):  # (B, N, H, A) -> (B, N): a quadratic bowl that rises by 10 per call
        cost = (cand - 0.3).pow(2).sum(dim=(-1, -2)) + 10.0 * len(seen)
        seen.append((cand.clone(), cost.clone()))
        return cost

    result = cem(
        rising,
        batch=2,
        horizon=3,
        action_dim=2,
        samples=16,
        elites=4,
        iterations=3,
        generator=torch.Generator().manual_seed(0),
    )
    assert len(seen) == 3
    cands = torch.cat([c for c, _ in seen], dim=1)  # (B, I*N, H, A)
    costs = torch.cat([c for _, c in seen], dim=1)  # (B, I*N)
    best = costs.argmin(dim=1)
    assert (best < 16).all()  # by construction the first iteration holds the best sequence
    assert (seen[-1][1].min(dim=1).values > costs.min(dim=1).values + 5).all()
    for b in range(2):
        assert result.best_cost[b].item() == pytest.approx(costs[b, best[b]].item()), (
            f"problem {b}: best cost {result.best_cost[b].item():.3f}, the lowest seen is "
            f"{costs[b, best[b]].item():.3f} (iteration 0); the last iteration's best is "
            f"{seen[-1][1][b].min().item():.3f}"
        )
        assert torch.equal(result.best[b], cands[b, best[b]]), (
            f"problem {b}: the returned sequence is not the lowest-cost one seen (iteration 0)"
        )


def _rounded(t: torch.Tensor) -> list[float]:
    return [round(v, 3) for v in t.flatten().tolist()]


# 4. The executed actions are the best sequence's first n_action_steps, then a replan
@pytest.mark.parametrize("n_action_steps", [1, 3])
def test_executed_actions_are_the_best_sequence_not_the_mean(n_action_steps):
    pol = tiny_policy(n_action_steps=n_action_steps, cem_horizon=4)
    batch = training_batch(pol.config, batch=1, seed=5)
    pol.set_goal(observation(batch, pol.config.window - 1))
    plans = []
    for t in range(n_action_steps + 1):
        action = pol.select_action(observation(batch, t))
        if not plans or pol.last_plan is not plans[-1]:
            plans.append(pol.last_plan)
        k = t % n_action_steps
        plan = plans[-1]
        assert not torch.allclose(plan.best[:, k], plan.mean[:, k], atol=1e-3)  # they can be told apart
        assert torch.equal(action, plan.best[:, k]), (
            f"call {t}: executed {_rounded(action)}, the best sequence's step {k} is "
            f"{_rounded(plan.best[:, k])}, the mean's {_rounded(plan.mean[:, k])}"
        )
    assert len(plans) == 2  # replanned exactly after n_action_steps actions


# 5. The per-step bound counts from the last executed action
def test_first_planned_step_is_within_the_bound_of_the_last_executed_action():
    delta = 0.05  # dataset units = normalised units here (no dataset statistics)
    pol = tiny_policy(action_max_delta=[delta] * 7, n_action_steps=1, cem_init_std=2.0)
    batch = training_batch(pol.config, batch=1, seed=1)
    pol.set_goal(observation(batch, pol.config.window - 1))
    obs = observation(batch, 0)
    first = pol.select_action(obs)
    # Before any action the bound counts from the state (the identity map here).
    assert (first - obs[F.STATE_KEY]).abs().max() <= delta + 1e-6
    moved = observation(batch, 1)
    moved[F.STATE_KEY] = first + 1.0  # the arm reports a pose far from the action just sent
    second = pol.select_action(moved)
    step = (second - first).abs().max().item()
    assert step <= delta + 1e-6, (
        f"the second action is {step:.3f} from the last executed one (bound {delta}); "
        f"{(second - moved[F.STATE_KEY]).abs().max().item():.3f} from the state"
    )


# 6. The goal keeps each sensor's cloud in its own row
def _distinct_clouds(n: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(7)
    base = torch.randn(n, 3, generator=g)
    return {"left_finger": base * 3.0, "right_finger": base.flip(0) * -2.0 + 1.5}


def _assert_goal_rows(pol, clouds: dict[str, torch.Tensor]):
    assert list(pol.sensors) == list(SENSORS)
    with torch.no_grad():
        want = {s: pol.tactile_encoder(clouds[s].unsqueeze(0))[0] for s in SENSORS}
    assert not torch.allclose(want["left_finger"], want["right_finger"], atol=1e-3)
    for i, s in enumerate(pol.sensors):
        assert torch.allclose(pol.goal.get().tactile[i], want[s], atol=1e-5), (
            f"goal row {i} (the predictions' {s} row) is not the encoding of the {s} goal cloud"
        )


def test_set_goal_keeps_left_and_right_clouds_apart():
    pol = tiny_policy()
    goal = observation(training_batch(pol.config, batch=1), 4)
    clouds = _distinct_clouds(goal[F.tactile_key("left_finger")].shape[1])
    for s, cloud in clouds.items():
        goal[F.tactile_key(s)] = cloud.unsqueeze(0)
    pol.set_goal(goal)
    _assert_goal_rows(pol, clouds)
    # The row order is the one the model's tactile predictions (and so Eq. 15) use.
    frames = pol.world.encode({k: v.unsqueeze(1) for k, v in goal.items()})
    assert torch.allclose(pol.goal.get().tactile, frames.tactile[0, 0], atol=1e-5)


def test_goal_from_files_and_from_the_observation_keep_left_and_right_apart(tmp_path):
    from PIL import Image

    from lerobot_feelworld.goals import goal_from_files

    pol = tiny_policy()
    batch = training_batch(pol.config, batch=1)
    clouds = _distinct_clouds(batch[F.tactile_key("left_finger")].shape[2])
    images, tactile = {}, {}
    for c in CAMERAS:
        images[F.image_key(c)] = tmp_path / f"{c}.png"
        Image.fromarray(np.full((24, 32, 3), 90, np.uint8)).save(images[F.image_key(c)])
    for s, cloud in clouds.items():
        tactile[s] = tmp_path / f"{s}.npy"
        np.save(tactile[s], cloud.numpy())
    goal = goal_from_files({F.camera_of(k): p for k, p in images.items()}, tactile)
    for s, cloud in clouds.items():
        assert torch.equal(goal[F.tactile_key(s)], cloud), f"goal_from_files put another cloud under {s}"
    pol.set_goal(goal)
    _assert_goal_rows(pol, clouds)

    # A goal carried in the first observation of an episode (the twin's --env.goal_from_expert).
    pol = tiny_policy()
    obs = observation(batch, 0)
    for c in CAMERAS:
        obs[F.GOAL_IMAGE_PREFIX + c] = obs[F.image_key(c)]
    for s, cloud in clouds.items():
        obs[F.GOAL_TACTILE_PREFIX + s] = cloud.unsqueeze(0)
    pol.select_action(obs)
    _assert_goal_rows(pol, clouds)


# 7 and 8. The converter: flat clouds interleaved, episodes in index order
N_EPISODES = 12  # episode_10 and episode_11 sort before episode_2 by name
RAW_POINTS = 16
RAW_FRAMES = 20  # at 30 Hz -> 4 kept frames at 6 fps (raw frames 0, 5, 10, 15)


def _known_points(episode: int, sensor: int, frames: int) -> np.ndarray:
    """(T, N, 3): point n of frame t has x = n, y = 100 + n, z = -(200 + n), offset by frame,
    sensor and episode, so that every stored value names its axis, point, frame and source."""
    n = np.arange(RAW_POINTS, dtype=np.float32)
    pts = np.stack([n, 100 + n, -(200 + n)], axis=-1)  # (N, 3)
    offset = 1000 * episode + 0.5 * sensor + np.arange(frames, dtype=np.float32)[:, None, None] / 8
    return (pts[None] + offset).astype(np.float32)


@pytest.fixture(scope="module")
def flat_conversion(tmp_path_factory):
    """12 hand-written recorder files (created in shuffled order), converted with
    `tactile_storage="flat"`; state and clouds carry the episode number."""
    raw = tmp_path_factory.mktemp("raw")
    order = list(range(N_EPISODES))
    random.Random(0).shuffle(order)
    for i in order:
        path = raw / f"episode_{i}.hdf5"
        write_official(path, T=RAW_FRAMES, cams=("cam_high",), h=16, w=16, tactile=True)
        with h5py.File(path, "r+") as f:
            f["observation/state"][:, 6] = f["observation/state"][:, 6] + i  # the episode number (gripper, mm)
            for si, s in enumerate(SENSORS):
                f[f"observation/tactile/{s}/points"][...] = _known_points(i, si, RAW_FRAMES)
    root = tmp_path_factory.mktemp("out") / "ds"
    convert(
        ConvertConfig(
            raw_dir=raw,
            repo_id="test/flat",
            root=root,
            use_videos=False,
            tactile_storage="flat",
            progress=False,
        )
    )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("test/flat", root=root)


def _column(ds, key) -> np.ndarray:
    return np.stack([np.asarray(x) for x in ds.hf_dataset[key]])


@pytest.mark.e2e
def test_flat_tactile_is_stored_interleaved_and_read_back_by_as_points(flat_conversion):
    ds = flat_conversion
    key = F.tactile_key("right_finger")
    assert tuple(ds.meta.features[key]["shape"]) == (3 * RAW_POINTS,)
    stored = _column(ds, key)  # (frames, 3N), as written
    episodes = _column(ds, "episode_index").reshape(-1)
    frame_index = _column(ds, "frame_index").reshape(-1)
    for row in (0, 5, len(stored) - 1):
        raw_pts = _known_points(int(episodes[row]), 1, RAW_FRAMES)[5 * int(frame_index[row])]  # (N, 3)
        n = 7
        got = stored[row, 3 * n : 3 * n + 3].tolist()
        assert got == raw_pts[n].tolist(), (
            f"row {row}: values 3n..3n+2 of point n={n} are {got}, expected its x, y, z {raw_pts[n].tolist()}"
        )
        # x0, y0, z0, x1, ... by hand
        hand = [raw_pts[p, axis] for p in range(RAW_POINTS) for axis in range(3)]
        np.testing.assert_array_equal(stored[row], np.array(hand, np.float32))
        np.testing.assert_array_equal(F.as_points(stored[row], RAW_POINTS), raw_pts)
        as_torch = F.as_points(torch.from_numpy(stored[row : row + 1]), RAW_POINTS)
        assert torch.equal(as_torch, torch.from_numpy(raw_pts).unsqueeze(0))


def test_as_points_reads_x0_y0_z0_x1_by_hand():
    flat = torch.arange(12.0).view(1, 12)  # (B, 3N) with N = 4
    assert F.as_points(flat, 4).tolist() == [[[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]]
    assert F.as_points(np.arange(6.0), 2).tolist() == [[0, 1, 2], [3, 4, 5]]


def test_episodes_are_listed_in_index_order_not_name_order(tmp_path):
    for i in random.Random(1).sample(range(N_EPISODES), N_EPISODES):
        (tmp_path / f"episode_{i}.hdf5").touch()
    names = [p.name for p in ImetaHdf5Reader().list_episodes(tmp_path)]
    assert names == [f"episode_{i}.hdf5" for i in range(N_EPISODES)], f"listed in the order {names}"


def test_converted_episode_i_comes_from_episode_i(flat_conversion):
    ds = flat_conversion
    assert ds.num_episodes == N_EPISODES
    state = _column(ds, F.STATE_KEY)
    episodes = _column(ds, "episode_index").reshape(-1)
    source = np.floor(state[:, 6]).astype(int)  # the episode number written into the gripper column
    for e in range(N_EPISODES):
        assert set(source[episodes == e].tolist()) == {e}, (
            f"dataset episode {e} holds frames of {sorted(set(source[episodes == e].tolist()))}"
        )

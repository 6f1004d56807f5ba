"""LeRobot contract: discovery, config, processors, save / load, latents, select_action."""

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_feelworld import features as F
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.modeling_feelworld import FeelWorldPolicy
from lerobot_feelworld.processor_feelworld import make_feelworld_pre_post_processors

from helpers import observation, tiny_config, tiny_policy, training_batch


def test_factory_finds_the_plugin():
    from lerobot.policies.factory import get_policy_class, make_policy_config

    import lerobot_policy_feelworld  # noqa: F401  (what LeRobot imports by distribution name)

    assert get_policy_class("feelworld") is FeelWorldPolicy
    assert isinstance(make_policy_config("feelworld"), FeelWorldConfig)


def test_distribution_name_is_discoverable():
    from importlib.metadata import distribution

    name = distribution("lerobot_policy_feelworld").metadata["Name"]
    assert name.startswith("lerobot_policy_")  # LeRobot imports exactly this name
    __import__(name)


def test_paper_defaults():
    c = FeelWorldConfig()
    assert (c.lambda_tactile, c.lambda_contact, c.lambda_slip, c.lambda_rollout) == (0.3, 0.03, 0.03, 0.5)
    assert (c.rollout_steps, c.context_noise_std, c.n_context) == (4, 0.007, 9)
    assert (c.focal_alpha, c.focal_gamma, c.slip_kernel, c.gate_threshold) == (0.95, 2.0, 3, 0.5)
    assert (c.cem_samples, c.cem_horizon, c.cem_elites, c.cem_iterations, c.n_action_steps) == (
        400,
        6,
        8,
        8,
        2,
    )
    assert c.observation_delta_indices == list(range(-8, 5))
    assert c.action_delta_indices == list(range(-8, 4))


def test_presets_and_ablations():
    assert FeelWorldConfig(preset="base").sizes.vision_encoder == "facebook/vjepa2-vitl-fpc64-256"
    assert FeelWorldConfig(preset="tiny").sizes.vision_encoder is None
    assert FeelWorldConfig(preset="small").sizes.dim > FeelWorldConfig(preset="tiny").sizes.dim
    assert FeelWorldConfig(preset="tiny", dim=48, heads=4).sizes.dim == 48
    switches = {
        a: (c.use_tactile, c.use_hierarchical, c.use_gate)
        for a in ("full", "no_gate", "no_hierarchical", "visual_only")
        for c in [FeelWorldConfig(ablation=a, planner_cost="visual_only")]
    }
    assert switches == {
        "full": (True, True, True),
        "no_gate": (True, True, False),
        "no_hierarchical": (True, False, False),
        "visual_only": (False, False, False),
    }


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"preset": "huge"}, "preset"),
        ({"ablation": "nope"}, "ablation"),
        ({"cem_elites": 500}, "cem_elites"),
        ({"n_action_steps": 7}, "n_action_steps"),
        ({"ablation": "visual_only"}, "contact_aware"),
        ({"gate_threshold": 1.5}, "gate_threshold"),
    ],
)
def test_bad_config_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FeelWorldConfig(**kwargs)


def test_missing_tactile_is_refused_unless_visual_only():
    cfg = tiny_config()
    inputs = {k: v for k, v in cfg.input_features.items() if not F.is_tactile_key(k)}
    with pytest.raises(ValueError, match="visual_only"):
        tiny_config(input_features=inputs).validate_features()
    tiny_config(input_features=inputs, ablation="visual_only", planner_cost="visual_only").validate_features()


def _stats(cfg):
    stats = {}
    for key, ft in cfg.input_features.items():
        if ft.type.name == "VISUAL":
            continue
        shape = ft.shape[-1:]
        stats[key] = {"mean": torch.full(shape, 3.0), "std": torch.full(shape, 2.0)}
    stats[F.ACTION_KEY] = {
        "mean": torch.zeros(7),
        "std": torch.ones(7),
        "min": -torch.ones(7) * 0.5,
        "max": torch.ones(7) * 0.25,
    }
    return stats


def test_processor_normalises_state_only():
    cfg = tiny_config()
    pre, _ = make_feelworld_pre_post_processors(cfg, dataset_stats=_stats(cfg))
    batch = observation(training_batch(cfg, batch=1), 0)
    batch = {k: v[0] for k, v in batch.items()}
    batch[F.CONTACT_KEY] = torch.ones(1)
    out = pre(batch)
    assert torch.allclose(out[F.STATE_KEY][0], (batch[F.STATE_KEY] - 3.0) / 2.0)
    for key in (F.CONTACT_KEY, F.SLIP_KEY, F.tactile_key("left_finger")):
        assert torch.equal(out[key][0], batch[key]), key  # batch axis added, values untouched


def test_feelworld_steps_keep_the_pipeline_features():
    """The FeelWorld observation steps bring tensors into the contract's form, which the policy's
    features already describe: the features the pipeline reports pass through them unchanged."""
    from lerobot.configs.types import PipelineFeatureType

    cfg = tiny_config()
    pre, _ = make_feelworld_pre_post_processors(cfg, dataset_stats=_stats(cfg))
    feats = {
        PipelineFeatureType.OBSERVATION: dict(cfg.input_features),
        PipelineFeatureType.ACTION: dict(cfg.output_features),
    }
    steps = [s for s in pre.steps if type(s).__name__.startswith("FeelWorld")]
    assert len(steps) == 3
    for step in steps:
        assert step.transform_features(feats) == feats, type(step).__name__


@pytest.mark.parametrize("label_shape", [(), (1,)])
def test_processed_single_observation_drives_select_action(tmp_path, label_shape):
    """A raw single observation (no batch axis; LeRobot datasets give (1,) labels as 0-d
    tensors) through the saved preprocessor to an action."""
    cfg = tiny_config()
    stats = _stats(cfg)
    pre, post = make_feelworld_pre_post_processors(cfg, dataset_stats=stats)
    pre.save_pretrained(tmp_path)
    from lerobot.processor import PolicyProcessorPipeline

    pre = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    torch.manual_seed(0)
    pol = FeelWorldPolicy(cfg, dataset_stats=stats).eval()
    batch = training_batch(cfg, batch=1)
    pol.set_goal({k: v for k, v in observation(batch, 4).items()})
    raw = {k: v[0] for k, v in observation(batch, 0).items()}
    for key in (F.CONTACT_KEY, F.SLIP_KEY):
        raw[key] = raw[key].reshape(label_shape)
    action = post(pol.select_action(pre(raw)))
    assert action.shape == (1, 7)
    assert (action >= stats[F.ACTION_KEY]["min"] - 1e-5).all() and (
        action <= stats[F.ACTION_KEY]["max"] + 1e-5
    ).all()


def _policy(**kw):
    return tiny_policy(stats=_stats(tiny_config(**kw)), **kw)


def test_save_load_bit_identical(tmp_path):
    pol = _policy()
    batch = training_batch(pol.config)
    pol.set_goal({k: v[:1] for k, v in observation(batch, 4).items()})
    pol.save_pretrained(tmp_path)
    loaded = FeelWorldPolicy.from_pretrained(tmp_path).eval()
    with torch.no_grad():
        a, b = pol.forward(batch), loaded.forward(batch)
    assert torch.equal(a[0], b[0]) and a[1] == b[1]
    for name, t in pol.state_dict().items():
        assert torch.equal(t, loaded.state_dict()[name]), name
    assert bool(loaded.goal.is_set) and torch.equal(loaded.goal.get().visual, pol.goal.get().visual)
    # The planner gives the same action too.
    pol.reset()
    loaded.reset()
    obs = observation(batch, 0)
    assert torch.equal(pol.select_action(obs), loaded.select_action(obs))


def test_checkpoint_with_missing_or_extra_weights_is_refused(tmp_path):
    pol = _policy()
    pol.save_pretrained(tmp_path)
    path = tmp_path / "model.safetensors"
    state = load_file(str(path))
    dropped = sorted(state)[3]
    broken = {k: v for k, v in state.items() if k != dropped}
    broken["model.extra.weight"] = torch.zeros(2)
    save_file(broken, str(path))
    with pytest.raises(ValueError) as err:
        FeelWorldPolicy.from_pretrained(tmp_path)
    assert dropped in str(err.value) and "model.extra.weight" in str(err.value)


def test_external_encoder_weights_are_not_copied(tmp_path):
    """A tactile encoder loaded from its own safetensors file is not duplicated in the
    checkpoint, and loads again from that file."""
    from lerobot_feelworld.world_model.encoders import TactileEncoder

    enc = TactileEncoder(latent_dim=16, hidden=32, seed=5)
    weights = tmp_path / "tactile.safetensors"
    save_file({k: v.contiguous() for k, v in enc.state_dict().items()}, str(weights))
    pol = _policy(tactile_encoder=str(weights))
    assert torch.equal(pol.tactile_encoder.proj.weight, enc.proj.weight)
    pol.save_pretrained(tmp_path / "ckpt")
    keys = load_file(str(tmp_path / "ckpt" / "model.safetensors")).keys()
    assert not any(k.startswith("tactile_encoder.") for k in keys)
    assert any(k.startswith("vision_encoder.") for k in keys)  # random-initialised: kept
    loaded = FeelWorldPolicy.from_pretrained(tmp_path / "ckpt")
    assert torch.equal(loaded.tactile_encoder.proj.weight, enc.proj.weight)


def test_bad_tactile_weights_name_the_keys(tmp_path):
    from lerobot_feelworld.world_model.encoders import TactileEncoder

    path = tmp_path / "bad.safetensors"
    save_file({"proj.weight": torch.zeros(16, 32)}, str(path))
    with pytest.raises(ValueError, match="point_mlp"):
        TactileEncoder(latent_dim=16, hidden=32, weights=path)


def test_flat_clouds_are_encoded_by_a_checkpoint_that_knows_no_point_count():
    """A checkpoint trained on a latent cache has no point-cloud input features: a goal taken from
    the recorded dataset (clouds stored flat, point-major) is still encoded, N from the width."""
    pol = _policy()
    batch = training_batch(pol.config)
    world = pol.world
    key = F.tactile_key(pol.sensors[0])
    clouds = batch[key]  # (B, T, N, 3)
    flat = {**batch, key: clouds.flatten(-2)}
    want = world.raw_latents(batch)
    world.tactile_points.clear()  # what a latent-trained checkpoint's world knows
    got = world.raw_latents(flat)
    lkey = F.tactile_latent_key(pol.sensors[0])
    assert torch.allclose(got[lkey], want[lkey], atol=1e-6)
    with pytest.raises(ValueError, match="flat"):
        world.raw_latents({**batch, key: clouds.flatten(-2)[..., :-1]})


def test_precomputed_latents_give_the_same_loss():
    pol = _policy()
    batch = training_batch(pol.config)
    with torch.no_grad():
        latents = pol.world.encode_latents(batch)
    from_latents = {
        k: v for k, v in batch.items() if not (k.startswith(F.IMAGE_PREFIX) or F.is_tactile_key(k))
    }
    from_latents.update(latents)
    with torch.no_grad():
        a, b = pol.forward(batch), pol.forward(from_latents)
    assert torch.allclose(a[0], b[0], atol=1e-6)
    assert latents[F.VISUAL_LATENT_KEY].shape == (2, pol.config.window, 8, 32)


def test_latent_cache_from_another_encoder_is_refused(tmp_path):
    pol = _policy()
    meta = tmp_path / "meta"
    meta.mkdir()
    fp = pol.world.fingerprint()
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    pol.check_latent_cache(tmp_path)  # same encoders: accepted
    fp["visual"] = {**fp["visual"], "weights_sha256_16": "0" * 16}
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    with pytest.raises(ValueError, match="visual"):
        pol.check_latent_cache(tmp_path)


def test_latent_cache_made_from_a_moved_encoder_file_is_accepted(tmp_path):
    """The weights' hash identifies an encoder, not the path it was loaded from: a cache made
    from the same tactile weights at another path (a copied run folder) is accepted."""
    pol = _policy()
    meta = tmp_path / "meta"
    meta.mkdir()
    fp = pol.world.fingerprint()
    fp["tactile"] = {**fp["tactile"], "source": "/elsewhere/tactile_encoder.safetensors"}
    fp["visual"] = {**fp["visual"], "source": "/elsewhere/vjepa2"}
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    pol.check_latent_cache(tmp_path)
    fp["tactile"] = {**fp["tactile"], "latent_dim": fp["tactile"]["latent_dim"] + 1}
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    with pytest.raises(ValueError, match="tactile"):
        pol.check_latent_cache(tmp_path)


def test_latent_cache_tactile_parts_do_not_concern_a_vision_only_policy(tmp_path):
    full = _policy()
    meta = tmp_path / "meta"
    meta.mkdir()
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": full.world.fingerprint()}))
    vis = _policy(ablation="visual_only", planner_cost="visual_only")
    assert vis.world.fingerprint()["tactile"] is None
    vis.check_latent_cache(tmp_path)  # same visual encoder and cameras: accepted
    fp = full.world.fingerprint()
    fp["cameras"] = fp["cameras"][::-1]
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    with pytest.raises(ValueError, match="cameras"):
        vis.check_latent_cache(tmp_path)
    fp = full.world.fingerprint()
    fp["tactile"] = {**fp["tactile"], "weights_sha256_16": "0" * 16}
    (meta / "feelworld_latents.json").write_text(json.dumps({"encoders": fp}))
    with pytest.raises(ValueError, match="tactile"):
        full.check_latent_cache(tmp_path)  # the tactile policy still refuses another tactile encoder


def test_select_action_replans_every_n_action_steps():
    pol = _policy(n_action_steps=2)
    batch = training_batch(pol.config)
    pol.set_goal({k: v[:1] for k, v in observation(batch, 4).items()})
    plans = []
    original = pol.plan

    def counting(*a, **k):
        plans.append(1)
        return original(*a, **k)

    pol.plan = counting
    actions = [pol.select_action(observation(batch, t)) for t in range(5)]
    assert len(plans) == 3  # calls 0, 2, 4
    for a in actions:
        assert a.shape == (2, 7)
        low, high = pol.action_bounds
        assert (a >= low - 1e-6).all() and (a <= high + 1e-6).all()
    pol.reset()
    assert len(pol._action_queue) == 0 and len(pol.history) == 0


def test_select_action_needs_a_goal():
    pol = _policy()
    with pytest.raises(RuntimeError, match="set_goal"):
        pol.select_action(observation(training_batch(pol.config), 0))


def test_vision_encoder_from_a_local_checkpoint(tmp_path):
    """`--policy.vision_encoder=PATH` loads V-JEPA 2 with transformers (a tiny random model
    saved here stands in for a downloaded one); its weights are not copied into the policy
    checkpoint and load from the source again."""
    from transformers import VJEPA2Config, VJEPA2Model

    from lerobot_feelworld.presets import PRESETS

    src = tmp_path / "vjepa2_tiny"
    torch.manual_seed(7)
    VJEPA2Model(VJEPA2Config(**{**PRESETS["tiny"]["vision_encoder_arch"], "crop_size": 32})).save_pretrained(
        src
    )
    pol = _policy(vision_encoder=str(src))
    assert pol.vision_encoder.fingerprint()["source"] == str(src)
    ref = VJEPA2Model.from_pretrained(src).encoder
    name, weight = next(iter(ref.state_dict().items()))
    assert torch.equal(pol.vision_encoder.backbone.state_dict()[name], weight)
    pol.save_pretrained(tmp_path / "ckpt")
    keys = load_file(str(tmp_path / "ckpt" / "model.safetensors")).keys()
    assert not any(k.startswith("vision_encoder.") for k in keys)
    loaded = FeelWorldPolicy.from_pretrained(tmp_path / "ckpt").eval()
    batch = training_batch(pol.config)
    with torch.no_grad():
        assert torch.equal(pol.forward(batch)[0], loaded.forward(batch)[0])


def test_configured_action_limits_apply_after_loading(tmp_path):
    """Limits given as flags at inference (dataset units) bound the plan, also on a loaded
    checkpoint whose stored bounds are the dataset's min / max."""
    from dataclasses import replace

    pol = _policy()
    pol.save_pretrained(tmp_path)
    loaded = FeelWorldPolicy.from_pretrained(tmp_path)
    low, high = loaded.action_bounds  # dataset min / max (-0.5, 0.25), mean 0, std 1
    assert torch.allclose(low, torch.full((7,), -0.5)) and torch.allclose(high, torch.full((7,), 0.25))
    loaded.config = replace(loaded.config, action_low=[-0.1] * 7, action_high=[0.05] * 7)
    batch = training_batch(loaded.config)
    loaded.set_goal({k: v[:1] for k, v in observation(batch, 4).items()})
    a = loaded.select_action(observation(batch, 0))
    assert (a >= -0.1 - 1e-6).all() and (a <= 0.05 + 1e-6).all()
    assert (a.min() < -0.09) or (a.max() > 0.04)  # the limits bind
    loaded.config = replace(loaded.config, action_low=[0.0], action_high=[1.0])
    with pytest.raises(ValueError, match="7 values"):
        loaded.action_bounds  # noqa: B018

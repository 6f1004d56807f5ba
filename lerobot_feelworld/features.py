"""The FeelWorld data contract: every feature key, shape and dtype, in one place.

The converter (`dataset_tools`), the recorder and the policy all read the contract from
here. Units and frames of reference are documented in CARD.md.

| key                            | dtype / shape     | meaning                                       |
| ------------------------------ | ----------------- | --------------------------------------------- |
| observation.images.<camera>    | video (H, W, 3)   | one RGB stream per camera                     |
| observation.state              | float32 (7,)      | 6 joint positions (rad) + gripper (mm)        |
|                                | float32 (14,)     | two arms: the right arm's 7, then the left's  |
| action                         | float32 (7,)      | the 7-D command, same layout as the state     |
| observation.tactile.<sensor>   | float32 (N, 3)    | tactile point cloud in the sensor frame (mm)  |
|                                | or (3N,)          | flat storage form (`as_points` reshapes it)   |
| observation.contact            | float32 (1,)      | 1.0 when the sensor API reports contact       |
| observation.slip               | float32 (1,)      | 1.0 when the sensor API reports slip          |

Precomputed encoder latents (written by `feelworld-cache-latents`, read by the policy in place
of the frozen encoders):

| key                                   | dtype / shape          | meaning                        |
| ------------------------------------- | ---------------------- | ------------------------------ |
| observation.latent.visual             | float32 (S, D_v)       | pooled V-JEPA 2 tokens, all    |
|                                       |                        | cameras concatenated (S = V*P) |
| observation.latent.tactile.<sensor>   | float32 (d_tau,)       | tactile encoder output h_t     |
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

OBS_PREFIX = "observation."
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
TACTILE_PREFIX = "observation.tactile."
CONTACT_KEY = "observation.contact"
SLIP_KEY = "observation.slip"
VISUAL_LATENT_KEY = "observation.latent.visual"
TACTILE_LATENT_PREFIX = "observation.latent.tactile."
PAD_SUFFIX = "_is_pad"

# Imeta-Y1 camera names in the official recorder.
IMETA_CAMERAS: tuple[str, ...] = ("cam_high", "cam_left_wrist", "cam_right_wrist")
DEFAULT_TACTILE_SENSORS: tuple[str, ...] = ("left_finger", "right_finger")

STATE_DIM = 7
ACTION_DIM = 7
# Names end in ".pos" so that LeRobot's robot-side tooling accepts them as float features.
JOINT_NAMES: tuple[str, ...] = (
    "joint_1.pos",
    "joint_2.pos",
    "joint_3.pos",
    "joint_4.pos",
    "joint_5.pos",
    "joint_6.pos",
    "gripper.pos",
)

# Two-arm recordings (the recorder's `two_master_slave` configuration): 14-D state and action,
# the right arm's 7 values, then the left arm's 7.
TWO_ARM_STATE_DIM = 2 * STATE_DIM
TWO_ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"right_{n}" for n in JOINT_NAMES) + tuple(
    f"left_{n}" for n in JOINT_NAMES
)


def joint_names(dim: int) -> list[str]:
    """Per-value names of a state or action of width `dim`: one arm (7) or two arms (14)."""
    if dim == STATE_DIM:
        return list(JOINT_NAMES)
    if dim == TWO_ARM_STATE_DIM:
        return list(TWO_ARM_JOINT_NAMES)
    raise ValueError(
        f"state width must be {STATE_DIM} (one arm) or {TWO_ARM_STATE_DIM} (two arms), got {dim}"
    )


# Imeta-Y1 command limits in the state / action layout (joints 1-6 in rad, gripper opening in
# mm), from the vendor URDF `y1_with_gripper_0912` and the 0-80 mm gripper stroke. The MuJoCo
# twin, the robot's safety module and the planner's clipping all read these.
IMETA_Y1_ACTION_LOW: tuple[float, ...] = (-3.0, -3.5, -0.2, -2.5, -2.0, -3.0, 0.0)
IMETA_Y1_ACTION_HIGH: tuple[float, ...] = (3.0, 0.2, 4.1, 1.7, 2.0, 3.0, 80.0)
# Largest change of the command per control step at 6 fps (1/6 s), same layout and units:
# 0.25 rad per step is 1.5 rad/s per joint, 16 mm per step is 96 mm/s of gripper travel. The
# planner (`FeelWorldConfig.action_max_delta`), the twin and the robot apply the same bound, so
# that what is executed equals what was planned.
IMETA_Y1_MAX_STEP_DELTA: tuple[float, ...] = (0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 16.0)


def robot_step_bound(action_dim: int) -> tuple[float, ...] | None:
    """`IMETA_Y1_MAX_STEP_DELTA` for an action of `action_dim` values (per arm of a two-arm
    action), None for any other width."""
    n = len(IMETA_Y1_MAX_STEP_DELTA)
    return IMETA_Y1_MAX_STEP_DELTA * (action_dim // n) if action_dim and action_dim % n == 0 else None


# Floor of every normalisation std of the state and the action, as a fraction of the joint's (or
# the gripper's) range: a joint the demonstrations never move (joint 5: std 4e-6 rad) would
# otherwise put any other command tens of sigma away (LeRobot divides by std + 1e-8).
STD_FLOOR_FRACTION = 1e-3


def std_floor(dim: int) -> tuple[float, ...] | None:
    """The std floor (dim,) of an Imeta-Y1 state / action of `dim` values (one arm or two), None
    for any other width."""
    if dim % STATE_DIM:
        return None
    span = [
        STD_FLOOR_FRACTION * (hi - lo)
        for lo, hi in zip(IMETA_Y1_ACTION_LOW, IMETA_Y1_ACTION_HIGH, strict=True)
    ]
    return tuple(span * (dim // STATE_DIM))


def floor_stats(stats: Mapping | None) -> dict | None:
    """Dataset statistics with the std of the state and the action floored at `std_floor` (the
    policy and its pre-processor normalise with the same floored values); others unchanged."""
    if stats is None:
        return None
    out = dict(stats)
    for key in (STATE_KEY, ACTION_KEY):
        entry = stats.get(key)
        if not isinstance(entry, Mapping) or entry.get("std") is None:
            continue
        std = entry["std"]
        import numpy as np
        import torch

        as_tensor = isinstance(std, torch.Tensor)
        value = np.asarray(std.detach().cpu() if as_tensor else std, dtype=np.float64)
        floor = std_floor(value.shape[-1]) if value.ndim else None
        if floor is None:
            continue
        floored = np.maximum(value, np.asarray(floor))
        out[key] = {
            **entry,
            "std": torch.as_tensor(floored, dtype=std.dtype) if as_tensor else floored.astype(value.dtype),
        }
    return out


# Label keys: binary flags that must never be mean/std normalised like a state.
LABEL_KEYS: tuple[str, ...] = (CONTACT_KEY, SLIP_KEY)


# A per-episode planning goal carried in the observation (the twin's `--env.goal_from_expert`):
# images float32 (3, H, W) in [0, 1], tactile clouds float32 (N, 3) in mm, as the policy sees them.
GOAL_IMAGE_PREFIX = "observation.goal_image."
GOAL_TACTILE_PREFIX = "observation.goal_tactile."


def image_key(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}"


def tactile_key(sensor: str) -> str:
    return f"{TACTILE_PREFIX}{sensor}"


def tactile_latent_key(sensor: str) -> str:
    return f"{TACTILE_LATENT_PREFIX}{sensor}"


def camera_of(key: str) -> str:
    if not key.startswith(IMAGE_PREFIX):
        raise ValueError(f"'{key}' is not an image key (expected prefix '{IMAGE_PREFIX}')")
    return key[len(IMAGE_PREFIX) :]


def sensor_of(key: str) -> str:
    for prefix in (TACTILE_PREFIX, TACTILE_LATENT_PREFIX):
        if key.startswith(prefix):
            return key[len(prefix) :]
    raise ValueError(f"'{key}' is not a tactile key (expected prefix '{TACTILE_PREFIX}')")


def is_tactile_key(key: str) -> bool:
    return key.startswith(TACTILE_PREFIX)


def is_latent_key(key: str) -> bool:
    return key == VISUAL_LATENT_KEY or key.startswith(TACTILE_LATENT_PREFIX)


def is_normalised_key(key: str) -> bool:
    """Whether a feature takes mean/std normalisation: only the state and the action do.

    Images are normalised by the visual encoder itself, tactile point clouds are fed in
    millimetres to the tactile encoder, latents are already in encoder space and the contact
    and slip labels are binary targets.
    """
    return key in (STATE_KEY, ACTION_KEY)


# Storage forms of a tactile point cloud in a LeRobot dataset. "points" stores (N, 3) (an
# Array2D column in parquet). "flat" stores (3 N,) = x0, y0, z0, x1, ... with the (N, 3) shape
# kept in the feature's names; LeRobot's `lerobot-edit-dataset` (delete_episodes, split, merge)
# fails on Array2D columns (pandas cannot concatenate the `datasets` extension dtype) and
# works on the flat form. Readers turn either back into (..., N, 3) with `as_points`:
#     points = features.as_points(item["observation.tactile.left_finger"], n_points)
TACTILE_STORAGES: tuple[str, ...] = ("points", "flat")
# What the writers (`feelworld-convert`, `feelworld-record`) store unless told otherwise: the flat
# form, so that every stock dataset tool works on their output. `build_features` keeps "points".
DEFAULT_TACTILE_STORAGE = "flat"
TACTILE_POINTS_NAME = "points_xyz_mm"  # names key holding [N, 3] in the flat form


def tactile_feature(n_points: int, storage: str = "points") -> dict:
    """The dataset feature of one tactile sensor's cloud of `n_points` points (see TACTILE_STORAGES)."""
    n = int(n_points)
    if storage == "points":
        return {"dtype": "float32", "shape": (n, 3), "names": ["points", "xyz_mm"]}
    if storage == "flat":
        return {"dtype": "float32", "shape": (3 * n,), "names": {TACTILE_POINTS_NAME: [n, 3]}}
    raise ValueError(f"tactile storage must be one of {TACTILE_STORAGES}, got '{storage}'")


def tactile_points_of(feature: Mapping) -> int:
    """N, the number of points, of a tactile feature in either storage form."""
    shape = tuple(feature["shape"])
    if len(shape) == 2 and shape[1] == 3:
        return int(shape[0])
    names = feature.get("names")
    if len(shape) == 1 and isinstance(names, Mapping) and TACTILE_POINTS_NAME in names:
        return int(names[TACTILE_POINTS_NAME][0])
    if len(shape) == 1 and shape[0] % 3 == 0:
        return shape[0] // 3
    raise ValueError(f"tactile feature: expected shape (N, 3) or (3N,), found {shape}")


def is_flat_tactile(feature: Mapping) -> bool:
    return len(tuple(feature["shape"])) == 1


def as_points(x, n_points: int):
    """(..., 3 N) -> (..., N, 3) for a flat tactile value (tensor or array); (..., N, 3) unchanged."""
    n = int(n_points)
    shape = tuple(x.shape)
    if len(shape) >= 2 and shape[-2:] == (n, 3):
        return x
    if not shape or shape[-1] != 3 * n:
        raise ValueError(f"tactile value: expected shape (..., {n}, 3) or (..., {3 * n}), found {shape}")
    return x.reshape(*shape[:-1], n, 3)


def build_features(
    cameras: Mapping[str, tuple[int, int]],
    tactile_sensors: Mapping[str, int],
    *,
    use_videos: bool = True,
    state_dim: int = STATE_DIM,
    tactile_storage: str = "points",
) -> dict[str, dict]:
    """Feature schema for `LeRobotDataset.create`.

    Args:
        cameras: camera name -> (height, width) in pixels.
        tactile_sensors: sensor name -> number of points N of its point cloud. Empty for a
            vision-only dataset (then contact and slip are left out too).
        use_videos: store cameras as video (True) or as PNG images.
        state_dim: width of state and action: 7 (one arm) or 14 (two arms, see `joint_names`).
        tactile_storage: "points" (N, 3) or "flat" (3N,), see `TACTILE_STORAGES`.
    """
    features: dict[str, dict] = {}
    for cam, (h, w) in cameras.items():
        features[image_key(cam)] = {
            "dtype": "video" if use_videos else "image",
            "shape": (int(h), int(w), 3),
            "names": ["height", "width", "channels"],
        }
    names = joint_names(state_dim)
    features[STATE_KEY] = {"dtype": "float32", "shape": (state_dim,), "names": names}
    features[ACTION_KEY] = {"dtype": "float32", "shape": (state_dim,), "names": list(names)}
    for sensor, n_points in tactile_sensors.items():
        features[tactile_key(sensor)] = tactile_feature(n_points, tactile_storage)
    if tactile_sensors:
        features[CONTACT_KEY] = {"dtype": "float32", "shape": (1,), "names": ["contact"]}
        features[SLIP_KEY] = {"dtype": "float32", "shape": (1,), "names": ["slip"]}
    return features


def policy_features(
    cameras: Mapping[str, tuple[int, int]],
    tactile_sensors: Mapping[str, int],
    *,
    state_dim: int = STATE_DIM,
) -> tuple[dict, dict]:
    """The policy's (input_features, output_features) for a dataset in this contract, as
    LeRobot's `make_policy` derives them from the dataset: LeRobot `PolicyFeature`s, images as
    (3, H, W), every other observation as STATE. For tests, benchmarks and tools that build a
    policy without a dataset at hand."""
    from lerobot.configs.types import FeatureType, PolicyFeature  # heavy: only when called

    inputs = {
        image_key(c): PolicyFeature(FeatureType.VISUAL, (3, int(h), int(w))) for c, (h, w) in cameras.items()
    }
    inputs[STATE_KEY] = PolicyFeature(FeatureType.STATE, (state_dim,))
    for sensor, n_points in tactile_sensors.items():
        inputs[tactile_key(sensor)] = PolicyFeature(FeatureType.STATE, (int(n_points), 3))
    if tactile_sensors:
        for key in LABEL_KEYS:
            inputs[key] = PolicyFeature(FeatureType.STATE, (1,))
    return inputs, {ACTION_KEY: PolicyFeature(FeatureType.ACTION, (state_dim,))}


# The folded layout. Stock `lerobot-record` / `lerobot-rollout` keep only camera tuples and scalar
# floats of a robot, and fold every float into `observation.state`; the `imeta_y1` robot therefore
# exposes each tactile point as three floats and contact / slip as one each. Its state is then
# 7 joints / gripper + 3 N per sensor + contact + slip (1545 values for two 16 x 16 pads), in
# this order, named as below. `feelworld-convert --from-lerobot` turns such a dataset into the
# contract's keys; the pre-processor's `feelworld_split_state` step does the same at run time.
FOLDED_CONTACT_NAME = "contact.pos"
FOLDED_SLIP_NAME = "slip.pos"
FOLDED_TACTILE_PREFIX = "tactile."
FOLDED_AXES: tuple[str, ...] = ("x", "y", "z")


def folded_tactile_names(sensor: str, n_points: int) -> list[str]:
    """The 3 N float names of one sensor's folded cloud, point-major: p000.x, p000.y, p000.z, p001.x, ..."""
    prefix = f"{FOLDED_TACTILE_PREFIX}{sensor}"
    return [f"{prefix}.p{i:03d}.{a}.pos" for i in range(int(n_points)) for a in FOLDED_AXES]


def folded_state_names(sensors: Sequence[str], n_points: int) -> list[str]:
    """The names of a folded `observation.state`, in the order stock LeRobot stores them."""
    names = list(JOINT_NAMES)
    for s in sensors:
        names += folded_tactile_names(s, n_points)
    return names + [FOLDED_CONTACT_NAME, FOLDED_SLIP_NAME]


def looks_folded(names) -> bool:
    """Whether a state's per-value names are (meant to be) the folded layout: a contact or a tactile name."""
    if not isinstance(names, Sequence) or isinstance(names, str):
        return False
    return FOLDED_CONTACT_NAME in names or any(str(n).startswith(FOLDED_TACTILE_PREFIX) for n in names)


def folded_tactile_hint(input_features: Mapping) -> str | None:
    """Why a dataset has no tactile feature when it holds the tactile data folded into its state,
    and how to fix it; None when it does not look folded.

    `input_features`: dataset features (dicts with "shape" and "names", as in `info.json`) or a
    policy's `PolicyFeature`s (shape only). With names, the folded names (`folded_state_names`)
    decide; with shapes only, a state wider than two arms' (14) whose extra values are
    3 N per sensor + contact + slip, in a dataset without `observation.tactile.*` keys.
    """
    if any(is_tactile_key(k) for k in input_features):
        return None
    state = input_features.get(STATE_KEY)
    if state is None:
        return None
    shape = tuple(state["shape"] if isinstance(state, Mapping) else state.shape)
    names = state.get("names") if isinstance(state, Mapping) else None
    width = int(shape[0]) if len(shape) == 1 else 0
    if isinstance(names, Sequence) and not isinstance(names, str):
        folded = looks_folded(names)
    else:
        folded = width > TWO_ARM_STATE_DIM and (width - STATE_DIM - 2) % 3 == 0
    if not folded:
        return None
    return (
        f"the dataset has no '{TACTILE_PREFIX}<sensor>' feature, but its '{STATE_KEY}' has {width} values: "
        f"it looks recorded by stock lerobot-record / lerobot-rollout with --robot.type=imeta_y1, which folds "
        f"the tactile clouds, contact and slip into the state ({STATE_DIM} joints / gripper + 3 N per sensor + "
        "contact + slip). Convert it into the data contract's layout with `feelworld-convert --from-lerobot "
        "SRC_ROOT --repo-id USER/NAME --root NEW_ROOT` and train on NEW_ROOT (or pass "
        "--policy.ablation=visual_only to train without the tactile data)"
    )


def latent_feature(shape: Sequence[int]) -> dict:
    """The dataset feature of a precomputed latent (`observation.latent.*`): float32 of `shape`
    ((S, D_v) for the visual latent, (d_tau,) per tactile sensor)."""
    return {"dtype": "float32", "shape": tuple(int(n) for n in shape), "names": None}


def split_keys(keys: Sequence[str]) -> dict[str, list[str]]:
    """Group feature keys by role: images, tactile, labels, state, latents, other."""
    groups: dict[str, list[str]] = {
        "images": [],
        "tactile": [],
        "labels": [],
        "state": [],
        "latents": [],
        "other": [],
    }
    for key in keys:
        if key.startswith(IMAGE_PREFIX):
            groups["images"].append(key)
        elif is_tactile_key(key):
            groups["tactile"].append(key)
        elif key in LABEL_KEYS:
            groups["labels"].append(key)
        elif key == STATE_KEY:
            groups["state"].append(key)
        elif is_latent_key(key):
            groups["latents"].append(key)
        else:
            groups["other"].append(key)
    return groups

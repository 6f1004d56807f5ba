"""The folded layout of datasets recorded by stock `lerobot-record` / `lerobot-rollout`.

Stock LeRobot keeps only a robot's camera tuples and scalar floats and folds every float into
`observation.state`: for the `imeta_y1` robot the 7 joints / gripper, then each tactile sensor's
cloud point-major (`tactile.<sensor>.p000.x.pos`, ...), then `contact.pos` and `slip.pos`
(`features.folded_state_names`; 1545 values for two 16 x 16 pads). Two paths read such data:

- `feelworld-convert --from-lerobot` rewrites it into the data contract's keys (`parse_folded_state`
  finds each value by its name, in any order);
- `lerobot-train --policy.type=feelworld` trains on it as it is: LeRobot's `make_policy` hands the
  config the dataset's features with their names (`FeelWorldConfig.set_dataset_feature_metadata`),
  `unfolded_input_features` turns the folded state into the contract's inputs, the pre-processor's
  split step (`processor_feelworld.FeelWorldSplitStateStep`) cuts each batch's state before it is
  normalised, and `contract_stats` keeps the joint values' statistics for the state.

    layout = parse_folded_state(info["features"]["observation.state"]["names"])
    layout.points          # {"left_finger": 256, "right_finger": 256}
    layout.is_canonical()  # True for what the stock recorders write
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_feelworld import features as F

_TACTILE_NAME = re.compile(
    re.escape(F.FOLDED_TACTILE_PREFIX) + r"(?P<sensor>.+)\.p(?P<point>\d+)\.(?P<axis>[xyz])\.pos$"
)
NAMES_FIELD = f"features['{F.STATE_KEY}'].names"


class FoldedStateError(ValueError):
    """A state's names that are not the imeta_y1 robot's folded layout: what was expected, what was found."""

    def __init__(self, expected: str, found: str):
        self.field, self.expected, self.found = NAMES_FIELD, expected, found
        super().__init__(f"field '{self.field}': expected {expected}, found {found}")


@dataclass
class FoldedLayout:
    """Where each contract value sits in a folded `observation.state` (column indices)."""

    joints: np.ndarray  # (7,)
    tactile: dict[str, np.ndarray]  # sensor -> (3N,), point-major x, y, z
    contact: int
    slip: int

    @property
    def points(self) -> dict[str, int]:
        return {s: len(idx) // 3 for s, idx in self.tactile.items()}

    @property
    def width(self) -> int:
        return len(self.joints) + sum(len(i) for i in self.tactile.values()) + 2

    def is_canonical(self) -> bool:
        """Whether the values sit in the order the stock recorders write them: joints, each sensor's
        cloud (in this layout's sensor order), contact, slip. The pre-processor's split relies on it."""
        order = np.concatenate([self.joints, *self.tactile.values(), [self.contact, self.slip]])
        return bool(np.array_equal(order, np.arange(self.width)))


def parse_folded_state(names) -> FoldedLayout:
    """The layout of a folded state from its per-value names (`features.folded_state_names`), in
    any order; `FoldedStateError` where a name is missing, repeated or unknown."""
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise FoldedStateError("a list of per-value names", f"{names!r:.80}")
    names = list(names)
    pos = {n: i for i, n in enumerate(names)}
    if len(pos) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise FoldedStateError("distinct names", f"'{dup}' more than once")
    missing = [n for n in (*F.JOINT_NAMES, F.FOLDED_CONTACT_NAME, F.FOLDED_SLIP_NAME) if n not in pos]
    if missing:
        raise FoldedStateError(
            f"the imeta_y1 robot's folded names ({', '.join(F.JOINT_NAMES[:2])} ..., "
            f"{F.FOLDED_TACTILE_PREFIX}<sensor>.p000.x.pos ..., {F.FOLDED_CONTACT_NAME}, {F.FOLDED_SLIP_NAME})",
            f"no {', '.join(missing[:3])}",
        )
    points: dict[str, dict[tuple[int, str], int]] = {}
    for n, i in pos.items():
        m = _TACTILE_NAME.match(n)
        if m:
            points.setdefault(m["sensor"], {})[(int(m["point"]), m["axis"])] = i
        elif n not in F.JOINT_NAMES and n not in (F.FOLDED_CONTACT_NAME, F.FOLDED_SLIP_NAME):
            raise FoldedStateError(
                f"joint, '{F.FOLDED_TACTILE_PREFIX}<sensor>.pNNN.<x|y|z>.pos', contact or slip names",
                f"'{n}'",
            )
    if not points:
        raise FoldedStateError(
            f"tactile values '{F.FOLDED_TACTILE_PREFIX}<sensor>.pNNN.<x|y|z>.pos' (the robot's tactile sensors)",
            f"none among {len(names)} names",
        )
    tactile = {}
    for sensor, got in sorted(points.items(), key=lambda kv: min(kv[1].values())):
        n_points = max(p for p, _ in got) + 1
        want = F.folded_tactile_names(sensor, n_points)
        absent = [w for w in want if w not in pos]
        if absent or len(got) != 3 * n_points:
            raise FoldedStateError(
                f"{3 * n_points} values of sensor '{sensor}' (x, y, z of points 0..{n_points - 1})",
                f"no {absent[0]}" if absent else f"{len(got)} values",
            )
        tactile[sensor] = np.array([pos[w] for w in want], np.int64)
    return FoldedLayout(
        joints=np.array([pos[n] for n in F.JOINT_NAMES], np.int64),
        tactile=tactile,
        contact=pos[F.FOLDED_CONTACT_NAME],
        slip=pos[F.FOLDED_SLIP_NAME],
    )


def dataset_layout(dataset_features: Mapping) -> FoldedLayout | None:
    """The folded layout of a dataset (its `meta.features`, names included), None when its state is
    not folded (a dataset in the contract's layout, or one without tactile data at all)."""
    if any(F.is_tactile_key(k) for k in dataset_features):
        return None
    state = dataset_features.get(F.STATE_KEY)
    if not isinstance(state, Mapping) or not F.looks_folded(state.get("names")):
        return None
    layout = parse_folded_state(state.get("names"))
    if not layout.is_canonical():
        raise FoldedStateError(
            "the folded values in the order stock lerobot-record writes them (joints, each sensor's cloud, "
            "contact, slip); convert such a dataset with `feelworld-convert --from-lerobot`, which reads any order",
            "another order",
        )
    return layout


def unfolded_input_features(input_features: Mapping, layout: FoldedLayout) -> dict:
    """A policy's input features with the folded state replaced by the contract's: the 7-D state,
    one (N, 3) cloud per sensor (in the layout's order) and the contact and slip labels."""
    from lerobot.configs.types import FeatureType, PolicyFeature  # heavy: only when called

    out = {}
    for key, ft in input_features.items():
        if key != F.STATE_KEY:
            out[key] = ft
            continue
        out[key] = PolicyFeature(FeatureType.STATE, (len(layout.joints),))
        for sensor, n in layout.points.items():
            out[F.tactile_key(sensor)] = PolicyFeature(FeatureType.STATE, (n, 3))
        for label in F.LABEL_KEYS:
            out[label] = PolicyFeature(FeatureType.STATE, (1,))
    return out


def contract_stats(stats: Mapping | None, state_dim: int) -> dict | None:
    """Dataset statistics for the contract's inputs: a folded state's per-value statistics cut to
    its first `state_dim` values (the joints, where the stock recorders put them); others unchanged."""
    if stats is None or F.STATE_KEY not in stats:
        return None if stats is None else dict(stats)
    out = dict(stats)
    state = {}
    for name, value in stats[F.STATE_KEY].items():
        if not hasattr(value, "shape"):
            value = np.asarray(value)
        if len(value.shape) >= 1 and value.shape[-1] > state_dim:
            value = value[..., :state_dim]
        state[name] = value
    out[F.STATE_KEY] = state
    return out


def unfold_item(item: Mapping, layout: FoldedLayout | None) -> dict:
    """One dataset item (or a batch) with a folded `observation.state` split into the contract's
    keys, as the pre-processor splits it; unchanged when `layout` is None."""
    out = dict(item)
    if layout is None or F.STATE_KEY not in item:
        return out
    state = item[F.STATE_KEY]

    def take(idx) -> torch.Tensor | np.ndarray:
        idx = np.asarray(idx, np.int64)
        return state[..., torch.from_numpy(idx)] if isinstance(state, torch.Tensor) else state[..., idx]

    out[F.STATE_KEY] = take(layout.joints)
    for sensor, idx in layout.tactile.items():
        cloud = take(idx)
        out[F.tactile_key(sensor)] = cloud.reshape(*cloud.shape[:-1], len(idx) // 3, 3)
    out[F.CONTACT_KEY] = take([layout.contact])
    out[F.SLIP_KEY] = take([layout.slip])
    return out

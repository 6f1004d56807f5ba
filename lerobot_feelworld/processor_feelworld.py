"""Pre/post-processors of the `feelworld` policy.

Only the state and the action are mean/std normalised (`features.is_normalised_key`): images go
to V-JEPA 2's own normalisation, point clouds stay in millimetres, precomputed latents are in
encoder space and the contact / slip labels stay binary. LeRobot's factory would put every
`observation.*` key into the normaliser as a state, so the feature set is filtered here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    NormalizerProcessorStep,
    ObservationProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
)
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from torch import Tensor

from lerobot_feelworld import features as F
from lerobot_feelworld import folded
from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.features import is_normalised_key


class _ContractStep(ObservationProcessorStep):
    """A FeelWorld observation step: it brings tensors into the data contract's form, whose
    features the policy already declares, so it leaves the pipeline's feature set as it is."""

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@dataclass
@ProcessorStepRegistry.register(name="feelworld_add_batch_dim")
class FeelWorldBatchStep(_ContractStep):
    """Adds the batch axis to the FeelWorld observations LeRobot's own step leaves alone: a
    single point cloud (N, 3), a contact / slip flag (() or (1,)), precomputed latents."""

    def observation(self, observation: dict[str, Tensor]) -> dict[str, Tensor]:
        out = dict(observation)
        for key, value in observation.items():
            if not isinstance(value, Tensor):
                continue
            single = (
                (F.is_tactile_key(key) and value.dim() == 2)
                or (key in F.LABEL_KEYS and value.dim() <= 1)
                or (key == F.VISUAL_LATENT_KEY and value.dim() == 2)
                or (key.startswith(F.TACTILE_LATENT_PREFIX) and value.dim() == 1)
            )
            if single:
                out[key] = value.unsqueeze(0)
        return out


@dataclass
@ProcessorStepRegistry.register(name="feelworld_tactile_points")
class FeelWorldTactilePointsStep(_ContractStep):
    """Reshapes tactile clouds stored flat, (..., 3N), back to (..., N, 3); a no-op on (N, 3).

    `points` maps each flat tactile key to its N (from the dataset feature, see
    `features.TACTILE_STORAGES`); datasets in the (N, 3) form give an empty map.
    """

    points: dict[str, int] | None = None

    def observation(self, observation: dict[str, Tensor]) -> dict[str, Tensor]:
        out = dict(observation)
        for key, n in (self.points or {}).items():
            if isinstance(out.get(key), Tensor):
                out[key] = F.as_points(out[key], n)
        return out

    def get_config(self) -> dict[str, Any]:
        return {"points": dict(self.points or {})}


@dataclass
@ProcessorStepRegistry.register(name="feelworld_split_state")
class FeelWorldSplitStateStep(_ContractStep):
    """Splits a folded `observation.state` back into the data contract's keys; a no-op on a
    `state_dim`-wide state (training, `lerobot-eval`, `feelworld-record`).

    Stock `lerobot-rollout` folds every `.pos` float of the robot into `observation.state`; the
    `imeta_y1` robot's floats are, in this order: the 7 joints / gripper, each tactile sensor's
    cloud point-major (x, y, z of point 0, then point 1, ...), `contact.pos`, `slip.pos`
    (`robots.imeta_y1.imeta_y1.flat_state_layout`). `tactile` maps each tactile key, in the
    policy's input order, to its N; `labels` lists the label keys the policy takes.
    """

    state_dim: int = F.STATE_DIM
    tactile: dict[str, int] | None = None
    labels: list[str] | None = None

    def observation(self, observation: dict[str, Tensor]) -> dict[str, Tensor]:
        state = observation.get(F.STATE_KEY)
        if not isinstance(state, Tensor) or state.shape[-1] == self.state_dim:
            return observation
        tactile, labels = dict(self.tactile or {}), list(self.labels or [])
        widths = [self.state_dim, *(3 * n for n in tactile.values()), *([1] * len(labels))]
        if state.shape[-1] != sum(widths):
            raise ValueError(
                f"'{F.STATE_KEY}' has {state.shape[-1]} values: expected {self.state_dim} (the state) or "
                f"{sum(widths)} (the state, {', '.join(f'{k} {3 * n}' for k, n in tactile.items()) or 'no tactile'}"
                f"{', ' + ', '.join(labels) if labels else ''}, as the imeta_y1 robot folds them)"
            )
        parts = torch.split(state, widths, dim=-1)
        out = dict(observation)
        out[F.STATE_KEY] = parts[0]
        for (key, n), part in zip(tactile.items(), parts[1 : 1 + len(tactile)], strict=True):
            out[key] = part.reshape(*part.shape[:-1], n, 3)
        for key, part in zip(labels, parts[1 + len(tactile) :], strict=True):
            out[key] = part
        return out

    def get_config(self) -> dict[str, Any]:
        return {
            "state_dim": self.state_dim,
            "tactile": dict(self.tactile or {}),
            "labels": list(self.labels or []),
        }


def split_state_step(input_features: dict[str, PolicyFeature]) -> FeelWorldSplitStateStep:
    """The split step for a policy's inputs (see `FeelWorldSplitStateStep`)."""
    state = input_features.get(F.STATE_KEY)
    tactile = {}
    for k, ft in input_features.items():
        if F.is_tactile_key(k):
            tactile[k] = F.tactile_points_of({"shape": ft.shape})
    return FeelWorldSplitStateStep(
        state_dim=state.shape[0] if state is not None else F.STATE_DIM,
        tactile=tactile,
        labels=[k for k in F.LABEL_KEYS if k in input_features],
    )


def flat_tactile_points(input_features: dict[str, PolicyFeature]) -> dict[str, int]:
    """Flat tactile inputs (shape (3N,)) and their N."""
    return {
        k: ft.shape[0] // 3 for k, ft in input_features.items() if F.is_tactile_key(k) and len(ft.shape) == 1
    }


def make_feelworld_pre_post_processors(
    config: FeelWorldConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    state = config.input_features.get(F.STATE_KEY)
    # A folded state (stock-recorded datasets) is split before normalising: the joints' statistics.
    dataset_stats = folded.contract_stats(dataset_stats, state.shape[0] if state is not None else F.STATE_DIM)
    dataset_stats = F.floor_stats(dataset_stats)  # the policy floors the same std (`features.std_floor`)
    steps = make_default_policy_processor_steps(config, dataset_stats)
    normalised = {
        k: ft for k, ft in {**config.input_features, **config.output_features}.items() if is_normalised_key(k)
    }
    normalize = NormalizerProcessorStep(
        features=normalised, norm_map=config.normalization_mapping, stats=dataset_stats
    )
    return make_policy_processor_pipelines(
        input_steps=[
            steps.rename_observations,
            split_state_step(config.input_features),
            FeelWorldTactilePointsStep(points=flat_tactile_points(config.input_features)),
            steps.add_batch_dim,
            FeelWorldBatchStep(),
            steps.to_device,
            normalize,
        ],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )

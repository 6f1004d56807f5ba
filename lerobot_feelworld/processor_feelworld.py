"""Pre/post-processors of the `feelworld` policy.

Only the state and the action are mean/std normalised (`features.is_normalised_key`): images go
to V-JEPA 2's own normalisation, point clouds stay in millimetres, precomputed latents are in
encoder space and the contact / slip labels stay binary. LeRobot's factory would put every
`observation.*` key into the normaliser as a state, so the feature set is filtered here.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import NormalizerProcessorStep, PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_feelworld.configuration_feelworld import FeelWorldConfig
from lerobot_feelworld.features import is_normalised_key


def make_feelworld_pre_post_processors(
    config: FeelWorldConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    steps = make_default_policy_processor_steps(config, dataset_stats)
    normalised = {
        k: ft for k, ft in {**config.input_features, **config.output_features}.items() if is_normalised_key(k)
    }
    normalize = NormalizerProcessorStep(
        features=normalised, norm_map=config.normalization_mapping, stats=dataset_stats
    )
    return make_policy_processor_pipelines(
        input_steps=[steps.rename_observations, steps.add_batch_dim, steps.to_device, normalize],
        output_steps=[steps.unnormalize, steps.to_cpu],
    )

"""Processors of the reference policies: batch axis and device in, CPU out; no normalisation
(both act in the env's units: rad and mm)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines

from .configuration_reference import RandomActionsConfig, TwinExpertConfig, TwinOracleConfig


def _pipelines(
    config,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_policy_processor_pipelines(
        input_steps=[
            RenameObservationsProcessorStep(rename_map={}),
            AddBatchDimensionProcessorStep(),
            DeviceProcessorStep(device=config.device),
        ],
        output_steps=[DeviceProcessorStep(device="cpu")],
    )


def make_twin_expert_pre_post_processors(config: TwinExpertConfig, dataset_stats: Any = None):
    return _pipelines(config)


def make_twin_oracle_pre_post_processors(config: TwinOracleConfig, dataset_stats: Any = None):
    return _pipelines(config)


def make_random_actions_pre_post_processors(config: RandomActionsConfig, dataset_stats: Any = None):
    return _pipelines(config)

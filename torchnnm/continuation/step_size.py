"""Adaptive step-size rule: grow on easy convergence, shrink on hard or failed steps."""
from __future__ import annotations

from .config import StepSizeConfig


def next_step_size(ds: float, iterations: int, config: StepSizeConfig) -> float:
    """Step after a converged step that needed ``iterations`` corrections."""
    if iterations <= config.easy_iterations:
        ds *= config.growth
    elif iterations > config.hard_iterations:
        ds *= config.hard_shrink
    return min(max(ds, config.ds_min), config.ds_max)


def retry_step_size(ds: float, config: StepSizeConfig) -> float | None:
    """Smaller step after a failure, or ``None`` when it would fall below ``ds_min``."""
    ds *= config.shrink
    return ds if ds >= config.ds_min else None

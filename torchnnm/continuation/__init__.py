"""Pseudo-arclength continuation of NNM branches."""
from .config import ContinuationConfig, StepSizeConfig, StopConfig
from .controller import BranchPoint, Continuation, ContinuationState
from .start import StartGuess, linear_mode_start
from .switching import branch_from_event

__all__ = [
    "BranchPoint",
    "Continuation",
    "ContinuationConfig",
    "ContinuationState",
    "StartGuess",
    "StepSizeConfig",
    "StopConfig",
    "branch_from_event",
    "linear_mode_start",
]

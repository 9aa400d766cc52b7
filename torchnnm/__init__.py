"""torchnnm: nonlinear normal modes of structures by shooting and pseudo-arclength continuation."""
from __future__ import annotations

from typing import Any

__all__ = ["nnm_at_energy", "NNMPoint"]


def __getattr__(name: str) -> Any:  # PEP 562: the command line's --help must not pay for torch
    if name in __all__:
        from . import sensitivity

        return getattr(sensitivity, name)
    raise AttributeError(f"module 'torchnnm' has no attribute {name!r}")

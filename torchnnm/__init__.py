"""torchnnm: nonlinear normal modes of structures by shooting and pseudo-arclength continuation."""
from __future__ import annotations

from importlib import import_module
from typing import Any

_LAZY = {"nnm_at_energy": "sensitivity", "NNMPoint": "sensitivity",
         "nnm_at_amplitude": "fixed_amplitude", "FirstHarmonicAmplitude": "fixed_amplitude"}
__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:  # PEP 562: the command line's --help must not pay for torch
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'torchnnm' has no attribute {name!r}")

"""Name -> integrator registry (as torchdiffeq's ``SOLVERS``).

``make_integrator("torchdiffeq", method="dopri8", rtol=1e-10)`` builds one; structure-exploiting
integrators register themselves here with :func:`register_integrator`.
"""
from __future__ import annotations

from typing import Any

from .base import AbstractIntegrator, IntegrationError, Propagation, supported_newton_tol
from .fixed_dopri8 import FixedStepDopri8Integrator
from .modal_splitting import ModalSplittingIntegrator
from .torchdiffeq_solver import TorchdiffeqIntegrator

INTEGRATORS: dict[str, type[AbstractIntegrator]] = {}

DEFAULT_INTEGRATOR = "fixed_dopri8"
"""What backbones use unless told otherwise: the same Dormand-Prince 8 as torchdiffeq's, at an
error-chosen fixed step count and with far fewer torch operations per stage (checked against
torchdiffeq's adaptive ``dopri8`` in the tests)."""


def register_integrator(cls: type[AbstractIntegrator]) -> type[AbstractIntegrator]:
    """Make ``cls`` available under ``cls.name``."""
    INTEGRATORS[cls.name] = cls
    return cls


def make_integrator(name: str, **options: Any) -> AbstractIntegrator:
    """Build the integrator registered as ``name`` with its keyword options."""
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; available: {sorted(INTEGRATORS)}")
    try:
        return INTEGRATORS[name](**options)
    except TypeError as err:
        raise ValueError(f"invalid options for integrator {name!r}: {err}") from None


register_integrator(TorchdiffeqIntegrator)
register_integrator(ModalSplittingIntegrator)
register_integrator(FixedStepDopri8Integrator)

__all__ = [
    "AbstractIntegrator",
    "DEFAULT_INTEGRATOR",
    "FixedStepDopri8Integrator",
    "INTEGRATORS",
    "IntegrationError",
    "ModalSplittingIntegrator",
    "Propagation",
    "TorchdiffeqIntegrator",
    "make_integrator",
    "register_integrator",
    "supported_newton_tol",
]

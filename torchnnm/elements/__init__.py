"""Nonlinear element library and the ``type`` name -> class registry used by model files.

A new element type becomes available to model files (and to every solver) by subclassing
:class:`AbstractElement` and calling :func:`register_element` once.
"""
from __future__ import annotations

from .base import AbstractElement, ConnectionElement, ElementSpecError
from .clearance_spring import ClearanceSpring
from .cubic_spring import CubicSpring
from .dry_friction import DryFriction
from .jenkins_friction import JenkinsFriction, MemoryLawError
from .nonlinear_damper import NonlinearDamper
from .polynomial_spring import PolynomialSpring

ELEMENT_TYPES: dict[str, type[AbstractElement]] = {}


def register_element(cls: type[AbstractElement]) -> type[AbstractElement]:
    """Make ``cls`` available under ``cls.type_name`` in ``[[nonlinearity]]`` tables."""
    if cls.type_name in ELEMENT_TYPES and ELEMENT_TYPES[cls.type_name] is not cls:
        raise ValueError(f"element type name '{cls.type_name}' is already registered")
    ELEMENT_TYPES[cls.type_name] = cls
    return cls


register_element(CubicSpring)
register_element(PolynomialSpring)
register_element(ClearanceSpring)
register_element(DryFriction)
register_element(JenkinsFriction)
register_element(NonlinearDamper)

__all__ = [
    "AbstractElement",
    "ClearanceSpring",
    "ConnectionElement",
    "CubicSpring",
    "DryFriction",
    "ELEMENT_TYPES",
    "ElementSpecError",
    "JenkinsFriction",
    "MemoryLawError",
    "NonlinearDamper",
    "PolynomialSpring",
    "register_element",
]

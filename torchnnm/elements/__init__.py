"""Nonlinear element library and the ``type`` name -> class registry used by model files.

A new element type becomes available to model files (and to every solver) by subclassing
:class:`AbstractElement` and calling :func:`register_element` once.
"""
from __future__ import annotations

from .base import AbstractElement, ConnectionElement, ElementSpecError
from .cubic_spring import CubicSpring

ELEMENT_TYPES: dict[str, type[AbstractElement]] = {}


def register_element(cls: type[AbstractElement]) -> type[AbstractElement]:
    """Make ``cls`` available under ``cls.type_name`` in ``[[nonlinearity]]`` tables."""
    if cls.type_name in ELEMENT_TYPES and ELEMENT_TYPES[cls.type_name] is not cls:
        raise ValueError(f"element type name '{cls.type_name}' is already registered")
    ELEMENT_TYPES[cls.type_name] = cls
    return cls


register_element(CubicSpring)

__all__ = [
    "AbstractElement",
    "ConnectionElement",
    "CubicSpring",
    "ELEMENT_TYPES",
    "ElementSpecError",
    "register_element",
]

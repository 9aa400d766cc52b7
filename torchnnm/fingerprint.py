"""Fingerprints of what a stored branch was computed from, so that a resume never mixes two models.

Each part (mass, stiffness, damping, the element tables, the DOF labels) gets its own SHA-256, so a
refusal can name what changed. Element parameters are hashed at full precision (``repr`` of every
public attribute, bytes of every tensor), not as printed.
"""
from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import torch

from .model import StructuralModel


def _digest(*parts: bytes) -> str:
    hasher = hashlib.sha256()
    for part in parts:
        hasher.update(part)
        hasher.update(b"\0")
    return hasher.hexdigest()[:16]


def _array_bytes(tensor: torch.Tensor) -> bytes:
    array = np.ascontiguousarray(tensor.detach().cpu().numpy().astype(np.float64))
    return repr(array.shape).encode() + array.tobytes()


def _parameter_repr(value: torch.Tensor) -> bytes:
    """An element parameter as its number (or tuple of numbers) was written before parameters were
    tensors, so that stores fingerprinted then still resume."""
    numbers = value.detach().tolist()
    return repr(tuple(numbers) if isinstance(numbers, list) else numbers).encode()


def _element_bytes(element: torch.nn.Module) -> bytes:
    names = getattr(type(element), "parameter_names", ())
    attributes = {key: value for key, value in vars(element).items() if not key.startswith("_") and key != "training"}
    attributes.update({key: getattr(element, key) for key in names})
    fields = []
    for key, value in sorted(attributes.items()):
        if key in names:
            fields.append(key.encode() + b"=" + _parameter_repr(torch.as_tensor(value)))
        else:
            fields.append(key.encode() + b"=" + (_array_bytes(value) if isinstance(value, torch.Tensor)
                                                  else repr(value).encode()))
    for key, value in sorted(element.named_buffers()) + sorted(element.named_parameters()):
        if key not in names:
            fields.append(key.encode() + b"=" + _array_bytes(value))
    return type(element).__name__.encode() + b"(" + b",".join(fields) + b")"


def model_fingerprint(model: StructuralModel) -> dict[str, str]:
    """Per-part digests of ``model``: ``mass``, ``stiffness``, ``damping``, ``elements``, ``dof_labels``."""
    return {
        "mass": _digest(_array_bytes(model.mass)),
        "stiffness": _digest(_array_bytes(model.stiffness)),
        "damping": _digest(_array_bytes(model.damping)),
        "elements": _digest(*(_element_bytes(e) for e in model.elements)),
        "dof_labels": _digest(*(label.encode() for label in model.dof_labels)),
    }


PART_NAMES = {"mass": "mass matrix", "stiffness": "stiffness matrix", "damping": "damping matrix",
              "elements": "nonlinear elements", "dof_labels": "DOF labels", "integrator": "integrator settings",
              "newton": "Newton settings"}


def fingerprint_changes(stored: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """What differs, in words (parts missing from an older store are not compared)."""
    return [PART_NAMES.get(key, key) for key in current if key in stored and stored[key] != current[key]]

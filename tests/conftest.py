"""Shared fixtures: small model TOML files written to temporary folders, and common helpers."""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.special import ellipk

torch.set_num_threads(1)

TWODOF_MASS = [[1.0, 0.0], [0.0, 1.0]]
TWODOF_STIFFNESS = [[2.0, -1.0], [-1.0, 2.0]]


def toml_matrix(matrix: object) -> str:
    """Inline TOML array of rows, or a quoted path when ``matrix`` is a string."""
    if isinstance(matrix, str):
        return f'"{matrix}"'
    rows = ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in np.asarray(matrix))
    return f"[{rows}]"


def model_toml(
    mass: object,
    stiffness: object,
    springs: Sequence[tuple[Sequence[str], float]] = (),
    *,
    dofs: Sequence[str] | None = None,
    name: str = "test",
) -> str:
    """Text of a model file; ``springs`` are ``(dof labels, k3)`` cubic springs."""
    lines = ["[model]", f'name = "{name}"', f"mass = {toml_matrix(mass)}",
             f"stiffness = {toml_matrix(stiffness)}"]
    if dofs is not None:
        lines.append("dofs = [" + ", ".join(f'"{d}"' for d in dofs) + "]")
    for labels, k3 in springs:
        lines += ["", "[[nonlinearity]]", 'type = "cubic_spring"',
                  "dofs = [" + ", ".join(f'"{d}"' for d in labels) + "]", f"k3 = {k3!r}"]
    return "\n".join(lines) + "\n"


def write_model(folder: Path, text: str, filename: str = "model.toml") -> Path:
    """Write ``text`` to ``folder/filename`` and return the path."""
    path = folder / filename
    path.write_text(text)
    return path


def chain_matrices(n: int, *, mass: float = 1.0, k: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-fixed spring-mass chain of ``n`` equal masses and ``n + 1`` equal springs."""
    stiffness = 2.0 * k * np.eye(n) - k * np.eye(n, k=1) - k * np.eye(n, k=-1)
    return mass * np.eye(n), stiffness


def duffing_period(amplitude: float) -> float:
    """Exact period [s] of ``x'' + x + x^3 = 0`` from ``x(0) = A, v(0) = 0`` (complete elliptic K).

    ``T = 4 K(m) / sqrt(1 + A^2)`` with parameter ``m = A^2 / (2 (1 + A^2))``.
    """
    a2 = amplitude * amplitude
    return 4.0 * float(ellipk(a2 / (2.0 * (1.0 + a2)))) / math.sqrt(1.0 + a2)


@pytest.fixture
def twodof_text() -> str:
    """The seed's Eq. (2) system as a model file text."""
    return model_toml(TWODOF_MASS, TWODOF_STIFFNESS, [(["1:1"], 0.5)], dofs=["1:1", "2:1"],
                      name="twodof")


@pytest.fixture
def duffing_model():
    """1-DOF Duffing ``x'' + x + x^3 = 0`` as a StructuralModel."""
    from torchnnm.elements import CubicSpring
    from torchnnm.model import StructuralModel

    one = torch.ones(1, 1, dtype=torch.float64)
    return StructuralModel(one, one, [CubicSpring(1, [0], 1.0)], name="duffing")

"""Cubic spring ``f = k3 d^3`` to ground or across two DOFs (``k3 < 0`` softens)."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

from .base import (
    number,
    ConnectionElement,
    read_float,
    reject_unknown_keys,
    resolve_connection_dofs,
)


class CubicSpring(ConnectionElement):
    """Cubic spring with force ``k3 d^3`` [N] and potential ``k3 d^4 / 4`` [J].

    ``d`` is ``x_i`` (to ground) or ``x_i - x_j`` [m]; ``k3`` in N/m^3.
    """

    type_name = "cubic_spring"
    parameter_names = ("k3",)

    def __init__(self, n_dofs: int, dofs: Sequence[int], k3: float) -> None:
        super().__init__(n_dofs, dofs)
        self.k3 = float(k3)

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return self.k3 * d**3

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return 0.25 * self.k3 * d**4

    @classmethod
    def stacked_law(cls, elements: Sequence[CubicSpring], d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return torch.stack([torch.as_tensor(e.k3, dtype=d.dtype) for e in elements]) * d**3

    @classmethod
    def stacked_law_function(cls, elements: Sequence[CubicSpring]) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        k3 = torch.tensor([number(e.k3) for e in elements], dtype=torch.float64)
        return lambda d, d_dot: k3 * (d * d * d)

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> CubicSpring:
        reject_unknown_keys(spec, {"dofs", "k3"})
        return cls(n_dofs, resolve_connection_dofs(spec, resolve_dof), read_float(spec, "k3"))

    def extra_repr(self) -> str:
        return f"dofs={self.dofs}, k3={number(self.k3):g}"

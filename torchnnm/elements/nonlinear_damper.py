"""Power-law damper ``f = c |d'|^p sign(d')`` (``p = 2``: quadratic velocity damping)."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

from .base import (
    number,
    ConnectionElement,
    ElementSpecError,
    read_float,
    reject_unknown_keys,
    resolve_connection_dofs,
)


class NonlinearDamper(ConnectionElement):
    """Damping force ``c |d'|^exponent sign(d')`` [N]; ``c`` in N (s/m)^exponent.

    ``exponent > 1`` keeps the law continuously differentiable at ``d' = 0`` (linear damping,
    ``exponent = 1``, belongs in the damping matrix). Dissipative: no potential.
    """

    type_name = "nonlinear_damper"
    parameter_names = ("c", "exponent")
    conservative = False

    def __init__(self, n_dofs: int, dofs: Sequence[int], c: float, exponent: float) -> None:
        super().__init__(n_dofs, dofs)
        if exponent <= 1:
            raise ElementSpecError(f"'exponent' must be > 1, got {exponent}")
        self.c = float(c)
        self.exponent = float(exponent)

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return self.c * torch.sign(d_dot) * d_dot.abs() ** self.exponent

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(d)

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> NonlinearDamper:
        reject_unknown_keys(spec, {"dofs", "c", "exponent"})
        return cls(
            n_dofs,
            resolve_connection_dofs(spec, resolve_dof),
            read_float(spec, "c"),
            read_float(spec, "exponent", default=2.0),
        )

    def extra_repr(self) -> str:
        return f"dofs={self.dofs}, c={number(self.c):g}, exponent={number(self.exponent):g}"

"""Regularised Coulomb friction ``f = force * tanh(d' / velocity_scale)``."""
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


class DryFriction(ConnectionElement):
    """Coulomb friction of level ``force`` [N], regularised by ``tanh(d' / velocity_scale)``.

    ``velocity_scale`` [m/s] is the regularisation: the exact ``force * sign(d')`` is recovered as
    it goes to zero. Dissipative: no potential.
    """

    type_name = "dry_friction"
    parameter_names = ("friction_force", "velocity_scale")
    conservative = False

    def __init__(
        self, n_dofs: int, dofs: Sequence[int], force: float, velocity_scale: float
    ) -> None:
        super().__init__(n_dofs, dofs)
        if force < 0:
            raise ElementSpecError(f"'force' must be >= 0 [N], got {force}")
        if velocity_scale <= 0:
            raise ElementSpecError(f"'velocity_scale' must be > 0 [m/s], got {velocity_scale}")
        self.friction_force = float(force)
        self.velocity_scale = float(velocity_scale)

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return self.friction_force * torch.tanh(d_dot / self.velocity_scale)

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(d)

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> DryFriction:
        reject_unknown_keys(spec, {"dofs", "force", "velocity_scale"})
        return cls(
            n_dofs,
            resolve_connection_dofs(spec, resolve_dof),
            read_float(spec, "force"),
            read_float(spec, "velocity_scale"),
        )

    def extra_repr(self) -> str:
        return f"dofs={self.dofs}, force={number(self.friction_force):g}, velocity_scale={number(self.velocity_scale):g}"

"""Clearance (gap) spring: piecewise-linear stiffness change beyond ``|d| = gap``, smoothed."""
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


def _smooth_ramp(u: torch.Tensor, width: float) -> torch.Tensor:
    """``(u + sqrt(u^2 + width^2)) / 2``: ``max(u, 0)`` with its corner rounded over ``width``."""
    return 0.5 * (u + torch.sqrt(u * u + width * width))


def _smooth_ramp_integral(u: torch.Tensor, width: float) -> torch.Tensor:
    """Antiderivative of :func:`_smooth_ramp` in ``u``."""
    root = torch.sqrt(u * u + width * width)
    return 0.25 * (u * u + u * root + width * width * torch.asinh(u / width))


class ClearanceSpring(ConnectionElement):
    """Stiffness changes by ``stiffness`` [N/m] once ``|d|`` exceeds ``gap`` [m].

    Added to the linear stiffness ``k`` already in the model, the connection is stiff ``k`` inside
    the gap and ``k + stiffness`` outside: ``stiffness < 0`` softens (the piecewise-linear softening
    of the seed's Fig. 8 tank connections), ``stiffness > 0`` hardens (contact after a clearance).
    The exact law ``stiffness * sign(d) * max(|d| - gap, 0)`` is non-smooth; it is regularised as

        f(d) = stiffness * (r(d - gap) - r(-d - gap)),   r(u) = (u + sqrt(u^2 + eps^2)) / 2

    with ``eps = regularisation`` [m] (the exact law as ``eps -> 0``); the potential is its exact
    integral, zero at ``d = 0``.
    """

    type_name = "clearance_spring"
    parameter_names = ("gap", "stiffness", "regularisation")

    def __init__(
        self, n_dofs: int, dofs: Sequence[int], gap: float, stiffness: float, regularisation: float
    ) -> None:
        super().__init__(n_dofs, dofs)
        if gap < 0:
            raise ElementSpecError(f"'gap' must be >= 0 [m], got {gap}")
        if regularisation <= 0:
            raise ElementSpecError(f"'regularisation' must be > 0 [m], got {regularisation}")
        self.gap = float(gap)
        self.stiffness = float(stiffness)
        self.regularisation = float(regularisation)

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        eps = self.regularisation
        return self.stiffness * (_smooth_ramp(d - self.gap, eps) - _smooth_ramp(-d - self.gap, eps))

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        eps, gap = self.regularisation, self.gap
        rest = 2.0 * _smooth_ramp_integral(torch.as_tensor(-gap, dtype=d.dtype), eps)
        return self.stiffness * (
            _smooth_ramp_integral(d - gap, eps) + _smooth_ramp_integral(-d - gap, eps) - rest
        )

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> ClearanceSpring:
        reject_unknown_keys(spec, {"dofs", "gap", "stiffness", "regularisation"})
        gap = read_float(spec, "gap")
        regularisation = read_float(spec, "regularisation", default=max(1e-3 * gap, 1e-12))
        return cls(
            n_dofs,
            resolve_connection_dofs(spec, resolve_dof),
            gap,
            read_float(spec, "stiffness"),
            regularisation,
        )

    def extra_repr(self) -> str:
        return (
            f"dofs={self.dofs}, gap={number(self.gap):g}, stiffness={number(self.stiffness):g}, "
            f"regularisation={number(self.regularisation):g}"
        )

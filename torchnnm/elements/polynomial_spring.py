"""Polynomial spring ``f = sum_p k_p d^p`` of any integer orders to ground or across two DOFs."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

from .base import (
    number,
    ConnectionElement,
    ElementSpecError,
    reject_unknown_keys,
    resolve_connection_dofs,
)


class PolynomialSpring(ConnectionElement):
    """Spring with force ``sum_p k_p d^p`` [N] and potential ``sum_p k_p d^(p+1) / (p+1)`` [J].

    ``powers`` are integers ``>= 2`` (the linear part lives in the stiffness matrix); ``k_p`` is in
    N/m^p. Even powers give an asymmetric (quadratic-like) characteristic, ``k_p < 0`` softens.
    """

    type_name = "polynomial_spring"
    parameter_names = ("coefficients",)

    def __init__(
        self, n_dofs: int, dofs: Sequence[int], powers: Sequence[int], coefficients: Sequence[float]
    ) -> None:
        super().__init__(n_dofs, dofs)
        if len(powers) != len(coefficients) or not powers:
            raise ElementSpecError(
                f"'powers' and 'coefficients' must be non-empty and of equal length, got "
                f"{list(powers)} and {list(coefficients)}"
            )
        if any(int(p) != p or p < 2 for p in powers) or len(set(powers)) != len(powers):
            raise ElementSpecError(f"'powers' must be distinct integers >= 2, got {list(powers)}")
        self.powers = tuple(int(p) for p in powers)
        self.coefficients = [float(c) for c in coefficients]

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return sum(k * d**p for p, k in zip(self.powers, self.coefficients))

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return sum(k * d ** (p + 1) / (p + 1) for p, k in zip(self.powers, self.coefficients))

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> PolynomialSpring:
        reject_unknown_keys(spec, {"dofs", "powers", "coefficients"})
        powers = spec.get("powers")
        coefficients = spec.get("coefficients")
        if not isinstance(powers, list) or not all(
            isinstance(p, int) and not isinstance(p, bool) for p in powers
        ):
            raise ElementSpecError(f"'powers' must be a list of integers like [2, 3], got {powers!r}")
        if not isinstance(coefficients, list) or not all(
            isinstance(c, (int, float)) and not isinstance(c, bool) for c in coefficients
        ):
            raise ElementSpecError(
                f"'coefficients' must be a list of numbers [N/m^p], one per power, got {coefficients!r}"
            )
        return cls(n_dofs, resolve_connection_dofs(spec, resolve_dof), powers, coefficients)

    def extra_repr(self) -> str:
        terms = " + ".join(f"{number(k):g} d^{p}" for p, k in zip(self.powers, self.coefficients))
        return f"dofs={self.dofs}, f={terms}"

"""The flow map over one period and its monodromy matrix — the only caller of the integrators.

``Flow.evaluate(z0, period)`` integrates the trajectory and the batch of ``2n`` tangent vectors
``dz(t)/dz0`` (sensitivity equations, seed Eqs. 11-12) in one solve, giving ``z(T)`` and the
monodromy ``Phi = dz(T)/dz0``. ``Flow.monodromy_finite_difference`` is the check used by tests: it
integrates a batch of perturbed initial conditions instead.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .integrators import AbstractIntegrator, TorchdiffeqIntegrator
from .model import StructuralModel


@dataclass(frozen=True)
class FlowResult:
    """One period of the flow from ``z0``.

    Attributes
    ----------
    z_end : (2n,) state at ``t = period`` [m, m/s]
    monodromy : (2n, 2n) ``dz(period)/dz0``, or ``None`` when not requested
    velocity_end : (2n,) ``g(z_end) = dz/dt`` at ``t = period``, i.e. ``dH/dT``
    samples : (k, 2n) states at the requested fractions of the period (last row is ``z_end``)
    n_rhs_evals : vector-field evaluations spent
    """

    z_end: torch.Tensor
    monodromy: torch.Tensor | None
    velocity_end: torch.Tensor
    samples: torch.Tensor
    n_rhs_evals: int


class Flow:
    """One-period flow of a model with a pluggable integrator."""

    def __init__(self, model: StructuralModel, integrator: AbstractIntegrator | None = None) -> None:
        self.model = model
        self.integrator = integrator if integrator is not None else TorchdiffeqIntegrator()

    def evaluate(
        self,
        z0: torch.Tensor,
        period: float,
        *,
        with_monodromy: bool = True,
        fractions: Sequence[float] = (1.0,),
    ) -> FlowResult:
        """Integrate one period [s] from ``z0`` ``(2n,)``; with the monodromy by batched tangents."""
        size = 2 * self.model.n_dofs
        if z0.shape != (size,):
            raise ValueError(f"z0 must have shape ({size},), got {tuple(z0.shape)}")
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        tangents = torch.eye(size, dtype=z0.dtype) if with_monodromy else None
        result = self.integrator.propagate(
            self.model, z0, float(period), tangents=tangents, fractions=fractions
        )
        z_end = result.states[-1]
        velocity_end = result.velocity_end
        if velocity_end is None:
            with torch.no_grad():
                velocity_end = self.model.vector_field(z_end)
        monodromy = None if result.tangents is None else result.tangents.T.contiguous()
        return FlowResult(z_end, monodromy, velocity_end, result.states, result.n_rhs_evals)

    def monodromy_finite_difference(
        self, z0: torch.Tensor, period: float, *, relative_step: float = 1e-6
    ) -> tuple[torch.Tensor, int]:
        """Central-difference monodromy ``(2n, 2n)`` from a batch of ``4n`` perturbed states.

        The step for component ``i`` is ``relative_step`` times the orbit scale of that component.
        Returns the matrix and the vector-field evaluations spent. For tests and benchmarks only.
        """
        from .integrators.base import state_scale

        size = 2 * self.model.n_dofs
        steps = relative_step * state_scale(self.model, z0, float(period))
        perturbation = torch.diag(steps)
        batch = torch.cat([z0 + perturbation, z0 - perturbation], dim=0)
        result = self.integrator.propagate(self.model, batch, float(period))
        ends = result.states[-1]
        columns = (ends[:size] - ends[size:]) / (2.0 * steps.unsqueeze(1))
        return columns.T.contiguous(), result.n_rhs_evals

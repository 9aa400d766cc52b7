"""The flow map over one period and its monodromy matrix — the only caller of the integrators.

``Flow.evaluate(z0, period)`` integrates the trajectory and the batch of ``2n`` tangent vectors
``dz(t)/dz0`` (sensitivity equations, seed Eqs. 11-12) in one solve, giving ``z(T)`` and the
monodromy ``Phi = dz(T)/dz0``. ``Flow.evaluate_half`` does the same over the first half of the
period, for brake orbits (:mod:`torchnnm.brake_shooting`). ``Flow.monodromy_finite_difference`` is
the check used by tests: it integrates a batch of perturbed initial conditions instead.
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


@dataclass(frozen=True)
class HalfPeriodResult:
    """The first half ``[0, T/2]`` of one period, integrated with the map used over the whole period.

    Attributes
    ----------
    z_half : (2n,) state at ``t = T/2`` [m, m/s]
    half_map : (2n, 2n) ``N = dz(T/2)/dz0``, or ``None`` when not requested
    velocity_half : (2n,) the time derivative of the map's orbit at ``t = T/2``
    velocity_start : (2n,) its time derivative at ``t = 0`` on a brake orbit (``x' = 0``; ``v'``
        from the central difference over the first steps and their mirror images ``z(-t) = R z(t)``,
        for a fixed-step map; ``g(z0)`` otherwise)
    samples : (k, 2n) states at the requested fractions of the whole period; those past ``T/2``
        are mirror images ``z(T - t) = R z(t)`` (exact on a brake orbit), ``R = diag(I, -I)``
    n_rhs_evals : vector-field evaluations spent
    """

    z_half: torch.Tensor
    half_map: torch.Tensor | None
    velocity_half: torch.Tensor
    velocity_start: torch.Tensor
    samples: torch.Tensor
    n_rhs_evals: int


def mirrored(z: torch.Tensor, n_dofs: int) -> torch.Tensor:
    """``R z`` ``(..., 2n)``: the state with its velocities reversed."""
    return torch.cat([z[..., :n_dofs], -z[..., n_dofs:]], dim=-1)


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

    def evaluate_half(
        self,
        z0: torch.Tensor,
        period: float,
        *,
        with_tangents: bool = True,
        fractions: Sequence[float] = (1.0,),
    ) -> HalfPeriodResult:
        """Integrate half of ``period`` [s] from ``z0`` ``(2n,)``, with ``N`` by batched tangents.

        ``fractions`` are of the whole period, as for :meth:`evaluate` (see
        :class:`HalfPeriodResult` for those past one half)."""
        n = self.model.n_dofs
        if z0.shape != (2 * n,):
            raise ValueError(f"z0 must have shape ({2 * n},), got {tuple(z0.shape)}")
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        requested = [float(f) for f in fractions]
        # a fraction f of the period past one half is the mirror image of 1 - f
        halves = sorted({2.0 * min(f, 1.0 - f) for f in requested} - {0.0} | {1.0})
        steps = self.integrator.half_period_steps(self.model, float(period))
        early = [k / steps for k in (1, 2) if steps is not None and k < steps]
        outputs = sorted(set(halves) | set(early))
        tangents = torch.eye(2 * n, dtype=z0.dtype) if with_tangents else None
        result = self.integrator.propagate_half(self.model, z0, float(period), tangents=tangents, fractions=outputs)
        state_at = dict(zip(outputs, result.states))
        state_at[0.0] = z0
        samples = torch.stack([state_at[2.0 * f] if f <= 0.5 else mirrored(state_at[2.0 * (1.0 - f)], n)
                               for f in requested])
        z_half = state_at[1.0]
        velocity_half = result.velocity_end
        with torch.no_grad():
            if velocity_half is None:
                velocity_half = self.model.vector_field(z_half)
            if len(early) == 2:
                step = 0.5 * float(period) / steps
                one, two = state_at[early[0]][n:], state_at[early[1]][n:]
                acceleration = (16.0 * one - 2.0 * two) / (12.0 * step)
                velocity_start = torch.cat([torch.zeros_like(acceleration), acceleration])
            else:
                velocity_start = self.model.vector_field(z0)
        half_map = None if result.tangents is None else result.tangents.T.contiguous()
        return HalfPeriodResult(z_half, half_map, velocity_half, velocity_start, samples, result.n_rhs_evals)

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

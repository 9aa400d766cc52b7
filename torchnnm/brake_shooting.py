"""Shooting on half the period for brake orbits, whose velocities all vanish at ``t = 0``.

The conservative system ``M x'' + K x + f_nl(x) = 0`` is reversible: with ``R = diag(I, -I)``,
``z(t)`` is a motion if and only if ``R z(-t)`` is one. An orbit that starts at rest, ``v(0) = 0``
(a brake orbit: the NNMs of a backbone, and of the tongues of symmetric orbits that grow out of
it, start at a turning point), is periodic with period ``T`` if and only if it is at rest again at
``T/2``. The second half is then the first one run backwards and mirrored, ``z(T - t) = R z(t)``.
So the shooting integrates half a period:

    F(z0, T) = [v0; 2 v(T/2; z0, T)] = 0,     h(z0) = 0,

with the ``2n + 1`` unknowns ``(z0, T)`` of :class:`~torchnnm.shooting.ShootingProblem`, so the
corrector and the continuation are unchanged. The Jacobian needs ``N = dz(T/2)/dz0``: the tangents
over half the period. The monodromy is ``Phi = R N^-1 R N``. That holds for a reversible discrete
map as well: the Strang splitting and its symmetric compositions are reversible. It is assembled
only where the multipliers are wanted (:attr:`~torchnnm.shooting.ShootingEvaluation.monodromy`).

The factor 2: a velocity error ``delta`` at ``T/2`` leaves a whole-period residual ``z(T) - z0`` of
about ``R N^-1 R [0; 2 delta]``, so ``tol`` on ``||F|| / ||z0||`` means what it means for the
whole-period problem.

Only orbits with this symmetry are found. Where non-symmetric orbits branch off, the multipliers
show it (they are counted as ever), but this Jacobian stays regular. Switching onto such a branch
needs the whole-period problem (:meth:`BrakeShootingProblem.whole_period`).
"""
from __future__ import annotations

import torch

from .flow import FlowResult, HalfPeriodResult
from .shooting import ResidualRows, ShootingEvaluation, ShootingProblem


class BrakeShootingProblem(ShootingProblem):
    """``F(z0, T) = [v0; 2 v(T/2)]`` with the phase row (module docstring)."""

    def whole_period(self) -> ShootingProblem:
        """The same orbits' shooting over the whole period, which also finds non-symmetric ones."""
        return ShootingProblem(self.flow, self.phase, fractions=self.fractions)

    def evaluate(self, z0: torch.Tensor, period: float, *,
                 jacobian_of: ShootingEvaluation | None = None) -> ShootingEvaluation:
        """Integrate half a period with ``N`` and assemble residuals and Jacobian; with
        ``jacobian_of``, the trajectory alone, keeping that evaluation's Jacobian and ``N``."""
        half = self.flow.evaluate_half(z0, period, with_tangents=jacobian_of is None, fractions=self.fractions)
        n = self.model.n_dofs
        residual = torch.cat([z0[n:], 2.0 * half.z_half[n:]])
        flow = _whole_period_view(half)
        if jacobian_of is not None:
            kept = ShootingEvaluation(z0=z0, period=float(period), residual=residual, phase=self.phase.value(z0),
                                      jacobian=jacobian_of.jacobian, flow=flow, rows=ResidualRows.VELOCITIES,
                                      half_map=jacobian_of.half_map)
            if "monodromy" in jacobian_of.__dict__:  # already assembled: keep it too
                kept.__dict__["monodromy"] = jacobian_of.__dict__["monodromy"]
            return kept
        assert half.half_map is not None
        size = 2 * n
        jacobian = torch.zeros(size + 1, size + 1, dtype=z0.dtype)
        jacobian[:n, n:size] = torch.eye(n, dtype=z0.dtype)
        jacobian[n:size, :size] = 2.0 * half.half_map[n:]
        jacobian[n:size, size] = half.velocity_half[n:]  # d(2 v(T/2))/dT = 2 * (1/2) v'(T/2)
        jacobian[size, :size] = self.phase.gradient(z0)
        return ShootingEvaluation(z0=z0, period=float(period), residual=residual, phase=self.phase.value(z0),
                                  jacobian=jacobian, flow=flow, rows=ResidualRows.VELOCITIES,
                                  half_map=half.half_map)


def _whole_period_view(half: HalfPeriodResult) -> FlowResult:
    """The half period's result in the whole period's terms: samples and ``z_end`` by the mirror
    symmetry, ``velocity_end = dz/dt(T) = dz/dt(0)``, no monodromy (it comes from ``N``)."""
    return FlowResult(z_end=half.samples[-1], monodromy=None, velocity_end=half.velocity_start,
                      samples=half.samples, n_rhs_evals=half.n_rhs_evals)

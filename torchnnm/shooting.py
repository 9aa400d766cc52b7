"""Shooting residual and phase conditions for periodic orbits of the autonomous system.

The augmented two-point boundary-value problem (seed Eq. 6) is

    H(z0, T) = z(T; z0) - z0 = 0,     h(z0) = 0,

with Jacobian blocks ``dH/dz0 = Phi - I`` (seed Eq. 10), ``dH/dT = g(z(T))`` and ``dh/dz0``.

Phase conditions
----------------
``VelocityPhase(dof)``: ``h = v_dof(0)``; the orbit starts where DOF ``dof`` reaches an extremum.
  Every periodic orbit has such instants, so it is always satisfiable; it is the usual choice for
  backbones (Peeters et al. 2009). The *all-velocities-zero* condition is NOT used: it only holds
  for synchronous motions and fails on internal-resonance tongues.
``OrthogonalPhase``: ``h = g(z_a)' (z0 - z_a)`` with ``z_a`` the last converged point (Poincaré
  section through the anchor, orthogonal to the flow there). It is valid for any periodic orbit,
  synchronous or not, and is re-anchored after each accepted point.
"""
from __future__ import annotations

import abc
import enum
import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch

from .flow import Flow, FlowResult
from .model import StructuralModel


class AbstractPhaseCondition(abc.ABC):
    """Scalar condition ``h(z0) = 0`` that removes the time-shift freedom of periodic orbits."""

    @abc.abstractmethod
    def value(self, z0: torch.Tensor) -> torch.Tensor:
        """``h(z0)``, a 0-d tensor with units of the state."""

    @abc.abstractmethod
    def gradient(self, z0: torch.Tensor) -> torch.Tensor:
        """``dh/dz0``, shape ``(2n,)``."""

    def anchored(self, z0: torch.Tensor, model: StructuralModel) -> AbstractPhaseCondition:
        """The condition to use after ``z0`` was accepted (default: unchanged)."""
        return self


@dataclass(frozen=True)
class VelocityPhase(AbstractPhaseCondition):
    """``h = v_dof(0) = 0`` for the DOF index ``dof`` (0-based)."""

    dof: int
    n_dofs: int

    def __post_init__(self) -> None:
        if not 0 <= self.dof < self.n_dofs:
            raise ValueError(f"phase dof must be in 0..{self.n_dofs - 1}, got {self.dof}")

    def value(self, z0: torch.Tensor) -> torch.Tensor:
        return z0[self.n_dofs + self.dof]

    def gradient(self, z0: torch.Tensor) -> torch.Tensor:
        grad = torch.zeros_like(z0)
        grad[self.n_dofs + self.dof] = 1.0
        return grad


@dataclass(frozen=True)
class OrthogonalPhase(AbstractPhaseCondition):
    """``h = d' (z0 - z_a) = 0`` with ``d = g(z_a) / |g(z_a)|`` at the anchor state ``z_a``."""

    anchor: torch.Tensor
    direction: torch.Tensor

    @classmethod
    def at(cls, z0: torch.Tensor, model: StructuralModel) -> OrthogonalPhase:
        """Condition anchored at ``z0``: the section through ``z0`` orthogonal to the flow."""
        with torch.no_grad():
            velocity = model.vector_field(z0)
        norm = velocity.norm()
        if not norm > 0:
            raise ValueError("cannot anchor an orthogonal phase condition at an equilibrium (g(z0) = 0)")
        return cls(anchor=z0.clone(), direction=velocity / norm)

    def value(self, z0: torch.Tensor) -> torch.Tensor:
        return self.direction @ (z0 - self.anchor)

    def gradient(self, z0: torch.Tensor) -> torch.Tensor:
        return self.direction

    def anchored(self, z0: torch.Tensor, model: StructuralModel) -> OrthogonalPhase:
        return OrthogonalPhase.at(z0, model)


class ResidualRows(enum.Enum):
    """What the ``2n`` residual rows of a shooting evaluation hold, and so how they are scaled."""

    STATE = "state"        # z(T) - z0: displacements then velocities
    VELOCITIES = "velocities"  # [v0; 2 v(T/2)] of brake shooting (torchnnm.brake_shooting)


@dataclass(frozen=True)
class ShootingEvaluation:
    """Residuals and Jacobian of the augmented shooting problem at ``(z0, period)``.

    Attributes
    ----------
    z0 : (2n,) initial state;  period : [s]
    residual : (2n,) ``H = z(T) - z0`` (or ``[v0; 2 v(T/2)]``, see ``rows``);  phase : 0-d ``h(z0)``
    jacobian : (2n + 1, 2n + 1) ``[[dH/dz0, dH/dT], [dh/dz0, 0]]`` (seed Eq. 8 matrix:
        ``dH/dz0 = Phi - I``, ``dH/dT = g(z(T))``)
    flow : the underlying :class:`~torchnnm.flow.FlowResult` (monodromy, samples, work)
    rows : what the residual rows hold
    half_map : (2n, 2n) ``N = dz(T/2)/dz0`` of a brake evaluation, from which :attr:`monodromy`
        is assembled; ``None`` otherwise
    """

    z0: torch.Tensor
    period: float
    residual: torch.Tensor
    phase: torch.Tensor
    jacobian: torch.Tensor
    flow: FlowResult
    rows: ResidualRows = ResidualRows.STATE
    half_map: torch.Tensor | None = None

    @property
    def relative_residual(self) -> float:
        """``||H|| / ||z0||``, the seed's convergence measure."""
        return float(self.residual.norm() / self.z0.norm().clamp_min(torch.finfo(self.z0.dtype).tiny))

    @functools.cached_property
    def monodromy(self) -> torch.Tensor:
        """``Phi = dz(T)/dz0`` ``(2n, 2n)``: the flow's, or for a brake orbit ``R N^-1 R N``
        (:mod:`torchnnm.brake_shooting`), assembled on first use."""
        if self.flow.monodromy is not None:
            return self.flow.monodromy
        if self.half_map is None:
            raise ValueError("this evaluation was integrated without tangents: it has no monodromy")
        return monodromy_of_brake_orbit(self.half_map)

    def row_scale(self, state_scale: torch.Tensor) -> torch.Tensor:
        """Scale ``(2n,)`` of the residual rows from that of the state ``(2n,)``."""
        if self.rows is ResidualRows.STATE:
            return state_scale
        velocities = state_scale[state_scale.shape[0] // 2:]
        return torch.cat([velocities, velocities])


def monodromy_of_brake_orbit(half_map: torch.Tensor) -> torch.Tensor:
    """``Phi = R N^-1 R N`` ``(2n, 2n)`` from the half-period map ``N`` ``(2n, 2n)`` of a brake
    orbit of a reversible map (``R`` reverses velocities; the second half is the first one run
    backwards and mirrored)."""
    n = half_map.shape[0] // 2
    reversed_map = half_map.clone()
    reversed_map[n:] = -reversed_map[n:]                        # R N
    phi = torch.linalg.solve(half_map, reversed_map)          # N^-1 R N
    phi[n:] = -phi[n:]
    return phi


class ShootingProblem:
    """``F(z0, T) = [H; h]`` for one model, flow and phase condition."""

    def __init__(
        self, flow: Flow, phase: AbstractPhaseCondition, *, fractions: Sequence[float] = (1.0,)
    ) -> None:
        self.flow = flow
        self.phase = phase
        self.fractions = tuple(fractions)

    @property
    def model(self) -> StructuralModel:
        return self.flow.model

    def with_phase(self, phase: AbstractPhaseCondition) -> ShootingProblem:
        """The same problem with another phase condition."""
        return type(self)(self.flow, phase, fractions=self.fractions)

    def with_flow(self, flow: Flow) -> ShootingProblem:
        """The same problem on another flow (another model or integrator)."""
        return type(self)(flow, self.phase, fractions=self.fractions)

    def with_fractions(self, fractions: Sequence[float]) -> ShootingProblem:
        """The same problem sampling the orbit at other ``fractions`` of the period."""
        return type(self)(self.flow, self.phase, fractions=fractions)

    def evaluate(self, z0: torch.Tensor, period: float, *,
                 jacobian_of: ShootingEvaluation | None = None) -> ShootingEvaluation:
        """Integrate one period with the monodromy and assemble residuals and Jacobian.

        With ``jacobian_of`` only the trajectory is integrated and that evaluation's Jacobian and
        monodromy are kept (see :attr:`~torchnnm.newton.NewtonConfig.reuse_final_jacobian`).
        """
        if jacobian_of is not None:
            flow = self.flow.evaluate(z0, period, with_monodromy=False, fractions=self.fractions)
            flow = replace(flow, monodromy=jacobian_of.flow.monodromy)
            return ShootingEvaluation(z0=z0, period=float(period), residual=flow.z_end - z0,
                                      phase=self.phase.value(z0), jacobian=jacobian_of.jacobian, flow=flow)
        flow = self.flow.evaluate(z0, period, with_monodromy=True, fractions=self.fractions)
        size = z0.shape[0]
        jacobian = torch.zeros(size + 1, size + 1, dtype=z0.dtype)
        jacobian[:size, :size] = flow.monodromy - torch.eye(size, dtype=z0.dtype)
        jacobian[:size, size] = flow.velocity_end
        jacobian[size, :size] = self.phase.gradient(z0)
        return ShootingEvaluation(
            z0=z0,
            period=float(period),
            residual=flow.z_end - z0,
            phase=self.phase.value(z0),
            jacobian=jacobian,
            flow=flow,
        )

"""The contract of an integrator in the registry.

An integrator propagates the state ``z = [x; v]`` of a :class:`~torchnnm.model.StructuralModel`
over one period together with a batch of tangent vectors (the variational equations,
seed Eqs. 11-12). Shooting and continuation only ever see this interface, so integrators that
exploit structure (modal coordinates, low-rank nonlinearity) plug in without touching them.

Implementer's contract
----------------------
1. ``propagate(model, z0, period, tangents=..., fractions=...)`` integrates ``z' = g(z)`` from
   ``t = 0`` to ``t = period`` starting at ``z0`` of shape ``(2n,)`` or ``(B, 2n)``.
2. It returns the states at ``t = f * period`` for each ``f`` in ``fractions`` (ascending, in
   ``(0, 1]``, the last one ``1``) with shape ``(len(fractions), *z0.shape)``.
3. When ``tangents`` ``(m, 2n)`` is given (only with an unbatched ``z0``), it also returns their
   images ``dz(period)/dz0 @ tangent`` as rows ``(m, 2n)``: with ``tangents = I`` the rows are the
   transposed monodromy matrix. Tangents must be the derivative of the map actually computed, so
   Newton sees a consistent Jacobian.
4. It counts vector-field evaluations in ``n_rhs_evals``.
5. Accuracy options are relative, so results do not change with a uniform scaling of units.
"""
from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import torch

from ..elements.base import ConnectionElement
from ..model import StructuralModel


ESCAPE_FACTOR = 1e3
"""A state this many times the orbit's scale (:func:`state_scale`) has left any periodic orbit near
the guess: the integration stops there instead of following a blow-up to step underflow."""


class IntegrationError(RuntimeError):
    """One period could not be integrated: step underflow, a non-finite state, the state leaving
    ``ESCAPE_FACTOR`` times the orbit's scale, or too many steps. The corrector treats it as a
    failed guess (a rejected step), never as the end of the run."""


@dataclass(frozen=True)
class Propagation:
    """What an integrator returns for one period.

    Attributes
    ----------
    states : (k, *z0.shape) states at the requested fractions of the period
    tangents : (m, 2n) propagated tangent vectors at ``t = period``, or ``None``
    n_rhs_evals : number of vector-field evaluations (each covering the whole batch)
    velocity_end : (*z0.shape) the time derivative of the integrator's own discrete orbit at
        ``t = period``, for integrators whose discrete map differs from the flow by more than the
        vector field can tell (stiff modes stepped at ``omega h ~ 1``); ``None``: use ``g(z(T))``
    """

    states: torch.Tensor
    tangents: torch.Tensor | None
    n_rhs_evals: int
    velocity_end: torch.Tensor | None = None


class AbstractIntegrator(abc.ABC):
    """Propagates a model's state, and optionally tangent vectors, over one period."""

    name: ClassVar[str]

    @abc.abstractmethod
    def propagate(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        """Integrate over ``[0, period]`` [s]; see the module docstring for the contract."""

    def half_period_steps(self, model: StructuralModel, period: float) -> int | None:
        """Steps of this integrator's map over half of ``period`` [s]; ``None`` for adaptive ones."""
        return None

    def propagate_half(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        """Integrate over ``[0, period / 2]`` with the map used over the whole ``period`` [s];
        ``fractions`` are of the half period. Default: :meth:`propagate` over ``period / 2``."""
        return self.propagate(model, z0, 0.5 * period, tangents=tangents, fractions=fractions)

    def period_derivative(self, model: StructuralModel, z0: torch.Tensor, period: float) -> torch.Tensor:
        """``dz(T)/dT`` ``(2n,)`` of this integrator's map at ``(z0, period)``, for derivatives that
        must be those of the discrete map (:mod:`torchnnm.sensitivity`). Default: the end velocity
        the propagation reports, else ``g(z(T))``; an integrator whose map is far from the flow
        overrides it."""
        propagation = self.propagate(model, z0, period)
        if propagation.velocity_end is not None:
            return propagation.velocity_end
        with torch.no_grad():
            return model.vector_field(propagation.states[-1])


NEWTON_TOL_PER_RTOL = 100.0
"""An integration error of ``rtol`` per step floors the periodicity residual at about this many times
``rtol`` (measured: torchdiffeq dopri8 at rtol 1e-10 stalls near 2.5e-9 on the 2-DOF's mode 2)."""


def law_parameter_derivative(element: ConnectionElement, name: str, d: torch.Tensor, d_dot: torch.Tensor
                             ) -> torch.Tensor:
    """``d law / d p`` ``(S,)`` of ``element``'s scalar parameter ``name`` at ``S`` deformations ``d``
    (and rates ``d_dot``), each its own: one autograd call on the parameter repeated once per
    sample, which the elementwise laws broadcast. The element's parameter is put back afterwards."""
    original = getattr(element, name)
    repeated = original.detach().reshape(()).expand(d.shape[0]).clone().requires_grad_(True)
    try:
        setattr(element, name, repeated)
        with torch.enable_grad():
            (derivative,) = torch.autograd.grad(element.law(d, d_dot).sum(), repeated, allow_unused=True)
    finally:
        setattr(element, name, original)
    return torch.zeros_like(repeated) if derivative is None else derivative


def supported_newton_tol(integrator: AbstractIntegrator) -> float:
    """Smallest Newton tolerance the integrator's accuracy supports: ``NEWTON_TOL_PER_RTOL * rtol``,
    or 0 for an integrator without an ``rtol`` (fixed step counts, whose map is smooth)."""
    rtol = getattr(integrator, "rtol", None)
    return 0.0 if rtol is None else NEWTON_TOL_PER_RTOL * float(rtol)


def check_fractions(fractions: Sequence[float]) -> list[float]:
    """Validate output fractions: ascending, within ``(0, 1]``, ending at ``1``."""
    values = [float(f) for f in fractions]
    if not values or values[-1] != 1.0:
        raise ValueError(f"fractions must end with 1.0, got {values}")
    if any(b <= a for a, b in zip(values, values[1:])) or values[0] <= 0.0:
        raise ValueError(f"fractions must be ascending within (0, 1], got {values}")
    return values


def state_scale(model: StructuralModel, z0: torch.Tensor, period: float) -> torch.Tensor:
    """Per-component magnitude ``(2n,)`` of the orbit through ``z0``, used for relative tolerances.

    Displacements get ``max(|x0|, |v0| / w)`` and velocities ``w`` times that, ``w = 2 pi / period``,
    so the scale follows any uniform change of length or mass units.
    """
    omega = 2.0 * torch.pi / period
    x0, v0 = z0.reshape(-1, 2 * model.n_dofs).split(model.n_dofs, dim=-1)
    length = torch.maximum(x0.abs().max(), v0.abs().max() / omega)
    length = length.clamp_min(torch.finfo(z0.dtype).tiny)
    n = model.n_dofs
    return torch.cat([length.expand(n), (length * omega).expand(n)])

"""The modal splitting's discrete map as a differentiable torch graph, for reverse-mode derivatives.

:class:`~torchnnm.integrators.modal_splitting.ModalSplittingIntegrator` works without graphs: its
modal data come from scipy and its tangents are propagated by hand. Derivatives with respect to
the mass and stiffness matrices change the modal data themselves, so the reverse pass of
:mod:`torchnnm.sensitivity` rebuilds the same map from the model's parameters here:

- the modal data from ``torch.linalg.eigh`` of ``L^-1 K L^-T`` (``M = L L'``), ``Phi = L^-T Y``,
  so that frequencies, shapes and couplings carry the graph of ``M`` and ``K``;
- the same step count, composition, kicks and start and end corrections as the integrator;
- where modes are condensed, the deformation ``d`` of ``d + G s(d) = reach`` is solved without a
  graph (by the integrator's own kick), then entered as one Newton step from that solution,
  ``d* - (I + G S)^-1 (d* + G s(d*) - reach)``: its value is ``d*`` and its derivative the implicit
  one, ``(I + G S)^-1 (d reach - dG s)``.

The map differs from the integrator's by round-off only (torch's and scipy's eigensolvers). The
eigen-derivative needs distinct frequencies; a double mode makes it ill-conditioned.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch

from ..elements import ConnectionElement
from ..model import StructuralModel
from .modal_splitting import ModalSplittingIntegrator, _Kick, _modal_data, _rotation, composition


def _graph_modal_data(model: StructuralModel, reference: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``omega`` ``(n,)`` [rad/s] and mass-normalised ``Phi`` ``(n, n)`` with the graph of ``M``, ``K``,
    each column signed like the same column of ``reference`` (the integrator's shapes), so that both
    use the same modal coordinates."""
    cholesky = torch.linalg.cholesky(model.mass)
    half = torch.linalg.solve_triangular(cholesky, model.stiffness, upper=False)
    symmetric = torch.linalg.solve_triangular(cholesky, half.T, upper=False)
    eigenvalues, vectors = torch.linalg.eigh(0.5 * (symmetric + symmetric.T))
    positive = eigenvalues > 0
    omega = torch.where(positive, torch.sqrt(torch.where(positive, eigenvalues, torch.ones_like(eigenvalues))),
                        torch.zeros_like(eigenvalues))
    shapes = torch.linalg.solve_triangular(cholesky.T, vectors, upper=True)
    signs = torch.where((shapes.detach() * reference).sum(0) < 0, -1.0, 1.0).to(shapes.dtype)
    return omega, shapes * signs


def _element_forces(elements: Sequence[ConnectionElement], d: torch.Tensor) -> torch.Tensor:
    """``s(d)`` ``(m_e,)`` from each element's own law (differentiable in its parameters)."""
    rate = torch.zeros((), dtype=d.dtype)
    if not elements:
        return d.new_zeros(0)
    return torch.stack([element.law(d[i], rate) for i, element in enumerate(elements)])


def splitting_end_with_graph(integrator: ModalSplittingIntegrator, model: StructuralModel, z0: torch.Tensor,
                             period: float, *, solver_model: StructuralModel | None = None) -> torch.Tensor:
    """``z(T)`` ``(2n,)`` of ``integrator``'s map over ``period`` [s] from ``z0`` ``(2n,)``,
    differentiable in ``model``'s mass, stiffness and element parameters (not in ``z0``).
    ``solver_model``: the same model without graphs (default ``model``), whose modal data give the
    step count and the mode partition and whose kicks solve the condensation."""
    solver_model = model if solver_model is None else solver_model
    frozen = _modal_data(solver_model)
    dynamic = integrator._dynamic(frozen)
    steps = integrator.step_count(solver_model, period)
    step = period / steps
    solver = _Kick(frozen, dynamic)  # solves the condensation without a graph
    omega, shapes = _graph_modal_data(model, frozen.shapes)
    elements = [e for e in model.elements if e.conservative]  # those of the solver model, in its order
    localisation = torch.stack([e.localisation for e in elements]) if elements else \
        torch.zeros(0, model.n_dofs, dtype=z0.dtype)
    coupling = localisation @ shapes
    static = ~dynamic
    safe = torch.where(static, omega, torch.ones_like(omega))
    response = coupling * static / safe**2
    flexibility = response @ coupling.T
    coupling_dynamic = coupling * dynamic
    eye = torch.eye(coupling.shape[0], dtype=z0.dtype)

    def kick(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        reach = q @ coupling.T
        if not solver.condensed:
            force = _element_forces(elements, reach)
            return force @ coupling_dynamic, force
        _, solved, _, stiffness = solver(q.detach(), with_stiffness=True)
        solved = solved.detach()
        residual = solved + _element_forces(elements, solved) @ flexibility.T - reach
        d = solved - torch.linalg.solve(eye + flexibility * stiffness.detach().unsqueeze(-2), residual)
        force = _element_forces(elements, d)
        return force @ coupling_dynamic, force

    n = model.n_dofs
    x0, v0 = z0.detach().split(n)
    to_modal = model.mass @ shapes
    q, p = x0 @ to_modal, v0 @ to_modal
    if solver.condensed:
        q = q + _element_forces(elements, q @ coupling.T) @ response
    substeps = [(0.5 * fraction * step, *_rotation(omega, fraction * step)) for fraction in composition(integrator.order)]
    modal_force, force = kick(q)
    for _ in range(steps):
        for half, cos, sin_over, omega_sin in substeps:
            p = p - half * modal_force
            q, p = cos * q + sin_over * p, cos * p - omega_sin * q
            modal_force, force = kick(q)
            p = p - half * modal_force
    if solver.condensed:
        q = q - force @ response
    return torch.cat([q @ shapes.T, p @ shapes.T])

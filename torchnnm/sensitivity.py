"""Derivatives of NNM points with respect to model parameters, by implicit differentiation.

A converged NNM point ``y = (z0, T)`` solves

    R(y; p) = [z(T; z0, p) - z0;  h(z0);  E(z0; p) - E*] = 0,

the shooting residual, the phase condition and the energy constraint: the derivative is taken **at
fixed energy** ``E*`` (and fixed phase condition). ``R`` has ``2n + 2`` rows for ``2n + 1`` unknowns
and one dependent row (energy conservation: ``grad E' (Phi - I) = 0``), so with the bordered
Jacobian ``J = dR/dy`` the implicit function theorem gives ``dy/dp = -J^+ dR/dp`` (Moore-Penrose).

:func:`nnm_at_energy` returns ``z0``, ``T`` and the frequency as tensors whose graph reaches the
model's parameters (``model.named_parameters()``: ``mass``, ``stiffness``,
``nonlinearity.<k>.<name>``). ``J`` is the corrector's Jacobian at the converged point (monodromy
from the sensitivity equations), with the integrator's own ``dz(T)/dT`` as its period column.
``dR/dp`` comes

- for scalar parameters of connection elements, from the integrator's forward-mode parameter
  tangents of its own discrete map (``parameter_tangents`` of ``fixed_dopri8`` and
  ``modal_splitting``: about one shooting iteration), then ``dy/dp`` by least squares;
- otherwise (matrices among the parameters), from the adjoint: for cotangents ``ybar``,
  ``lambda = J (J'J)^-1 ybar`` and ``-lambda' dR/dp`` for every parameter at once, the
  vector-Jacobian product of ``z(T; p)`` from one reverse pass through a differentiable
  Dormand-Prince 8 orbit (at ``fixed_dopri8``'s step count, else one converged to
  :data:`~torchnnm.differentiable_orbit.MAP_RTOL`).

Second derivatives are not supported.
"""
from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import torch

from .continuation import ContinuationConfig
from .differentiable_orbit import converged_steps, dopri8_map, parameter_field
from .events import DetectionConfig
from .integrators import DEFAULT_INTEGRATOR, AbstractIntegrator, make_integrator
from .elements import ConnectionElement
from .model import StructuralModel
from .shooting import AbstractPhaseCondition, OrthogonalPhase, VelocityPhase

class SensitivityError(ValueError):
    """A parameter cannot be differentiated with respect to; the message names it."""


@dataclass(frozen=True)
class NNMPoint:
    """One NNM orbit at a given energy, differentiable in the model's parameters.

    Attributes
    ----------
    z0 : (2n,) initial state [m, m/s] on the phase condition ``v_{phase_dof}(0) = 0``
    period : 0-d tensor [s];  freq_hz : 0-d tensor [Hz], ``1 / period`` on a backbone (``k / period``
        where the orbit repeats ``k`` times)
    energy : the energy it was computed at [J];  mode : linear mode of its branch (1-based)
    phase_dof : index of the DOF whose velocity is zero at ``t = 0``
    parameter_names : the parameters the graph reaches, as in ``model.named_parameters()``
    """

    z0: torch.Tensor
    period: torch.Tensor
    freq_hz: torch.Tensor
    energy: float
    mode: int
    phase_dof: int
    parameter_names: tuple[str, ...]


def differentiable_parameters(model: StructuralModel) -> dict[str, torch.nn.Parameter]:
    """The parameters an NNM of ``model`` depends on: ``mass``, ``stiffness`` and those of its
    conservative elements (a dissipative element is left out of the NNM problem)."""
    used = {id(p) for e in model.elements if e.conservative for p in e.parameters()}
    used |= {id(model.mass), id(model.stiffness)}
    return {name: p for name, p in model.named_parameters() if id(p) in used}


def select_parameters(model: StructuralModel, names: Sequence[str] | None) -> dict[str, torch.nn.Parameter]:
    available = differentiable_parameters(model)
    if names is None:
        return {name: p for name, p in available.items() if p.requires_grad}
    every = dict(model.named_parameters())
    chosen = {}
    for name in names:
        if name not in every:
            raise SensitivityError(f"parameters: {name!r} is not a parameter of model {model.name!r}; it has "
                                   f"{sorted(every)}")
        if name not in available:
            raise SensitivityError(f"parameters: {name!r} belongs to a dissipative element, which the NNM (a periodic "
                                   "orbit of the conservative system) does not depend on")
        if not available[name].requires_grad:
            raise SensitivityError(f"parameters: {name!r} is frozen (requires_grad=False); select it with "
                                   f"model.get_parameter({name!r}).requires_grad_()")
        chosen[name] = available[name]
    return chosen


def _map_steps(integrator: AbstractIntegrator | None) -> int | None:
    """The step count of the integrator's last monodromy when its map is fixed-step Dormand-Prince 8
    (:class:`~torchnnm.integrators.fixed_dopri8.FixedStepDopri8Integrator`): the differentiable
    orbit then is the same discrete map, consistent with ``J``; otherwise ``None`` (converge one)."""
    return getattr(integrator, "tangent_steps", None) if getattr(integrator, "name", "") == "fixed_dopri8" else None


def element_attributes(model: StructuralModel, parameters: Sequence[torch.Tensor]) -> list[tuple[int, str]] | None:
    """``(element index, attribute)`` of each parameter when all are scalar (0-d) parameters of
    connection elements of ``model``, else ``None``."""
    located = []
    for parameter in parameters:
        found = [(index, name) for index, element in enumerate(model.elements) if isinstance(element, ConnectionElement)
                 for name, value in element._parameters.items() if value is parameter and value.dim() == 0]
        if len(found) != 1:
            return None
        located.append(found[0])
    return located


class Constraint(Protocol):
    """The point's last row ``c(z0, T; p) = c*``: the energy (:class:`EnergyConstraint`) or, for
    example, an amplitude (:class:`~torchnnm.fixed_amplitude.FirstHarmonicAmplitude`)."""

    def gradients(self, model: StructuralModel, z0: torch.Tensor, period: float,
                  parameters: Sequence[torch.Tensor]) -> tuple[float, torch.Tensor, list[torch.Tensor]]:
        """``c``, ``dc/d(z0, T)`` ``(2n + 1,)`` and ``dc/dp`` for each of ``parameters`` (their shapes)."""


class EnergyConstraint:
    """The total energy [J] of ``z0``: derivatives at fixed energy."""

    def gradients(self, model: StructuralModel, z0: torch.Tensor, period: float,
                  parameters: Sequence[torch.Tensor]) -> tuple[float, torch.Tensor, list[torch.Tensor]]:
        with torch.enable_grad():
            state = z0.detach().clone().requires_grad_(True)
            energy = model.energy(state)
            rates = torch.autograd.grad(energy, [state, *parameters], allow_unused=True)
        rate_y = torch.cat([rates[0], torch.zeros(1, dtype=z0.dtype)])
        return float(energy.detach()), rate_y, [torch.zeros_like(p) if g is None else g
                                                for p, g in zip(parameters, rates[1:])]


class PointLinearisation:
    """What the backward pass needs at a converged point: ``J``, the model and the orbit.

    ``J = [[Phi - I, dz(T)/dT], [dh/dz0, 0], [dc/dz0, dc/dT]]`` with the monodromy ``Phi`` of the
    converged point, the integrator's own ``dz(T)/dT`` (``g(z0)`` without an integrator) and the
    constraint's gradient (the energy's by default). ``dR/dp`` comes, for scalar parameters of
    connection elements and an integrator that offers it (``parameter_tangents``), from
    forward-mode tangents of its own discrete map (about one tangent pass of a row per parameter);
    otherwise from one reverse pass through the integrator's own map as a graph where it offers one
    (``end_with_graph``: the modal splitting), else through a differentiable Dormand-Prince 8 orbit
    at the integrator's step count or a converged one.
    """

    def __init__(self, model: StructuralModel, phase: AbstractPhaseCondition, z0: torch.Tensor, period: float,
                 monodromy: torch.Tensor, parameters: dict[str, torch.nn.Parameter],
                 integrator: AbstractIntegrator | None = None, constraint: Constraint | None = None) -> None:
        self.model, self.z0, self.period, self.parameters = model, z0, period, parameters
        self.integrator = integrator
        self.solver_model = frozen_conservative(model)  # the integrator's calls need no graph (and may swap parameters)
        constraint = constraint if constraint is not None else EnergyConstraint()
        size = z0.shape[0]
        with torch.no_grad():
            if integrator is not None:  # dz(T)/dT of the integrator's own map (a splitting's differs from g);
                # a copy, so that the branch's integrator keeps its step memory (resumes stay bit-identical)
                velocity = copy.deepcopy(integrator).period_derivative(self.solver_model, z0, period)
            else:
                velocity = model.vector_field(z0)
        _, constraint_rate, self.constraint_rates = constraint.gradients(model, z0, period, list(parameters.values()))
        jacobian = torch.zeros(size + 2, size + 1, dtype=z0.dtype)
        jacobian[:size, :size] = monodromy - torch.eye(size, dtype=z0.dtype)
        jacobian[:size, size] = velocity
        jacobian[size, :size] = phase.gradient(z0)
        jacobian[size + 1] = constraint_rate
        self.jacobian = jacobian
        self.steps = _map_steps(integrator)  # the monodromy's discrete map, before the integrator moves on
        self._derivatives: tuple[torch.Tensor | None] | None = None

    def _forward_derivatives(self) -> torch.Tensor | None:
        """``dy/dp = -J^+ dR/dp`` ``(2n + 1, P)`` by forward mode (computed once, on the first call),
        or ``None`` where it is not offered."""
        if self._derivatives is None:
            self._derivatives = (self._forward_solve(),)
        return self._derivatives[0]

    def _forward_solve(self) -> torch.Tensor | None:
        leaves = list(self.parameters.values())
        located = element_attributes(self.model, leaves)
        offered = getattr(self.integrator, "parameter_tangents", None)
        if located is None or offered is None:
            return None
        end_tangents = offered(self.solver_model, self.z0, self.period, located, self.steps)
        if end_tangents is None:
            return None
        size = self.z0.shape[0]
        rhs = torch.zeros(size + 2, len(leaves), dtype=self.z0.dtype)
        rhs[:size] = end_tangents.T
        rhs[size + 1] = torch.stack([c.reshape(()) for c in self.constraint_rates])
        return -torch.linalg.lstsq(self.jacobian, rhs).solution

    def vjp(self, z0_bar: torch.Tensor, period_bar: torch.Tensor) -> list[torch.Tensor]:
        """``ybar' dy/dp`` for every parameter, ``ybar = [z0_bar; period_bar]``."""
        y_bar = torch.cat([z0_bar, period_bar.reshape(1)])
        leaves = list(self.parameters.values())
        derivatives = self._forward_derivatives()
        if derivatives is not None:
            return [(y_bar @ derivatives[:, i]).reshape(p.shape) for i, p in enumerate(leaves)]
        # reverse mode: -lambda' dR/dp with lambda = J (J'J)^-1 ybar, J = Q R so J (J'J)^-1 = Q R^-T
        q, r = torch.linalg.qr(self.jacobian)
        lam = q @ torch.linalg.solve_triangular(r.T, y_bar.unsqueeze(-1), upper=False).squeeze(-1)
        size = self.z0.shape[0]
        with torch.enable_grad():
            grads = torch.autograd.grad(self._end_with_graph(), leaves, grad_outputs=lam[:size], allow_unused=True)
        return [-(torch.zeros_like(p) if g is None else g) - lam[size + 1] * c
                for p, g, c in zip(leaves, grads, self.constraint_rates)]

    def _end_with_graph(self) -> torch.Tensor:
        """``z(T)`` differentiable in the parameters: the integrator's own map where it offers one
        (modal splitting), else Dormand-Prince 8 at the monodromy's step count or a converged one."""
        offered = getattr(self.integrator, "end_with_graph", None)
        if offered is not None:
            return offered(self.model, self.z0, self.period, solver_model=self.solver_model)
        steps = self.steps or converged_steps(self.model, self.z0, self.period)
        return dopri8_map(parameter_field(self.model), self.z0, torch.tensor(self.period, dtype=self.z0.dtype), steps)


class ImplicitPoint(torch.autograd.Function):
    """``(z0, T)`` of a converged point as a function of the parameters (forward: the solved values)."""

    @staticmethod
    def forward(ctx, linearisation: PointLinearisation, *parameters: torch.Tensor):  # noqa: ANN001, ANN205
        ctx.linearisation = linearisation
        return linearisation.z0.clone(), torch.tensor(linearisation.period, dtype=linearisation.z0.dtype)

    @staticmethod
    def backward(ctx, z0_bar: torch.Tensor, period_bar: torch.Tensor):  # noqa: ANN001, ANN205
        return (None, *ctx.linearisation.vjp(z0_bar, period_bar))


def frozen_conservative(model: StructuralModel) -> StructuralModel:
    """The conservative part of ``model`` on copies of its parameters that need no gradient (for the solver)."""
    return copy.deepcopy(model.conservative_part()).requires_grad_(False)


def resolve_parameter_names(model: StructuralModel, names: Sequence[str]) -> list[str]:
    """Full names (``nonlinearity.0.k3``) of ``names``; a bare key (``k3``) names the one parameter
    that ends with it. Raises :class:`SensitivityError` naming an unknown or ambiguous entry."""
    every = [name for name, _ in model.named_parameters()]
    resolved = []
    for name in names:
        matches = [name] if name in every else [full for full in every if full.endswith("." + name)]
        if len(matches) != 1:
            why = "is not a parameter" if not matches else f"is ambiguous ({', '.join(matches)})"
            raise SensitivityError(f"sensitivities: {name!r} {why} of model {model.name!r}; its parameters are "
                                   f"{', '.join(every)}")
        resolved.append(matches[0])
    return resolved


class BranchSensitivity:
    """``d freq_hz / d p`` [Hz per unit of ``p``] at fixed energy for the points of a branch.

    integrator : the branch's integrator (its step count is reused, see :func:`_map_steps`)
    names : scalar parameters (full or bare names, see :func:`resolve_parameter_names`); matrices
        (``mass``, ``stiffness``) have one derivative per entry and are refused here (use
        :func:`nnm_at_energy`).
    ``columns`` are the CSV column names ``dfreq_d_<full name>``; calling it with a converged
    :class:`~torchnnm.continuation.BranchPoint` gives their values.
    """

    def __init__(self, model: StructuralModel, names: Sequence[str], integrator: AbstractIntegrator | None = None
                 ) -> None:
        self.names = resolve_parameter_names(model, names)
        self.integrator = integrator
        self.model = frozen_conservative(model)
        available = differentiable_parameters(self.model)
        self.parameters = {}
        for name in self.names:
            if name not in available:
                raise SensitivityError(f"sensitivities: {name!r} belongs to a dissipative element, which the NNM "
                                       "does not depend on")
            if available[name].numel() != 1:
                raise SensitivityError(f"sensitivities: {name!r} is a matrix; branch columns take scalar parameters "
                                       "(differentiate matrices with nnm_at_energy)")
            self.parameters[name] = available[name].requires_grad_(True)
        self.columns = tuple(f"dfreq_d_{name}" for name in self.names)

    def __call__(self, point) -> dict[str, str]:  # noqa: ANN001 - a BranchPoint
        z0 = point.z0.detach()
        # dT/dp does not depend on the phase condition: the section through z0 orthogonal to the flow serves every point.
        phase = OrthogonalPhase.at(z0, self.model)
        linearisation = PointLinearisation(self.model, phase, z0, float(point.period), point.monodromy, self.parameters,
                                       self.integrator)
        dfreq_dperiod = -point.harmonic / float(point.period) ** 2
        grads = linearisation.vjp(torch.zeros_like(z0), torch.tensor(dfreq_dperiod, dtype=z0.dtype))
        return {column: repr(float(g)) for column, g in zip(self.columns, grads)}


def nnm_at_energy(
    model: StructuralModel,
    mode: int = 1,
    energy: float = 1.0,
    *,
    parameters: Sequence[str] | None = None,
    integrator: AbstractIntegrator | None = None,
    config: ContinuationConfig | None = None,
    energy_start: float | None = None,
) -> NNMPoint:
    """The NNM of linear mode ``mode`` (1-based) at total energy ``energy`` [J], differentiable.

    The branch is continued from the linear mode (from ``energy_start``, default
    :func:`~torchnnm.continuation.linear_mode_start`'s; event detection off) to exactly ``energy``
    (:class:`~torchnnm.continuation.config.StopConfig` ``energy_max``); the returned tensors carry a
    graph to ``parameters`` (names as in ``model.named_parameters()``; default: every parameter the
    NNM depends on that requires a gradient). ``torch.autograd.grad(point.freq_hz, [k3])`` and
    ``loss.backward()`` then give derivatives at fixed energy. Under :func:`torch.no_grad` the point
    carries no graph.
    """
    from .nnm import compute_branch

    if not energy > 0:
        raise ValueError(f"energy must be > 0 [J], got {energy}")
    chosen = select_parameters(model, parameters)
    solver_model = frozen_conservative(model)
    integrator = integrator if integrator is not None else make_integrator(DEFAULT_INTEGRATOR)
    config = config or ContinuationConfig()
    config = replace(config, stop=replace(config.stop, energy_max=float(energy)),
                     detection=DetectionConfig(enabled=False))
    result = compute_branch(solver_model, mode=mode, config=config, integrator=integrator, energy_start=energy_start)
    last = result.points[-1] if result.points else None
    if last is None or abs(last.energy - energy) > 1e-6 * energy:
        reached = "no point" if last is None else f"{last.energy:.6g} J"
        raise RuntimeError(f"the branch of mode {mode} did not reach {energy:g} J ({reached}; stop reason: "
                           f"{result.stop_reason})")
    phase: AbstractPhaseCondition = VelocityPhase(result.start.phase_dof, model.n_dofs)
    z0, period = last.z0.detach().clone(), float(last.period)
    if not chosen or not torch.is_grad_enabled():
        z0_out, period_out = z0, torch.tensor(period, dtype=z0.dtype)
    else:
        linearisation = PointLinearisation(model.conservative_part(), phase, z0, period, last.monodromy, chosen,
                                       integrator)
        z0_out, period_out = ImplicitPoint.apply(linearisation, *chosen.values())
    return NNMPoint(z0=z0_out, period=period_out, freq_hz=last.harmonic / period_out, energy=float(last.energy),
                    mode=mode,
                    phase_dof=phase.dof, parameter_names=tuple(chosen))

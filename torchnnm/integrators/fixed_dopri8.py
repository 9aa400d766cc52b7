"""Dormand-Prince 8 at a fixed step count per period, with the tangents in a second pass.

For the small and medium models users start with, the cost of torchdiffeq's adaptive solver is
Python bookkeeping per step, not arithmetic: a batched evaluation of a 2-DOF system costs a few
hundred microseconds. This integrator takes torchdiffeq's Dormand-Prince 8(7) tableau and spends
as few torch operations per stage as the structure allows:

1. **Trajectory pass.** The state rows ``Y`` ``(R, 2n)`` advance with ``N`` equal steps per period
   (each output fraction ends a segment exactly, so ``z(T/k)`` is a grid state, not an
   interpolation). For a model whose elements are all :class:`~torchnnm.elements.ConnectionElement`
   the vector field is ``Y L' - s(Y B_x, Y B_v) P`` (one linear operator, the laws of the stacked
   deformations, the rank-``m`` spread ``P = [0, (M^-1 B)']``): about five operations per stage.
2. **One derivative call per period.** The trajectory does not depend on the tangents, so the law
   derivatives at every stage of every step come from a single ``torch.autograd.grad`` call on the
   ``(13 N, m)`` stack of stage deformations (autograd stays the source of the derivative).
3. **Tangent pass.** The tangents go through the same stages with those derivatives: they are the
   exact derivative of the discrete map, so Newton converges quadratically on it.

Step count. Fixed steps make the discrete map a smooth function of ``T`` (no step-size decisions
inside Newton). ``N`` is taken from a geometric grid (ratio ``2^(1/4)``) as the fixed point of
"the fewest grid steps whose predicted embedded error estimate (order 8: ``~ N^-8``) is below
``rtol``": a call starts at the previous call's ``N``, integrates, and moves to the predicted
grid value and integrates again until the prediction stays put. So ``N`` depends only on the
orbit (a resumed run chooses what the uninterrupted one chose), and a call with tangents also
resolves the fast modes the tangents carry (their error counts too, against ``tangent_rtol``).

Other elements (not connection elements) use the model's ``vector_field`` and ``tangent_field``
at the stored stage states: slower, same contract.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torchdiffeq._impl.dopri8 import _DOPRI8_TABLEAU

from ..elements.base import ConnectionElement
from ..model import StructuralModel
from .base import (
    ESCAPE_FACTOR,
    AbstractIntegrator,
    IntegrationError,
    Propagation,
    check_fractions,
    law_parameter_derivative,
    state_scale,
)

_ORDER = 8
_STAGES = 13  # stage 14 of Dormand-Prince 8 is the next step's first (FSAL)
_GRID_BASE = 8
_GRID_RATIO = 2.0 ** 0.25
_TARGET = 0.5
"""Fraction of ``rtol`` the predicted error of the chosen step count aims at."""
_ESCAPE_CHECK_EVERY = 16
"""Steps between checks that the state stays within ``ESCAPE_FACTOR`` x the orbit's scale."""
_MAX_CHOICES = 6
"""Integrations one call may spend finding its step count (one when the count stays put)."""
_STABLE_STEP_TIMES_OMEGA = 3.7
"""Largest ``h omega`` for which Dormand-Prince 8 keeps an undamped mode: its stability function
satisfies ``|R(i y)| <= 1 + 1e-6`` up to ``y = 3.70`` on the imaginary axis."""
_BLOCK_DOFS = 16
"""From this many DOFs on, tangent rates use the operator's blocks ``[[0, I], [-M^-1 K, 0]]`` instead
of one dense product (fewer operations matter less than fewer multiply-adds there)."""
_JACOBIAN_ELEMENTS = 4_000_000
"""Largest ``stages x (2n)^2`` for which the tangent pass forms every stage's Jacobian (32 MB)."""


def _grid_value(index: int) -> int:
    """Steps per period at grid position ``index``: ``ceil(8 * 2^(index / 4))``."""
    return math.ceil(_GRID_BASE * _GRID_RATIO ** index)


def _grid_index_at_least(steps: float) -> int:
    """The first grid position with at least ``steps`` steps."""
    index = max(0, math.floor(math.log(max(steps, 1.0) / _GRID_BASE, _GRID_RATIO)))
    while _grid_value(index) < steps:
        index += 1
    while index > 0 and _grid_value(index - 1) >= steps:
        index -= 1
    return index


@dataclass
class _StepMemory:
    """Grid index of the last call, for trajectory-only calls and for calls with tangents."""

    trajectory: int | None = None
    with_tangents: int | None = None


@dataclass(frozen=True)
class _StageOperators:
    """Per-stage tangent data of :class:`_LowRankField`: transposed Jacobians, or law derivatives."""

    jacobians: Sequence[torch.Tensor] | None
    stiffness: Sequence[torch.Tensor] | None
    damping: Sequence[torch.Tensor] | None


class _LowRankField:
    """Vector field and tangent rates of a model whose elements are all connection elements."""

    def __init__(self, model: StructuralModel) -> None:
        n = model.n_dofs
        dtype = model.mass.dtype
        eye = torch.eye(n, dtype=dtype)
        zero = torch.zeros(n, n, dtype=dtype)
        operator = torch.cat([torch.cat([zero, eye], 1), torch.cat([-model.minv_stiffness, zero], 1)], 0)
        self.linear_t = operator.T.contiguous()
        self.n = n
        self.blocks = n >= _BLOCK_DOFS
        self.stiffness_t = self.linear_t[:n, n:].contiguous()  # (-M^-1 K)': the block that is not 0 or I
        elements = list(model.elements)
        self.m = len(elements)
        self.rate_dependent = False
        if not self.m:
            return
        basis = torch.stack([e.localisation.to(dtype) for e in elements], dim=1)  # (n, m)
        pad = torch.zeros_like(basis)
        self.displacement = torch.cat([basis, pad], 0)  # (2n, m): Y @ it = deformations
        self.velocity = torch.cat([pad, basis], 0)
        self.spread = torch.cat([pad, model.mass_inverse @ basis], 0).T.neg().contiguous()  # (m, 2n)
        self.spread_velocity = self.spread[:, n:].contiguous()  # (m, n): the spread's nonzero half
        groups: dict[type, list[int]] = {}
        for index, element in enumerate(elements):
            groups.setdefault(type(element), []).append(index)
        self.groups = [(torch.tensor(columns), kind.stacked_law_function([elements[i] for i in columns]))
                       for kind, columns in groups.items()]
        with torch.enable_grad():  # does any law read the deformation rate at all?
            d = torch.full((1, self.m), 0.1, dtype=dtype, requires_grad=True)
            d_dot = torch.full((1, self.m), 0.1, dtype=dtype, requires_grad=True)
            (rate_derivative,) = torch.autograd.grad(self.laws(d, d_dot).sum(), d_dot, allow_unused=True)
        self.rate_dependent = rate_derivative is not None

    def laws(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        """Stacked element forces ``(..., m)`` [N], one stacked law per element class."""
        if len(self.groups) == 1:
            return self.groups[0][1](d, d_dot)
        force = torch.empty_like(d)
        for columns, law in self.groups:
            force[..., columns] = law(d[..., columns], d_dot[..., columns])
        return force

    def rate(self, y: torch.Tensor, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Write ``g(Y)`` of state rows ``(R, 2n)`` into ``out``; return the stage's deformations and
        rates for the tangent pass (a rate-independent law is handed ``d`` as its unused rate)."""
        if not self.m:
            torch.mm(y, self.linear_t, out=out)
            return None
        d = y @ self.displacement
        d_dot = y @ self.velocity if self.rate_dependent else d
        torch.addmm(y @ self.linear_t, self.laws(d, d_dot), self.spread, out=out)
        return d, d_dot

    def stage_derivatives(self, records: list) -> tuple[torch.Tensor, torch.Tensor | None] | None:
        """``dlaw/dd`` and ``dlaw/dd'`` ``(S, m)`` at all ``S`` recorded stages, one autograd call."""
        if not self.m:
            return None
        with torch.enable_grad():
            d = torch.cat([r[0] for r in records]).requires_grad_(True)
            if not self.rate_dependent:
                (stiffness,) = torch.autograd.grad(self.laws(d, d).sum(), d)
                return stiffness, None
            d_dot = torch.cat([r[1] for r in records]).requires_grad_(True)
            stiffness, damping = torch.autograd.grad(self.laws(d, d_dot).sum(), (d, d_dot), allow_unused=True)
        if stiffness is None:
            stiffness = torch.zeros_like(d)
        return stiffness, damping

    def parameter_forcing(self, records: list, parameters: Sequence[tuple[ConnectionElement, int, str]]
                          ) -> torch.Tensor:
        """``dg/dp`` ``(S, P, 2n)`` at every recorded stage for scalar element parameters, given as
        ``(element, its column, attribute)``: ``dlaw/dp`` at the stage deformations times the element's
        spread row (:func:`~torchnnm.integrators.base.law_parameter_derivative`: one autograd call
        per parameter, every stage its own derivative)."""
        d = torch.cat([r[0] for r in records])
        d_dot = torch.cat([r[1] for r in records])
        rows = [law_parameter_derivative(element, name, d[:, column], d_dot[:, column]).unsqueeze(-1)
                * self.spread[column] for element, column, name in parameters]
        return torch.stack(rows, dim=1)

    def stage_operators(self, records: list) -> _StageOperators:
        """What the tangent pass needs at every recorded stage: the law derivatives, and for a
        small model the whole transposed Jacobians ``(S, 2n, 2n)`` (one product per stage then)."""
        derivatives = self.stage_derivatives(records)
        if derivatives is None:
            return _StageOperators(None, None, None)
        stiffness, damping = derivatives
        size = self.linear_t.shape[0]
        if stiffness.shape[0] * size * size <= _JACOBIAN_ELEMENTS:
            coupling = self.displacement.unsqueeze(0) * stiffness.unsqueeze(1)  # (S, 2n, m)
            if damping is not None:
                coupling = coupling + self.velocity.unsqueeze(0) * damping.unsqueeze(1)
            jacobians = torch.baddbmm(self.linear_t.expand(stiffness.shape[0], -1, -1), coupling,
                                      self.spread.expand(stiffness.shape[0], -1, -1))
            return _StageOperators(jacobians.unbind(0), None, None)
        return _StageOperators(None, stiffness.unbind(0), None if damping is None else damping.unbind(0))

    def tangent_rate(self, t: torch.Tensor, operators: _StageOperators, stage: int, out: torch.Tensor) -> None:
        """Write the rates of tangent rows ``t`` ``(m_t, 2n)`` at recorded stage ``stage`` into ``out``."""
        if operators.jacobians is not None:
            torch.mm(t, operators.jacobians[stage], out=out)
            return
        if operators.stiffness is None:
            torch.mm(t, self.linear_t, out=out)
            return
        weighted = (t @ self.displacement) * operators.stiffness[stage]
        if operators.damping is not None:
            weighted = weighted + (t @ self.velocity) * operators.damping[stage]
        if not self.blocks:
            torch.addmm(t @ self.linear_t, weighted, self.spread, out=out)
            return
        # [x, v] -> [v, -M^-1 K x + spread]: a quarter of the dense operator's multiply-adds
        n = self.n
        out[:, :n] = t[:, n:]
        out[:, n:] = torch.addmm(t[:, :n] @ self.stiffness_t, weighted, self.spread_velocity)


class _GeneralField:
    """Any model: its own ``vector_field`` and, at the stored stage states, ``tangent_field``."""

    def __init__(self, model: StructuralModel) -> None:
        self.model = model

    def rate(self, y: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        out.copy_(self.model.vector_field(y))
        return y[0].clone()

    def stage_operators(self, records: list) -> list:
        return records

    def tangent_rate(self, t: torch.Tensor, states: list, stage: int, out: torch.Tensor) -> None:
        out.copy_(self.model.tangent_field(states[stage], t))


def _make_field(model: StructuralModel) -> _LowRankField | _GeneralField:
    if all(isinstance(e, ConnectionElement) and not e.has_memory for e in model.elements):
        return _LowRankField(model)
    return _GeneralField(model)


@dataclass(frozen=True)
class FixedStepDopri8Integrator(AbstractIntegrator):
    """Dormand-Prince 8 with an error-chosen fixed step count per period; see the module docstring.

    Parameters
    ----------
    rtol : bound on the embedded error estimate of every step of the orbit, relative to its scale
        (``state_scale``)
    tangent_rtol : the same bound for the tangent rows, each relative to its own size. The tangents
        only feed Newton's Jacobian and the Floquet multipliers, which need far less accuracy than
        the orbit's period; they carry the fast modes, which would otherwise set the step count
    min_steps : fewest steps per period
    max_steps : most steps per period; more raises :class:`IntegrationError`
    steps : a fixed step count per period instead of the error-chosen one (no error control)
    """

    name = "fixed_dopri8"
    rtol: float = 1e-11
    tangent_rtol: float = 1e-9
    min_steps: int = 16
    max_steps: int = 200_000
    steps: int | None = None
    _memory: _StepMemory = field(default_factory=_StepMemory, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.rtol > 0 and self.tangent_rtol > 0):
            raise ValueError(f"rtol and tangent_rtol must be positive, got {self.rtol}, {self.tangent_rtol}")
        if not 1 <= self.min_steps <= self.max_steps:
            raise ValueError(f"need 1 <= min_steps <= max_steps, got {self.min_steps}, {self.max_steps}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps must be >= 1 or None, got {self.steps}")

    @property
    def tangent_steps(self) -> int | None:
        """Steps per period of the last propagation with tangents (the discrete map whose derivative
        the last monodromy is), or ``None`` before the first."""
        if self.steps is not None:
            return self.steps
        index = self._memory.with_tangents
        return None if index is None else max(_grid_value(index), self.min_steps)

    def parameter_tangents(self, model: StructuralModel, z0: torch.Tensor, period: float,
                           parameters: Sequence[tuple[int, str]], steps: int | None = None) -> torch.Tensor | None:
        """``dz(T)/dp`` ``(P, 2n)`` for scalar parameters of the model's elements (``(element index,
        attribute)``), as forward-mode tangents of the discrete map at ``steps`` per period (default
        that of the last monodromy, :attr:`tangent_steps`) forced by ``dg/dp`` at every stage: about
        one tangent pass of ``P`` rows. ``None`` where no step count is known or the model is not
        made of memoryless connection elements (then the caller differentiates otherwise)."""
        steps = steps if steps is not None else self.tangent_steps
        vector_field = _make_field(model)
        if steps is None or not isinstance(vector_field, _LowRankField) or not parameters:
            return None
        elements = list(model.elements)
        chosen = [(elements[index], index, name) for index, name in parameters]
        rows = z0.reshape(1, -1)
        start = torch.zeros(len(chosen), z0.shape[-1], dtype=z0.dtype)
        with torch.no_grad():
            run = _Run(vector_field, rows, period, steps, [1.0], state_scale(model, z0, period), start,
                       forcing=lambda records: vector_field.parameter_forcing(records, chosen))
        return run.tangents

    def sampled_tangents(self, model: StructuralModel, z0: torch.Tensor, period: float, fractions: Sequence[float],
                         parameters: Sequence[tuple[int, str]] = ()) -> tuple[torch.Tensor, torch.Tensor] | None:
        """States ``(F, 2n)`` and tangent rows ``(F, 2n + P, 2n)`` at the ``fractions`` of the period,
        at the fixed step count :attr:`steps`: rows ``i < 2n`` are ``dz(t)/dz0_i``, the others
        ``dz(t)/dp`` for scalar element parameters ``(element index, attribute)``, of the discrete
        map. ``None`` where :attr:`steps` is not set or the model is not made of memoryless
        connection elements."""
        vector_field = _make_field(model)
        if self.steps is None or not isinstance(vector_field, _LowRankField):
            return None
        elements = list(model.elements)
        chosen = [(elements[index], index, name) for index, name in parameters]
        size = z0.shape[-1]
        start = torch.cat([torch.eye(size, dtype=z0.dtype), torch.zeros(len(chosen), size, dtype=z0.dtype)])

        forcing = (lambda records: vector_field.parameter_forcing(records, chosen)) if chosen else None
        with torch.no_grad():
            run = _Run(vector_field, z0.reshape(1, -1), period, self.steps, check_fractions(fractions),
                       state_scale(model, z0, period), start, forcing=forcing)
        return torch.cat(run.outputs), torch.stack(run.sampled_tangents)

    def propagate(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        if tangents is not None and z0.ndim != 1:
            raise ValueError("tangents can only be propagated with an unbatched z0 of shape (2n,)")
        fractions = check_fractions(fractions)
        rows = z0.reshape(-1, z0.shape[-1])
        scale = state_scale(model, z0, period)
        vector_field = _make_field(model)
        if self.steps is not None:
            with torch.no_grad():
                run = _Run(vector_field, rows, period, self.steps, fractions, scale, tangents)
            return Propagation(torch.stack([s.reshape(z0.shape) for s in run.outputs]), run.tangents,
                               run.evaluations)
        remembered = self._memory.trajectory if tangents is None else self._memory.with_tangents
        index = remembered if remembered is not None else _grid_index_at_least(self.min_steps)
        evaluations, tried, converged, failure = 0, {}, False, None
        with torch.no_grad():
            for _ in range(_MAX_CHOICES):
                steps = max(_grid_value(index), self.min_steps)
                if steps > self.max_steps:
                    raise IntegrationError(f"fixed_dopri8: more than max_steps={self.max_steps} steps per period "
                                           f"would be needed for rtol={self.rtol:g}")
                try:
                    run = _Run(vector_field, rows, period, steps, fractions, scale, tangents)
                except IntegrationError as err:  # too coarse a step can blow up an orbit that exists
                    if index in tried or _grid_value(index + 4) > self.max_steps:
                        raise
                    tried[index], failure = (None, math.inf), err
                    index += 4
                    continue
                evaluations += run.evaluations
                error = run.error_ratio(self.rtol, self.tangent_rtol)
                tried[index] = (run, error)
                wanted = _grid_index_at_least(steps * (error / _TARGET) ** (1.0 / _ORDER))
                if wanted == index:
                    converged = True
                    break
                if wanted in tried:  # a two-cycle between neighbours: take the cheaper acceptable one
                    break
                index = wanted
        if not converged:
            acceptable = [i for i, (_, e) in tried.items() if e <= 1.0]
            if not acceptable and failure is not None and all(run is None for run, _ in tried.values()):
                most = _grid_value(max(tried))
                raise IntegrationError(f"{failure} at every step count up to {most} per period"
                                       f"{_stiffness_hint(model, period, most)}")
            if not acceptable:
                raise IntegrationError(f"fixed_dopri8: no step count up to {_grid_value(max(tried))} per period "
                                       f"reached rtol={self.rtol:g}")
            index = min(acceptable)
        run = tried[index][0]
        if tangents is None:
            self._memory.trajectory = index
        else:
            self._memory.with_tangents = index
        states = torch.stack([s.reshape(z0.shape) for s in run.outputs])
        return Propagation(states, run.tangents, evaluations)


class _Run:
    """One integration over a period at ``steps`` equal steps (segments end on the fractions).

    ``k`` holds the 13 stage rates of the current step as rows of one buffer, so every stage input
    is a single ``addmv`` against a prefix view of it and every rate is written in place.
    """

    def __init__(self, vector_field, rows: torch.Tensor, period: float, steps: int,
                 fractions: list[float], scale: torch.Tensor, tangents: torch.Tensor | None,
                 forcing=None) -> None:  # noqa: ANN001 - records -> (S, m_t, 2n) forcing of the tangent rates
        tableau = _DOPRI8_TABLEAU
        self.beta = [b.to(rows.dtype) for b in tableau.beta[: _STAGES - 1]]
        self.solution = tableau.c_sol[:_STAGES].to(rows.dtype)
        self.error = tableau.c_error[:_STAGES].to(rows.dtype)
        bound = ESCAPE_FACTOR * scale
        keep_records = tangents is not None
        shape = rows.shape
        k = torch.empty(_STAGES, *shape, dtype=rows.dtype)
        flat = k.view(_STAGES, -1)
        prefixes = [flat[:i].T for i in range(1, _STAGES)]
        every = flat.T
        worst = torch.zeros(rows.numel(), dtype=rows.dtype)
        state = rows.clone()  # the current state and one stage input, each with a flat view
        stage_input = torch.empty_like(rows)
        y, stage_flat = state.view(-1), stage_input.view(-1)
        bound = bound.repeat(shape[0])
        record = vector_field.rate(state, k[0])
        records, self.plan, outputs = [], [], []
        self.evaluations = 1
        previous, done = 0.0, 0
        for fraction in fractions:
            count = max(1, math.ceil(steps * (fraction - previous) - 1e-9))
            h = (fraction - previous) * period / count
            weights = self._weights(h)
            stage_weights, step_weights, error_weights = weights
            for _ in range(count):
                if keep_records:
                    records.append(record)
                for i in range(1, _STAGES):
                    torch.addmv(y, prefixes[i - 1], stage_weights[i - 1], out=stage_flat)
                    record = vector_field.rate(stage_input, k[i])
                    if keep_records:
                        records.append(record)
                torch.maximum(worst, torch.mv(every, error_weights).abs_(), out=worst)
                y.addmv_(every, step_weights)
                record = vector_field.rate(state, k[0])  # the next step's first stage (FSAL)
                self.evaluations += _STAGES
                done += 1
                if done % _ESCAPE_CHECK_EVERY == 0:
                    _check_bounds(y, bound)
            self.plan.append((count, weights))
            _check_bounds(y, bound)
            outputs.append(state.clone())
            previous = fraction
        self.outputs = outputs
        self.trajectory_error = (worst.view(shape) / scale).pow(2).mean(-1).sqrt().max()
        self.tangents, self.tangent_error = None, torch.zeros((), dtype=rows.dtype)
        self.sampled_tangents: list[torch.Tensor] = []
        if tangents is not None:
            self._propagate_tangents(vector_field, records, tangents, scale,
                                     None if forcing is None else forcing(records))

    def _weights(self, h: float) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        """Stage, solution and error weights of the tableau for a step of ``h`` [s]."""
        return [h * b for b in self.beta], h * self.solution, h * self.error

    def _propagate_tangents(self, vector_field, records: list, tangents: torch.Tensor,
                            scale: torch.Tensor, forcing: torch.Tensor | None = None) -> None:
        """The same stages for the tangent rows, with the law derivatives of the recorded stages;
        rates at a stage count as the other half of that stage's evaluation (not counted again).
        ``forcing`` ``(S, m_f, 2n)`` is added to the rates of the last ``m_f`` rows at every stage
        (parameter tangents); the rows at the end of each fraction's segment are kept in
        ``sampled_tangents``."""
        derivatives = vector_field.stage_operators(records)
        shape = tangents.shape
        size = (tangents / scale).abs().amax(dim=1, keepdim=True).clamp_min(1e-300) * scale
        k = torch.empty(_STAGES, *shape, dtype=tangents.dtype)
        flat = k.view(_STAGES, -1)
        prefixes = [flat[:i].T for i in range(1, _STAGES)]
        every = flat.T
        worst = torch.zeros(tangents.numel(), dtype=tangents.dtype)
        current = tangents.clone()
        inner = torch.empty_like(current)
        t, inner_flat = current.view(-1), inner.view(-1)
        stage = 0
        forced = 0 if forcing is None else shape[0] - forcing.shape[1]  # the forced rows are the last ones
        self.sampled_tangents = []
        for count, (stage_weights, step_weights, error_weights) in self.plan:
            for _ in range(count):
                vector_field.tangent_rate(current, derivatives, stage, k[0])
                if forcing is not None:
                    k[0][forced:].add_(forcing[stage])
                for i in range(1, _STAGES):
                    torch.addmv(t, prefixes[i - 1], stage_weights[i - 1], out=inner_flat)
                    vector_field.tangent_rate(inner, derivatives, stage + i, k[i])
                    if forcing is not None:
                        k[i][forced:].add_(forcing[stage + i])
                torch.maximum(worst, torch.mv(every, error_weights).abs_(), out=worst)
                t.addmv_(every, step_weights)
                stage += _STAGES
            self.sampled_tangents.append(current.clone())
        if not bool(torch.isfinite(t).all()):
            raise IntegrationError("fixed_dopri8: the tangents are not finite after one period")
        self.tangents = current
        size = torch.maximum(size, self.tangents.abs().amax(dim=1, keepdim=True))  # rows that grew: relative
        self.tangent_error = (worst.view(shape) / size).pow(2).mean(-1).sqrt().max()

    def error_ratio(self, rtol: float, tangent_rtol: float) -> float:
        """Largest per-step embedded error estimate over its tolerance, trajectory or tangent rows."""
        return max(float(self.trajectory_error) / rtol, float(self.tangent_error) / tangent_rtol)


def _stiffness_hint(model: StructuralModel, period: float, steps: int) -> str:
    """Why an explicit step count of ``steps`` per period cannot hold the model's stiffest mode, or
    ``""`` when it can."""
    omega_max = float(model.linear_modes().omega.max())
    needed = omega_max * period / _STABLE_STEP_TIMES_OMEGA
    if needed <= steps:
        return ""
    return (f"; the model is stiff: its highest linear frequency, {omega_max / (2 * math.pi):.4g} Hz, needs at "
            f"least {math.ceil(needed)} explicit steps per period; the modal_splitting integrator "
            "(--integrator modal_splitting) integrates the linear part exactly")


def _check_bounds(y: torch.Tensor, bound: torch.Tensor) -> None:
    """Raise :class:`IntegrationError` when a flattened state leaves ``bound`` or is not finite."""
    if not bool((y.abs() <= bound).all()):  # also catches NaN
        raise IntegrationError(f"fixed_dopri8: the state left {ESCAPE_FACTOR:g} x the orbit's scale "
                               "(the orbit escapes or blows up)")

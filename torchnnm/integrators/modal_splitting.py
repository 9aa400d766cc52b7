"""Exponential (impulse) splitting in modal coordinates for models with connection nonlinearities.

In mass-normalised modal coordinates ``x = Phi q`` (``Phi' M Phi = I``, ``Phi' K Phi = Omega^2``)
a model whose nonlinear elements are conservative :class:`~torchnnm.elements.ConnectionElement`
reads

    q'' + Omega^2 q + C' s(C q) = 0,     C = B' Phi  (m_e x n),

with ``B`` the element localisation vectors and ``s`` the elements' scalar laws: the linear part
is diagonal and integrated exactly, the nonlinear force is rank ``m_e``. One step of length
``h`` is the Strang splitting (the impulse / Verlet-I method, Grubmüller et al. 1991; Tuckerman
et al. 1992)

    p <- p - h/2 F(q);  (q, p) <- exact rotation by Omega h;  p <- p - h/2 F(q),

symmetric, symplectic and second order; consecutive half kicks share one force evaluation.
``order = 4`` composes it (Suzuki 1990): a step is five Strang steps of lengths
``(g, g, 1 - 4 g, g, g) h`` with ``g = 1 / (4 - 4^(1/3))``, which keeps the map symmetric and
symplectic and makes it fourth order; one step then costs 5 kicks.

Step resonance. The impulse method is unstable where ``omega h`` is near a multiple of pi
(Garcia-Archilla, Sanz-Serna & Skeel 1999). Two remedies, both exact for the linear part:

- ``max_step_phase``: the step count is raised until ``omega h <= max_step_phase`` for every mode
  integrated dynamically (the default; no approximation beyond the splitting itself);
- ``cutoff_hz``: modes above it are *condensed*: they keep their free linear vibration but
  respond quasi-statically, ``q_s = -Omega_s^-2 C_s' s(d)``, to the element forces. The
  deformation then solves the small system ``d + G s(d) = C_D q_D + C_S q_S,free`` with
  ``G = C_S Omega_S^-2 C_S'`` (``m_e x m_e``, Newton), the static part is removed from the initial
  state and added to the final one, and its velocity is neglected (relative error of order
  ``(f_motion / cutoff_hz)^2`` on the condensed modes' share of the connection flexibility).

Tangents are propagated through the same operations (rotations and rank-``m_e`` kick
Jacobians), so they are the exact derivative of the discrete map: for a batch of ``m`` tangents one
step costs a few element-wise products of ``(m, n)`` arrays and two ``(m, n) x (n, m_e)`` products.
"""
from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..elements import ConnectionElement
from ..model import StructuralModel
from .base import AbstractIntegrator, IntegrationError, Propagation, check_fractions, law_parameter_derivative

_FIXED_POINT_ITERATIONS = 12
# kicks per block of the tangent propagation: the (m, 2n) tangents are read and updated once per
# block in two matrix products instead of four memory-bound passes per kick
_TANGENT_BLOCK = 32


def composition(order: int) -> tuple[float, ...]:
    """Substep lengths, as fractions of one step, of the symmetric composition of order ``order``
    (2 or 4) of the Strang step (Suzuki's fractal, module docstring); they sum to one."""
    if order == 2:
        return (1.0,)
    if order == 4:
        g = 1.0 / (4.0 - 4.0 ** (1.0 / 3.0))
        return (g, g, 1.0 - 4.0 * g, g, g)
    raise ValueError(f"order must be 2 or 4, got {order}")


@dataclass(frozen=True)
class _ModalData:
    """Modal basis of one model: frequencies, shapes, projections and element couplings."""

    omega: torch.Tensor  # (n,) [rad/s]
    shapes: torch.Tensor  # (n, n) Phi
    to_modal: torch.Tensor  # (n, n) M Phi, so that q = x @ M Phi
    coupling: torch.Tensor  # (m_e, n) C = B' Phi
    elements: tuple[ConnectionElement, ...]


_MODAL_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _modal_data(model: StructuralModel) -> _ModalData:
    if model in _MODAL_CACHE:
        return _MODAL_CACHE[model]
    elements = tuple(model.elements)
    for element in elements:
        if not isinstance(element, ConnectionElement) or not element.conservative:
            raise ValueError(
                f"the modal_splitting integrator needs conservative connection elements whose law "
                f"depends on the deformation only; {element!r} is not one (use 'torchdiffeq')"
            )
    modes = model.linear_modes()
    dtype = model.mass.dtype
    shapes = torch.as_tensor(modes.shapes, dtype=dtype)
    if elements:
        localisation = torch.stack([e.localisation for e in elements])
    else:
        localisation = torch.zeros(0, model.n_dofs, dtype=dtype)
    data = _ModalData(
        omega=torch.as_tensor(modes.omega, dtype=dtype),
        shapes=shapes,
        to_modal=model.mass @ shapes,
        coupling=localisation @ shapes,
        elements=elements,
    )
    _MODAL_CACHE[model] = data
    return data


def _rotation(omega: torch.Tensor, step: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``cos(w h)``, ``sin(w h) / w`` and ``w sin(w h)`` ``(n,)`` of the exact flow of ``q'' = -w^2 q``."""
    cos, sin_over, omega_sin = _rotations(omega, omega.new_tensor([step]))
    return cos[0], sin_over[0], omega_sin[0]


def _rotations(omega: torch.Tensor, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_rotation` at several ``times`` ``(k,)`` [s]: three ``(k, n)`` arrays."""
    phase = times.unsqueeze(-1) * omega
    safe = torch.where(omega > 0, omega, torch.ones_like(omega))
    sin_over = torch.where(omega > 0, torch.sin(phase) / safe, times.unsqueeze(-1).expand_as(phase))
    return torch.cos(phase), sin_over, omega * torch.sin(phase)


class _Kick:
    """Element forces in modal coordinates, with the optional static condensation.

    Arrays are full width (``n`` modes) with zero columns where they do not apply, so the
    integrator never indexes by mode set inside its loop.
    """

    def __init__(self, data: _ModalData, dynamic: torch.Tensor) -> None:
        self.data = data
        static = ~dynamic
        self.condensed = bool(static.any())
        # force on the dynamic modes per unit element force (m_e, n)
        self.dynamic = dynamic
        self.coupling_dynamic = data.coupling * dynamic
        # quasi-static response of the condensed modes per unit element force: q_s = -s @ response
        safe = torch.where(static, data.omega, torch.ones_like(data.omega))
        self.response = data.coupling * static / safe**2
        self.flexibility = self.response @ data.coupling.T  # G (m_e, m_e)
        self.evaluations = 0
        # elements of one class are evaluated together: (class, column indices, elements)
        kinds: dict[type, list[int]] = {}
        for column, element in enumerate(data.elements):
            kinds.setdefault(type(element), []).append(column)
        self.groups = [(columns, kind.stacked_law_function([data.elements[c] for c in columns]))
                       for kind, columns in kinds.items()]
        self._correction: torch.Tensor | None = None

    def law(self, d: torch.Tensor, *, with_stiffness: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Element forces ``s(d)`` and, if asked, stiffnesses ``s'(d)``, each ``(..., m_e)``."""
        if not self.data.elements:
            return torch.zeros_like(d), torch.zeros_like(d)
        if not with_stiffness:
            return self._forces(d), None
        with torch.enable_grad():
            d = d.detach().requires_grad_(True)
            force = self._forces(d)
            (stiffness,) = torch.autograd.grad(force.sum(), d)
        return force.detach(), stiffness

    def _forces(self, d: torch.Tensor) -> torch.Tensor:
        """``s(d)`` ``(..., m_e)``, one :meth:`~ConnectionElement.stacked_law` call per element class."""
        rate = torch.zeros_like(d)
        if len(self.groups) == 1:
            ((_, law),) = self.groups
            return law(d, rate)
        force = torch.empty_like(d)
        for columns, law in self.groups:
            force[..., columns] = law(d[..., columns], rate[..., columns])
        return force

    def deformation(self, reach: torch.Tensor, guess: torch.Tensor, *, with_stiffness: bool):
        """Solve ``d + G s(d) = reach`` (exactly ``d = reach`` without condensation); returns ``d``
        and the element forces and, if asked, stiffnesses at it.

        ``G s'(d)`` is the condensed modes' share of the connection flexibility times the relative
        nonlinear stiffness, usually far below one, so the fixed point ``d <- reach - G s(d)`` from
        the previous step's ``d`` converges in a few law evaluations without derivatives; Newton
        takes over when it contracts by less than a half per iteration.
        """
        if not self.condensed:
            return (reach, *self.law(reach, with_stiffness=with_stiffness))
        tol = 1e-14 * float(reach.abs().amax().clamp_min(torch.finfo(reach.dtype).tiny))
        d, previous, converged = guess, math.inf, False
        for _ in range(_FIXED_POINT_ITERATIONS):
            force, _ = self.law(d, with_stiffness=False)
            updated = reach - force @ self.flexibility.T
            change = float((updated - d).abs().amax())
            d = updated
            if change <= tol:
                converged = True
                break
            if change > 0.5 * previous:
                break
            previous = change
        if not converged:
            d = self._newton(reach, d, tol)
        force, stiffness = self.law(d, with_stiffness=with_stiffness)
        return d, force, stiffness

    def _newton(self, reach: torch.Tensor, d: torch.Tensor, tol: float) -> torch.Tensor:
        eye = torch.eye(reach.shape[-1], dtype=reach.dtype)
        for _ in range(30):
            force, stiffness = self.law(d, with_stiffness=True)
            residual = d + force @ self.flexibility.T - reach
            if float(residual.abs().amax()) <= tol:
                break
            jacobian = eye + self.flexibility * stiffness.unsqueeze(-2)
            d = d - torch.linalg.solve(jacobian, residual.unsqueeze(-1)).squeeze(-1)
        return d

    def __call__(self, q: torch.Tensor, *, with_stiffness: bool, remember: bool = True):
        """Modal force ``(..., n)`` (zero on condensed modes), the deformation ``d`` and the
        element forces and stiffnesses at it; ``q`` holds the free parts of condensed modes.

        The deformation is solved from the last remembered call's condensed correction
        ``reach - d``, which changes far less from kick to kick than ``d`` itself; output steps off
        the grid do not remember theirs, so that the grid's map does not depend on them."""
        self.evaluations += 1
        reach = q @ self.data.coupling.T
        guess = reach if self._correction is None else reach - self._correction
        d, force, stiffness = self.deformation(reach, guess, with_stiffness=with_stiffness)
        if remember:
            self._correction = reach - d
        return force @ self.coupling_dynamic, d, force, stiffness

    def flexibility_effect(self, forces: torch.Tensor) -> torch.Tensor:
        """``G f`` ``(m, m_e)``: the deformation that element-force rows ``f`` cause through the
        condensed modes (zero without condensation)."""
        return forces @ self.flexibility.T if self.condensed else torch.zeros_like(forces)

    def tangent_force_maps(self, stiffness: torch.Tensor) -> torch.Tensor:
        """``T_k`` ``(K, m_e, m_e)``: element-force tangents ``df = dreach T_k`` of ``K`` kicks with element
        stiffnesses ``stiffness`` ``(K, m_e)``; through the condensation ``dd = dreach (I + G B_k)^-T``."""
        maps = torch.diag_embed(stiffness)
        if self.condensed:
            eye = torch.eye(stiffness.shape[-1], dtype=stiffness.dtype)
            maps = torch.linalg.inv(eye + self.flexibility * stiffness.unsqueeze(-2)).transpose(-1, -2) @ maps
        return maps


def _modal_tangents(tangents: torch.Tensor, to_modal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Modal ``dq, dp`` ``(m, n)`` of physical tangents ``(m, 2n)``; for the identity (the
    monodromy's batch) they are ``to_modal`` itself, which saves two ``(2n, n, n)`` products."""
    n = to_modal.shape[0]
    if tangents.shape == (2 * n, 2 * n) and torch.equal(tangents, torch.eye(2 * n, dtype=tangents.dtype)):
        zeros = torch.zeros_like(to_modal)
        return torch.cat([to_modal, zeros]), torch.cat([zeros, to_modal])
    dx, dv = tangents.split(n, dim=-1)
    return dx @ to_modal, dv @ to_modal


def _strictly_earlier(size: int, m_e: int, dtype: torch.dtype) -> torch.Tensor:
    """``(size m_e, size m_e)`` mask of the entries from an earlier kick's force to a later kick's reach."""
    kick = torch.arange(size).repeat_interleave(m_e)
    return (kick.unsqueeze(1) < kick.unsqueeze(0)).to(dtype)


def _propagate_tangents(
    kick: _Kick,
    omega: torch.Tensor,
    dq: torch.Tensor,
    dp: torch.Tensor,
    times: torch.Tensor,
    weights: torch.Tensor,
    stiffness: torch.Tensor,
    forcing: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tangents ``dq, dp`` ``(m, n)`` through the kicks at ``times`` ``(K,)`` [s] of lengths
    ``weights`` ``(K,)`` [s] with element stiffnesses ``stiffness`` ``(K, m_e)``; returns them at
    ``times[-1]``. ``forcing`` ``(K, m, m_e)``: element-force changes at each kick that do not come
    from the tangents (parameter tangents: ``d law / d p``), entering like them through the
    condensation.

    The tangents live in the frame rotating with the exact linear flow, ``[dq; dp](t) = R(t) U``,
    ``U = [u_q, u_p]`` ``(m, 2n)``, where a kick is the rank-``m_e`` update ``U <- U (I + M_k B_k G_k)``:
    ``M_k`` ``(2n, m_e)`` maps ``U`` to the deformation ``C dq(t_k)``, ``B_k`` is the elements' tangent
    stiffness (with the condensation) and ``G_k`` ``(m_e, 2n)`` the kick in the rotating frame. In a block
    of kicks starting from ``U_s``, ``U_s M_j`` for all of them is one product, the updates of earlier
    kicks of the block enter through the small ``G_i M_j``, and ``U_s`` is updated once at the end.

    Condensed modes receive no kick: their columns of ``U`` keep their start values, so only the
    dynamic columns are updated, and the condensed ones enter the deformation through one product
    with the start values (which are fixed).
    """
    coupling = kick.data.coupling
    m, n = dq.shape
    m_e = coupling.shape[0]
    kicked = torch.cat([kick.dynamic, kick.dynamic])  # (2n,) columns of U that kicks change
    u_full = torch.cat([dq, dp], dim=-1)
    u, u_fixed = u_full[:, kicked], u_full[:, ~kicked]
    coupling_twice = coupling.repeat(1, 2)  # (m_e, 2n): the kick acts on dq and dp alike
    for start in range(0, len(times), _TANGENT_BLOCK):
        block = slice(start, start + _TANGENT_BLOCK)
        cos, sin_over, _ = _rotations(omega, times[block])
        size = cos.shape[0]
        reach_map = torch.cat([coupling * cos.unsqueeze(1), coupling * sin_over.unsqueeze(1)], dim=-1)
        reach_map = reach_map.reshape(size * m_e, 2 * n).T  # (2n, b m_e), columns per kick then element
        w = weights[block].reshape(size, 1, 1)
        update = torch.cat([w * sin_over.unsqueeze(1), -w * cos.unsqueeze(1)], dim=-1) * coupling_twice
        update = update.reshape(size * m_e, 2 * n)[:, kicked]  # (b m_e, 2n_D)
        reach_kicked = reach_map[kicked]
        reach_start = u @ reach_kicked
        if u_fixed.shape[1]:
            reach_start += u_fixed @ reach_map[~kicked]
        # Kick j's element forces are f_j = (r_j + sum_{i<j} f_i I_ij - e_j) T_j + d_j: r_j its reach
        # from U_s, I_ij = G_i M_j, T_j the tangent stiffness through the condensation, e_j, d_j
        # the forcing's (zero without). With F = [f_1 .. f_b] that is F (I - I_< T) = (R - E) T + D,
        # a unit upper-triangular system: one solve per block instead of one pass per kick.
        strict = (update @ reach_kicked) * _strictly_earlier(size, m_e, u.dtype)
        transfer = torch.block_diag(*kick.tangent_force_maps(stiffness[block]))
        system = torch.eye(size * m_e, dtype=u.dtype) - strict @ transfer
        if forcing is None:
            rhs = reach_start @ transfer
        else:
            direct = forcing[block].permute(1, 0, 2).reshape(m, size * m_e)
            rhs = (reach_start - kick.flexibility_effect(direct.reshape(m, size, m_e)).reshape(m, size * m_e)) \
                @ transfer + direct
        forces = torch.linalg.solve_triangular(system, rhs, upper=True, left=False, unitriangular=True)
        u.addmm_(forces, update)
    u_full[:, kicked] = u
    cos, sin_over, omega_sin = _rotation(omega, float(times[-1]))
    u_q, u_p = u_full.split(n, dim=-1)
    return cos * u_q + sin_over * u_p, cos * u_p - omega_sin * u_q


def _parameter_forcing(data: _ModalData, parameters: Sequence[tuple[int, str]], deformations: torch.Tensor
                       ) -> torch.Tensor:
    """``d law / d p`` ``(K, P, m_e)`` at the deformations ``(K, m_e)`` of ``K`` kicks, each parameter
    ``(element index, attribute)`` in its element's column."""
    forcing = torch.zeros(deformations.shape[0], len(parameters), deformations.shape[1], dtype=deformations.dtype)
    rates = torch.zeros(deformations.shape[0], dtype=deformations.dtype)
    for row, (index, name) in enumerate(parameters):
        forcing[:, row, index] = law_parameter_derivative(data.elements[index], name, deformations[:, index], rates)
    return forcing


@dataclass(frozen=True)
class ModalSplittingIntegrator(AbstractIntegrator):
    """Strang splitting with exact modal rotations and rank-``m_e`` kicks (module docstring).

    Parameters
    ----------
    steps_per_period : smallest number of steps per period (second order: the error falls by 4
        when it doubles)
    max_step_phase : largest ``omega h`` [rad] allowed for a dynamically integrated mode; the step
        count is raised to respect it (keeps clear of step resonance at ``omega h = pi``)
    cutoff_hz : modes above this frequency [Hz] are condensed statically (None: none is)
    order : 2 (the Strang step) or 4 (its composition, module docstring; a step costs 5 kicks);
        the error falls by ``2^order`` when the step count doubles
    """

    name = "modal_splitting"
    steps_per_period: int = 256
    max_step_phase: float = 1.0
    cutoff_hz: float | None = None
    order: int = 2

    def __post_init__(self) -> None:
        if self.steps_per_period < 1:
            raise ValueError(f"steps_per_period must be >= 1, got {self.steps_per_period}")
        if self.order not in (2, 4):
            raise ValueError(f"order must be 2 or 4, got {self.order}")
        if not 0 < self.max_step_phase < math.pi:
            raise ValueError(f"max_step_phase must be in (0, pi), got {self.max_step_phase}")
        if self.cutoff_hz is not None and not self.cutoff_hz > 0:
            raise ValueError(f"cutoff_hz must be positive or None, got {self.cutoff_hz}")

    def step_count(self, model: StructuralModel, period: float) -> int:
        """Steps used over ``period`` [s] for ``model``."""
        data = _modal_data(model)
        omega = data.omega[self._dynamic(data)]
        longest = max(abs(length) for length in composition(self.order))
        needed = math.ceil(longest * float(omega.max()) * period / self.max_step_phase) if len(omega) else 1
        return max(self.steps_per_period, needed)

    def _dynamic(self, data: _ModalData) -> torch.Tensor:
        if self.cutoff_hz is None:
            return torch.ones_like(data.omega, dtype=torch.bool)
        return data.omega <= 2 * math.pi * self.cutoff_hz

    def propagate(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        return self._integrate(model, z0, period, tangents, fractions, ())

    def half_period_steps(self, model: StructuralModel, period: float) -> int:
        """Half of :meth:`step_count`, rounded up: a brake orbit's half period is stepped exactly as
        its first half in a whole period of twice as many steps."""
        return math.ceil(self.step_count(model, period) / 2)

    def propagate_half(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        return self._integrate(model, z0, 0.5 * period, tangents, fractions, (),
                               steps=self.half_period_steps(model, period))

    def period_derivative(self, model: StructuralModel, z0: torch.Tensor, period: float) -> torch.Tensor:
        """``dz(T)/dT`` of the map at its step count for ``period``, by a central difference in ``T``
        (relative step 1e-6) at that fixed count: the splitting's map differs from the flow by its
        error (1e-5 to 1e-4 of the frequency on the aircraft), and so does the central difference
        of its orbit that Newton uses (``velocity_end``)."""
        steps = self.step_count(model, period)
        delta = 1e-6 * period
        ends = [self._integrate(model, z0, period + sign * delta, None, (1.0,), (), steps=steps).states[-1]
                for sign in (1.0, -1.0)]
        return (ends[0] - ends[1]) / (2.0 * delta)

    def parameter_tangents(self, model: StructuralModel, z0: torch.Tensor, period: float,
                           parameters: Sequence[tuple[int, str]], steps: int | None = None) -> torch.Tensor | None:
        """``dz(T)/dp`` ``(P, 2n)`` for scalar element parameters ``(element index, attribute)``:
        tangent rows of the same discrete map (the step count depends on the model and the period
        only, so ``steps`` is not needed), started at zero and forced at every kick by
        ``d law / d p`` at its deformation (through the condensation where modes are condensed)."""
        if not parameters:
            return None
        start = torch.zeros(len(parameters), z0.shape[-1], dtype=z0.dtype)
        return self._integrate(model, z0, period, start, (1.0,), parameters).tangents

    def end_with_graph(self, model: StructuralModel, z0: torch.Tensor, period: float, *,
                       solver_model: StructuralModel | None = None) -> torch.Tensor:
        """``z(T)`` of this map, differentiable in the model's matrices and element parameters
        (:mod:`~torchnnm.integrators.splitting_graph`; ``solver_model``: ``model`` without graphs),
        for reverse-mode derivatives."""
        from .splitting_graph import splitting_end_with_graph  # it builds on this module

        return splitting_end_with_graph(self, model, z0, period, solver_model=solver_model)

    def _integrate(self, model: StructuralModel, z0: torch.Tensor, period: float, tangents: torch.Tensor | None,
                   fractions: Sequence[float], parameters: Sequence[tuple[int, str]], steps: int | None = None
                   ) -> Propagation:
        values = check_fractions(fractions)
        if tangents is not None and z0.ndim != 1:
            raise ValueError("tangents can only be propagated with an unbatched z0 of shape (2n,)")
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        data = _modal_data(model)
        n = model.n_dofs
        steps = steps if steps is not None else self.step_count(model, period)
        step = period / steps
        kick = _Kick(data, self._dynamic(data))
        with_tangents = tangents is not None
        with torch.no_grad():
            x0, v0 = z0.split(n, dim=-1)
            q, p = x0 @ data.to_modal, v0 @ data.to_modal
            dq = dp = None
            if with_tangents:
                dq, dp = _modal_tangents(tangents, data.to_modal)
            if kick.condensed:
                # the condensed modes start with their free part: remove the quasi-static one
                force, stiffness = kick.law(q @ data.coupling.T, with_stiffness=with_tangents)
                if with_tangents:
                    dq = dq + ((dq @ data.coupling.T) * stiffness) @ kick.response
                    if parameters:
                        dq = dq + _parameter_forcing(data, parameters, (q @ data.coupling.T).unsqueeze(0))[0] \
                            @ kick.response
                q = q + force @ kick.response
            lengths = [fraction * step for fraction in composition(self.order)]
            substeps = [(0.5 * length, *_rotation(data.omega, length)) for length in lengths]
            modal_force, d, force, stiffness = kick(q, with_stiffness=with_tangents)
            stiffnesses, deformations = [stiffness], [d]
            outputs, before_end = [], []
            done = 0
            for fraction in values:
                target = fraction * steps
                whole = min(steps, int(math.floor(target + 1e-9)))
                while done < whole:
                    if done >= steps - 2:
                        before_end.append(self._physical(kick, data, q, p, force))
                    for half, cos, sin_over, omega_sin in substeps:
                        p = p - half * modal_force
                        q, p = cos * q + sin_over * p, cos * p - omega_sin * q
                        modal_force, d, force, stiffness = kick(q, with_stiffness=with_tangents)
                        p = p - half * modal_force
                        stiffnesses.append(stiffness)
                        deformations.append(d)
                    done += 1
                remainder = (target - whole) * step
                if remainder > 1e-9 * step:
                    outputs.append(self._partial(kick, data, (q, p, modal_force),
                                                 [remainder * c for c in composition(self.order)])[0])
                else:
                    outputs.append(self._physical(kick, data, q, p, force))
            # the discrete orbit's time derivative at t = period: central difference over the
            # steps before and after it (the vector field itself misses the discrete map's
            # quasi-static error of the stiff modes, by up to 40 % of g on the aircraft), over
            # two steps each side: the trivial Floquet pair's drift is that of this difference
            velocity_end = self._end_velocity(kick, data, (q, p, modal_force), before_end, lengths, step)
            images = None
            if with_tangents:
                # a kick at every substep's end; its length is the mean of the substeps beside it
                spans = torch.tensor(lengths * steps, dtype=z0.dtype)
                times = torch.cat([spans.new_zeros(1), torch.cumsum(spans, 0)])
                weights = 0.5 * (torch.cat([spans.new_zeros(1), spans]) + torch.cat([spans, spans.new_zeros(1)]))
                forcing = _parameter_forcing(data, parameters, torch.stack(deformations)) if parameters else None
                dq, dp = _propagate_tangents(kick, data.omega, dq, dp, times, weights,
                                             torch.stack(stiffnesses), forcing)
                if kick.condensed:
                    direct = torch.zeros_like(dq[:, : len(data.elements)]) if forcing is None else forcing[-1]
                    reach = dq @ data.coupling.T - kick.flexibility_effect(direct)
                    forces = reach @ kick.tangent_force_maps(stiffness.unsqueeze(0))[0] + direct
                    dq = dq - forces @ kick.response
                images = torch.cat([dq @ data.shapes.T, dp @ data.shapes.T], dim=-1)
        states = torch.stack(outputs)
        if not bool(torch.isfinite(states).all()) or (images is not None and not bool(torch.isfinite(images).all())):
            raise IntegrationError("modal_splitting: the state is not finite over the period (the orbit blows up)")
        return Propagation(states, images, kick.evaluations + 1, velocity_end)

    @staticmethod
    def _physical(kick: _Kick, data: _ModalData, q: torch.Tensor, p: torch.Tensor,
                  force: torch.Tensor) -> torch.Tensor:
        """State ``[x; v]`` from modal free parts, adding the static part of condensed modes."""
        if kick.condensed:
            q = q - force @ kick.response
        return torch.cat([q @ data.shapes.T, p @ data.shapes.T], dim=-1)

    def _end_velocity(self, kick: _Kick, data: _ModalData, state: tuple, before: list[torch.Tensor],
                      lengths: Sequence[float], step: float) -> torch.Tensor:
        """``dz/dt`` at the last grid state ``state`` from the grid states ``before`` it (the last
        two, or one when there is one step) and the steps after it: the central difference of
        fourth order (of second order with one step)."""
        one, state = self._partial(kick, data, state, lengths)
        if len(before) < 2:
            return (one - before[-1]) / (2.0 * step)
        two, _ = self._partial(kick, data, state, lengths)
        return (8.0 * (one - before[-1]) - (two - before[-2])) / (12.0 * step)

    def _partial(self, kick: _Kick, data: _ModalData, state: tuple, lengths: Sequence[float]
                 ) -> tuple[torch.Tensor, tuple]:
        """Physical state after Strang substeps of ``lengths`` [s] from the modal state ``(q, p,
        modal force)``, and that modal state (output only; the grid, and so the map over the full
        period, does not depend on the output times)."""
        q, p, modal_force = state
        for length in lengths:
            cos, sin_over, omega_sin = _rotation(data.omega, length)
            p = p - 0.5 * length * modal_force
            q, p = cos * q + sin_over * p, cos * p - omega_sin * q
            modal_force, _, force, _ = kick(q, with_stiffness=False, remember=False)
            p = p - 0.5 * length * modal_force
        return self._physical(kick, data, q, p, force), (q, p, modal_force)

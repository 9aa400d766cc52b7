"""NNM points at a fixed first-harmonic amplitude, differentiable in the model's parameters.

A measured backbone is a set of frequency-amplitude points, so a model is compared with it at the
measured amplitudes, not at energies. The point ``y = (z0, T)`` solves

    R(y; p) = [z(T; z0, p) - z0;  h(z0);  A(z0, T; p) - A*] = 0,

the shooting residual, the phase condition and the amplitude constraint, where ``A`` is the
first-harmonic amplitude [m] of a deformation ``d(t) = b' x(t)`` over one period
(:class:`FirstHarmonicAmplitude`). :func:`correct_at_amplitude` solves it by Newton with a
Moore-Penrose corrector (the monodromy from the shooting problem, ``dA/dy`` by autograd through a
differentiable orbit); :func:`nnm_at_amplitude` returns the point with a graph to the parameters,
by the implicit function theorem as in :mod:`torchnnm.sensitivity`, so ``d freq / d p`` is taken
**at fixed amplitude**.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .differentiable_orbit import OrbitNotConverged, converged_steps, dopri8_samples, parameter_field
from .flow import Flow
from .integrators import AbstractIntegrator, FixedStepDopri8Integrator, IntegrationError
from .model import StructuralModel
from .sensitivity import (
    ImplicitPoint, NNMPoint, PointLinearisation, element_attributes, frozen_conservative, select_parameters,
)
from .shooting import ShootingProblem, VelocityPhase

AMPLITUDE_RTOL = 1e-10
"""Step count of the amplitude's orbit: converged to this, relative to the orbit's scale."""


CHORD_CONTRACTION = 0.1
"""The corrector's amplitude row is recomputed when an iteration shrinks the amplitude error by less."""


class FixedAmplitudeError(RuntimeError):
    """The corrector at fixed amplitude did not converge; the message says how far it got."""


class FirstHarmonicAmplitude:
    """``A(z0, T) = 2 |sum_k d_k exp(-2 pi i k / N)| / N`` [m] of ``d = b' x`` sampled ``N`` times
    over one period by Dormand-Prince 8 at a fixed step count, converged once at the first call
    (``AMPLITUDE_RTOL``) and then kept, so that the functional is one smooth map.

    Its derivatives (:meth:`gradients`) come from forward-mode tangents of that map at the samples
    (:meth:`~torchnnm.integrators.fixed_dopri8.FixedStepDopri8Integrator.sampled_tangents`: rows
    for ``z0`` and for scalar parameters of connection elements), else from autograd through the
    orbit as a graph (:meth:`__call__`; any model and parameter, at several times the cost).

    direction : (n,) localisation vector ``b`` (``e_i - e_j`` across a connection, ``e_i`` to ground)
    n_samples : samples per period ``N``
    """

    def __init__(self, direction: np.ndarray | torch.Tensor, n_samples: int = 64) -> None:
        if n_samples < 8:
            raise ValueError(f"n_samples must be >= 8, got {n_samples}")
        self.direction = torch.as_tensor(np.asarray(direction, dtype=np.float64))
        self.n_samples = n_samples
        angles = 2.0 * math.pi * torch.arange(n_samples, dtype=torch.float64) / n_samples
        self._cos, self._sin = torch.cos(angles), torch.sin(angles)
        self._fractions = [k / n_samples for k in range(1, n_samples + 1)]
        self.steps: int | None = None

    def _first_harmonic(self, samples: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Real and imaginary sums of ``d_k e^{-2 pi i k / N}`` and their modulus, from states ``(N, 2n)``."""
        deformation = samples[:, :n] @ self.direction
        real, imaginary = deformation @ self._cos, deformation @ self._sin
        return real, imaginary, torch.sqrt(real * real + imaginary * imaginary)

    def _steps(self, model: StructuralModel, z0: torch.Tensor, period: float) -> int:
        if self.steps is None:
            self.steps = converged_steps(model, z0.detach(), period, rtol=AMPLITUDE_RTOL, multiple_of=self.n_samples)
        return self.steps

    def __call__(self, model: StructuralModel, z0: torch.Tensor, period: torch.Tensor) -> torch.Tensor:
        """``A`` as a 0-d tensor whose graph reaches ``z0``, ``period`` and the model's parameters."""
        steps = self._steps(model, z0, float(period.detach()))
        states = dopri8_samples(parameter_field(model), z0, period, self.n_samples, steps // self.n_samples)
        return 2.0 * self._first_harmonic(states, model.n_dofs)[2] / self.n_samples

    def gradients(self, model: StructuralModel, z0: torch.Tensor, period: float,
                  parameters: Sequence[torch.Tensor] = ()) -> tuple[float, torch.Tensor, list[torch.Tensor]]:
        """``A`` [m], ``dA/d(z0, T)`` ``(2n + 1,)`` and ``dA/dp`` for each of ``parameters``."""
        located = element_attributes(model, parameters)
        if located is not None:
            sampled = FixedStepDopri8Integrator(steps=self._steps(model, z0, period)).sampled_tangents(
                model, z0.detach(), period, self._fractions, located)
            if sampled is not None:
                return self._from_tangents(model, z0.detach(), period, *sampled)
        with torch.enable_grad():
            state = z0.detach().clone().requires_grad_(True)
            time = torch.tensor(period, dtype=z0.dtype, requires_grad=True)
            value = self(model, state, time)
            rates = torch.autograd.grad(value, [state, time, *parameters], allow_unused=True)
        rate_y = torch.cat([rates[0], rates[1].reshape(1)])
        return float(value.detach()), rate_y, [torch.zeros_like(p) if g is None else g
                                               for p, g in zip(parameters, rates[2:])]

    def _from_tangents(self, model: StructuralModel, z0: torch.Tensor, period: float, states: torch.Tensor,
                       tangents: torch.Tensor) -> tuple[float, torch.Tensor, list[torch.Tensor]]:
        """The same from states ``(N, 2n)`` and tangent rows ``(N, 2n + P, 2n)`` at ``k T / N``,
        ``k = 1 ... N`` (the last is ``T``, the same instant as ``k = 0`` on a closed orbit but not
        its derivative: the sample at ``t = 0`` is ``z0`` itself)."""
        n, size, count = model.n_dofs, z0.shape[0], self.n_samples
        samples = torch.cat([z0.unsqueeze(0), states[:-1]])
        rows = torch.cat([torch.eye(tangents.shape[1], size, dtype=z0.dtype).unsqueeze(0), tangents[:-1]])
        real, imaginary, modulus = self._first_harmonic(samples, n)
        weights = 2.0 * (real * self._cos + imaginary * self._sin) / (count * modulus)  # dA / dd_k
        rates = torch.einsum("k,kij,j->i", weights, rows[:, :, :n], self.direction)
        # the samples sit at t_k = k T / N: dz(t_k)/dT = (k / N) g(z(t_k))
        fractions = torch.arange(count, dtype=z0.dtype) / count
        with torch.no_grad():
            velocity = model.vector_field(samples)[:, :n] @ self.direction
        rate_t = (weights * fractions * velocity).sum()
        value = float(2.0 * modulus / count)
        return value, torch.cat([rates[:size], rate_t.reshape(1)]), [r for r in rates[size:]]

    def value_and_gradient(self, model: StructuralModel, z0: torch.Tensor, period: float
                           ) -> tuple[float, torch.Tensor]:
        """``A`` [m] and ``dA/d(z0, T)`` ``(2n + 1,)``."""
        value, rate_y, _ = self.gradients(model, z0, period)
        return value, rate_y

    def value(self, model: StructuralModel, z0: torch.Tensor, period: float) -> float:
        """``A`` [m] alone (the same map, no tangents and no graph)."""
        states = FixedStepDopri8Integrator(steps=self._steps(model, z0, period)).propagate(
            model, z0.detach(), period, fractions=self._fractions).states
        samples = torch.cat([z0.detach().unsqueeze(0), states[:-1]])
        return float(2.0 * self._first_harmonic(samples, model.n_dofs)[2] / self.n_samples)


@dataclass(frozen=True)
class AmplitudeCorrection:
    """A converged orbit at the target amplitude.

    z0 : (2n,) initial state;  period : [s];  monodromy : (2n, 2n) at that orbit
    amplitude : the reached amplitude [m];  iterations : Newton iterations;  residual : ``|H| / |z0|``
    """

    z0: torch.Tensor
    period: float
    monodromy: torch.Tensor
    amplitude: float
    iterations: int
    residual: float


def correct_at_amplitude(problem: ShootingProblem, amplitude: FirstHarmonicAmplitude, target: float,
                         z0: torch.Tensor, period: float, *, tol: float = 1e-9, max_iterations: int = 12
                         ) -> AmplitudeCorrection:
    """Newton (Moore-Penrose corrector) on ``[H; h; A - target] = 0`` from the guess ``(z0, period)``.

    The shooting rows are exact at every iteration (monodromy from the sensitivity equations); the
    amplitude row ``dA/dy`` is taken at the guess and kept while the amplitude error contracts by
    ``CHORD_CONTRACTION`` per iteration (a chord row: near a good guess one tangent pass of the
    amplitude's orbit per correction instead of one per iteration). Converged when
    ``|H| / |z0| <= tol`` and ``|A - target| <= tol * target``. Raises :class:`FixedAmplitudeError`
    when it is not within ``max_iterations`` or the orbit cannot be integrated.
    """
    if not target > 0:
        raise ValueError(f"target amplitude must be positive [m], got {target}")
    z, t = z0.detach().clone(), float(period)
    size, error = z.shape[0], math.inf
    for iteration in range(max_iterations + 1):
        try:
            evaluation = problem.evaluate(z, t)
            value = None if iteration == 0 else amplitude.value(problem.model, z, t)
            if value is None or abs(value - target) > CHORD_CONTRACTION * error:  # the chord row has gone stale
                value, gradient = amplitude.value_and_gradient(problem.model, z, t)
        except (IntegrationError, OrbitNotConverged) as failure:
            raise FixedAmplitudeError(f"the orbit at iteration {iteration} could not be integrated: {failure}"
                                      ) from failure
        error = abs(value - target)
        residual = evaluation.relative_residual
        if residual <= tol and abs(value - target) <= tol * target:
            return AmplitudeCorrection(z, t, evaluation.monodromy, value, iteration, residual)
        if iteration == max_iterations:
            break
        jacobian = torch.cat([evaluation.jacobian, gradient.unsqueeze(0)])
        rhs = torch.cat([evaluation.residual, evaluation.phase.reshape(1), torch.tensor([value - target])])
        step = torch.linalg.lstsq(jacobian, -rhs.unsqueeze(-1)).solution.squeeze(-1)
        z, t = z + step[:size], t + float(step[size])
        if not (t > 0 and torch.isfinite(z).all()):
            break
    raise FixedAmplitudeError(f"no orbit at amplitude {target:.6g} m within {max_iterations} Newton iterations "
                              f"(last relative residual {residual:.3g}, amplitude {value:.6g} m)")


def nnm_at_amplitude(
    model: StructuralModel, amplitude: FirstHarmonicAmplitude, target: float, guess: tuple[torch.Tensor, float],
    *, phase_dof: int, integrator: AbstractIntegrator, parameters: Sequence[str] | None = None,
    mode: int = 1, tol: float = 1e-9,
) -> NNMPoint:
    """The NNM orbit of ``model``'s conservative part at first-harmonic amplitude ``target`` [m].

    guess : ``(z0, period)`` near the point (an orbit of the same branch, e.g. interpolated)
    phase_dof : DOF whose velocity is zero at ``t = 0``;  integrator : the shooting integrator
    parameters : names as in ``model.named_parameters()`` (default: every parameter the NNM depends
        on that requires a gradient). ``point.freq_hz`` then differentiates at fixed amplitude.
    The first-harmonic frequency is ``1 / period`` (a backbone orbit, one repetition per period).
    """
    chosen = select_parameters(model, parameters)
    conservative = model.conservative_part()
    solver = frozen_conservative(model)
    problem = ShootingProblem(Flow(solver, integrator), VelocityPhase(phase_dof, model.n_dofs))
    point = correct_at_amplitude(problem, amplitude, target, guess[0], guess[1], tol=tol)
    z0 = point.z0
    if not chosen or not torch.is_grad_enabled():
        z0_out, period_out = z0, torch.tensor(point.period, dtype=z0.dtype)
    else:
        linearisation = PointLinearisation(conservative, problem.phase, z0, point.period, point.monodromy, chosen,
                                       integrator, constraint=amplitude)
        z0_out, period_out = ImplicitPoint.apply(linearisation, *chosen.values())
    return NNMPoint(z0=z0_out, period=period_out, freq_hz=1.0 / period_out, energy=float(solver.energy(z0)),
                    mode=mode, phase_dof=phase_dof, parameter_names=tuple(chosen))

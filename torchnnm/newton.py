"""Newton-Raphson corrector with the Moore-Penrose pseudo-inverse (seed Eq. 9).

Unknowns are ``y = (z0, T)``. Each iteration solves, in the least-squares / minimum-norm sense,

    [ dH/dz0  dH/dT ] [dz0]   [-H]
    [ dh/dz0    0   ] [dT ] = [-h]
    [   p_z'   p_T  ]         [ 0]     (last row only with a predictor tangent p)

The last row makes the correction orthogonal to the predictor (pseudo-arclength). Without it the
minimum-norm correction converges to the nearest point of the family (used for the first point);
with ``p`` the period's unit vector it holds the period fixed (:func:`correct_at_period`).
For a conservative system the first ``2n`` rows are rank-deficient by one (energy is conserved),
hence the Moore-Penrose solution rather than a plain solve.

All linear algebra happens in scaled unknowns ``y / scale`` so that results do not depend on the
units of length and mass. Non-convergence is returned as a result, never raised.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from .integrators.base import AbstractIntegrator, IntegrationError, state_scale, supported_newton_tol
from .shooting import ShootingEvaluation, ShootingProblem


DEFAULT_TOL = 1e-9
"""Newton's default threshold: with the default integrator, whose discrete map is smooth, it gives
NNM frequencies to about 1e-10 (2-DOF S11+ to 130 J: largest error 5.4e-11 against
``tests/reference.py``; 1e-6, the seed's value, left 1e-7)."""


@dataclass(frozen=True)
class NewtonConfig:
    """Corrector settings.

    tol : convergence threshold on ``||H|| / ||z0||``; ``None`` (default): ``DEFAULT_TOL``, or what
        the integrator's accuracy supports where that is larger (:func:`supported_newton_tol`:
        100 x its ``rtol``). The seed used 1e-6.
    max_iterations : corrections before giving up
    divergence_factor : stop early when the residual grows by this factor over the best one
    max_stalls : stop early after this many corrections that did not reduce the residual
        (a Newton iteration that converges at all contracts quickly; waiting longer only costs
        integrations before the step-size controller retries with a smaller step)
    reuse_final_jacobian : after a correction from an iterate whose relative residual is at most
        ``sqrt(tol)``, integrate the trajectory alone first; if it has converged, keep the
        Jacobian (and monodromy) of that iterate, one correction away, instead of integrating the
        tangents again (saves one monodromy per converged point; the tolerance on the residual is
        unchanged). The kept monodromy then differs from the converged orbit's by about that
        correction, ``sqrt(tol)`` relative at most (on the aircraft a last correction from a
        residual of 2e-4 moved the Floquet multipliers by 1.5e-6, below ``stability_tol``).
    """

    tol: float | None = None
    max_iterations: int = 8
    divergence_factor: float = 1e3
    max_stalls: int = 2
    reuse_final_jacobian: bool = False

    def tolerance_for(self, integrator: AbstractIntegrator) -> float:
        """The threshold used with ``integrator``: ``tol``, or its default (see the class docstring)."""
        if self.tol is not None:
            return self.tol
        return max(DEFAULT_TOL, supported_newton_tol(integrator))

    def __post_init__(self) -> None:
        if self.tol is not None and not self.tol > 0:
            raise ValueError(f"newton tol must be positive, got {self.tol}")
        if self.max_iterations < 1:
            raise ValueError(f"newton max_iterations must be >= 1, got {self.max_iterations}")
        if self.max_stalls < 1:
            raise ValueError(f"newton max_stalls must be >= 1, got {self.max_stalls}")


@dataclass(frozen=True)
class UnknownScaling:
    """Characteristic sizes of the unknowns: ``state`` ``(2n,)`` [m, m/s] and ``period`` [s]."""

    state: torch.Tensor
    period: float

    @property
    def vector(self) -> torch.Tensor:
        """(2n + 1,) scale of ``y = (z0, T)``."""
        return torch.cat([self.state, self.state.new_tensor([self.period])])

    def to_scaled(self, z0: torch.Tensor, period: float) -> torch.Tensor:
        return torch.cat([z0, z0.new_tensor([period])]) / self.vector

    def from_scaled(self, y: torch.Tensor) -> tuple[torch.Tensor, float]:
        unscaled = y * self.vector
        return unscaled[:-1], float(unscaled[-1])


@dataclass(frozen=True)
class CorrectionResult:
    """Outcome of one corrector run.

    converged : whether ``||H|| / ||z0|| < tol`` was reached
    evaluation : shooting evaluation at the final iterate (with its monodromy)
    iterations : number of corrections applied
    residual_history : relative residual at each evaluated iterate
    n_rhs_evals : vector-field evaluations spent
    message : why it stopped
    """

    converged: bool
    evaluation: ShootingEvaluation | None  # None when not even the guess could be integrated
    iterations: int
    residual_history: tuple[float, ...]
    n_rhs_evals: int
    message: str = field(default="")


def scaled_jacobian(evaluation: ShootingEvaluation, scaling: UnknownScaling) -> torch.Tensor:
    """Jacobian of ``[H / s; h / |dh|]`` with respect to ``y / scale``, ``(2n + 1, 2n + 1)``."""
    size = evaluation.z0.shape[0]
    row_scale = torch.cat([evaluation.row_scale(scaling.state), evaluation.jacobian[size, :size].norm().reshape(1)])
    return evaluation.jacobian * scaling.vector.unsqueeze(0) / row_scale.unsqueeze(1)


def _scaled_residual(evaluation: ShootingEvaluation, scaling: UnknownScaling) -> torch.Tensor:
    size = evaluation.z0.shape[0]
    phase_norm = evaluation.jacobian[size, :size].norm()
    return torch.cat([evaluation.residual / evaluation.row_scale(scaling.state),
                      (evaluation.phase / phase_norm).reshape(1)])


def _moore_penrose_solve(
    matrix: torch.Tensor, rhs: torch.Tensor, *, drop_smallest: bool
) -> torch.Tensor:
    """Minimum-norm least-squares solution.

    With the tangent row the matrix ``(2n + 2, 2n + 1)`` has full column rank and the least-squares
    solution is unique: a QR factorisation gives it (measured 0.27 s against 2.4 s for the SVD with
    1097 unknowns on a loaded 2-core machine). Without it
    the square Jacobian has a one-dimensional null space (the family direction), whose singular
    value is round-off: an SVD drops it, so the Moore-Penrose inverse of the exact rank-``2n``
    matrix is applied instead of amplifying that noise.
    """
    if not drop_smallest:
        return torch.linalg.lstsq(matrix, rhs.unsqueeze(-1), driver="gels").solution.squeeze(-1)
    u, singular, vh = torch.linalg.svd(matrix, full_matrices=False)
    keep = singular > singular[0] * torch.finfo(matrix.dtype).eps * max(matrix.shape)
    keep[-1] = False
    coefficients = (u.T @ rhs)[keep] / singular[keep]
    return vh[keep].T @ coefficients


def _energy_row(problem: ShootingProblem, z0: torch.Tensor, scaling: UnknownScaling,
                energy: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Row ``(2n + 1,)`` and value of the energy condition ``E(z0) / energy - 1`` in scaled unknowns."""
    value, gradient = problem.model.energy_gradient(z0)
    row = torch.cat([gradient * scaling.state, gradient.new_zeros(1)]) / energy
    return row, value / energy - 1.0


def correct(
    problem: ShootingProblem,
    z0: torch.Tensor,
    period: float,
    *,
    scaling: UnknownScaling,
    config: NewtonConfig,
    tangent: torch.Tensor | None = None,
    energy: float | None = None,
) -> CorrectionResult:
    """Correct the guess ``(z0, period)`` onto a periodic orbit.

    Parameters
    ----------
    z0 : (2n,) initial-state guess [m, m/s];  period : period guess [s]
    scaling : unknown scaling used for the linear algebra
    tangent : (2n + 1,) unit predictor direction in scaled unknowns; adds the orthogonality row
    energy : target energy [J]; adds the row ``E(z0) = energy`` (instead of ``tangent``), which
        picks the orbit of the family at that energy; converged also needs ``|E / energy - 1| < tol``
    """
    if energy is not None and (tangent is not None or not energy > 0):
        raise ValueError(f"energy must be positive and excludes tangent, got energy={energy}, tangent given: "
                         f"{tangent is not None}")
    history: list[float] = []
    n_rhs = 0
    tol = config.tolerance_for(problem.flow.integrator)
    try:
        evaluation = problem.evaluate(z0, period)
    except IntegrationError as err:
        return CorrectionResult(False, None, 0, (), n_rhs, f"the guess could not be integrated: {err}")
    n_rhs += evaluation.flow.n_rhs_evals
    for iteration in range(config.max_iterations + 1):
        residual = evaluation.relative_residual
        history.append(residual)
        phase_ok = abs(float(_scaled_residual(evaluation, scaling)[-1])) < tol
        energy_row = None if energy is None else _energy_row(problem, evaluation.z0, scaling, energy)
        energy_ok = energy_row is None or abs(float(energy_row[1])) < tol
        if residual < tol and phase_ok and energy_ok:
            return CorrectionResult(True, evaluation, iteration, tuple(history), n_rhs, "converged")
        if not torch.isfinite(evaluation.residual).all():
            return CorrectionResult(False, evaluation, iteration, tuple(history), n_rhs,
                                    "residual is not finite (the orbit blew up)")
        if residual > config.divergence_factor * min(history):
            return CorrectionResult(False, evaluation, iteration, tuple(history), n_rhs,
                                    f"diverging: residual {residual:.3g} vs best {min(history):.3g}")
        stalls = sum(later >= earlier for earlier, later in zip(history, history[1:]))
        if stalls >= config.max_stalls:
            return CorrectionResult(False, evaluation, iteration, tuple(history), n_rhs,
                                    f"stalled: residual did not decrease in {stalls} iterations "
                                    f"(history {', '.join(f'{r:.2g}' for r in history)})")
        if iteration == config.max_iterations:
            break
        matrix = scaled_jacobian(evaluation, scaling)
        rhs = -_scaled_residual(evaluation, scaling)
        if tangent is not None:
            matrix = torch.cat([matrix, tangent.unsqueeze(0)], dim=0)
            rhs = torch.cat([rhs, rhs.new_zeros(1)])
        if energy_row is not None:
            matrix = torch.cat([matrix, energy_row[0].unsqueeze(0)], dim=0)
            rhs = torch.cat([rhs, -energy_row[1].reshape(1)])
        step = _moore_penrose_solve(matrix, rhs, drop_smallest=tangent is None and energy_row is None)
        y = scaling.to_scaled(evaluation.z0, evaluation.period) + step
        z0, period = scaling.from_scaled(y)
        if not period > 0:
            return CorrectionResult(False, evaluation, iteration + 1, tuple(history), n_rhs,
                                    f"the correction made the period non-positive ({period:.3g} s)")
        try:
            if config.reuse_final_jacobian and residual <= math.sqrt(tol):
                trial = problem.evaluate(z0, period, jacobian_of=evaluation)
                n_rhs += trial.flow.n_rhs_evals
                if trial.relative_residual < tol and \
                        abs(float(_scaled_residual(trial, scaling)[-1])) < tol:
                    history.append(trial.relative_residual)
                    return CorrectionResult(True, trial, iteration + 1, tuple(history), n_rhs,
                                            "converged (Jacobian of the last iterate kept)")
            evaluation = problem.evaluate(z0, period)
        except IntegrationError as err:
            return CorrectionResult(False, evaluation, iteration + 1, tuple(history), n_rhs,
                                    f"iterate {iteration + 1} could not be integrated: {err}")
        n_rhs += evaluation.flow.n_rhs_evals
    return CorrectionResult(False, evaluation, config.max_iterations, tuple(history), n_rhs,
                            f"no convergence in {config.max_iterations} iterations "
                            f"(residual {history[-1]:.3g} > tol {tol:g})")


def correct_at_period(
    problem: ShootingProblem,
    z0: torch.Tensor,
    period: float,
    *,
    config: NewtonConfig,
    scaling: UnknownScaling | None = None,
) -> CorrectionResult:
    """Correct ``z0`` ``(2n,)`` onto a periodic orbit of the given ``period`` [s], held fixed.

    The phase condition is anchored at ``z0``; ``scaling`` defaults to the orbit scale of ``z0``.
    """
    model = problem.model
    if scaling is None:
        scaling = UnknownScaling(state_scale(model, z0, period), period)
    anchored = problem.with_phase(problem.phase.anchored(z0, model))
    fixed_period = torch.zeros(2 * model.n_dofs + 1, dtype=z0.dtype)
    fixed_period[-1] = 1.0
    return correct(anchored, z0, period, scaling=scaling, config=config, tangent=fixed_period)

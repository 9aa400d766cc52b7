"""Add the effect: fit its parameters through the simulation (output error), with honest uncertainty.

Levenberg-Marquardt on a weighted residual vector ``r(theta)`` (the response residual of
:func:`~torchnnm.diagnose.simulate.weighted_residuals`, or the FRF residual of stepped-sine runs,
or both stacked). The Jacobian is a forward difference of the simulation, one extra simulation per
parameter: Gauss-Newton needs the full ``(N, p)`` Jacobian, and PyTorch's forward mode through a
time-stepping loop was measured ~60 times slower than a plain simulation.

Uncertainty. The residual is band-limited and correlated in time (the noise is filtered by the
band, a model-form error rings with the modes), so ``s^2 (J'J)^-1`` on the raw samples counts
correlated samples as independent and is far too small (12 to 190 sigma off on earlier studies).
The covariance here is a batch-means sandwich (a heteroscedasticity- and autocorrelation-
consistent estimate): the rows are grouped into segments (a run's time window over all its
channels; the frequency lines of an FRF run), each segment's score ``J_s' r_s`` is taken as one
independent draw, and ``Cov = (J'J)^-1 (sum_s J_s' r_s r_s' J_s) (J'J)^-1 * G / (G - p)`` with ``G``
segments. It stays valid when the noise is correlated within a segment and when the law of the
fitted element is not quite the law of the structure.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..elements import ElementSpecError
from .localised import NotConverged

FD_STEP = 1e-6
"""Relative forward-difference step of the Jacobian."""

ResidualFunction = Callable[[np.ndarray], np.ndarray]
"""Parameter values (p,) -> weighted residual (N,); raises ``ElementSpecError`` outside the valid range."""


class FitStatus(str, Enum):
    """How a fit ended."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    DIVERGED = "diverged"  # the simulation at the starting values is not finite: nothing was fitted


@dataclass(frozen=True)
class FitResult:
    """Fitted parameters with their standard deviations, and the iteration record.

    values, sigma : (p,) [units of each parameter]; sigma from the batch-means sandwich
    cost : ``||r||^2`` at ``values``; gaps : ``sqrt(cost / n_pairs)`` after each iteration
    residual : (N,) at ``values``; status, message : how it ended
    """

    values: np.ndarray
    sigma: np.ndarray
    cost: float
    gaps: list[float]
    iterations: int
    status: FitStatus
    message: str
    residual: np.ndarray


def _evaluate(residual_of: ResidualFunction, values: np.ndarray) -> np.ndarray | None:
    try:
        residual = residual_of(values)
    except (ElementSpecError, NotConverged):  # out of the element's valid range, or no solution there
        return None
    return residual if np.all(np.isfinite(residual)) else None


def _jacobian(residual_of: ResidualFunction, values: np.ndarray, residual: np.ndarray) -> np.ndarray | None:
    columns = []
    for k in range(values.size):
        step = FD_STEP * max(abs(values[k]), 1e-300)
        shifted = values.copy()
        shifted[k] += step
        trial = _evaluate(residual_of, shifted)
        if trial is None:
            shifted[k] -= 2.0 * step
            trial = _evaluate(residual_of, shifted)
            if trial is None:
                return None
            step = -step
        columns.append((trial - residual) / step)
    return np.stack(columns, axis=1)


def sandwich_sigma(jacobian: np.ndarray, residual: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Standard deviations (p,) from the batch-means sandwich of the module docstring.

    segments : (N,) integer segment id of each residual row
    """
    p = jacobian.shape[1]
    # Columns scaled to unit norm first: parameters of different units (a stiffness of 1e4 N/m and a
    # slip distance of 1e-4 m) make J'J so ill-conditioned that pinv would drop a direction and
    # report a sigma of ~0 for it.
    norms = np.linalg.norm(jacobian, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    scaled = jacobian / norms
    bread = np.linalg.pinv(scaled.T @ scaled)
    ids, inverse = np.unique(segments, return_inverse=True)
    scores = np.zeros((ids.size, p))
    np.add.at(scores, inverse, scaled * residual[:, None])
    meat = scores.T @ scores
    g = ids.size
    covariance = bread @ meat @ bread * (g / max(g - p, 1))
    return np.sqrt(np.clip(np.diag(covariance), 0.0, None)) / norms


def fit_parameters(
    residual_of: ResidualFunction,
    initial: Sequence[float],
    *,
    n_pairs: int,
    segments: np.ndarray,
    max_iterations: int = 8,
    tolerance: float = 1e-5,
    on_iteration: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Minimise ``||r(theta)||^2`` from ``initial``.

    n_pairs : number of (run, channel) pairs, so that ``sqrt(cost / n_pairs)`` is the gap
    segments : (N,) segment id of each residual row (uncertainty, module docstring)
    """
    values = np.asarray(initial, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"initial must be a non-empty list of parameter values, got {initial!r}")
    residual = _evaluate(residual_of, values)
    jac = None if residual is None else _jacobian(residual_of, values, residual)
    if residual is None or jac is None:
        nan = np.full(values.size, np.nan)
        return FitResult(values, nan, np.inf, [], 0, FitStatus.DIVERGED,
                         f"the simulation with the initial parameters {values.tolist()} has no finite response",
                         np.zeros(0))
    cost = float(residual @ residual)
    gaps = [float(np.sqrt(cost / n_pairs))]
    damping = 1e-3
    status, message = FitStatus.MAX_ITERATIONS, f"stopped after {max_iterations} iterations"
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        normal = jac.T @ jac
        gradient = jac.T @ residual
        accepted = False
        for _ in range(8):
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal).clip(1e-300)), -gradient)
            trial_values = values + step
            trial_residual = _evaluate(residual_of, trial_values)
            trial_cost = np.inf if trial_residual is None else float(trial_residual @ trial_residual)
            if trial_cost < cost:
                accepted = True
                break
            damping *= 10.0
        if not accepted:
            status, message = FitStatus.CONVERGED, "no step lowers the cost further (Levenberg-Marquardt)"
            break
        relative = (cost - trial_cost) / cost
        values, residual, cost = trial_values, trial_residual, trial_cost
        damping = max(damping / 10.0, 1e-7)
        gaps.append(float(np.sqrt(cost / n_pairs)))
        if on_iteration is not None:
            on_iteration(iteration, gaps[-1])
        new_jac = _jacobian(residual_of, values, residual)
        if new_jac is None:
            status, message = FitStatus.CONVERGED, "the Jacobian left the element's valid range; stopped there"
            break
        jac = new_jac
        if relative < tolerance:
            status, message = FitStatus.CONVERGED, f"relative cost change {relative:.2e} < {tolerance:g}"
            break
    sigma = sandwich_sigma(jac, residual, segments)
    return FitResult(values, sigma, cost, gaps, iteration, status, message, residual)

"""Add the effect: fit its parameters to the estimation runs through the simulation (output error).

Levenberg-Marquardt on the weighted response residual of :func:`weighted_residuals`. The
Jacobian is a forward difference of the simulation, one extra simulation per parameter. Why not
autograd: Gauss-Newton needs the full ``(N, p)`` Jacobian, i.e. ``N`` reverse-mode passes or ``p``
forward-mode passes, and PyTorch's forward mode through the RK4 loop was measured ~60 times
slower than a plain simulation here (100 s against 1.5 s per pass). The simulation is a fixed-step
RK4 map, smooth in the element parameters, so a relative step of 1e-6 in float64 gives
sensitivities accurate to about 1e-6 (tests check them against the reverse-mode autograd
gradient of the cost). The uncertainty is the Gauss-Newton covariance ``s^2 (J' J)^-1`` with
``s^2 = RSS / (N - p)`` at the optimum.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..elements import AbstractElement, ElementSpecError
from ..model import StructuralModel
from .measurements import MeasuredRun
from .simulate import SimulationConfig, simulate_runs, weighted_residuals, with_elements

ElementFactory = Callable[[list[torch.Tensor]], list[AbstractElement]]
"""Builds the added elements from the parameter values (0-d tensors)."""

FD_STEP = 1e-6
"""Relative forward-difference step of the Jacobian."""


class FitDiverged(ValueError):
    """The simulation at the starting parameters of a fit blew up, so there is nothing to fit."""


@dataclass(frozen=True)
class FitResult:
    """Fitted parameters with their standard deviations, and the iteration record.

    values, sigma : (p,) [units of each parameter]; gaps : estimation gap after each iteration
    status : ``"converged"`` or ``"max_iterations"``; message : what happened
    """

    values: np.ndarray
    sigma: np.ndarray
    gaps: list[float]
    iterations: int
    status: str
    message: str


def _evaluate(
    model: StructuralModel, factory: ElementFactory, values: np.ndarray, runs: Sequence[MeasuredRun],
    config: SimulationConfig, jacobian: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    if not jacobian:
        with torch.no_grad():
            params = [torch.tensor(v, dtype=torch.float64) for v in values]
            trial = with_elements(model, factory(params))
            return weighted_residuals(simulate_runs(trial, runs, config), runs, config).numpy(), None
    residual, _ = _evaluate(model, factory, values, runs, config, False)
    columns = []
    for k in range(values.size):
        step = FD_STEP * max(abs(values[k]), 1e-300)
        shifted = values.copy()
        shifted[k] += step
        columns.append((_evaluate(model, factory, shifted, runs, config, False)[0] - residual) / step)
    return residual, np.stack(columns, axis=1)


def fit_parameters(
    model: StructuralModel,
    factory: ElementFactory,
    initial: Sequence[float],
    runs: Sequence[MeasuredRun],
    config: SimulationConfig,
    *,
    max_iterations: int = 8,
    tolerance: float = 1e-5,
    on_iteration: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Minimise ``||weighted residual||^2`` over the parameters, from ``initial``."""
    values = np.asarray(initial, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"initial must be a non-empty list of parameter values, got {initial!r}")
    pairs = sum(len(run.channels) for run in runs)
    residual, jac = _evaluate(model, factory, values, runs, config, True)
    if not (np.isfinite(residual).all() and np.isfinite(jac).all()):
        raise FitDiverged(f"the simulation with the initial parameters {values.tolist()} is not finite "
                          "(the response grows without bound)")
    cost = float(residual @ residual)
    gaps = [float(np.sqrt(cost / pairs))]
    damping = 1e-3
    status, message = "max_iterations", f"stopped after {max_iterations} iterations"
    iteration = 0
    for iteration in range(1, max_iterations + 1):
        normal = jac.T @ jac
        gradient = jac.T @ residual
        accepted = False
        for _ in range(8):
            step = np.linalg.solve(normal + damping * np.diag(np.diag(normal).clip(1e-300)), -gradient)
            trial_values = values + step
            try:
                trial_residual, _ = _evaluate(model, factory, trial_values, runs, config, False)
                trial_cost = float(trial_residual @ trial_residual)
            except ElementSpecError:  # a step out of the element's valid range (a negative gap)
                trial_cost = float("inf")
            if np.isfinite(trial_cost) and trial_cost < cost:
                accepted = True
                break
            damping *= 10.0
        if not accepted:
            status, message = "converged", "no step lowers the cost further (Levenberg-Marquardt)"
            break
        relative = (cost - trial_cost) / cost
        values = trial_values
        damping = max(damping / 10.0, 1e-7)
        residual, jac = _evaluate(model, factory, values, runs, config, True)
        cost = float(residual @ residual)
        gaps.append(float(np.sqrt(cost / pairs)))
        if on_iteration is not None:
            on_iteration(iteration, gaps[-1])
        if relative < tolerance:
            status, message = "converged", f"relative cost change {relative:.2e} < {tolerance:g}"
            break
    dof = max(residual.size - values.size, 1)
    if not np.isfinite(jac).all():  # a finite-difference step left the stable range: no uncertainty
        return FitResult(values, np.full(values.size, np.nan), gaps, iteration, status, message)
    covariance = (cost / dof) * np.linalg.pinv(jac.T @ jac)
    return FitResult(values, np.sqrt(np.clip(np.diag(covariance), 0.0, None)), gaps, iteration, status, message)

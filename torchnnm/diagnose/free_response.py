"""The free response of a run's initial state, fitted to the measurement by linear least squares.

A record cut from the middle of a longer test (the F-16 sweeps between two instantaneous
frequencies) starts in a state that is neither rest nor well reconstructed from a few sensors:
with more modes near the band than sensors, the state at the first sample is underdetermined.
The free response of the linear part, however, is linear in that state. So the initial state is
fitted: the band-limited channel responses of each near-band complex mode (real and imaginary
part, two columns per mode) form a basis ``(C, T, 2k)``, and the coefficients that best explain
``measured - simulated`` on the compared samples, with the gap's channel weights, are added to the
simulation. For a nonlinear model this is the linear part's transient superposed on the forced
response: exact for the linear model, first order in the nonlinearity.
"""
from __future__ import annotations

import numpy as np

from ..model import StructuralModel
from .measurements import MeasuredRun, band_limit

_DERIVATIVE = {"displacement": 0, "velocity": 1, "acceleration": 2}
BAND_MARGIN = 0.05  # modes within this relative distance of the band enter the basis


def free_response_basis(model: StructuralModel, run: MeasuredRun, band: tuple[float, float]) -> np.ndarray:
    """Band-limited channel responses ``(C, T, 2k)`` of the ``k`` near-band complex modes of the
    linear part (``M, C, K``; the model's elements left out), each started at ``t = 0`` with unit
    complex amplitude: real and imaginary parts."""
    n = model.n_dofs
    mass, stiffness, damping = (model.mass.detach().numpy(), model.stiffness.detach().numpy(), model.damping.numpy())
    system = np.block([[np.zeros((n, n)), np.eye(n)],
                       [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)]])
    rates, vectors = np.linalg.eig(system)
    freq = np.abs(rates.imag) / (2.0 * np.pi)
    near = (rates.imag > 0) & (freq >= band[0] * (1 - BAND_MARGIN)) & (freq <= band[1] * (1 + BAND_MARGIN))
    t = np.arange(run.n_samples) / run.sample_rate
    rows = [model.dof_index(c.label) for c in run.channels]
    orders = np.array([_DERIVATIVE[c.quantity] for c in run.channels])
    columns = []
    for rate, vector in zip(rates[near], vectors[:n, near].T):
        response = (vector[rows] * rate**orders)[:, None] * np.exp(rate * t)[None]  # (C, T)
        columns += [response.real, response.imag]
    if not columns:
        return np.zeros((len(rows), run.n_samples, 0))
    basis = np.stack(columns, axis=1)  # (C, 2k, T)
    return band_limit(basis, run.sample_rate, band).transpose(0, 2, 1)


def add_fitted_free_response(simulated: np.ndarray, run: MeasuredRun, basis: np.ndarray, start: int) -> np.ndarray:
    """``simulated`` (C, T) plus the free response that best fits ``run.response - simulated`` on the
    samples from ``start`` on, each channel weighted by ``1 / ||measured||`` like the gap."""
    if basis.shape[-1] == 0:
        return simulated
    measured = run.response[:, start:]
    weights = 1.0 / np.maximum(np.linalg.norm(measured, axis=1), 1e-300)
    design = (basis[:, start:, :] * weights[:, None, None]).reshape(-1, basis.shape[-1])
    target = ((measured - simulated[:, start:]) * weights[:, None]).reshape(-1)
    coefficients = np.linalg.lstsq(design, target, rcond=None)[0]
    return simulated + basis @ coefficients

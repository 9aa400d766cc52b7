"""Fixed-step classical Runge-Kutta (RK4) for the damped, forced model, batched and differentiable.

Forced-response records are sampled uniformly, so a fixed step tied to the sampling rate is both
the natural and the fastest choice. The linear part ``[[0, I], [-M^-1 K, -M^-1 C]]`` is one
precomputed matrix and the force is evaluated for a whole block of steps at once, which keeps the
per-step Python work small; the element forces are evaluated live with torch operations, so
gradients with respect to element parameters flow through a simulation when they are requested.
"""
from __future__ import annotations

from collections.abc import Callable

import torch

from ..model import StructuralModel

ForceFunction = Callable[[torch.Tensor], torch.Tensor]
"""``force(t)``: external force ``(T, ..., n)`` [N] at the times ``t`` ``(T,)``."""

_BLOCK = 1024


class ForcedDynamics:
    """``dz/dt = A z + [0; M^-1 (f - f_nl(x, v))]``, the damped, forced first-order system.

    Equal to :meth:`StructuralModel.forced_vector_field`, arranged for repeated evaluation.
    """

    def __init__(self, model: StructuralModel) -> None:
        n = model.n_dofs
        eye = torch.eye(n, dtype=model.mass.dtype)
        top = torch.cat([torch.zeros_like(eye), eye], dim=1)
        bottom = torch.cat([-model.minv_stiffness, -model.minv_damping], dim=1)
        self.model = model
        self.n_dofs = n
        self.state_matrix_t = torch.cat([top, bottom], dim=0).T.contiguous()
        self.input_matrix_t = torch.cat([torch.zeros_like(eye), model.mass_inverse], dim=1)
        self.has_elements = len(model.elements) > 0

    def drive(self, force: torch.Tensor) -> torch.Tensor:
        """``[0; M^-1 f]`` ``(..., 2n)`` for forces ``(..., n)`` [N]."""
        return force @ self.input_matrix_t

    def __call__(self, z: torch.Tensor, drive: torch.Tensor) -> torch.Tensor:
        rate = z @ self.state_matrix_t + drive
        if self.has_elements:
            n = self.n_dofs
            rate = rate - self.model.nonlinear_force(z[..., :n], z[..., n:]) @ self.input_matrix_t
        return rate


def integrate_sampled(
    model: StructuralModel,
    force: ForceFunction,
    z0: torch.Tensor,
    *,
    n_samples: int,
    sample_rate: float,
    substeps: int = 1,
    scale: float | torch.Tensor = 1.0,
) -> torch.Tensor:
    """States ``(n_samples, ..., 2n)`` at ``t_k = k / sample_rate``, ``k = 0 .. n_samples - 1``.

    ``z0`` is ``(..., 2n)`` [m, m/s]; each sample interval takes ``substeps`` RK4 steps of
    ``dz/dt = scale * g(z, force(t))``. ``scale`` (a number or a tensor broadcasting against the
    state) lets callers integrate in a normalised time: ``scale = period`` for ``t = tau * period``.
    """
    if n_samples < 1 or substeps < 1:
        raise ValueError(f"n_samples and substeps must be >= 1, got {n_samples}, {substeps}")
    dynamics = ForcedDynamics(model)
    h = 1.0 / (sample_rate * substeps)
    n_steps = (n_samples - 1) * substeps
    states = [z0]
    z = z0
    for start in range(0, n_steps, _BLOCK):
        count = min(_BLOCK, n_steps - start)
        times = (start + 0.5 * torch.arange(2 * count + 1, dtype=z0.dtype)) * h
        drives = dynamics.drive(force(times))
        for step in range(count):
            k1 = scale * dynamics(z, drives[2 * step])
            k2 = scale * dynamics(z + (0.5 * h) * k1, drives[2 * step + 1])
            k3 = scale * dynamics(z + (0.5 * h) * k2, drives[2 * step + 1])
            k4 = scale * dynamics(z + h * k3, drives[2 * step + 2])
            z = z + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            if (start + step + 1) % substeps == 0:
                states.append(z)
    return torch.stack(states)

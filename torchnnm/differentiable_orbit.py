"""Orbits as torch graphs: fixed-step Dormand-Prince 8 that autograd differentiates end to end.

The solvers integrate without a graph (:mod:`torchnnm.integrators`); derivatives with respect to
the model's parameters (:mod:`torchnnm.sensitivity`, :mod:`torchnnm.fixed_amplitude`) need the
orbit as a function of ``z0``, ``T`` and the parameters. The vector field here is built from the
parameters themselves, so the graph reaches ``mass``, ``stiffness`` and every element parameter.
"""
from __future__ import annotations

from collections.abc import Callable

import torch
from torchdiffeq._impl.dopri8 import _DOPRI8_TABLEAU

from .integrators.base import state_scale
from .model import StructuralModel

MAP_RTOL = 1e-12
"""The differentiable orbit's step count is doubled until ``z(T)`` changes by less than this,
relative to the orbit's scale, between two step counts."""
MAP_MIN_STEPS, MAP_MAX_STEPS = 32, 1 << 16

_STAGES = len(_DOPRI8_TABLEAU.c_sol) - 1  # the 14th stage is the next step's first (FSAL)
_BETA = [b.to(torch.float64) for b in _DOPRI8_TABLEAU.beta[: _STAGES - 1]]
_WEIGHTS = _DOPRI8_TABLEAU.c_sol[:_STAGES].to(torch.float64)

Rate = Callable[[torch.Tensor], torch.Tensor]


class OrbitNotConverged(RuntimeError):
    """The fixed-step orbit did not settle within ``MAP_MAX_STEPS`` steps per period."""


def parameter_field(model: StructuralModel) -> Rate:
    """``g(z) = [v; -M^-1 (K x + f_nl(x, v))]`` built from the parameters (differentiable in them)."""
    n = model.n_dofs
    cholesky = torch.linalg.cholesky(model.mass)

    def rate(z: torch.Tensor) -> torch.Tensor:
        x, v = z[:n], z[n:]
        force = model.stiffness @ x
        for element in model.elements:
            force = force + element.force(x, v)
        return torch.cat([v, -torch.cholesky_solve(force.unsqueeze(-1), cholesky).squeeze(-1)])

    return rate


def dopri8_step(rate: Rate, z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """One Dormand-Prince 8 step of size ``h`` [s] from ``z`` (2n,)."""
    k = [rate(z)]
    for beta in _BETA:
        k.append(rate(z + h * (beta @ torch.stack(k))))
    return z + h * (_WEIGHTS @ torch.stack(k))


def dopri8_map(rate: Rate, z0: torch.Tensor, period: torch.Tensor, steps: int) -> torch.Tensor:
    """``z(T)`` (2n,) by Dormand-Prince 8 at ``steps`` equal steps over ``period`` [s]."""
    h = period / steps
    z = z0
    for _ in range(steps):
        z = dopri8_step(rate, z, h)
    return z


def dopri8_samples(rate: Rate, z0: torch.Tensor, period: torch.Tensor, n_samples: int,
                   steps_per_sample: int) -> torch.Tensor:
    """States ``z(k T / n_samples)`` for ``k = 0 ... n_samples - 1``, shape ``(n_samples, 2n)``."""
    h = period / (n_samples * steps_per_sample)
    states, z = [z0], z0
    for _ in range(n_samples - 1):
        for _ in range(steps_per_sample):
            z = dopri8_step(rate, z, h)
        states.append(z)
    return torch.stack(states)


def converged_steps(model: StructuralModel, z0: torch.Tensor, period: float, *, rtol: float = MAP_RTOL,
                    multiple_of: int = 1) -> int:
    """Smallest doubling of ``MAP_MIN_STEPS`` (rounded up to ``multiple_of``) at which the
    fixed-step orbit has converged to ``rtol``; raises :class:`OrbitNotConverged` otherwise.

    The orbits are those of ``fixed_dopri8`` at fixed step counts: the same map as
    :func:`dopri8_map`, without a graph and at a fraction of its cost.
    """
    from .integrators.fixed_dopri8 import FixedStepDopri8Integrator  # it builds on the integrators

    scale = state_scale(model, z0, period)
    steps = -(-MAP_MIN_STEPS // multiple_of) * multiple_of
    previous = None
    with torch.no_grad():
        while steps <= MAP_MAX_STEPS:
            end = FixedStepDopri8Integrator(steps=steps, max_steps=MAP_MAX_STEPS).propagate(model, z0, period).states[-1]
            if previous is not None and float(((end - previous) / scale).abs().max()) <= rtol:
                return steps
            previous, steps = end, 2 * steps
    raise OrbitNotConverged(f"the orbit did not converge to rtol={rtol:g} within {MAP_MAX_STEPS} fixed steps")

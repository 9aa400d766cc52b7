"""The general-purpose integrator: torchdiffeq's solvers on the first-order system."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torchdiffeq

from ..model import StructuralModel
from .base import ESCAPE_FACTOR, AbstractIntegrator, IntegrationError, Propagation, check_fractions, state_scale

_ADAPTIVE = {"dopri8", "dopri5", "bosh3", "fehlberg2", "adaptive_heun"}
_FIXED = {"euler", "midpoint", "heun2", "heun3", "rk4", "explicit_adams", "implicit_adams"}


@dataclass(frozen=True)
class TorchdiffeqIntegrator(AbstractIntegrator):
    """Integrates ``z' = g(z)`` and the variational equations ``Phi' = dg/dz Phi`` with torchdiffeq.

    Time is normalised to ``tau = t / period`` so one period is ``tau`` in ``[0, 1]``. The batch of
    tangent vectors travels as extra rows of the state and shares the trajectory: their derivative
    is the vector field's Jacobian at the current state applied to them
    (:meth:`~torchnnm.model.StructuralModel.tangent_field`, from autograd derivatives of the
    elements, low-rank for connection elements; no hand-derived Jacobians).

    Parameters
    ----------
    method : torchdiffeq solver name (adaptive: dopri8, dopri5, bosh3, ...; fixed: rk4, ...)
    rtol : relative tolerance of the adaptive error control
    atol : absolute tolerance as a fraction of the orbit's scale (see ``state_scale``)
    steps_per_period : step count for fixed-step methods
    """

    name = "torchdiffeq"
    method: str = "dopri8"
    rtol: float = 1e-10
    atol: float = 1e-10
    steps_per_period: int = 200
    max_steps: int = 1_000_000

    def __post_init__(self) -> None:
        if self.method not in _ADAPTIVE | _FIXED:
            raise ValueError(
                f"method must be one of {sorted(_ADAPTIVE | _FIXED)}, got {self.method!r}"
            )
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"rtol and atol must be positive, got rtol={self.rtol}, atol={self.atol}")
        if self.steps_per_period < 1:
            raise ValueError(f"steps_per_period must be >= 1, got {self.steps_per_period}")

    def propagate(
        self,
        model: StructuralModel,
        z0: torch.Tensor,
        period: float,
        *,
        tangents: torch.Tensor | None = None,
        fractions: Sequence[float] = (1.0,),
    ) -> Propagation:
        times = torch.tensor([0.0, *check_fractions(fractions)], dtype=z0.dtype)
        if tangents is not None and z0.ndim != 1:
            raise ValueError("tangents can only be propagated with an unbatched z0 of shape (2n,)")
        scale = state_scale(model, z0, period)
        evaluations = [0]
        bound = ESCAPE_FACTOR * scale

        def field_scaled(z: torch.Tensor) -> torch.Tensor:
            if not bool((z.abs() <= bound).all()):  # also catches NaN
                raise IntegrationError(f"the state left {ESCAPE_FACTOR:g} x the orbit's scale (the orbit escapes "
                                       "or blows up)")
            return period * model.vector_field(z)

        if tangents is None:
            y0 = z0
            atol = self.atol * scale

            def rhs(_t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
                evaluations[0] += 1
                return field_scaled(y)
        else:
            y0 = torch.cat([z0.unsqueeze(0), tangents], dim=0)
            tangent_size = (tangents / scale).abs().amax(dim=1, keepdim=True).clamp_min(1e-300)
            atol = self.atol * torch.cat([scale.unsqueeze(0), scale * tangent_size], dim=0)

            def rhs(_t: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
                evaluations[0] += 1
                z = y[0]
                tangent_rates = period * model.tangent_field(z, y[1:])
                return torch.cat([field_scaled(z).unsqueeze(0), tangent_rates], dim=0)

        options: dict[str, object]
        if self.method in _FIXED:
            options = {"step_size": 1.0 / self.steps_per_period}
        else:
            options = {"max_num_steps": self.max_steps}
            if tangents is not None:
                # The error control covers every row: the trajectory alone (the slow mode on a
                # backbone) would leave the fast modes carried by the tangents unresolved and give
                # spurious Floquet multipliers. The tangents go through the same stages as the
                # trajectory, so they stay the exact derivative of the discrete map.
                options["norm"] = _worst_row_rms
        # One solve per output interval, each ending exactly on its output time: torchdiffeq's
        # dense output is not error-controlled, and its ``step_t`` pointer can stall when a step
        # lands on an output time, so later outputs would silently be interpolated.
        outputs, y = [], y0
        with torch.no_grad():
            for start, end in zip(times[:-1], times[1:]):
                interval = torch.stack([start, end])
                if self.method not in _FIXED:
                    options["step_t"] = interval[1:]
                try:
                    y = torchdiffeq.odeint(
                        rhs, y, interval, rtol=self.rtol, atol=atol, method=self.method, options=options
                    )[-1]
                except AssertionError as err:  # torchdiffeq's "underflow in dt", "max_num_steps exceeded"
                    raise IntegrationError(f"{self.method}: {err}") from None
                if not bool(torch.isfinite(y).all()):
                    raise IntegrationError(f"{self.method}: the state is not finite after t = {float(end):.3g} T")
                outputs.append(y)
        solution = torch.stack(outputs)
        if tangents is None:
            return Propagation(solution, None, evaluations[0])
        return Propagation(solution[:, 0], solution[-1, 1:], evaluations[0])



def _worst_row_rms(error_ratio: torch.Tensor) -> torch.Tensor:
    """Largest row RMS of the error ratio of an augmented ``(1 + m, 2n)`` state."""
    return error_ratio.pow(2).mean(dim=-1).sqrt().max()

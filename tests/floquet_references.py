"""Independent references (scipy only, no torchnnm numerics) for stability and fold tests.

* ``hill_trace``: trace of the monodromy of the Hill equation ``w'' + (w0^2 + 2 c u(t)) w = 0``
  along the exact Duffing orbit ``u = A cn(W t, m)`` of ``u'' + u + u^3 = 0``. For the model
  ``x1'' + x1 + x1^3 + c x2^2 = 0, x2'' + w0^2 x2 + 2 c x1 x2 = 0`` the orbits with ``x2 = 0`` are
  Duffing orbits and their non-trivial multipliers are those of this Hill equation, so a
  period doubling sits where the trace is -2 and a branch point where it is +2.
* ``duffing_quintic_period``: period of ``x'' + x + k3 x^3 + k5 x^5 = 0`` at amplitude ``A`` from
  the energy integral (smooth after ``x = A sin(theta)``).
"""
from __future__ import annotations

import numpy as np
import scipy.special as sp
from scipy.integrate import quad, solve_ivp


def duffing_period(amplitude: float) -> float:
    """Period of ``u'' + u + u^3 = 0`` with ``u(0) = A``: ``4 K(m) / sqrt(1 + A^2)``."""
    omega2 = 1.0 + amplitude**2
    return 4.0 * sp.ellipk(amplitude**2 / (2.0 * omega2)) / np.sqrt(omega2)


def hill_trace(amplitude: float, w0: float, coupling: float, *, parametric_power: int = 1) -> float:
    """Trace of the Hill monodromy over one Duffing period (see module docstring).

    ``parametric_power = 2`` uses ``w0^2 + 3 k u(t)^2`` with ``k = coupling`` instead (the
    antisymmetric perturbation of two identical Duffing oscillators coupled linearly).
    """
    omega2 = 1.0 + amplitude**2
    m = amplitude**2 / (2.0 * omega2)
    omega = np.sqrt(omega2)
    period = duffing_period(amplitude)

    def rhs(t: float, y: np.ndarray) -> list[float]:
        u = amplitude * sp.ellipj(omega * t, m)[1]
        stiffness = w0**2 + (2.0 * coupling * u if parametric_power == 1 else 3.0 * coupling * u * u)
        return [y[1], -stiffness * y[0], y[3], -stiffness * y[2]]

    solution = solve_ivp(rhs, [0.0, period], [1.0, 0.0, 0.0, 1.0], rtol=1e-12, atol=1e-14, method="DOP853")
    end = solution.y[:, -1]
    return float(end[0] + end[3])


def duffing_quintic_period(amplitude: float, k3: float, k5: float) -> float:
    """Period of ``x'' + x + k3 x^3 + k5 x^5 = 0`` with ``x(0) = A``, ``x'(0) = 0``."""

    def potential(x: float) -> float:
        return 0.5 * x * x + 0.25 * k3 * x**4 + k5 * x**6 / 6.0

    top = potential(amplitude)

    def integrand(theta: float) -> float:
        x = amplitude * np.sin(theta)
        return amplitude * np.cos(theta) / np.sqrt(2.0 * (top - potential(x)))

    value, _ = quad(integrand, 0.0, np.pi / 2, epsabs=1e-15, epsrel=1e-14, limit=200)
    return 4.0 * value

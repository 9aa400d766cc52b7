"""Restoring force surface across a connection (seed Sec. IV.A.3, Eqs. 14-16, Fig. 8).

Newton's law at the mass-side DOF ``c`` of a connection, ``m_c x_c'' + f_r(x_rel, x_rel') = 0``
(Eq. 14), gives the restoring force per unit mass ``f_r / m_c = -x_c''`` (Eq. 15). Plotted against
the relative displacement and velocity across the connection (from integrated accelerations),
it shows the type of nonlinearity; the zero-velocity section is the stiffness curve.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


def integrate_acceleration(
    acceleration: np.ndarray, sample_rate: float, band: tuple[float, float], *, taper: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity [m/s] and displacement [m] from an acceleration [m/s^2] by FFT division by ``i w``.

    Lines outside ``band`` [Hz] are zeroed, which removes the drift and offsets that time-domain
    integration of measured accelerations accumulates. The FFT treats the record as periodic: for a
    record that does not start and end at rest, give ``taper`` (a Tukey-window fraction, e.g. 0.1):
    the record is tapered and zero-padded to twice its length, and the ``taper / 2`` fraction at
    each end is then unreliable.
    """
    n = acceleration.size
    if taper > 0:
        acceleration = np.concatenate([acceleration * scipy.signal.windows.tukey(n, taper), np.zeros(n)])
    spectrum = np.fft.rfft(acceleration)
    frequency = np.fft.rfftfreq(acceleration.size, 1.0 / sample_rate)
    keep = (frequency >= band[0]) & (frequency <= band[1]) & (frequency > 0)
    i_omega = np.where(keep, 2j * np.pi * frequency, 1.0)
    velocity = np.fft.irfft(np.where(keep, spectrum / i_omega, 0.0), acceleration.size)[:n]
    displacement = np.fft.irfft(np.where(keep, spectrum / i_omega**2, 0.0), acceleration.size)[:n]
    return velocity, displacement


@dataclass(frozen=True)
class RestoringForceSurface:
    """Scattered restoring-force samples across one connection.

    Attributes
    ----------
    displacement : (k,) relative displacement ``x_c - x_other`` [m]
    velocity : (k,) relative velocity [m/s]
    restoring : (k,) ``-x_c''`` [m/s^2], the restoring force per unit mass (Eq. 15)
    """

    displacement: np.ndarray
    velocity: np.ndarray
    restoring: np.ndarray

    def stiffness_section(self, velocity_tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """Samples with ``|x_rel'| < velocity_tolerance * max|x_rel'|``, sorted by displacement.

        Returns ``(displacement [m], restoring [m/s^2])``: the stiffness curve of Fig. 8 (right).
        """
        return _section(self.velocity, self.displacement, self.restoring, velocity_tolerance)

    def damping_section(self, displacement_tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """Samples with ``|x_rel| < displacement_tolerance * max|x_rel|``, sorted by velocity.

        Returns ``(velocity [m/s], restoring [m/s^2])``: the damping curve (a jump at zero velocity
        reveals dry friction).
        """
        return _section(self.displacement, self.velocity, self.restoring, displacement_tolerance)

    def section_stiffness(
        self, *, inner_fraction: float = 0.3, velocity_tolerance: float = 0.05
    ) -> tuple[float, float]:
        """Least-squares slopes [1/s^2] of the stiffness section near and far from zero.

        ``inner`` fits ``k d + b`` where ``|d| < inner_fraction * max|d|``; ``outer`` fits
        ``k d + c sign(d) + b`` to the rest (exact for a symmetric piecewise-linear law).
        ``|outer| < |inner|`` is a softening characteristic, ``|outer| > |inner|`` a hardening one.
        """
        return _inner_outer_slopes(*self.stiffness_section(velocity_tolerance), inner_fraction)

    def section_damping(
        self, *, inner_fraction: float = 0.3, displacement_tolerance: float = 0.05
    ) -> tuple[float, float]:
        """Slopes [1/s] of the damping section near and far from zero velocity (see above)."""
        return _inner_outer_slopes(*self.damping_section(displacement_tolerance), inner_fraction)


def _section(
    selector: np.ndarray, abscissa: np.ndarray, ordinate: np.ndarray, tolerance: float
) -> tuple[np.ndarray, np.ndarray]:
    mask = np.abs(selector) < tolerance * np.abs(selector).max()
    order = np.argsort(abscissa[mask])
    return abscissa[mask][order], ordinate[mask][order]


def _inner_outer_slopes(x: np.ndarray, y: np.ndarray, inner_fraction: float) -> tuple[float, float]:
    inner = np.abs(x) < inner_fraction * np.abs(x).max()
    if inner.sum() < 3 or (~inner).sum() < 3:
        raise ValueError("too few section samples; raise the tolerance or use a longer record")

    def slope(mask: np.ndarray, *extra: np.ndarray) -> float:
        design = np.stack([x[mask], np.ones(mask.sum()), *extra], axis=1)
        return float(np.linalg.lstsq(design, y[mask], rcond=None)[0][0])

    # Outside, a piecewise-linear law is ``k x + c sign(x) + b``: fit the offset per side too.
    return slope(inner), slope(~inner, np.sign(x[~inner]))


def restoring_force_surface(
    mass_side_acceleration: np.ndarray,
    other_side_acceleration: np.ndarray,
    sample_rate: float,
    *,
    band: tuple[float, float],
    taper: float = 0.0,
) -> RestoringForceSurface:
    """Restoring force surface from the accelerations [m/s^2] on both sides of a connection.

    ``mass_side_acceleration`` is ``x_c''`` of Eq. 14 (e.g. the F-16 payload, sensor ``3:3``);
    relative motion is ``x_c - x_other``, integrated within ``band`` [Hz] (``taper``: see
    :func:`integrate_acceleration`; the unreliable tapered ends are dropped).
    """
    a_c = np.asarray(mass_side_acceleration, dtype=float)
    a_o = np.asarray(other_side_acceleration, dtype=float)
    if a_c.shape != a_o.shape or a_c.ndim != 1:
        raise ValueError(f"accelerations must be two (n,) arrays alike, got {a_c.shape}, {a_o.shape}")
    velocity, displacement = integrate_acceleration(a_c - a_o, sample_rate, band, taper=taper)
    keep = slice(int(np.ceil(0.5 * taper * a_c.size)), a_c.size - int(np.ceil(0.5 * taper * a_c.size)))
    return RestoringForceSurface(displacement[keep], velocity[keep], -a_c[keep])

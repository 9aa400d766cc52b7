"""Floquet multipliers of a periodic orbit of a conservative system, with the trivial pair deflated.

For ``M x'' + K x + f(x) = 0`` the monodromy ``Phi`` is symplectic for the form
``w(a, b) = a_x' M b_v - a_v' M b_x``. Two multipliers are +1 with the invariant subspace
``V = span{g(z0), p_z}`` (flow direction and family tangent; ``Phi p_z = p_z - p_T g``); the
symplectic complement ``W = {w : w(w, g) = w(w, p_z) = 0}`` is invariant as well and carries the
``2n - 2`` non-trivial multipliers, which come in reciprocal (and conjugate) pairs.

Deflating through ``W`` instead of discarding "the two eigenvalues closest to 1" keeps a
non-trivial pair that collides at +1 (the onset of a k:1 tongue) from being mistaken for the
trivial one. The trivial pair is a Jordan block, whose eigenvalues react to a perturbation ``e``
like ``1 +- sqrt(e)``; its drift is therefore measured by the mean ``tr(B)/2`` and the product
``det(B)`` of the pair (``B`` = ``Phi`` restricted to ``V``), which move linearly with ``e``.

Brake orbits (every velocity zero at ``z0``, as the NNMs of the backbones and tongues are at their
turning point) take a half-size route. The system is reversible, so such an orbit is symmetric,
``z(-t) = R z(t)`` with ``R = diag(I, -I)``, and its monodromy is ``Phi = R N^-1 R N``, ``N`` the
half-period map. With ``N = [[A, B], [C, D]]`` symplectic, the position block
``Phi_xx = D'A + B'C`` has the eigenvalues ``(mu + 1/mu) / 2`` of the multiplier pairs: ``n``
values instead of ``2n``, an eigenproblem 8 times cheaper. The trivial pair is the value whose left
eigenvector is the restoring force at ``z0`` (``-M a0``, with ``a0`` from the map's own flow
direction); deflating it leaves ``n - 1`` values, whose pairs ``p +- sqrt(p^2 - 1)`` are the
multipliers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .model import StructuralModel


@dataclass(frozen=True)
class FloquetConfig:
    """Classification tolerances.

    stability_tol : a multiplier is off the unit circle when ``| |mu| - 1 | > stability_tol``
    real_tol : a multiplier is real when ``|Im mu| < real_tol``
    drift_tol : largest trivial-pair drift at which stability and events are trusted
    brake_orbits : use the half-size eigenproblem (module docstring) for orbits whose initial
        velocities are zero to :data:`BRAKE_TOL`
    """

    stability_tol: float = 1e-5
    real_tol: float = 1e-7
    drift_tol: float = 1e-4
    brake_orbits: bool = True

    def __post_init__(self) -> None:
        for name in ("stability_tol", "real_tol", "drift_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


BRAKE_TOL = 1e-7
"""An orbit is a brake orbit when ``|v0|_M T / (2 pi |x0|_M) <= BRAKE_TOL`` (velocity against the
orbit's frequency times its amplitude; Newton at its default tolerance leaves about 5e-9 on the
aircraft's backbone)."""


@dataclass(frozen=True)
class FloquetResult:
    """Multipliers of one orbit.

    multipliers : (2n - 2,) complex non-trivial multipliers, sorted by angle then modulus
    trivial : (2,) complex eigenvalues of the trivial block (informative only, see module doc)
    trivial_drift : ``max(|tr B / 2 - 1|, |det B - 1|)``, the accuracy check of the point (on the
        half-size route: ``max(|p_t - 1|, |leak|)``, ``p_t`` the trivial pair's value of ``Phi_xx``
        and ``leak`` the coupling of its left eigenvector to the rest)
    n_positive, n_negative, n_complex : multipliers off the circle that are real > 0, real < 0,
        and complex (Krein quadruplets); changes of these counts are bp, pd and ns events
    reliable : ``trivial_drift <= drift_tol``; when False no event is reported here
    half_size : whether the brake-orbit route (module docstring) gave the multipliers (a brake
        orbit whose half-size drift exceeds ``drift_tol`` is analysed on the full route)
    """

    multipliers: np.ndarray
    trivial: np.ndarray
    trivial_drift: float
    n_positive: int
    n_negative: int
    n_complex: int
    reliable: bool
    half_size: bool = False

    @property
    def stable(self) -> bool:
        """Linearly stable: every non-trivial multiplier on the unit circle (to stability_tol)."""
        return self.n_positive + self.n_negative + self.n_complex == 0

    @property
    def max_modulus(self) -> float:
        return float(np.abs(self.multipliers).max()) if self.multipliers.size else 1.0


def symplectic_form(model: StructuralModel) -> torch.Tensor:
    """Matrix ``J`` ``(2n, 2n)`` with ``w(a, b) = a' J b`` for states ``z = [x; v]``."""
    n = model.n_dofs
    form = torch.zeros(2 * n, 2 * n, dtype=model.mass.dtype)
    form[:n, n:] = model.mass
    form[n:, :n] = -model.mass
    return form


def floquet_analysis(
    model: StructuralModel,
    z0: torch.Tensor,
    monodromy: torch.Tensor,
    family_direction: torch.Tensor,
    config: FloquetConfig = FloquetConfig(),
    *,
    flow_direction: torch.Tensor | None = None,
) -> FloquetResult:
    """Non-trivial multipliers from the monodromy already computed for Newton.

    Parameters
    ----------
    z0 : (2n,) initial state of the converged orbit
    monodromy : (2n, 2n) ``dz(T)/dz0``
    family_direction : (2n,) state part of the branch tangent (unscaled)
    flow_direction : (2n,) time derivative of the orbit at ``z0``; default ``g(z0)``. Pass the
        integrator's own (:attr:`~torchnnm.flow.FlowResult.velocity_end`) when its discrete map
        is not time-shift invariant to the accuracy of ``g``.
    """
    if flow_direction is None:
        with torch.no_grad():
            flow_direction = model.vector_field(z0)
    half_size = config.brake_orbits and is_brake_orbit(model, z0, flow_direction[model.n_dofs:])
    if half_size:
        multipliers, trivial, drift = _brake_multipliers(model, monodromy, flow_direction)
        # its drift reacts more strongly than the full route's to a monodromy kept from the last
        # iterate (2-DOF Duffing pair: 1.0e-4 against 1.6e-5): the full route judges such a point
        half_size = drift <= config.drift_tol
    if not half_size:
        multipliers, trivial, drift = _deflated_multipliers(model, monodromy, family_direction, flow_direction)
    order = np.lexsort((np.abs(multipliers), np.angle(multipliers)))
    multipliers = multipliers[order]
    off_circle = np.abs(np.abs(multipliers) - 1.0) > config.stability_tol
    real = np.abs(multipliers.imag) < config.real_tol
    outside = np.abs(multipliers) > 1.0
    return FloquetResult(
        multipliers=multipliers,
        trivial=trivial,
        trivial_drift=drift,
        n_positive=int(np.sum(off_circle & real & (multipliers.real > 0) & outside)),
        n_negative=int(np.sum(off_circle & real & (multipliers.real < 0) & outside)),
        n_complex=int(np.sum(off_circle & ~real & outside)),
        reliable=drift <= config.drift_tol,
        half_size=half_size,
    )


def is_brake_orbit(model: StructuralModel, z0: torch.Tensor, acceleration: torch.Tensor) -> bool:
    """Whether the velocities of ``z0`` (2n,) vanish to :data:`BRAKE_TOL`: ``|v0|_M`` against
    ``w |x0|_M``, with ``w = sqrt(|a0|_M / |x0|_M)`` from the acceleration ``a0`` (n,) at ``z0``."""
    n = model.n_dofs
    x0, v0 = z0[:n], z0[n:]
    position = float(torch.sqrt(x0 @ model.mass @ x0))
    acceleration = float(torch.sqrt(acceleration @ model.mass @ acceleration))
    if not position > 0 or not acceleration > 0:
        return False
    omega = math.sqrt(acceleration / position)
    return float(torch.sqrt(v0 @ model.mass @ v0)) <= BRAKE_TOL * omega * position


def _pairs(values: np.ndarray) -> np.ndarray:
    """Multiplier pairs ``p +- sqrt(p^2 - 1)`` of values ``p = (mu + 1/mu) / 2``."""
    root = np.sqrt(values.astype(complex) ** 2 - 1.0)
    return np.concatenate([values + root, values - root])


def _brake_multipliers(model: StructuralModel, monodromy: torch.Tensor, flow_direction: torch.Tensor
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """Non-trivial multipliers, trivial pair and drift of a brake orbit from ``Phi_xx`` (module docstring)."""
    n = model.n_dofs
    force = -(model.mass @ flow_direction[n:])
    reflectors, factors = torch.geqrf(force.unsqueeze(1))
    position = monodromy[:n, :n]
    rotated = torch.ormqr(reflectors, factors, position, left=True, transpose=True)
    rotated = torch.ormqr(reflectors, factors, rotated, left=False, transpose=False)
    trivial_value = float(rotated[0, 0])
    drift = max(abs(trivial_value - 1.0), float(rotated[0, 1:].norm()))
    values = np.linalg.eigvals(rotated[1:, 1:].numpy())
    return _pairs(values), _pairs(np.array([trivial_value])), drift


def _deflated_multipliers(model: StructuralModel, monodromy: torch.Tensor, family_direction: torch.Tensor,
                          flow_direction: torch.Tensor) -> tuple[np.ndarray, np.ndarray, float]:
    """Non-trivial multipliers, trivial pair and drift through the symplectic complement of the
    trivial subspace (module docstring)."""
    trivial_basis = torch.stack([flow_direction, family_direction], dim=1)
    trivial_basis, _ = torch.linalg.qr(trivial_basis)
    # W is the orthogonal complement of J V: with the Householder QR  J V = Q R, the last 2n - 2
    # columns of Q span W, and Q' Phi Q is two reflections applied on each side (O(n^2))
    reflectors, factors = torch.geqrf(symplectic_form(model) @ trivial_basis)
    rotated = torch.ormqr(reflectors, factors, monodromy, left=True, transpose=True)
    rotated = torch.ormqr(reflectors, factors, rotated, left=False, transpose=False)
    block = trivial_basis.T @ monodromy @ trivial_basis
    drift = max(abs(float(torch.trace(block)) / 2.0 - 1.0), abs(float(torch.linalg.det(block)) - 1.0))
    return np.linalg.eigvals(rotated[2:, 2:].numpy()), np.linalg.eigvals(block.numpy()), drift

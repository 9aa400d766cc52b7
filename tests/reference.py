"""Independent high-accuracy shooting reference, written with numpy/scipy only.

It reads a torchnnm TOML model file itself (``tomllib``; inline matrices, ``.mtx``, ``.npz`` or
``.npy``), builds its own vector field of ``M x'' + K x + sum k3 d^3 b = 0`` and solves, for a given
energy ``E``, the boundary-value problem

    z(T; z0) - z0 = 0          (periodicity, 2n equations, rank 2n - 1 for a conservative system)
    v_p(0)       = 0          (phase condition on DOF ``p``)
    E(z0)        = E          (energy equality)

for the unknowns ``(z0, T)`` with ``scipy.optimize.least_squares`` (Levenberg-Marquardt, exact
Jacobian from the variational equations) and ``scipy.integrate.solve_ivp`` (DOP853, ``rtol`` 1e-12).
Nothing here imports torchnnm, so agreement with torchnnm is evidence that both are right.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
import scipy.optimize
import scipy.sparse
from scipy.integrate import solve_ivp


@dataclass(frozen=True)
class Spring:
    """Cubic spring ``k3 d^3`` with ``d = b' x``; ``b`` (n,) has +1 at ``i`` and -1 at ``j``."""

    b: np.ndarray
    k3: float


@dataclass(frozen=True)
class ReferenceModel:
    """``M`` and ``K`` (n, n) and the cubic springs of a model file."""

    mass: np.ndarray
    stiffness: np.ndarray
    springs: tuple[Spring, ...]

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    def force(self, x: np.ndarray) -> np.ndarray:
        """Nonlinear force (n,) at displacement ``x`` (n,)."""
        total = np.zeros_like(x)
        for spring in self.springs:
            total += spring.k3 * (spring.b @ x) ** 3 * spring.b
        return total

    def force_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d force / dx`` (n, n), written out by hand (independent of autograd)."""
        total = np.zeros((self.n, self.n))
        for spring in self.springs:
            total += 3.0 * spring.k3 * (spring.b @ x) ** 2 * np.outer(spring.b, spring.b)
        return total

    def energy(self, z: np.ndarray) -> float:
        """Kinetic + strain + spring potentials ``k3 d^4 / 4``."""
        x, v = z[: self.n], z[self.n :]
        potential = sum(0.25 * s.k3 * (s.b @ x) ** 4 for s in self.springs)
        return float(0.5 * v @ self.mass @ v + 0.5 * x @ self.stiffness @ x + potential)

    def energy_gradient(self, z: np.ndarray) -> np.ndarray:
        x, v = z[: self.n], z[self.n :]
        return np.concatenate([self.stiffness @ x + self.force(x), self.mass @ v])

    def rhs(self, z: np.ndarray) -> np.ndarray:
        x, v = z[: self.n], z[self.n :]
        return np.concatenate([v, -np.linalg.solve(self.mass, self.stiffness @ x + self.force(x))])

    def rhs_jacobian(self, z: np.ndarray) -> np.ndarray:
        n = self.n
        x = z[:n]
        lower = -np.linalg.solve(self.mass, self.stiffness + self.force_jacobian(x))
        return np.block([[np.zeros((n, n)), np.eye(n)], [lower, np.zeros((n, n))]])


def _read_matrix(value: object, base: Path) -> np.ndarray:
    if isinstance(value, list):
        return np.asarray(value, dtype=float)
    path = base / str(value)
    if path.suffix == ".mtx":
        matrix = scipy.io.mmread(str(path))
    elif path.suffix == ".npy":
        matrix = np.load(path)
    else:
        with np.load(path) as archive:
            sparse = "format" in archive.files
            matrix = None if sparse else archive[archive.files[0]]
        if sparse:
            matrix = scipy.sparse.load_npz(path)
    if scipy.sparse.issparse(matrix):
        matrix = matrix.toarray()
    return np.asarray(matrix, dtype=float)


def read_model(path: str | Path) -> ReferenceModel:
    """Parse a TOML model file (cubic springs only) into a :class:`ReferenceModel`."""
    path = Path(path)
    document = tomllib.loads(path.read_text())
    table = document["model"]
    mass = _read_matrix(table["mass"], path.parent)
    stiffness = _read_matrix(table["stiffness"], path.parent)
    n = mass.shape[0]
    labels = list(table.get("dofs", [str(i) for i in range(n)]))
    springs = []
    for spec in document.get("nonlinearity", []):
        if spec["type"] != "cubic_spring":
            raise ValueError(f"reference handles cubic springs only, got {spec['type']!r}")
        b = np.zeros(n)
        b[labels.index(spec["dofs"][0])] = 1.0
        if len(spec["dofs"]) == 2:
            b[labels.index(spec["dofs"][1])] = -1.0
        springs.append(Spring(b, float(spec["k3"])))
    return ReferenceModel(mass, stiffness, tuple(springs))


@dataclass(frozen=True)
class ReferenceOrbit:
    """A periodic orbit found by the reference: ``z0`` (2n,), ``period`` [s], ``energy`` [J].

    ``residual`` is ``||z(T) - z0|| / ||z0||`` re-evaluated after convergence.
    """

    z0: np.ndarray
    period: float
    energy: float
    residual: float

    @property
    def freq_hz(self) -> float:
        return 1.0 / self.period


def flow(model: ReferenceModel, z0: np.ndarray, period: float, *, rtol: float = 1e-12,
         with_monodromy: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """``z(period)`` and optionally the monodromy ``dz(period)/dz0`` (2n, 2n), DOP853."""
    size = 2 * model.n
    length = max(np.abs(z0[: model.n]).max(), 1e-300)
    omega = 2.0 * np.pi / period
    scale = np.concatenate([np.full(model.n, length), np.full(model.n, length * omega)])
    if not with_monodromy:
        solution = solve_ivp(lambda _t, z: model.rhs(z), (0.0, period), z0, method="DOP853",
                             rtol=rtol, atol=rtol * scale)
        return solution.y[:, -1], None

    def augmented(_t: float, y: np.ndarray) -> np.ndarray:
        z, phi = y[:size], y[size:].reshape(size, size)
        return np.concatenate([model.rhs(z), (model.rhs_jacobian(z) @ phi).ravel()])

    y0 = np.concatenate([z0, np.eye(size).ravel()])
    atol = np.concatenate([rtol * scale, np.full(size * size, rtol)])
    solution = solve_ivp(augmented, (0.0, period), y0, method="DOP853", rtol=rtol, atol=atol)
    end = solution.y[:, -1]
    return end[:size], end[size:].reshape(size, size)


def _levenberg_marquardt(residual_and_jacobian, u0: np.ndarray) -> np.ndarray:
    """scipy's Levenberg-Marquardt at tight tolerances on a function returning the residual and
    its Jacobian together (each evaluation integrates the monodromy, so it is computed once)."""
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def cached(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = u.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = residual_and_jacobian(u)
        return cache[key]

    solution = scipy.optimize.least_squares(
        lambda u: cached(u)[0], u0, jac=lambda u: cached(u)[1], method="lm",
        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=50,
    )
    return solution.x


def orbit_at_energy(model: ReferenceModel, z0: np.ndarray, period: float, energy: float | None = None,
                    *, rtol: float = 1e-12) -> ReferenceOrbit:
    """Periodic orbit at ``energy`` (default: the energy of ``z0``) near the guess ``(z0, period)``.

    The phase condition is ``v_p(0) = 0`` on the DOF ``p`` of largest ``|x0|`` (an extremum of that
    DOF, which every periodic orbit has). ``residual`` of the result is re-evaluated independently.
    """
    n = model.n
    z0 = np.asarray(z0, dtype=float).copy()
    energy = model.energy(z0) if energy is None else float(energy)
    phase_dof = int(np.argmax(np.abs(z0[:n])))
    length = np.abs(z0[:n]).max()
    omega = 2.0 * np.pi / period
    unknown_scale = np.concatenate([np.full(n, length), np.full(n, length * omega), [period]])

    def split(u: np.ndarray) -> tuple[np.ndarray, float]:
        y = u * unknown_scale
        return y[:-1], float(y[-1])

    def residual_and_jacobian(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z, t = split(u)
        z_end, monodromy = flow(model, z, t, rtol=rtol, with_monodromy=True)
        row_scale = unknown_scale[:-1]
        residual = np.concatenate([(z_end - z) / row_scale, [z[n + phase_dof] / row_scale[n]],
                                   [(model.energy(z) - energy) / energy]])
        jac = np.zeros((2 * n + 2, 2 * n + 1))
        jac[: 2 * n, : 2 * n] = (monodromy - np.eye(2 * n)) / row_scale[:, None]
        jac[: 2 * n, 2 * n] = model.rhs(z_end) / row_scale
        jac[2 * n, n + phase_dof] = 1.0 / row_scale[n]
        jac[2 * n + 1, : 2 * n] = model.energy_gradient(z) / energy
        return residual, jac * unknown_scale[None, :]

    z, t = split(_levenberg_marquardt(residual_and_jacobian, np.concatenate([z0, [period]]) / unknown_scale))
    z_end, _ = flow(model, z, t, rtol=rtol)
    residual = float(np.linalg.norm(z_end - z) / np.linalg.norm(z))
    return ReferenceOrbit(z0=z, period=t, energy=model.energy(z), residual=residual)


def orbit_at_period(model: ReferenceModel, z0: np.ndarray, period: float, *,
                    rtol: float = 1e-12) -> ReferenceOrbit:
    """Periodic orbit of the given ``period`` near the guess ``z0``.

    Unknowns are ``z0`` only; the equations are periodicity and ``v_p(0) = 0`` on the DOF ``p`` of
    largest ``|x0|``. The orbit is isolated wherever the period changes along the family, in
    particular at an energy turning point, where :func:`orbit_at_energy` has no solution beyond it.
    """
    n = model.n
    z0 = np.asarray(z0, dtype=float).copy()
    phase_dof = int(np.argmax(np.abs(z0[:n])))
    length = np.abs(z0[:n]).max()
    scale = np.concatenate([np.full(n, length), np.full(n, length * 2.0 * np.pi / period)])

    def residual_and_jacobian(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = u * scale
        z_end, monodromy = flow(model, z, period, rtol=rtol, with_monodromy=True)
        residual = np.concatenate([(z_end - z) / scale, [z[n + phase_dof] / scale[n]]])
        jac = np.zeros((2 * n + 1, 2 * n))
        jac[: 2 * n] = (monodromy - np.eye(2 * n)) / scale[:, None]
        jac[2 * n, n + phase_dof] = 1.0 / scale[n]
        return residual, jac * scale[None, :]

    z = _levenberg_marquardt(residual_and_jacobian, z0 / scale) * scale
    z_end, _ = flow(model, z, period, rtol=rtol)
    residual = float(np.linalg.norm(z_end - z) / np.linalg.norm(z))
    return ReferenceOrbit(z0=z, period=period, energy=model.energy(z), residual=residual)

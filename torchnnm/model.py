"""The structural model ``M x'' + K x + f_nl(x, x') = 0`` as a ``torch.nn.Module``."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import torch

from .elements import AbstractElement, ConnectionElement

DTYPE = torch.float64


class ModelError(ValueError):
    """Invalid structural matrices or labels; the message names the argument and the fix."""


@dataclass(frozen=True)
class LinearModes:
    """Undamped linear normal modes, ascending in frequency.

    Attributes
    ----------
    omega : (n,) circular frequencies [rad/s]
    shapes : (n, n) mass-normalised mode shapes, one per column (``shapes' M shapes = I``)
    """

    omega: np.ndarray
    shapes: np.ndarray

    @property
    def freq_hz(self) -> np.ndarray:
        """(n,) natural frequencies [Hz]."""
        return self.omega / (2.0 * np.pi)


def _check_matrix(name: str, matrix: torch.Tensor, n: int | None) -> None:
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise ModelError(f"{name} must be a square matrix, got shape {tuple(matrix.shape)}")
    if n is not None and matrix.shape[0] != n:
        raise ModelError(f"{name} must be {n}x{n} like the mass matrix, got {tuple(matrix.shape)}")
    if not torch.isfinite(matrix).all():
        raise ModelError(f"{name} contains NaN or infinite entries")
    scale = matrix.abs().max().clamp_min(torch.finfo(DTYPE).tiny)
    asymmetry = (matrix - matrix.T).abs().max() / scale
    if asymmetry > 1e-10:
        raise ModelError(
            f"{name} must be symmetric; max |A - A'| / max |A| = {asymmetry.item():.3g}"
        )


def _as_parameter(matrix: torch.Tensor) -> torch.nn.Parameter:
    """``matrix`` as a float64 parameter: a parameter is shared as it is (a model derived from another,
    such as its conservative part, keeps the same leaves), any other tensor is copied."""
    if isinstance(matrix, torch.nn.Parameter) and matrix.dtype == DTYPE:
        return matrix
    return torch.nn.Parameter(matrix.detach().clone(), requires_grad=False)


class StructuralModel(torch.nn.Module):
    """Conservative (or later damped) structure with localised nonlinear elements.

    Parameters
    ----------
    mass : (n, n) symmetric positive definite mass matrix [kg]
    stiffness : (n, n) symmetric stiffness matrix [N/m]
    elements : nonlinear elements, each an :class:`~torchnnm.elements.AbstractElement`
    dof_labels : n labels ``"node:component"``; default ``"0", "1", ...``
    name : model name used in outputs
    damping : (n, n) symmetric viscous damping matrix ``C`` [N s/m]; ``None`` (default) is undamped.
        Only :meth:`forced_vector_field` uses it: the NNM solvers (``vector_field``,
        ``tangent_operator``, ``energy``) always see the undamped, unforced system.

    ``mass`` and ``stiffness`` are float64 :class:`torch.nn.Parameter`s, and so are the elements'
    parameters (``nonlinearity.<index>.<name>``, see
    :attr:`~torchnnm.elements.AbstractElement.parameter_names`): ``named_parameters()`` lists what
    :mod:`torchnnm.sensitivity` differentiates NNMs with respect to. They start frozen
    (``requires_grad=False``: the solvers build no graphs); ``model.requires_grad_()`` or
    ``model.get_parameter(name).requires_grad_()`` selects them. The solvers use ``M^-1 K``,
    ``M^-1`` and ``M^-1 C``, computed without a graph and recomputed when ``mass``, ``stiffness`` or
    ``damping`` is changed in place, so the vector field is two dense products; the state is
    ``z = [x; v]`` of shape ``(..., 2n)``.
    """

    def __init__(
        self,
        mass: torch.Tensor | np.ndarray,
        stiffness: torch.Tensor | np.ndarray,
        elements: Sequence[AbstractElement] = (),
        *,
        dof_labels: Sequence[str] | None = None,
        name: str = "model",
        damping: torch.Tensor | np.ndarray | None = None,
    ) -> None:
        super().__init__()
        mass = torch.as_tensor(mass, dtype=DTYPE)
        stiffness = torch.as_tensor(stiffness, dtype=DTYPE)
        _check_matrix("mass", mass, None)
        n = mass.shape[0]
        _check_matrix("stiffness", stiffness, n)
        cholesky, info = torch.linalg.cholesky_ex(mass)
        if info.item() != 0:
            raise ModelError("mass must be positive definite (its Cholesky factorisation failed)")
        labels = [str(i) for i in range(n)] if dof_labels is None else [str(s) for s in dof_labels]
        if len(labels) != n:
            raise ModelError(f"dof_labels must hold {n} labels, got {len(labels)}")
        if len(set(labels)) != n:
            raise ModelError("dof_labels must be unique")
        for element in elements:
            if element.n_dofs != n:
                raise ModelError(
                    f"element {element!r} was built for {element.n_dofs} DOFs, model has {n}"
                )
        self.name = name
        self.dof_labels = tuple(labels)
        self.nonlinearity = torch.nn.ModuleList(elements)
        self.mass = _as_parameter(mass)
        self.stiffness = _as_parameter(stiffness)
        if damping is None:
            damping = torch.zeros_like(mass)
        damping = torch.as_tensor(damping, dtype=DTYPE).detach()
        _check_matrix("damping", damping, n)
        self.register_buffer("damping", damping)
        self._derived_from: tuple[int, ...] = ()
        self._derived: dict[str, torch.Tensor] = {}

    @property
    def elements(self) -> torch.nn.ModuleList:
        """The nonlinear elements (registered as ``nonlinearity``, the model file's table name)."""
        return self.nonlinearity

    def _derived_matrix(self, name: str) -> torch.Tensor:
        """``M^-1``, ``M^-1 K`` or ``M^-1 C`` (no graph), recomputed after a change to ``M``, ``K`` or ``C``."""
        sources = (self.mass, self.stiffness, self.damping)
        key = tuple(v for t in sources for v in (id(t), t._version))
        if key != self._derived_from:
            with torch.no_grad():
                cholesky = torch.linalg.cholesky(self.mass)
                mass_inverse = torch.cholesky_solve(torch.eye(self.n_dofs, dtype=DTYPE), cholesky)
                self._derived = {"mass_inverse": 0.5 * (mass_inverse + mass_inverse.T),
                                 "minv_stiffness": torch.cholesky_solve(self.stiffness, cholesky),
                                 "minv_damping": torch.cholesky_solve(self.damping, cholesky)}
            self._derived_from = key
        return self._derived[name]

    @property
    def mass_inverse(self) -> torch.Tensor:
        """``M^-1`` ``(n, n)`` [1/kg]."""
        return self._derived_matrix("mass_inverse")

    @property
    def minv_stiffness(self) -> torch.Tensor:
        """``M^-1 K`` ``(n, n)`` [1/s^2]."""
        return self._derived_matrix("minv_stiffness")

    @property
    def minv_damping(self) -> torch.Tensor:
        """``M^-1 C`` ``(n, n)`` [1/s]."""
        return self._derived_matrix("minv_damping")

    @property
    def n_dofs(self) -> int:
        """Number of DOFs ``n``; the state has ``2n`` entries."""
        return self.mass.shape[0]

    def dof_index(self, label: str) -> int:
        """Index of the DOF called ``label``; raises ``KeyError`` listing the labels if unknown."""
        try:
            return self.dof_labels.index(label)
        except ValueError:
            raise KeyError(
                f"unknown DOF label {label!r}; the model has {list(self.dof_labels)[:20]}"
            ) from None

    def nonlinear_force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Sum of element forces ``f_nl(x, v)``, shape ``(..., n)`` [N]."""
        force = torch.zeros_like(x)
        for element in self.elements:
            force = force + element.force(x, v)
        return force

    def acceleration(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """``x'' = -M^-1 (K x + f_nl(x, v))``, shape ``(..., n)`` [m/s^2]."""
        accel = -(x @ self.minv_stiffness.T)
        if len(self.elements):
            accel = accel - self.nonlinear_force(x, v) @ self.mass_inverse
        return accel

    def conservative_part(self) -> StructuralModel:
        """This model without viscous damping and without its dissipative elements: the system whose
        periodic orbits are the NNMs (the solvers ignore ``C`` already; a dissipative element
        would make every orbit decay)."""
        return StructuralModel(self.mass, self.stiffness, [e for e in self.elements if e.conservative],
                               dof_labels=self.dof_labels, name=self.name)

    def vector_field(self, z: torch.Tensor) -> torch.Tensor:
        """State derivative ``g(z) = [v; x'']`` (seed Eq. 4), shape ``(..., 2n)``."""
        x, v = z.split(self.n_dofs, dim=-1)
        return torch.cat([v, self.acceleration(x, v)], dim=-1)

    def forced_vector_field(self, z: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        """Damped, forced state derivative ``[v; M^-1 (f - C v - K x - f_nl(x, v))]``, ``(..., 2n)``.

        ``z`` is ``(..., 2n)`` [m, m/s] and ``force`` the external force ``(..., n)`` [N]; leading
        dimensions broadcast, so a batch of excitation levels is one call.
        """
        x, v = z.split(self.n_dofs, dim=-1)
        accel = self.acceleration(x, v) - v @ self.minv_damping.T + force @ self.mass_inverse
        return torch.cat([v.expand_as(accel), accel], dim=-1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.vector_field(z)

    def tangent_operator(self, z: torch.Tensor) -> torch.Tensor:
        """Jacobian ``dg/dz`` ``(2n, 2n)`` of the vector field at one state ``z`` ``(2n,)``.

        ``[[0, I], [-M^-1 (K + df/dx), -M^-1 df/dv]]`` with the element Jacobians from autograd;
        tangent vectors obey ``dz' = dg/dz dz`` (seed Eq. 11).
        """
        n = self.n_dofs
        x, v = z.split(n)
        stiffness = self.minv_stiffness
        damping = torch.zeros_like(stiffness)
        for element in self.elements:
            element_stiffness, element_damping = element.jacobian(x, v)
            stiffness = stiffness + self.mass_inverse @ element_stiffness
            damping = damping + self.mass_inverse @ element_damping
        eye = torch.eye(n, dtype=z.dtype)
        top = torch.cat([torch.zeros_like(eye), eye], dim=1)
        return torch.cat([top, torch.cat([-stiffness, -damping], dim=1)], dim=0)

    def tangent_field(self, z: torch.Tensor, tangents: torch.Tensor) -> torch.Tensor:
        """Derivatives of tangent vectors along the flow: ``tangents @ (dg/dz)'``, ``(m, 2n)``.

        ``z`` is one state ``(2n,)`` and ``tangents`` a batch of row vectors ``(m, 2n)``. Equal to
        ``tangents @ tangent_operator(z).T`` without forming ``dg/dz``: the linear part is one
        ``(m, n) x (n, n)`` product and each :class:`~torchnnm.elements.ConnectionElement` a rank-one
        update ``(t_x b k + t_v b c) (M^-1 b)'``, so a call costs about ``m n^2`` multiply-adds
        instead of ``8 m n^2`` plus ``n^3`` per element. Other elements use their ``jacobian``.
        """
        n = self.n_dofs
        x, v = z.split(n)
        dx, dv = tangents.split(n, dim=-1)
        accel = -(dx @ self.minv_stiffness.T)
        for element in self.elements:
            if isinstance(element, ConnectionElement):
                k, c = element.law_derivatives(x, v)
                rate = (dx @ element.localisation) * k + (dv @ element.localisation) * c
                accel = accel - rate.unsqueeze(-1) * (self.mass_inverse @ element.localisation)
            else:
                stiffness, damping = element.jacobian(x, v)
                accel = accel - (dx @ stiffness.T + dv @ damping.T) @ self.mass_inverse
        return torch.cat([dv, accel], dim=-1)

    def energy(self, z: torch.Tensor) -> torch.Tensor:
        """Total energy ``1/2 v'Mv + 1/2 x'Kx + sum of element potentials``, shape ``(...)`` [J]."""
        x, v = z.split(self.n_dofs, dim=-1)
        kinetic = 0.5 * ((v @ self.mass) * v).sum(-1)
        strain = 0.5 * ((x @ self.stiffness) * x).sum(-1)
        total = kinetic + strain
        for element in self.elements:
            total = total + element.potential(x)
        return total

    def energy_gradient(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Total energy [J] at one state ``z`` ``(2n,)`` and its gradient ``dE/dz`` ``(2n,)``, by autograd."""
        state = z.detach().requires_grad_(True)
        with torch.enable_grad():
            energy = self.energy(state)
            (gradient,) = torch.autograd.grad(energy, state)
        return energy.detach(), gradient

    def linear_modes(self) -> LinearModes:
        """Undamped linear modes of ``(K, M)``, ascending, mass-normalised."""
        eigenvalues, shapes = scipy.linalg.eigh(self.stiffness.detach().numpy(), self.mass.detach().numpy())
        omega = np.sqrt(np.clip(eigenvalues, 0.0, None))
        return LinearModes(omega=omega, shapes=shapes)

"""The contract every nonlinear element fulfils.

An element is a small ``torch.nn.Module`` that maps the displacement and velocity of the whole
structure to the restoring force it adds to the equations of motion

    M x'' + K x + sum_e f_e(x, v) = 0.

Implementer's contract
----------------------
1. ``force(x, v)`` takes ``x, v`` of shape ``(..., n)`` and returns ``(..., n)``; it is written with
   differentiable torch operations only, so tangents come from autograd (no hand-written Jacobians).
2. ``potential(x)`` returns ``(...)``, the potential energy whose gradient is the conservative part of
   the force; elements without a potential (dissipative ones) return zeros and set
   ``conservative = False``.
3. ``dofs`` lists the global DOF indices the element touches, so solvers can exploit locality.
4. ``from_spec`` builds the element from one ``[[nonlinearity]]`` table of a model file and raises
   :class:`ElementSpecError` naming the key when the table is invalid.
"""
from __future__ import annotations

import abc
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import torch


class ElementSpecError(ValueError):
    """A ``[[nonlinearity]]`` table is invalid; the message names the offending key."""


class AbstractElement(torch.nn.Module, abc.ABC):
    """A nonlinear restoring force acting on a few DOFs of the structure."""

    type_name: ClassVar[str]
    conservative: ClassVar[bool] = True
    parameter_names: ClassVar[tuple[str, ...]] = ()
    """Attributes that are model parameters: a number (or a sequence of numbers) assigned to one is
    stored as a float64 :class:`torch.nn.Parameter`, so ``model.named_parameters()`` lists it (as
    ``nonlinearity.<index>.<name>``) and NNMs can be differentiated with respect to it
    (:mod:`torchnnm.sensitivity`). It starts frozen (``requires_grad=False``), so that solvers build
    no graphs; ``requires_grad_()`` selects it for differentiation. A plain tensor assigned to one replaces the parameter, for callers
    that evaluate the element at trial values (the diagnose fits)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in type(self).parameter_names and not isinstance(value, torch.nn.Parameter):
            if isinstance(value, (tuple, list)) and any(isinstance(v, torch.Tensor) for v in value):
                value = torch.stack([torch.as_tensor(v, dtype=torch.float64) for v in value])
            if isinstance(value, torch.Tensor):
                self._parameters.pop(name, None)
            else:
                value = torch.nn.Parameter(torch.tensor(value, dtype=torch.float64), requires_grad=False)
        super().__setattr__(name, value)

    def __init__(self, n_dofs: int, dofs: Sequence[int]) -> None:
        super().__init__()
        if len(set(dofs)) != len(dofs):
            raise ElementSpecError(f"dofs must be distinct, got indices {list(dofs)}")
        for dof in dofs:
            if not 0 <= dof < n_dofs:
                raise ElementSpecError(f"dof index {dof} is outside 0..{n_dofs - 1}")
        self.n_dofs = n_dofs
        self.dofs = tuple(int(d) for d in dofs)

    @abc.abstractmethod
    def force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Restoring force, ``(..., n)`` [N], for displacement ``x`` [m] and velocity ``v`` [m/s]."""

    @abc.abstractmethod
    def potential(self, x: torch.Tensor) -> torch.Tensor:
        """Potential energy ``(...)`` [J] stored in the element at displacement ``x`` ``(..., n)``."""

    def jacobian(self, x: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Tangent stiffness ``df/dx`` and damping ``df/dv``, each ``(n, n)``, at one state ``(n,)``.

        Computed by reverse-mode autograd of :meth:`force` restricted to the element's own
        ``dofs`` (one backward pass per touched DOF); subclasses may give a cheaper autograd
        route (see :class:`ConnectionElement`), never a hand-derived formula.
        """
        index = torch.tensor(self.dofs)
        stiffness = torch.zeros(self.n_dofs, self.n_dofs, dtype=x.dtype)
        damping = torch.zeros_like(stiffness)
        with torch.enable_grad():
            x_local = x[index].detach().requires_grad_(True)
            v_local = v[index].detach().requires_grad_(True)
            x_full = x.detach().index_put((index,), x_local)
            v_full = v.detach().index_put((index,), v_local)
            force = self.force(x_full, v_full)[index]
            for row, dof in enumerate(self.dofs):
                dx, dv = torch.autograd.grad(force[row], (x_local, v_local), retain_graph=True,
                                             allow_unused=True)
                if dx is not None:
                    stiffness[dof, index] = dx
                if dv is not None:
                    damping[dof, index] = dv
        return stiffness, damping

    @classmethod
    @abc.abstractmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> AbstractElement:
        """Build the element from a model-file table.

        ``resolve_dof(label, key)`` maps a DOF label to its index and raises a clear error naming
        ``key`` when the label is unknown.
        """


class ConnectionElement(AbstractElement):
    """An element whose force depends on one scalar deformation across a connection.

    The deformation is ``d = x_i`` (element to ground) or ``d = x_i - x_j`` (between two DOFs),
    i.e. ``d = b' x`` with a localisation vector ``b``; the force is ``b * law(d, d')``. The nonlinear
    force of a structure built from such elements is therefore low-rank: ``B s(B' x, B' v)``.
    Subclasses implement the scalar ``law`` and its ``law_potential``.
    """

    def __init__(self, n_dofs: int, dofs: Sequence[int]) -> None:
        if len(dofs) not in (1, 2):
            raise ElementSpecError(
                f"dofs must hold one label (to ground) or two (relative), got {len(dofs)}"
            )
        super().__init__(n_dofs, dofs)
        localisation = torch.zeros(n_dofs, dtype=torch.float64)
        localisation[self.dofs[0]] = 1.0
        if len(self.dofs) == 2:
            localisation[self.dofs[1]] = -1.0
        self.register_buffer("localisation", localisation)

    has_memory: ClassVar[bool] = False
    """Whether the law is hysteretic (see :mod:`torchnnm.elements.jenkins_friction`): then ``law`` at
    single states raises, and ``history_law`` / ``periodic_law`` take deformation histories."""

    def deformation(self, x: torch.Tensor) -> torch.Tensor:
        """Scalar deformation ``d = b' x``, shape ``(...)``."""
        return x @ self.localisation

    @property
    def harmonic_law(self) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """The law the first-harmonic balance samples over one period (last axis): ``law`` for a
        memoryless element, the steady hysteresis loop for one with memory."""
        return self.law

    @abc.abstractmethod
    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        """Scalar force [N] for deformation ``d`` [m] and deformation rate ``d_dot`` [m/s]."""

    @abc.abstractmethod
    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        """Scalar potential [J] of the conservative part of ``law`` at deformation ``d``."""

    @classmethod
    def stacked_law(
        cls, elements: Sequence[ConnectionElement], d: torch.Tensor, d_dot: torch.Tensor
    ) -> torch.Tensor:
        """Laws of several elements of this class at once: ``d``, ``d_dot`` ``(..., k)`` -> ``(..., k)``.

        The default calls each element; a class whose law is elementwise in its parameters
        overrides it with one tensor expression (integrators call this every step).
        """
        return torch.stack([e.law(d[..., i], d_dot[..., i]) for i, e in enumerate(elements)], -1)

    @classmethod
    def stacked_law_function(
        cls, elements: Sequence[ConnectionElement]
    ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """:meth:`stacked_law` bound to ``elements``, for callers that evaluate it every stage: a class
        may gather its parameters into tensors once here instead of on every call."""
        members = list(elements)
        return lambda d, d_dot: cls.stacked_law(members, d, d_dot)

    def force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        scalar = self.law(self.deformation(x), self.deformation(v))
        return scalar.unsqueeze(-1) * self.localisation

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        return self.law_potential(self.deformation(x))

    def law_derivatives(self, x: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``k = dlaw/dd`` [N/m] and ``c = dlaw/dd'`` [N s/m] at one state (scalars), by autograd."""
        with torch.enable_grad():
            d = self.deformation(x).detach().requires_grad_(True)
            d_dot = self.deformation(v).detach().requires_grad_(True)
            k, c = torch.autograd.grad(self.law(d, d_dot), (d, d_dot), allow_unused=True)
        zero = torch.zeros((), dtype=x.dtype)
        return (zero if k is None else k), (zero if c is None else c)

    def jacobian(self, x: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``b k b'`` and ``b c b'`` with ``k``, ``c`` from :meth:`law_derivatives`."""
        k, c = self.law_derivatives(x, v)
        outer = torch.outer(self.localisation, self.localisation)
        return outer * k, outer * c


def number(value: float | torch.Tensor) -> float:
    """A parameter's value as a float, without autograd's warning for one that requires a gradient."""
    return float(value.detach()) if isinstance(value, torch.Tensor) else float(value)


def resolve_connection_dofs(
    spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int]
) -> list[int]:
    """Read the ``dofs`` key of a connection element: one label (ground) or two (relative)."""
    labels = spec.get("dofs")
    if not isinstance(labels, list) or len(labels) not in (1, 2):
        raise ElementSpecError(
            f"'dofs' must be a list of one label (to ground) or two labels (relative), got {labels!r}"
        )
    return [resolve_dof(str(label), "dofs") for label in labels]


def read_float(spec: Mapping[str, Any], key: str, *, default: float | None = None) -> float:
    """Read a finite number from ``spec[key]`` or raise :class:`ElementSpecError` naming ``key``."""
    if key not in spec:
        if default is None:
            raise ElementSpecError(f"missing required key '{key}' (a number)")
        return default
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ElementSpecError(f"'{key}' must be a number, got {value!r}")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ElementSpecError(f"'{key}' must be finite, got {value!r}")
    return value


def reject_unknown_keys(spec: Mapping[str, Any], allowed: set[str]) -> None:
    """Raise :class:`ElementSpecError` naming any key of ``spec`` not in ``allowed`` (plus 'type')."""
    unknown = sorted(set(spec) - allowed - {"type"})
    if unknown:
        raise ElementSpecError(
            f"unknown key(s) {unknown}; allowed keys are {sorted(allowed | {'type'})}"
        )

"""The library of candidate effects: each a type at a location, built from the element registry.

Every registered element type with a :class:`CandidateSpec` becomes a candidate at every location
(connection) of the model: the built-in specs below cover the library's own elements, and a new
element class becomes a candidate by carrying a ``diagnose_candidate`` class attribute (a
:class:`CandidateSpec` or a dict of its fields) when it is registered. Two linear model errors
complete the library: a stiffness change at a connection and a modal damping change.

A candidate's force is linear in its ``amplitude`` parameter; an optional ``shape`` parameter (a
gap, a velocity scale) is chosen from a grid relative to the deformation seen at the location.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..elements import ELEMENT_TYPES, AbstractElement, ConnectionElement
from ..model import StructuralModel

LINEAR_STIFFNESS = "linear_stiffness_error"
LINEAR_DAMPING = "linear_damping_error"
NONE = "none"
EFFECT_TYPES = ("cubic_stiffness", "clearance", "friction", "nonlinear_damping", "quadratic_stiffness",
                LINEAR_STIFFNESS, LINEAR_DAMPING, NONE)
"""The effect type names of reports (a registered element may add its own)."""


@dataclass(frozen=True)
class CandidateSpec:
    """How one element type enters the library.

    Attributes
    ----------
    effect : effect type name in reports (``"cubic_stiffness"``)
    element_type : registered element ``type`` name
    amplitude : spec key of the parameter the force is linear in
    attributes : spec key -> element attribute holding it (set to tensors for the fit)
    shape : optional ``(spec key, relative grid, "displacement" | "velocity")``: the key's value is
        ``grid value * max |deformation|`` (or of its rate) at the location
    fixed : further spec entries, or callables ``(max |d|, max |d'|) -> value``
    fit_shape : whether the output-error fit also refines the shape parameter
    units : spec key -> unit string for reports
    names : spec key -> parameter name in reports (default: the key)
    """

    effect: str
    element_type: str
    amplitude: str
    attributes: Mapping[str, str]
    shape: tuple[str, tuple[float, ...], str] | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)
    fit_shape: bool = False
    units: Mapping[str, str] = field(default_factory=dict)
    names: Mapping[str, str] = field(default_factory=dict)

    def report_name(self, key: str) -> str:
        return self.names.get(key, key)


BUILTIN_SPECS = {
    "cubic_spring": CandidateSpec("cubic_stiffness", "cubic_spring", "k3", {"k3": "k3"}, units={"k3": "N/m^3"}),
    "polynomial_spring": CandidateSpec(
        "quadratic_stiffness", "polynomial_spring", "coefficients", {"coefficients": "coefficients"},
        fixed={"powers": [2]}, units={"coefficients": "N/m^2"}, names={"coefficients": "k2"},
    ),
    "clearance_spring": CandidateSpec(
        "clearance", "clearance_spring", "stiffness", {"stiffness": "stiffness", "gap": "gap"},
        shape=("gap", (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7), "displacement"),
        fixed={"regularisation": lambda d, v: 2e-3 * d}, fit_shape=True, units={"stiffness": "N/m", "gap": "m"},
    ),
    "dry_friction": CandidateSpec(
        "friction", "dry_friction", "force", {"force": "friction_force"},
        shape=("velocity_scale", (0.003, 0.01, 0.03, 0.1), "velocity"), units={"force": "N", "velocity_scale": "m/s"},
    ),
    "jenkins_friction": CandidateSpec(
        "friction", "jenkins_friction", "stiffness", {"stiffness": "stiffness", "slip_displacement": "slip_displacement"},
        shape=("slip_displacement", (0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8), "displacement"), fit_shape=True,
        units={"stiffness": "N/m", "slip_displacement": "m"}, names={"stiffness": "stuck_stiffness"},
    ),
    "nonlinear_damper": CandidateSpec(
        "nonlinear_damping", "nonlinear_damper", "c", {"c": "c"}, fixed={"exponent": 2.0},
        units={"c": "N s^2/m^2"},
    ),
}


class LinearSpring(ConnectionElement):
    """Linear stiffness change ``k d`` [N] at a connection (a model error, folded into ``K``)."""

    type_name = "linear_stiffness_change"

    def __init__(self, n_dofs: int, dofs: Sequence[int], k: float | torch.Tensor) -> None:
        super().__init__(n_dofs, dofs)
        self.k = k

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        return self.k * d

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return 0.5 * self.k * d * d

    @classmethod
    def from_spec(cls, spec, resolve_dof, n_dofs):  # noqa: ANN001 - never read from model files
        raise TypeError("a linear stiffness change is written into the stiffness matrix, not a [[nonlinearity]]")


class ModalDampingChange(AbstractElement):
    """Damping ratio changes ``dzeta_j`` of linear modes: ``f = sum_j 2 dzeta_j w_j (M phi_j)(phi_j' M v)``."""

    type_name = "modal_damping_change"
    conservative = False

    def __init__(self, model: StructuralModel, modes: Sequence[int], ratios: Sequence[float | torch.Tensor]) -> None:
        super().__init__(model.n_dofs, list(range(model.n_dofs)))
        linear = model.linear_modes()
        left = model.mass.detach().numpy() @ linear.shapes[:, list(modes)]
        self.register_buffer("left", torch.as_tensor(left))
        self.register_buffer("omega", torch.as_tensor(linear.omega[list(modes)]))
        self.modes = tuple(int(m) for m in modes)
        self.ratios = tuple(ratios)

    def force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        coefficient = torch.stack([2.0 * r * w for r, w in zip(self.ratios, self.omega)])
        return ((v @ self.left) * coefficient) @ self.left.T

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros(x.shape[:-1], dtype=x.dtype)

    @classmethod
    def from_spec(cls, spec, resolve_dof, n_dofs):  # noqa: ANN001 - never read from model files
        raise TypeError("a modal damping change is written into [damping].modal, not a [[nonlinearity]]")


@dataclass(frozen=True)
class Location:
    """Where a connection effect sits: one DOF label (to ground) or two (across a connection).

    group : further connections that carry the same effect with the same parameters (nominally
        identical joints, e.g. the four tank attachments of an aircraft); empty for one connection.
        ``indices``, ``vector`` and ``deformation`` describe the first connection, ``members`` all.
    """

    labels: tuple[str, ...]
    group: tuple[tuple[str, ...], ...] = ()

    @classmethod
    def parse(cls, entry: Sequence[str] | Sequence[Sequence[str]]) -> Location:
        """``("a", "b")`` or ``("a",)`` is one connection; ``(("a", "b"), ("c", "d"), ...)`` a group."""
        entry = tuple(entry)
        if entry and all(isinstance(item, str) for item in entry):
            members = (entry,)
        elif entry and all(not isinstance(item, str) and 1 <= len(item) <= 2 for item in entry):
            members = tuple(tuple(item) for item in entry)
        else:
            raise ValueError(f"a location is one or two DOF labels, or a list of such connections (a group); "
                             f"got {entry!r}")
        if len(members[0]) not in (1, 2) or len(set(members)) != len(members):
            raise ValueError(f"a location needs one or two DOF labels per connection, each connection once; "
                             f"got {entry!r}")
        return cls(members[0], members[1:])

    @property
    def members(self) -> tuple[Location, ...]:
        """Every connection of the location, each as a single-connection location."""
        return (Location(self.labels),) + tuple(Location(member) for member in self.group)

    @property
    def name(self) -> str:
        """``"a-b"``, or ``"a-b+c-d+..."`` for a group."""
        return "+".join("-".join(member.labels) for member in self.members)

    def indices(self, model: StructuralModel) -> list[int]:
        return [model.dof_index(label) for label in self.labels]

    def vector(self, model: StructuralModel) -> np.ndarray:
        """Localisation vector ``b`` (n,): ``d = b' x``."""
        b = np.zeros(model.n_dofs)
        index = self.indices(model)
        b[index[0]] = 1.0
        if len(index) == 2:
            b[index[1]] = -1.0
        return b

    def deformation(self, model: StructuralModel, x: np.ndarray) -> np.ndarray:
        index = self.indices(model)
        return x[..., index[0]] - (x[..., index[1]] if len(index) == 2 else 0.0)


def connections(model: StructuralModel, *, tolerance: float = 1e-9) -> list[Location]:
    """Candidate locations: DOF pairs coupled in ``K`` and DOFs with a spring to ground (row sum)."""
    stiffness = model.stiffness.detach().numpy()
    scale = np.abs(stiffness).max()
    labels = model.dof_labels
    out = []
    for i in range(model.n_dofs):
        if abs(stiffness[i].sum()) > tolerance * scale:
            out.append(Location((labels[i],)))
        for j in range(i + 1, model.n_dofs):
            if abs(stiffness[i, j]) > tolerance * scale:
                out.append(Location((labels[i], labels[j])))
    return out


def candidate_specs() -> list[CandidateSpec]:
    """One spec per registered element type that has one (built-in or ``diagnose_candidate``)."""
    specs = []
    for name, cls in ELEMENT_TYPES.items():
        declared = getattr(cls, "diagnose_candidate", None)
        if declared is not None:
            specs.append(declared if isinstance(declared, CandidateSpec) else CandidateSpec(**declared))
        elif name in BUILTIN_SPECS:
            specs.append(BUILTIN_SPECS[name])
    return specs


def _spec_value(spec: CandidateSpec, key: str, value: float) -> Any:
    # The polynomial spring takes its coefficients as a list, one per power.
    return [value] if key == "coefficients" else value


def build_element(
    model: StructuralModel,
    spec: CandidateSpec,
    location: Location,
    parameters: Mapping[str, float | torch.Tensor],
    fixed: Mapping[str, Any],
) -> AbstractElement:
    """The element of ``spec`` at ``location`` (its first connection); tensor ``parameters`` are set on
    its attributes."""
    table: dict[str, Any] = {"type": spec.element_type, "dofs": list(location.labels), **fixed}
    for key, value in parameters.items():
        table[key] = _spec_value(spec, key, float(value) if not isinstance(value, torch.Tensor) else float(value.detach()))
    index = {label: i for i, label in enumerate(model.dof_labels)}
    element = ELEMENT_TYPES[spec.element_type].from_spec(table, lambda label, key: index[label], model.n_dofs)
    for key, value in parameters.items():
        if isinstance(value, torch.Tensor) and key in spec.attributes:
            current = getattr(element, spec.attributes[key])
            vector = isinstance(current, (tuple, list)) or (isinstance(current, torch.Tensor) and current.dim() == 1)
            setattr(element, spec.attributes[key], (value,) if vector else value)
    return element


def build_elements(
    model: StructuralModel,
    spec: CandidateSpec,
    location: Location,
    parameters: Mapping[str, float | torch.Tensor],
    fixed: Mapping[str, Any],
) -> list[AbstractElement]:
    """One element of ``spec`` per connection of ``location``, all sharing ``parameters``."""
    return [build_element(model, spec, member, parameters, fixed) for member in location.members]


def resolved_fixed(spec: CandidateSpec, d_max: float, v_max: float) -> dict[str, Any]:
    """``spec.fixed`` with its callables evaluated at the location's deformation scales."""
    return {key: (value(d_max, v_max) if isinstance(value, Callable) else value) for key, value in spec.fixed.items()}

"""Sparse stiffness and mass assembly of shells, beams and springs with pyfe3d.

pyfe3d (Castro, https://github.com/saullocastro/pyfe3d) provides the element matrices
(``Quad4`` first-order shear shells, ``BeamC`` Timoshenko beams, ``Spring`` six-component
springs) written into COO triplets; it has no lumped-mass, rigid or MPC elements, so nodal
masses and grounded springs are added to the diagonal here and bolts are coincident-node
springs. Every node carries 6 DOFs ``(ux, uy, uz, rx, ry, rz)``; DOF ``6 i + c`` is component
``c`` of node ``i`` (0-based).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse
from pyfe3d import DOF, BeamC, BeamCData, BeamCProbe, Quad4, Quad4Data, Quad4Probe, Spring
from pyfe3d import SpringData, SpringProbe
from pyfe3d.beamprop import BeamProp
from pyfe3d.shellprop import ShellProp
from pyfe3d.shellprop_utils import isotropic_plate


@dataclass(frozen=True)
class Material:
    """Isotropic material: Young modulus ``E`` [Pa], Poisson ratio ``nu``, density ``rho`` [kg/m^3]."""

    E: float
    nu: float
    rho: float


@dataclass(frozen=True)
class ShellSection:
    """Isotropic shell of ``thickness`` [m]; ``bending_factor > 1`` makes it the equivalent plate
    of a stringer-stiffened skin: thickness ``t sqrt(b)``, modulus and density divided by
    ``sqrt(b)``, so membrane stiffness, shear stiffness and mass are those of the plain skin and
    the bending stiffness is ``b`` times larger (panels between stiffeners no longer vibrate as
    thin membranes)."""

    material: Material
    thickness: float
    bending_factor: float = 1.0

    @property
    def equivalent(self) -> tuple[float, float, float, float]:
        """``(E, nu, rho, thickness)`` of the equivalent isotropic plate."""
        root = float(np.sqrt(self.bending_factor))
        m = self.material
        return m.E / root, m.nu, m.rho / root, self.thickness * root

    @cached_property
    def prop(self) -> ShellProp:
        E, nu, rho, thickness = self.equivalent
        return isotropic_plate(thickness=thickness, E=E, nu=nu, rho=rho)


@dataclass(frozen=True)
class BeamSection:
    """Compact beam section: ``area`` [m^2], bending inertia about both axes ``inertia`` [m^4],
    torsion constant ``2 * inertia``; mass and rotary inertia from the material density."""

    material: Material
    area: float
    inertia: float

    @cached_property
    def prop(self) -> BeamProp:
        m = self.material
        prop = BeamProp()
        prop.A = self.area
        prop.E = m.E
        prop.G = m.E / (2.0 * (1.0 + m.nu))
        prop.Iyy = prop.Izz = self.inertia
        prop.J = 2.0 * self.inertia
        prop.intrho = m.rho * self.area
        prop.intrhoy2 = prop.intrhoz2 = m.rho * self.inertia
        return prop


def shell_property(material: Material, thickness: float, bending_factor: float = 1.0) -> ShellSection:
    """Shell section of ``thickness`` [m] (see :class:`ShellSection`)."""
    return ShellSection(material, float(thickness), float(bending_factor))


def beam_property(material: Material, area: float, inertia: float) -> BeamSection:
    """Beam section of ``area`` [m^2] and ``inertia`` [m^4] (see :class:`BeamSection`)."""
    return BeamSection(material, float(area), float(inertia))


def tube_property(material: Material, radius: float, wall: float) -> BeamSection:
    """Beam section of a thin-walled circular tube (``radius``, ``wall`` in m)."""
    return beam_property(material, 2.0 * np.pi * radius * wall, np.pi * radius**3 * wall)


@dataclass
class FeMesh:
    """Nodes and elements of a structure, collected before assembly.

    Elements refer to nodes by 0-based index. ``groups`` names sets of nodes (``"wing"``, ...)
    used to describe mode shapes.
    """

    coords: list[tuple[float, float, float]] = field(default_factory=list)
    quads: list[tuple[int, int, int, int, ShellSection]] = field(default_factory=list)
    beams: list[tuple[int, int, BeamSection, tuple[float, float, float]]] = field(default_factory=list)
    springs: list[tuple[int, int, tuple[float, ...], tuple[float, float, float]]] = field(
        default_factory=list
    )
    masses: list[tuple[int, float, float]] = field(default_factory=list)
    grounded: list[tuple[int, int, float]] = field(default_factory=list)
    groups: dict[str, list[int]] = field(default_factory=dict)

    def add_node(self, point: np.ndarray | tuple[float, float, float], group: str) -> int:
        self.coords.append(tuple(float(c) for c in point))
        self.groups.setdefault(group, []).append(len(self.coords) - 1)
        return len(self.coords) - 1

    def add_quad(self, n1: int, n2: int, n3: int, n4: int, prop: ShellSection) -> None:
        self.quads.append((n1, n2, n3, n4, prop))

    def add_beam(self, n1: int, n2: int, prop: BeamSection, vxy: tuple[float, float, float]) -> None:
        """Beam from node ``n1`` to ``n2``; ``vxy`` is a vector in the element xy plane."""
        self.beams.append((n1, n2, prop, vxy))

    def add_spring(
        self, n1: int, n2: int, stiffness: tuple[float, ...],
        axis: tuple[float, float, float] = (1.0, 0.0, 0.0),
    ) -> None:
        """Coincident-node spring; ``stiffness`` = (kx, ky, kz, krx, kry, krz) [N/m, N m/rad]
        along element axes whose x axis is ``axis`` and whose y axis lies in the plane of ``axis``
        and global y (global -x when ``axis`` is along y), so the default axes are the global ones."""
        self.springs.append((n1, n2, tuple(float(k) for k in stiffness), axis))

    def add_mass(self, node: int, mass: float, inertia: float = 0.0) -> None:
        """Lumped mass [kg] and rotary inertia [kg m^2] (same about the three axes) at ``node``."""
        self.masses.append((node, float(mass), float(inertia)))

    def add_grounded_spring(self, node: int, component: int, stiffness: float) -> None:
        """Spring [N/m or N m/rad] from DOF ``component`` (0-5) of ``node`` to the ground."""
        self.grounded.append((node, int(component), float(stiffness)))

    @property
    def n_nodes(self) -> int:
        return len(self.coords)


def spring_in_plane(axis: tuple[float, float, float]) -> tuple[float, float, float]:
    """Vector in the element xy plane of a spring along ``axis``: global y, or -x along y."""
    return (-1.0, 0.0, 0.0) if abs(axis[1]) > 0.9 * np.linalg.norm(axis) else (0.0, 1.0, 0.0)


def assemble(mesh: FeMesh) -> tuple[scipy.sparse.csc_matrix, scipy.sparse.csc_matrix]:
    """Assemble the sparse stiffness ``K`` [N/m] and consistent mass ``M`` [kg] (both CSC).

    Shell and beam masses are pyfe3d's consistent matrices; lumped masses and grounded springs
    are added to the diagonal.
    """
    x = np.asarray(mesh.coords, dtype=np.float64).ravel()
    n = DOF * mesh.n_nodes
    quad_data, beam_data, spring_data = Quad4Data(), BeamCData(), SpringData()
    size_k = (len(mesh.quads) * quad_data.KC0_SPARSE_SIZE
              + len(mesh.beams) * beam_data.KC0_SPARSE_SIZE
              + len(mesh.springs) * spring_data.KC0_SPARSE_SIZE)
    size_m = len(mesh.quads) * quad_data.M_SPARSE_SIZE + len(mesh.beams) * beam_data.M_SPARSE_SIZE
    kr, kc, kv = (np.zeros(size_k, dtype=np.int64), np.zeros(size_k, dtype=np.int64),
                  np.zeros(size_k))
    mr, mc, mv = (np.zeros(size_m, dtype=np.int64), np.zeros(size_m, dtype=np.int64),
                  np.zeros(size_m))
    init_k, init_m = 0, 0
    quad_probe = Quad4Probe()
    for n1, n2, n3, n4, prop in mesh.quads:
        quad = Quad4(quad_probe)
        quad.n1, quad.n2, quad.n3, quad.n4 = n1, n2, n3, n4
        quad.c1, quad.c2, quad.c3, quad.c4 = DOF * n1, DOF * n2, DOF * n3, DOF * n4
        quad.init_k_KC0, quad.init_k_M = init_k, init_m
        quad.update_rotation_matrix(x)
        quad.update_probe_xe(x)
        quad.update_area()
        quad.update_KC0(kr, kc, kv, prop.prop)
        quad.update_M(mr, mc, mv, prop.prop)
        init_k += quad_data.KC0_SPARSE_SIZE
        init_m += quad_data.M_SPARSE_SIZE
    beam_probe = BeamCProbe()
    for n1, n2, prop, vxy in mesh.beams:
        beam = BeamC(beam_probe)
        beam.n1, beam.n2 = n1, n2
        beam.c1, beam.c2 = DOF * n1, DOF * n2
        beam.init_k_KC0, beam.init_k_M = init_k, init_m
        beam.update_rotation_matrix(*vxy, x)
        beam.update_probe_xe(x)
        beam.update_length()
        beam.update_KC0(kr, kc, kv, prop.prop)
        beam.update_M(mr, mc, mv, prop.prop)
        init_k += beam_data.KC0_SPARSE_SIZE
        init_m += beam_data.M_SPARSE_SIZE
    spring_probe = SpringProbe()
    for n1, n2, stiffness, axis in mesh.springs:
        spring = Spring(spring_probe)
        spring.n1, spring.n2 = n1, n2
        spring.c1, spring.c2 = DOF * n1, DOF * n2
        spring.init_k_KC0 = init_k
        spring.kxe, spring.kye, spring.kze, spring.krxe, spring.krye, spring.krze = stiffness
        spring.update_rotation_matrix(*axis, *spring_in_plane(axis))
        spring.update_KC0(kr, kc, kv)
        init_k += spring_data.KC0_SPARSE_SIZE
    diag_k = np.zeros(n)
    for node, component, stiffness in mesh.grounded:
        diag_k[DOF * node + component] += stiffness
    diag_m = np.zeros(n)
    for node, mass, inertia in mesh.masses:
        diag_m[DOF * node: DOF * node + 3] += mass
        diag_m[DOF * node + 3: DOF * node + 6] += inertia
    stiffness = scipy.sparse.coo_matrix((kv, (kr, kc)), shape=(n, n)).tocsc()
    mass = scipy.sparse.coo_matrix((mv, (mr, mc)), shape=(n, n)).tocsc()
    stiffness = (stiffness + scipy.sparse.diags(diag_k)).tocsc()
    mass = (mass + scipy.sparse.diags(diag_m)).tocsc()
    # Element matrices are symmetric up to round-off; make the assembled ones exactly so.
    return (0.5 * (stiffness + stiffness.T)).tocsc(), (0.5 * (mass + mass.T)).tocsc()

"""Parametric full-scale light-jet airframe, a stand-in for the Morane-Saulnier Paris FE model.

Geometry follows Table 1 of Kerschen et al. (2013): length 10.4 m, span 10.1 m (tip tank to
tip tank), height 2.6 m (ground to fin tip), wing area 18 m^2, total mass 1945 kg. Axes: x aft
from the nose, y to starboard, z up; the model is mirror-symmetric about ``y = 0``.

Components (all aluminium shells unless noted): a circular-section fuselage; a wing box (skins,
front and rear spar webs, ribs) running through the fuselage and joined to it at its sides; a
fin box on the rear fuselage and a horizontal-tail box on top of the fin (T-tail); ailerons and
an elevator hinged by soft rotational springs (the three control-surface rigid modes of the
paper); wing-tip fuel tanks (tube beams plus fuel mass), each attached to its wing tip by a
front and a rear connection: coincident-node springs between a wing-side and a tank-side node,
whose vertical relative displacement later carries the nonlinear spring; landing-gear springs
to the ground (nose and main gear). Non-structural mass (engines, crew, systems) is lumped on
the fuselage so that the total mass is exactly ``total_mass``.

``mesh_density`` (elements per metre) sets the size: 2 gives ~2,500 DOFs for tests, 11 gives
more than 50,000 DOFs.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from .assembly import FeMesh, Material, assemble, beam_property, shell_property, tube_property

ALUMINIUM = Material(E=70e9, nu=0.33, rho=2700.0)
COMPONENT_NAMES = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class AircraftConfig:
    """Inputs of the airframe generator (lengths in m, masses in kg, stiffnesses in N/m, N m/rad).

    Defaults are the tuned values; see notes/issue-5.md for the resulting mode table.
    """

    mesh_density: float = 11.0
    length: float = 10.4
    half_span: float = 4.8
    tank_radius: float = 0.25
    tank_length: float = 1.45
    fuselage_radius: float = 0.62
    wing_root_chord: float = 2.3
    wing_tip_chord: float = 1.45
    wing_root_le: float = 3.6
    wing_z: float = -0.35  # the only input that may be negative (wing below the axis)
    wing_depth_ratio: float = 0.12
    fin_height: float = 1.4
    htail_half_span: float = 1.8
    skin_fuselage: float = 1.6e-3
    skin_wing: float = 3.5e-3
    web_wing: float = 5.0e-3
    rib: float = 1.5e-3
    skin_tail: float = 1.4e-3
    web_tail: float = 2.0e-3
    control_surface_thickness: float = 0.03
    control_surface_density: float = 250.0
    frame_area: float = 2.5e-4
    frame_inertia: float = 2e-6
    stringer_area: float = 6e-5
    stringer_inertia: float = 2e-9
    tank_wall: float = 2.0e-3
    fuel_mass: float = 65.0
    fitting_mass: float = 0.5
    fitting_inertia: float = 2e-3
    connection_vertical: float = 1.0e7
    connection_other: float = 5.0e7
    connection_rotation: float = 2.0e6
    hinge_rotation: float = 200.0
    gear_vertical: float = 1.0e5
    gear_lateral: float = 4.0e4
    gear_longitudinal: float = 1.0e3
    total_mass: float = 1945.0
    stiffening: float = 9.0  # bending factor of the stiffened-skin equivalent plates
    engine_mass: float = 160.0
    # Non-structural mass on the horizontal tail (elevator mass balances and actuators), spread over
    # its nodes: without it fin bending was 23 Hz and T-tail bending 47 Hz (paper 9.9 and 21.2); with
    # 20 kg the density-8 mesh gives 10.3 and 21.9 Hz and leaves the wing torsions unchanged.
    htail_mass: float = 20.0
    carry_through_factor: float = 6.0  # wing skins and webs inside the fuselage, relative to outside
    wing_fitting_modulus: float = 6e8  # Young's modulus [Pa] of the wing-to-fuselage fitting tubes

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if item.name == "wing_z":
                continue
            if not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"AircraftConfig.{item.name} must be a positive number, got {value!r}")
        if self.mesh_density < 1.0:
            raise ValueError(
                f"AircraftConfig.mesh_density must be >= 1 element per metre, got {self.mesh_density}"
            )


@dataclass(frozen=True)
class Attachment:
    """One tank connection: wing-side and tank-side node (0-based indices), e.g. ``"right front"``."""

    name: str
    wing_node: int
    tank_node: int


@dataclass(frozen=True)
class AircraftFeModel:
    """An assembled airframe.

    Attributes
    ----------
    stiffness, mass : (N, N) sparse CSC matrices [N/m, kg], ``N = 6 * n_nodes``
    coords : (n_nodes, 3) node coordinates [m]
    groups : component name -> node indices
    attachments : the four tank connections (right/left, front/rear)
    config : the generator inputs
    mesh : the nodes, elements, lumped masses and grounded springs it was assembled from
    """

    stiffness: scipy.sparse.csc_matrix
    mass: scipy.sparse.csc_matrix
    coords: np.ndarray
    groups: dict[str, np.ndarray]
    attachments: tuple[Attachment, ...]
    config: AircraftConfig
    mesh: FeMesh

    @property
    def n_dofs(self) -> int:
        return self.stiffness.shape[0]

    @property
    def connection_nodes(self) -> list[int]:
        """The 8 interface nodes: wing side then tank side of each attachment."""
        return [n for a in self.attachments for n in (a.wing_node, a.tank_node)]

    def dof_label(self, dof: int) -> str:
        """Label ``"node:component"`` of a full-model DOF, nodes numbered from 1 (as NASTRAN GRIDs),
        components 1-6."""
        return f"{dof // 6 + 1}:{dof % 6 + 1}"

    def node_of_label(self, label: str) -> int:
        return int(label.split(":")[0]) - 1


def _count(length: float, density: float, minimum: int) -> int:
    return max(minimum, int(round(length * density)))


def _box(mesh: FeMesh, le_points: np.ndarray, chords: np.ndarray, chord_dir: np.ndarray,
         normal: np.ndarray, depth_ratio: float, n_chord: int, skin, web, rib, rib_every: int,
         group: str) -> dict[str, np.ndarray]:
    """A lifting-surface box between 20 % and 65 % chord: two skins, two 2-element-deep spar
    webs, ribs every ``rib_every`` stations. ``skin`` and ``web`` are one section, or one per bay
    between stations. Returns node index arrays (stations along axis 0)."""
    n_bays = len(chords) - 1
    skins = list(skin) if isinstance(skin, (list, tuple)) else [skin] * n_bays
    webs = list(web) if isinstance(web, (list, tuple)) else [web] * n_bays
    fractions = np.linspace(0.20, 0.65, n_chord + 1)
    n_st = len(chords)
    upper = np.zeros((n_st, n_chord + 1), dtype=int)
    lower = np.zeros_like(upper)
    mid = np.full((n_st, n_chord + 1), -1, dtype=int)
    for j in range(n_st):
        half = 0.5 * depth_ratio * chords[j]
        for i, f in enumerate(fractions):
            point = le_points[j] + f * chords[j] * chord_dir
            upper[j, i] = mesh.add_node(point + half * normal, group)
            lower[j, i] = mesh.add_node(point - half * normal, group)
            is_spar = i in (0, n_chord)
            if is_spar or min(j, n_st - 1 - j) % rib_every == 0:  # ribs placed symmetrically
                mid[j, i] = mesh.add_node(point, group)
    for j in range(n_st - 1):
        for i in range(n_chord):
            mesh.add_quad(upper[j, i], upper[j, i + 1], upper[j + 1, i + 1], upper[j + 1, i], skins[j])
            mesh.add_quad(lower[j, i], lower[j + 1, i], lower[j + 1, i + 1], lower[j, i + 1], skins[j])
        for i in (0, n_chord):
            mesh.add_quad(lower[j, i], lower[j + 1, i], mid[j + 1, i], mid[j, i], webs[j])
            mesh.add_quad(mid[j, i], mid[j + 1, i], upper[j + 1, i], upper[j, i], webs[j])
    for j in range(n_st):
        if mid[j, 1] < 0:
            continue
        for i in range(n_chord):
            mesh.add_quad(lower[j, i], lower[j, i + 1], mid[j, i + 1], mid[j, i], rib)
            mesh.add_quad(mid[j, i], mid[j, i + 1], upper[j, i + 1], upper[j, i], rib)
    return {"upper": upper, "lower": lower, "mid": mid}


def _plate(mesh: FeMesh, hinge_points: np.ndarray, chords: np.ndarray,
           chord_dir: np.ndarray, n_chord: int, prop, group: str) -> np.ndarray:
    """A flat control-surface plate aft of a hinge line; returns its hinge-line nodes."""
    grid = np.zeros((len(chords), n_chord + 1), dtype=int)
    for j, (point, chord) in enumerate(zip(hinge_points, chords)):
        for i in range(n_chord + 1):
            grid[j, i] = mesh.add_node(point + chord * i / n_chord * chord_dir, group)
    for j in range(len(chords) - 1):
        for i in range(n_chord):
            mesh.add_quad(grid[j, i], grid[j, i + 1], grid[j + 1, i + 1], grid[j + 1, i], prop)
    return grid[:, 0]


def _hinge(mesh: FeMesh, wing_nodes: np.ndarray, surface_nodes: np.ndarray, rotation: float) -> None:
    """Coincident-node hinge springs, stiff except for the rotation about the hinge line through
    ``wing_nodes`` (total stiffness ``rotation`` [N m/rad])."""
    stiff_t, stiff_r = 1e8, 1e6
    coords = np.asarray(mesh.coords)
    axis = coords[wing_nodes[-1]] - coords[wing_nodes[0]]
    axis = axis / np.linalg.norm(axis)
    per_node = rotation / len(wing_nodes)
    for a, b in zip(wing_nodes, surface_nodes):
        mesh.add_spring(int(a), int(b), (stiff_t, stiff_t, stiff_t, per_node, stiff_r, stiff_r),
                        tuple(axis))


def _tie(mesh: FeMesh, sources: np.ndarray, targets: np.ndarray, coords: np.ndarray,
         modulus: float = 210e9) -> None:
    """Join each source node to its nearest target node by a short tube (a fitting) of Young's
    modulus ``modulus`` [Pa]."""
    tree = cKDTree(coords[targets])
    fitting = tube_property(Material(E=modulus, nu=0.3, rho=1.0), radius=0.02, wall=0.01)
    for node in sources:
        _, k = tree.query(coords[node])
        target = int(targets[k])
        direction = coords[target] - coords[node]
        vxy = (0.0, 0.0, 1.0) if abs(direction[2]) < 0.9 * np.linalg.norm(direction) else (1.0, 0.0, 0.0)
        mesh.add_beam(int(node), target, fitting, vxy)


def build_aircraft(config: AircraftConfig = AircraftConfig()) -> AircraftFeModel:
    """Generate and assemble the airframe described by ``config`` (see the module docstring)."""
    c, d = config, config.mesh_density
    mesh = FeMesh()
    # --- fuselage: rings of constant node count, radius and centre-line profiles along x
    n_circ = 4 * _count(2 * np.pi * c.fuselage_radius / 4, d, 2)
    n_long = _count(c.length, d, 8)
    stations = np.linspace(0.0, c.length, n_long + 1)
    radius = np.interp(stations, [0, 1.6, 5.2, c.length], [0.18, c.fuselage_radius, c.fuselage_radius, 0.2])
    centre = np.interp(stations, [0, 5.2, c.length], [0.0, 0.0, 0.35])
    theta = 2 * np.pi * np.arange(n_circ) / n_circ
    rings = np.zeros((n_long + 1, n_circ), dtype=int)
    for j, xs in enumerate(stations):
        for k, t in enumerate(theta):
            rings[j, k] = mesh.add_node((xs, radius[j] * np.sin(t), centre[j] - radius[j] * np.cos(t)), "fuselage")
    fuselage_skin = shell_property(ALUMINIUM, c.skin_fuselage, c.stiffening)
    for j in range(n_long):
        for k in range(n_circ):
            k2 = (k + 1) % n_circ
            mesh.add_quad(rings[j, k], rings[j + 1, k], rings[j + 1, k2], rings[j, k2], fuselage_skin)
    # frames on every ring and stringers on every node line, smeared so that the stiffness per
    # metre does not depend on the mesh density (a 0.4 m frame pitch, 0.15 m stringer pitch)
    pitch = c.length / n_long
    frame = beam_property(ALUMINIUM, c.frame_area * pitch / 0.4, c.frame_inertia * pitch / 0.4)
    stringer_pitch = 2 * np.pi * c.fuselage_radius / n_circ
    stringer = beam_property(ALUMINIUM, c.stringer_area * stringer_pitch / 0.15,
                             c.stringer_inertia * stringer_pitch / 0.15)
    for j in range(n_long + 1):
        for k in range(n_circ):
            mesh.add_beam(int(rings[j, k]), int(rings[j, (k + 1) % n_circ]), frame, (1.0, 0.0, 0.0))
    for j in range(n_long):
        for k in range(n_circ):
            mesh.add_beam(int(rings[j, k]), int(rings[j + 1, k]), stringer,
                          (0.0, -np.sin(theta[k]), np.cos(theta[k])))
    # --- wing box through the fuselage, tip to tip
    n_span = 2 * _count(c.half_span, d, 4)
    y = np.linspace(-c.half_span, c.half_span, n_span + 1)
    chords = c.wing_root_chord + (c.wing_tip_chord - c.wing_root_chord) * np.abs(y) / c.half_span
    le = np.stack([c.wing_root_le + 0.25 * (c.wing_root_chord - chords), y,
                   np.full_like(y, c.wing_z)], axis=1)
    n_chord = _count(0.45 * c.wing_root_chord, d, 2)
    rib_every = max(1, int(round(0.5 * d)))
    ex, ey, ez = np.eye(3)
    # the carry-through bays inside the fuselage are ``carry_through_factor`` times thicker
    inner = np.abs(0.5 * (y[1:] + y[:-1])) < c.fuselage_radius
    factor = np.where(inner, c.carry_through_factor, 1.0)
    wing = _box(mesh, le, chords, ex, ez, c.wing_depth_ratio, n_chord,
                [shell_property(ALUMINIUM, c.skin_wing * f, c.stiffening) for f in factor],
                [shell_property(ALUMINIUM, c.web_wing * f, c.stiffening) for f in factor],
                shell_property(ALUMINIUM, c.rib, c.stiffening), rib_every, "wing")
    coords = np.asarray(mesh.coords)
    side = [int(np.argmin(np.abs(y - s * c.fuselage_radius * 0.95))) for s in (-1, 1)]
    joint = np.concatenate([np.concatenate([wing[k][j] for k in ("upper", "lower")]) for j in side])
    _tie(mesh, joint, rings.ravel(), coords, c.wing_fitting_modulus)
    # --- ailerons on the outer 40 % of each wing, hinged on the rear spar mid nodes
    # control surfaces: an equivalent plate (two thin skins over a core) with the stiffness of a
    # closed section and the mass of its skins
    cs_skin = shell_property(Material(ALUMINIUM.E, ALUMINIUM.nu, c.control_surface_density),
                             c.control_surface_thickness)
    for s, name in ((1, "right"), (-1, "left")):
        span_sel = np.where((s * y >= 0.55 * c.half_span) & (s * y <= 0.95 * c.half_span))[0]
        hinge_wing = wing["mid"][span_sel, -1]
        hinge_pts = coords[hinge_wing]
        surface = _plate(mesh, hinge_pts, 0.35 * chords[span_sel], ex,
                         max(1, n_chord // 2), cs_skin, f"aileron {name}")
        _hinge(mesh, hinge_wing, surface, c.hinge_rotation)
    coords = np.asarray(mesh.coords)
    # --- fin box on the rear fuselage (span along z), horizontal tail on top (T-tail)
    fin_root_z = centre[-1] + 0.5 * radius[-4]
    n_fin = _count(c.fin_height, d, 3)
    zf = np.linspace(fin_root_z, fin_root_z + c.fin_height, n_fin + 1)
    fin_chords = np.linspace(1.7, 1.1, n_fin + 1)
    fin_sweep = np.linspace(0.0, 0.6, n_fin + 1)
    fin_le = np.stack([c.length - 1.75 + fin_sweep, np.zeros_like(zf), zf], axis=1)
    n_chord_tail = _count(0.45 * 1.7, d, 2)
    tail_skin = shell_property(ALUMINIUM, c.skin_tail, c.stiffening)
    tail_web = shell_property(ALUMINIUM, c.web_tail, c.stiffening)
    tail_rib = shell_property(ALUMINIUM, c.rib, c.stiffening)
    fin = _box(mesh, fin_le, fin_chords, ex, ey, 0.12, n_chord_tail, tail_skin, tail_web, tail_rib,
               rib_every, "fin")
    coords = np.asarray(mesh.coords)
    fin_root = np.concatenate([fin[k][0] for k in ("upper", "lower")])
    rear = rings[stations > c.length - 2.2].ravel()
    _tie(mesh, fin_root, rear, coords)
    n_ht = 2 * _count(c.htail_half_span, d, 2)
    yh = np.linspace(-c.htail_half_span, c.htail_half_span, n_ht + 1)
    ht_chords = 1.15 - 0.45 * np.abs(yh) / c.htail_half_span
    z_top = zf[-1] + 0.08
    # straight rear spar (the elevator hinge line): the leading edge follows the taper
    ht_le = np.stack([fin_le[-1, 0] + 0.69 - 0.65 * ht_chords, yh, np.full_like(yh, z_top)], axis=1)
    htail = _box(mesh, ht_le, ht_chords, ex, ez, 0.10, n_chord_tail, tail_skin, tail_web, tail_rib,
                 rib_every, "htail")
    coords = np.asarray(mesh.coords)
    centre_station = n_ht // 2
    ht_root = np.concatenate([htail[k][j] for k in ("upper", "lower")
                              for j in (centre_station - 1, centre_station, centre_station + 1)])
    fin_tip = np.concatenate([fin[k][-1] for k in ("upper", "lower", "mid") if (fin[k][-1] >= 0).all()])
    _tie(mesh, ht_root, fin_tip, coords)
    hinge_ht = htail["mid"][:, -1]
    surface = _plate(mesh, coords[hinge_ht], 0.4 * ht_chords, ex,
                     max(1, n_chord_tail // 2), cs_skin, "elevator")
    _hinge(mesh, hinge_ht, surface, c.hinge_rotation)
    coords = np.asarray(mesh.coords)
    # --- tip tanks: tube beams along x through the tip spar mid nodes, joined by connections
    tank_prop = tube_property(ALUMINIUM, c.tank_radius, c.tank_wall)
    attachments = []
    for s, name in ((1, "right"), (-1, "left")):
        tip = n_span if s > 0 else 0
        front, rear_node = int(wing["mid"][tip, 0]), int(wing["mid"][tip, -1])
        x_front, x_rear = coords[front, 0], coords[rear_node, 0]
        x_mid = 0.5 * (x_front + x_rear)
        n_tank = _count(c.tank_length, d, 4)
        xs = np.unique(np.concatenate([np.linspace(x_mid - c.tank_length / 2, x_mid + c.tank_length / 2,
                                                   n_tank + 1), [x_front, x_rear]]))
        tank_nodes = [mesh.add_node((xv, coords[front, 1], coords[front, 2]), "tanks") for xv in xs]
        for a, b in zip(tank_nodes, tank_nodes[1:]):
            mesh.add_beam(a, b, tank_prop, (0.0, 0.0, 1.0))
        for node in tank_nodes:
            mesh.add_mass(node, c.fuel_mass / len(tank_nodes), 0.0)
        for label, wing_node, xv in (("front", front, x_front), ("rear", rear_node, x_rear)):
            tank_node = tank_nodes[int(np.argmin(np.abs(xs - xv)))]
            mesh.add_spring(wing_node, tank_node,
                            (c.connection_other, c.connection_other, c.connection_vertical,
                             c.connection_rotation, c.connection_rotation, c.connection_rotation))
            for node in (wing_node, tank_node):
                mesh.add_mass(node, c.fitting_mass, c.fitting_inertia)
            attachments.append(Attachment(f"{name} {label}", wing_node, tank_node))
    coords = np.asarray(mesh.coords)
    # --- landing gear to the ground: nose gear under the cockpit, main gear under the wing
    nose = int(rings[int(np.argmin(np.abs(stations - 1.7))), 0])
    mains = [int(wing["lower"][int(np.argmin(np.abs(y - s * 1.3))), n_chord // 2]) for s in (-1, 1)]
    for node in (nose, *mains):
        for component, k in ((0, c.gear_longitudinal), (1, c.gear_lateral), (2, c.gear_vertical)):
            mesh.add_grounded_spring(node, component, k)
    # --- non-structural mass: engines on the rear fuselage sides, the rest spread on the fuselage
    engine_station = int(np.argmin(np.abs(stations - 6.3)))
    for k in (n_circ // 4, 3 * n_circ // 4):
        mesh.add_mass(int(rings[engine_station, k]), c.engine_mass, 0.0)
    tail_nodes = np.unique(np.asarray(mesh.groups["htail"]))
    for node in tail_nodes:
        mesh.add_mass(int(node), c.htail_mass / len(tail_nodes), 0.0)
    stiffness, mass = assemble(mesh)
    structural = _translational_mass(mass)
    remainder = c.total_mass - structural
    if remainder < 0:
        raise ValueError(
            f"structure alone weighs {structural:.1f} kg > total_mass {c.total_mass} kg; "
            "reduce the skin thicknesses"
        )
    cabin = rings[(stations >= 1.0) & (stations <= 6.0)].ravel()
    extra = np.zeros(stiffness.shape[0])
    for node in cabin:
        extra[6 * node: 6 * node + 3] = remainder / len(cabin)
        mesh.add_mass(int(node), remainder / len(cabin))  # recorded for the bulk-data export
    mass = (mass + scipy.sparse.diags(extra)).tocsc()
    groups = {name: np.asarray(nodes) for name, nodes in mesh.groups.items()}
    return AircraftFeModel(stiffness, mass, np.asarray(mesh.coords), groups, tuple(attachments), config,
                           mesh)


def _translational_mass(mass: scipy.sparse.csc_matrix) -> float:
    """Mass [kg] seen by a rigid unit translation along x."""
    rigid = np.zeros(mass.shape[0])
    rigid[0::6] = 1.0
    return float(rigid @ (mass @ rigid))

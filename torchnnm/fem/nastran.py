"""NASTRAN bulk data of a generated airframe, written as plain text (large-field format).

pyNastran pins ``numpy < 2``, so it is not a dependency; the cards are written directly (and read
back in the tests by pyyeti's card reader, an independent parser):
``GRID``, ``MAT1``, ``PSHELL``/``CQUAD4`` (shells, equivalent stiffened-skin plates),
``PBAR``/``CBAR`` (beams), ``CORD2R`` + ``PBUSH``/``CBUSH`` (coincident-node springs: tank
connections and control-surface hinges, in the spring's own axes), ``CELAS2`` (landing gear to
ground) and ``CONM2`` (lumped masses). Node ``i`` (0-based in :class:`FeMesh`) is ``GRID i+1``,
so the DOF labels ``"node:component"`` of the exported torchnnm model are NASTRAN grid/component
pairs. Units: m, kg, s, N.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .aircraft import AircraftFeModel
from .assembly import spring_in_plane


def _field(value) -> str:
    if value is None:
        return " " * 16
    if isinstance(value, str):
        return f"{value:<16}"
    if isinstance(value, (int, np.integer)):
        return f"{int(value):>16d}"
    return f"{float(value):>16.9E}"


def card(name: str, values: list) -> str:
    """One large-field card: ``NAME*`` then 4 fields of 16 characters per line, continued by ``*``."""
    lines = []
    for start in range(0, max(len(values), 1), 4):
        head = f"{name + '*':<8}" if start == 0 else f"{'*':<8}"
        lines.append(head + "".join(_field(v) for v in values[start:start + 4]))
    return "\n".join(lines)


def _spring_axes(axis: tuple[float, float, float]) -> np.ndarray:
    """Rows: the x, y, z axes of a pyfe3d spring along ``axis`` (as Spring.update_rotation_matrix)."""
    x = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    z = np.cross(x, spring_in_plane(axis))
    z /= np.linalg.norm(z)
    return np.stack([x, np.cross(z, x), z])


def write_bulk_data(fe_model: AircraftFeModel, path: str | Path) -> Path:
    """Write ``fe_model`` as a NASTRAN bulk-data file (``BEGIN BULK`` ... ``ENDDATA``)."""
    mesh = fe_model.mesh
    cards = ["$ torchnnm.fem airframe: "
             f"{mesh.n_nodes} grids, {fe_model.n_dofs} DOFs, mesh density {fe_model.config.mesh_density}",
             "BEGIN BULK"]
    for i, (x, y, z) in enumerate(mesh.coords):
        cards.append(card("GRID", [i + 1, None, x, y, z]))
    materials: dict[tuple, int] = {}
    properties: dict[tuple, int] = {}

    def material_id(E: float, nu: float, rho: float) -> int:
        key = (E, nu, rho)
        if key not in materials:
            materials[key] = len(materials) + 1
            cards.append(card("MAT1", [materials[key], E, None, nu, rho]))
        return materials[key]

    def property_id(kind: str, values: tuple) -> int:
        key = (kind, values)
        if key not in properties:
            properties[key] = len(properties) + 1
            pid = properties[key]
            if kind == "PSHELL":
                E, nu, rho, thickness = values
                mid = material_id(E, nu, rho)
                cards.append(card("PSHELL", [pid, mid, thickness, mid, None, mid]))
            elif kind == "PBAR":
                E, nu, rho, area, inertia = values
                cards.append(card("PBAR", [pid, material_id(E, nu, rho), area, inertia, inertia,
                                           2 * inertia]))
            else:
                cards.append(card("PBUSH", [pid, "K", *values]))
        return properties[key]

    eid = 0
    for n1, n2, n3, n4, section in mesh.quads:
        eid += 1
        cards.append(card("CQUAD4", [eid, property_id("PSHELL", section.equivalent),
                                     n1 + 1, n2 + 1, n3 + 1, n4 + 1]))
    for n1, n2, section, vxy in mesh.beams:
        eid += 1
        m = section.material
        pid = property_id("PBAR", (m.E, m.nu, m.rho, section.area, section.inertia))
        cards.append(card("CBAR", [eid, pid, n1 + 1, n2 + 1, *vxy]))
    coordinate = 0
    for n1, n2, stiffness, axis in mesh.springs:
        eid += 1
        coordinate += 1
        axes = _spring_axes(axis)
        origin = np.asarray(mesh.coords[n1])
        cards.append(card("CORD2R", [coordinate, 0, *origin, *(origin + axes[2]), *(origin + axes[0])]))
        pid = property_id("PBUSH", stiffness)
        cards.append(card("CBUSH", [eid, pid, n1 + 1, n2 + 1, None, None, None, coordinate]))
    for node, component, stiffness in mesh.grounded:
        eid += 1
        cards.append(card("CELAS2", [eid, stiffness, node + 1, component + 1]))
    for node, mass, inertia in mesh.masses:
        eid += 1
        cards.append(card("CONM2", [eid, node + 1, 0, mass, 0.0, 0.0, 0.0, None,
                                    inertia, 0.0, inertia, 0.0, 0.0, inertia]))
    cards.append("ENDDATA")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(cards) + "\n")
    return path

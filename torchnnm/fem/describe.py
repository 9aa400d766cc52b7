"""Heuristic names for airframe mode shapes ("symmetric wing torsion", ...), for mode tables.

A mode is named after the component holding most of its kinetic energy, its symmetry about the
``y = 0`` plane (mirror of the shape against itself) and, for lifting surfaces, whether the
front and rear spars move in phase (bending) or against each other (torsion); for the fuselage,
whether its cross-sections twist, translate sideways or vertically, and in which half (front /
rear) that motion is largest (Table 2's "front fuselage torsion"). Modes below
``rigid_below_hz`` are rigid-body (suspension) or control-surface modes. The names are a reading
aid, not a classification that other code relies on.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .aircraft import AircraftFeModel

# Mirror y -> -y: translations (x, -y, z), rotations (pseudo-vector) (-rx, ry, -rz).
_MIRROR_SIGNS = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def mirror_map(coords: np.ndarray, groups: dict[str, np.ndarray], tol: float = 1e-6) -> np.ndarray:
    """(n_nodes,) index of each node's mirror image about ``y = 0``, or -1 if none exists.

    Images are searched in the mirror component (``"aileron right"`` <-> ``"aileron left"``, others
    in themselves), so coincident nodes of different components (a wing node and the tank node
    bolted to it) are told apart.
    """
    image = np.full(len(coords), -1)
    for name, nodes in groups.items():
        twin = name.replace("right", "@").replace("left", "right").replace("@", "left")
        candidates = groups.get(twin, nodes)
        distance, index = cKDTree(coords[candidates]).query(coords[nodes] * np.array([1.0, -1.0, 1.0]))
        image[nodes] = np.where(distance < tol, candidates[index], -1)
    return image


def symmetry(shape: np.ndarray, mirror: np.ndarray) -> float:
    """Correlation in [-1, 1] of a full-model shape ``(6 n_nodes,)`` with its mirror image."""
    nodal = shape.reshape(-1, 6)
    has = mirror >= 0
    image = nodal[mirror[has]] * _MIRROR_SIGNS
    own = nodal[has]
    return float((own * image).sum() / max(np.sqrt((own**2).sum() * (image**2).sum()), 1e-300))


def describe_modes(model: AircraftFeModel, shapes: np.ndarray, freq_hz: np.ndarray,
                   *, rigid_below_hz: float = 4.0) -> list[str]:
    """One name per column of ``shapes`` ``(N, k)`` (full-model mode shapes) at ``freq_hz``."""
    mirror = mirror_map(model.coords, model.groups)
    diag_mass = model.mass.diagonal()
    names = []
    for column, freq in zip(shapes.T, freq_hz):
        kinetic = diag_mass * column**2
        share = {g: kinetic[(6 * nodes[:, None] + np.arange(6)).ravel()].sum()
                 for g, nodes in model.groups.items()}
        total = sum(share.values())
        main = max(share, key=share.get)
        sym = symmetry(column, mirror)
        side = "symmetric" if sym > 0.5 else "antisymmetric" if sym < -0.5 else "asymmetric"
        if freq < rigid_below_hz:
            kind = "control-surface" if main.startswith(("aileron", "elevator")) else "suspension"
            names.append(f"rigid-body ({kind}, {side})")
            continue
        part = {"htail": "T-tail", "tanks": "wing (tip tanks)"}.get(main, main)
        if main == "htail" and side == "antisymmetric":
            # the T-tail rides on the fin: its antisymmetric modes are the fin's (Table 2's "fin
            # bending / torsion"), though the tail plane on top carries most of their kinetic energy
            part = f"fin {_bending_or_torsion(model, column, 'fin')} (T-tail on top)"
        elif main in ("wing", "tanks", "htail", "fin"):
            part = f"{part} {_bending_or_torsion(model, column, main)}"
        elif main == "fuselage":
            part = _fuselage_deformation(model, column)
        names.append(f"{side} {part} ({100 * share[main] / total:.0f} % kinetic energy)")
    return names


def _bending_or_torsion(model: AircraftFeModel, shape: np.ndarray, group: str) -> str:
    """Compare the out-of-plane motion of the forward and aft thirds of the outer component
    (starboard side for the wing and tail plane, upper part for the fin)."""
    nodes = model.groups["wing" if group == "tanks" else group]
    coords = model.coords[nodes]
    if group == "fin":
        normal, height = 1, coords[:, 2] - coords[:, 2].min()
        sel = height >= 0.6 * height.max()
    else:
        normal = 2
        sel = coords[:, 1] >= 0.6 * coords[:, 1].max()
    x = coords[sel, 0]
    motion = shape[6 * nodes[sel] + normal]
    front = np.mean(motion[x <= np.quantile(x, 0.33)])
    rear = np.mean(motion[x >= np.quantile(x, 0.67)])
    return "torsion" if abs(front - rear) > abs(front + rear) else "bending"


def _fuselage_deformation(model: AircraftFeModel, shape: np.ndarray) -> str:
    """"front / rear fuselage torsion / lateral bending / vertical bending".

    Each ring of fuselage nodes (one station x) is fitted with its rigid cross-section motion:
    twist ``(-u_y dz + u_z dy) / r`` about the ring centre, lateral ``u_y`` and vertical ``u_z``
    means; the deformation with the largest sum of squares over the rings names the mode, and the
    station of its largest ring motion says front (ahead of mid-length) or rear.
    """
    nodes = model.groups["fuselage"]
    coords = model.coords[nodes]
    stations, ring = np.unique(np.round(coords[:, 0], 6), return_inverse=True)
    dy = coords[:, 1]
    dz = coords[:, 2] - (np.bincount(ring, coords[:, 2]) / np.bincount(ring))[ring]
    radius = np.maximum(np.hypot(dy, dz), 1e-9)
    uy, uz = shape[6 * nodes + 1], shape[6 * nodes + 2]
    count = np.bincount(ring)
    motions = {
        "torsion": np.bincount(ring, (-uy * dz + uz * dy) / radius) / count,
        "lateral bending": np.bincount(ring, uy) / count,
        "vertical bending": np.bincount(ring, uz) / count,
    }
    kind = max(motions, key=lambda name: float(np.sum(motions[name] ** 2)))
    largest = stations[int(np.argmax(np.abs(motions[kind])))]
    half = "front" if largest < 0.5 * (stations.min() + stations.max()) else "rear"
    return f"{half} fuselage {kind}"

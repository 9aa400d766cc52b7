"""Candidate locations from where the sensors are, for models without a connection topology.

A modal model couples every DOF with every other (its ``K`` is dense), so the model's own
connections (:func:`~torchnnm.diagnose.candidates.connections`) cannot say where a joint may be.
The sensor layout can: a joint is instrumented on both sides, so two sensors of the same direction
close to one another may span one, and a structure repeats its joints (left and right wing, front and
rear attachment), so connections of the same geometry are candidates for one shared law as well.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Connection = tuple[str, ...]
"""One location: ``(label,)`` to ground or ``(label, label)`` across a connection."""


def _direction(label: str) -> str:
    node, separator, direction = label.partition(":")
    if not separator or not node or not direction:
        raise ValueError(f"sensor label {label!r}: expected 'node:direction', for example '359:3'")
    return direction


def _congruence_key(separation: np.ndarray, direction: str, mirror_axis: int | None, decimals: int) -> tuple:
    """The same key for separations equal up to sign and (when given) a mirror of ``mirror_axis``."""
    variants = [separation, -separation]
    if mirror_axis is not None:
        mirrored = separation.copy()
        mirrored[mirror_axis] *= -1.0
        variants += [mirrored, -mirrored]
    rounded = [tuple(float(v) + 0.0 for v in np.round(variant, decimals)) for variant in variants]
    return direction, min(rounded)


def locations_from_geometry(
    labels: Sequence[str],
    coordinates: np.ndarray,
    radius: float,
    *,
    mirror_axis: int | None = 1,
    decimals: int = 3,
) -> tuple[Connection | tuple[Connection, ...], ...]:
    """Candidate locations (the format of :attr:`~torchnnm.diagnose.DiagnoseConfig.locations`).

    Parameters
    ----------
    labels : sensor DOF labels ``"node:direction"``, length n
    coordinates : (n, 3) position of each sensor's node [m]
    radius : largest distance [m] between the two nodes of a connection candidate
    mirror_axis : coordinate axis of the structure's plane of symmetry (1: ``y = 0``), or None
    decimals : separations are compared after rounding to this many decimals [m]

    Returns
    -------
    Every pair of same-direction sensors on different nodes within ``radius`` (coincident nodes
    included: a zero-length joint); every group of two or more such pairs whose separations are
    equal up to sign and the mirror (nominally identical joints); every sensor to ground.
    """
    coordinates = np.asarray(coordinates, dtype=float)
    if coordinates.shape != (len(labels), 3):
        raise ValueError(f"coordinates: expected shape ({len(labels)}, 3) for {len(labels)} labels, "
                         f"got {coordinates.shape}")
    if not radius > 0:
        raise ValueError(f"radius: expected a distance > 0 [m], got {radius}")
    if mirror_axis not in (None, 0, 1, 2):
        raise ValueError(f"mirror_axis: expected 0, 1, 2 or None, got {mirror_axis}")
    directions = [_direction(label) for label in labels]
    nodes = [label.partition(":")[0] for label in labels]
    pairs: list[Connection] = []
    groups: dict[tuple, list[Connection]] = {}
    for i in range(len(labels)):
        for j in range(i + 1, len(labels)):
            if directions[i] != directions[j] or nodes[i] == nodes[j]:
                continue
            separation = coordinates[j] - coordinates[i]
            if np.linalg.norm(separation) > radius:
                continue
            pair = (labels[i], labels[j])
            pairs.append(pair)
            groups.setdefault(_congruence_key(separation, directions[i], mirror_axis, decimals), []).append(pair)
    alike = tuple(tuple(members) for members in groups.values() if len(members) >= 2)
    return tuple(pairs) + alike + tuple((label,) for label in labels)

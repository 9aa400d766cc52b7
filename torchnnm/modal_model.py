"""The modal model form of an experimental modal analysis, turned into a :class:`StructuralModel`.

Test engineers have natural frequencies ``f_r``, damping ratios ``zeta_r`` and mass-normalised mode
shapes ``Phi`` (one column per mode) at labelled DOFs, plus nonlinear elements acting on those DOFs
(e.g. across the two sides of a connection).

Choice: the model is built in *physical coordinates at the labelled DOFs*, with as many labelled
DOFs as modes, so ``Phi`` is square and invertible and

    M = Phi^-T Phi^-1,   K = Phi^-T diag(w_r^2) Phi^-1,   C = Phi^-T diag(2 zeta_r w_r) Phi^-1

reproduce the identified modes exactly (``Phi' M Phi = I``, ``Phi' K Phi = diag(w^2)``). The result
is an ordinary :class:`StructuralModel`, usable wherever a physical ``M, K`` model is (NNM
continuation, virtual tests, UFF campaigns), and element forces act directly on the measured DOFs.
With more DOFs than modes, pick as many well-conditioned DOFs as modes (the others are outputs
``x = Phi q`` of the same model).

TOML form (``load_modal_model``)::

    [modal_model]
    name = "gvt-modes"
    dofs = ["2:3", "3:3"]
    frequencies = [7.3, 9.1]          # Hz, ascending
    damping = [0.005, 0.01]           # ratios, or one number for all modes
    shapes = [[0.8, 0.3], [0.2, -0.9]]  # rows: DOFs, columns: modes (mass-normalised)
    [[nonlinearity]]                  # as in model files
    type = "clearance_spring"
    dofs = ["2:3", "3:3"]
    gap = 1e-4
    stiffness = -2e5
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .elements import AbstractElement
from .io.model_file import ModelFileError, read_elements, read_toml
from .model import ModelError, StructuralModel

_KEYS = {"name", "dofs", "frequencies", "damping", "shapes"}


def modal_model(
    frequencies: Sequence[float],
    damping_ratios: Sequence[float] | float,
    shapes: np.ndarray,
    dof_labels: Sequence[str],
    elements: Sequence[AbstractElement] = (),
    *,
    name: str = "modal-model",
) -> StructuralModel:
    """Physical model at the labelled DOFs reproducing the given modes (see the module docstring).

    Parameters
    ----------
    frequencies : (m,) undamped natural frequencies [Hz], > 0
    damping_ratios : (m,) viscous ratios [-], or one ratio for every mode
    shapes : (m, m) mass-normalised mode shapes at ``dof_labels``, one column per mode [1/sqrt(kg)]
    dof_labels : m labels ``"node:component"``
    elements : nonlinear elements built for ``m`` DOFs (indices in ``dof_labels`` order)
    """
    omega = 2.0 * np.pi * np.asarray(frequencies, dtype=float).reshape(-1)
    m = omega.size
    shapes = np.asarray(shapes, dtype=float)
    if shapes.shape != (m, m):
        raise ModelError(
            f"shapes must be ({m}, {m}): one row per labelled DOF and one column per mode, with as many "
            f"DOFs as modes; got {shapes.shape}. Keep {m} well-conditioned DOFs."
        )
    if not np.all(omega > 0):
        raise ModelError(f"frequencies must be positive [Hz], got {list(frequencies)}")
    zeta = np.broadcast_to(np.asarray(damping_ratios, dtype=float), (m,))
    if not np.all(zeta >= 0):
        raise ModelError(f"damping ratios must be >= 0, got {zeta.tolist()}")
    condition = np.linalg.cond(shapes)
    if not np.isfinite(condition) or condition > 1e10:
        raise ModelError(f"shapes are singular or nearly so (condition number {condition:.3g}); choose other DOFs")
    inverse = np.linalg.inv(shapes)

    def physical(diagonal: np.ndarray) -> np.ndarray:
        matrix = inverse.T @ (diagonal[:, None] * inverse)
        return 0.5 * (matrix + matrix.T)

    return StructuralModel(
        physical(np.ones(m)),
        physical(omega**2),
        elements,
        dof_labels=dof_labels,
        name=name,
        damping=physical(2.0 * zeta * omega),
    )


def _numbers(path: Path, table: dict, key: str) -> list[float]:
    value = table.get(key)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)]
    if not isinstance(value, list) or not value or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ModelFileError(path, f"[modal_model].{key}", f"must be a number or a list of numbers, got {value!r}")
    return [float(v) for v in value]


def load_modal_model(path: str | Path) -> StructuralModel:
    """Build a :class:`StructuralModel` from a ``[modal_model]`` TOML file (module docstring)."""
    path = Path(path)
    document = read_toml(path)
    table = document.get("modal_model")
    if not isinstance(table, dict):
        raise ModelFileError(path, "[modal_model]", "missing table; it must give dofs, frequencies, damping, shapes")
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise ModelFileError(path, f"[modal_model].{unknown[0]}", f"unknown key; allowed: {sorted(_KEYS)}")
    labels = table.get("dofs")
    if not isinstance(labels, list) or not all(isinstance(s, str) for s in labels):
        raise ModelFileError(path, "[modal_model].dofs", 'must be a list of strings like "2:3"')
    frequencies = _numbers(path, table, "frequencies")
    damping = _numbers(path, table, "damping")
    if len(damping) not in (1, len(frequencies)):
        raise ModelFileError(path, "[modal_model].damping", f"give one ratio or {len(frequencies)} (one per mode)")
    try:
        shapes = np.array(table.get("shapes"), dtype=float)
    except (TypeError, ValueError):
        raise ModelFileError(path, "[modal_model].shapes", "must be a rectangular array of numbers (rows: DOFs)") from None
    elements = read_elements(path, document.get("nonlinearity", []), labels)
    try:
        return modal_model(
            frequencies, damping if len(damping) > 1 else damping[0], shapes, labels, elements,
            name=str(table.get("name", path.stem)),
        )
    except ModelError as err:
        key = "shapes" if "shapes" in str(err) else "frequencies" if "frequenc" in str(err) else "damping"
        if str(err).startswith("dof_labels"):
            key = "dofs"
        raise ModelFileError(path, f"[modal_model].{key}", str(err)) from None


def well_conditioned_dofs(
    shapes: np.ndarray, count: int, *, required: Sequence[int] = (), candidates: Sequence[int] | None = None,
) -> list[int]:
    """Row indices of ``shapes`` (N, m) at which a modal model of the m modes is well conditioned.

    Greedy pivoted Gram-Schmidt on the rows (sensor placement by QR column pivoting of ``shapes'``):
    starting from ``required``, each step adds the candidate row with the largest component outside
    the span of the rows chosen so far, until ``count`` rows are chosen (``count = m`` for
    :func:`modal_model`). ``candidates`` defaults to every row.
    """
    shapes = np.asarray(shapes, dtype=float)
    n_rows, n_modes = shapes.shape
    pool = list(range(n_rows)) if candidates is None else [int(c) for c in candidates]
    if not len(required) <= count <= min(n_modes, len(set(pool) | set(required))):
        raise ValueError(f"count must be between len(required) = {len(required)} and min(modes, rows) = "
                         f"{min(n_modes, len(set(pool) | set(required)))}, got {count}")
    chosen: list[int] = []
    basis = np.zeros((0, n_modes))

    def add(row: int) -> None:
        nonlocal basis
        residual = shapes[row] - (shapes[row] @ basis.T) @ basis
        norm = np.linalg.norm(residual)
        if norm <= 1e-12 * max(np.linalg.norm(shapes[row]), 1e-300):
            raise ValueError(f"row {row} is linearly dependent on the rows chosen before it")
        basis = np.vstack([basis, residual / norm])
        chosen.append(row)

    for row in required:
        add(int(row))
    while len(chosen) < count:
        remaining = [r for r in pool if r not in chosen]
        residual = shapes[remaining] - (shapes[remaining] @ basis.T) @ basis
        add(remaining[int(np.argmax(np.linalg.norm(residual, axis=1)))])
    return chosen

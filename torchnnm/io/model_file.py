"""TOML model files: ``[model]`` with mass, stiffness and DOF labels, plus ``[[nonlinearity]]`` tables.

Example::

    [model]
    name = "twodof"
    mass = [[1.0, 0.0], [0.0, 1.0]]      # inline array, "M.mtx" / "M.npz" relative to this file, or a
                                         # NASTRAN matrix "model.op4:MAA" / "model.pch:MAAX" (io.nastran_matrices)
    stiffness = [[2.0, -1.0], [-1.0, 2.0]]
    dofs = ["1:1", "2:1"]                # optional labels "node:component", or the NASTRAN file that holds
                                         # the DOF set: "se.asm", "nas2cam.op2[:SE]" (io.nastran_matrices)
    [[nonlinearity]]
    type = "cubic_spring"
    dofs = ["1:1"]                       # one label: to ground; two labels: relative
    k3 = 0.5
    [damping]                            # optional; omitted means undamped
    rayleigh = [0.0, 1e-4]               # C = alpha M + beta K, or instead:
    # modal = 0.01                       # ratio for every mode, or [0.01, 0.02] per mode
                                         # (ascending frequency; the last one repeats)
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from ..elements import ELEMENT_TYPES, AbstractElement, ElementSpecError
from ..model import ModelError, StructuralModel
from .matrices import MatrixReadError, read_matrix
from .nastran_matrices import read_nastran_dofs, read_nastran_matrix, split_dof_set_reference, split_reference

_MODEL_KEYS = {"name", "mass", "stiffness", "dofs"}
_DAMPING_KEYS = {"rayleigh", "modal"}


class ModelFileError(ValueError):
    """A model file is invalid; the message starts with ``FILE: KEY:`` and says what is expected."""

    def __init__(self, path: Path | str, key: str, message: str) -> None:
        super().__init__(f"{path}: {key}: {message}")
        self.path = str(path)
        self.key = key


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax problems into :class:`ModelFileError`."""
    if not path.is_file():
        raise ModelFileError(path, "(file)", "file not found")
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as err:
        raise ModelFileError(path, "(syntax)", f"not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise ModelFileError(path, "(file)", f"not a UTF-8 text file (byte {err.start}: {err.reason}); a model "
                                             "file is TOML text") from None
    except IsADirectoryError:
        raise ModelFileError(path, "(file)", "is a folder, not a model file") from None


def load_model(path: str | Path) -> StructuralModel:
    """Build a :class:`StructuralModel` from a TOML model file (see the module docstring)."""
    path = Path(path)
    document = read_toml(path)
    table = document.get("model")
    if not isinstance(table, dict):
        raise ModelFileError(path, "[model]", "missing table; it must give 'mass' and 'stiffness'")
    unknown = sorted(set(table) - _MODEL_KEYS)
    if unknown:
        raise ModelFileError(path, f"[model].{unknown[0]}", f"unknown key; allowed: {sorted(_MODEL_KEYS)}")
    mass, mass_labels = _matrix(path, table, "mass")
    stiffness, stiffness_labels = _matrix(path, table, "stiffness")
    stiffness = _on_dofs_of(path, stiffness, stiffness_labels, mass_labels)
    labels = _labels(path, table, mass.shape[0], mass_labels or stiffness_labels)
    elements = read_elements(path, document.get("nonlinearity", []), labels)
    name = str(table.get("name", path.stem))
    damping = _damping(path, document.get("damping"), mass, stiffness)
    try:
        return StructuralModel(
            mass, stiffness, elements, dof_labels=labels, name=name, damping=damping
        )
    except ModelError as err:
        key = next((k for k in ("stiffness", "mass", "dofs") if str(err).startswith(k)), "model")
        raise ModelFileError(path, f"[model].{key}", str(err)) from None


def _matrix(path: Path, table: dict[str, Any], key: str) -> tuple[np.ndarray, list[str] | None]:
    """The matrix of ``[model].key`` and, for a NASTRAN DMIG, its DOF labels (else ``None``)."""
    if key not in table:
        raise ModelFileError(path, f"[model].{key}", "missing; give an inline array, a .mtx/.npz path or a "
                                                     "NASTRAN matrix such as \"model.op4:KAA\"")
    value, labels = table[key], None
    reference = split_reference(value) if isinstance(value, str) else None
    try:
        if reference is not None:
            matrix, labels = read_nastran_matrix(path.parent / reference[0], reference[1])
        else:
            matrix = read_matrix(value, path.parent)
    except MatrixReadError as err:
        raise ModelFileError(path, f"[model].{key}", str(err)) from None
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise ModelFileError(path, f"[model].{key}", f"must be square, got shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise ModelFileError(path, f"[model].{key}", "contains NaN or infinite entries")
    return matrix, labels


def _on_dofs_of(path: Path, stiffness: np.ndarray, stiffness_labels: list[str] | None,
                mass_labels: list[str] | None) -> np.ndarray:
    """``stiffness`` reordered onto the mass matrix's DOFs where both come with labels (DMIG)."""
    if stiffness_labels is None or mass_labels is None or stiffness_labels == mass_labels:
        return stiffness
    if set(stiffness_labels) != set(mass_labels):
        only_k = sorted(set(stiffness_labels) - set(mass_labels))[:5]
        only_m = sorted(set(mass_labels) - set(stiffness_labels))[:5]
        raise ModelFileError(path, "[model].stiffness", f"its DOFs differ from the mass matrix's (only in stiffness: "
                                                        f"{only_k}, only in mass: {only_m}); both must be on one set")
    order = [stiffness_labels.index(label) for label in mass_labels]
    return stiffness[np.ix_(order, order)]


def _labels(path: Path, table: dict[str, Any], n: int, from_matrices: list[str] | None = None) -> list[str]:
    labels = table.get("dofs")
    if labels is None:
        return list(from_matrices) if from_matrices is not None else [str(i) for i in range(n)]
    reference = split_dof_set_reference(labels) if isinstance(labels, str) else None
    if reference is not None:
        try:
            labels = read_nastran_dofs(path.parent / reference[0], reference[1])
        except MatrixReadError as err:
            raise ModelFileError(path, "[model].dofs", str(err)) from None
        if len(labels) != n:
            raise ModelFileError(path, "[model].dofs", f"the DOF set of {reference[0]} holds {len(labels)} DOFs, "
                                                       f"the matrices {n}; they must be on the same set")
        return labels
    if not isinstance(labels, list) or not all(isinstance(s, str) for s in labels):
        raise ModelFileError(path, "[model].dofs", 'must be a list of strings like "12:3", or a NASTRAN file '
                                                   'that holds the DOF set ("se.asm", "nas2cam.op2", "nas2cam.op2:SE")')
    if len(labels) != n:
        raise ModelFileError(path, "[model].dofs", f"must hold {n} labels (one per DOF), got {len(labels)}")
    duplicates = sorted({s for s in labels if labels.count(s) > 1})
    if duplicates:
        raise ModelFileError(path, "[model].dofs", f"labels must be unique; repeated: {duplicates}")
    return labels


def read_elements(path: Path, tables: Any, labels: list[str]) -> list[AbstractElement]:
    """Build the ``[[nonlinearity]]`` tables of ``path`` on DOFs ``labels`` (shared by model forms)."""
    if not isinstance(tables, list):
        raise ModelFileError(path, "[[nonlinearity]]", "must be an array of tables ([[nonlinearity]])")
    index = {label: i for i, label in enumerate(labels)}
    elements = []
    for number, spec in enumerate(tables):
        where = f"nonlinearity[{number}]"
        if not isinstance(spec, dict):
            raise ModelFileError(path, where, f"must be a table with 'type' and 'dofs' ([[nonlinearity]]), "
                                              f"got {spec!r}")

        def resolve_dof(label: str, key: str, where: str = where) -> int:
            if label not in index:
                raise ModelFileError(
                    path, f"{where}.{key}", f"unknown DOF label {label!r}; known labels: {labels[:20]}"
                )
            return index[label]

        type_name = spec.get("type")
        if type_name not in ELEMENT_TYPES:
            raise ModelFileError(
                path, f"{where}.type", f"unknown nonlinearity type {type_name!r}; known: {sorted(ELEMENT_TYPES)}"
            )
        try:
            elements.append(ELEMENT_TYPES[type_name].from_spec(spec, resolve_dof, len(labels)))
        except ElementSpecError as err:
            raise ModelFileError(path, where, str(err)) from None
    return elements


def _numbers(value: Any) -> list[float] | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return [float(value)]
    if isinstance(value, list) and value and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        return [float(v) for v in value]
    return None


def _damping(
    path: Path, table: Any, mass: np.ndarray, stiffness: np.ndarray
) -> np.ndarray | None:
    """The ``[damping]`` table as a matrix ``C`` [N s/m], or ``None`` when absent."""
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ModelFileError(path, "[damping]", "must be a table with 'rayleigh' or 'modal'")
    unknown = sorted(set(table) - _DAMPING_KEYS)
    if unknown:
        raise ModelFileError(path, f"[damping].{unknown[0]}", f"unknown key; allowed: {sorted(_DAMPING_KEYS)}")
    if len(table) != 1:
        raise ModelFileError(path, "[damping]", "give exactly one of 'rayleigh' or 'modal'")
    if "rayleigh" in table:
        coefficients = _numbers(table["rayleigh"])
        if coefficients is None or len(coefficients) != 2 or not all(
            np.isfinite(c) and c >= 0 for c in coefficients
        ):
            raise ModelFileError(
                path, "[damping].rayleigh", f"must be [alpha, beta], two numbers >= 0, got {table['rayleigh']!r}"
            )
        alpha, beta = coefficients
        return alpha * mass + beta * stiffness
    ratios = _numbers(table["modal"])
    if ratios is None or not all(np.isfinite(r) and r >= 0 for r in ratios):
        raise ModelFileError(
            path, "[damping].modal", f"must be a ratio >= 0 or a list of them, got {table['modal']!r}"
        )
    try:
        eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ModelFileError(path, "[damping].modal", f"cannot compute the modes of (K, M): {err}") from None
    n = mass.shape[0]
    zeta = np.array(ratios[:n] + [ratios[-1]] * max(0, n - len(ratios)))
    omega = np.sqrt(np.clip(eigenvalues, 0.0, None))
    # Mass-normalised shapes: Phi' C Phi = diag(2 zeta w)  <=>  C = M Phi diag(2 zeta w) Phi' M.
    left = mass @ shapes
    damping = (left * (2.0 * zeta * omega)) @ left.T
    return 0.5 * (damping + damping.T)

"""NASTRAN matrices as model-file entries, read with pyyeti (the optional ``nastran`` extra).

A model file names a matrix in a NASTRAN file as ``"FILE:NAME"`` (the name is case-insensitive):

- ``"model.op4:KAA"``: OUTPUT4 files, binary or ASCII (:func:`pyyeti.nastran.op4.read`). They carry
  no DOF identifiers: labels come from ``[model].dofs`` (or are the indices);
- ``"model.pch:KAAX"``: DMIG entries of a punch (bulk) file, and ``"model.op2:KAAX"``: DMIG data
  blocks of an OUTPUT2 file (:func:`pyyeti.nastran.bulk.rddmig`). Their row identifiers give the
  DOF labels ``"grid:component"`` (components 1-6 are T1, T2, T3, R1, R2, R3); a scalar point
  (component 0, e.g. the SPOINTs that carry a Craig-Bampton reduction's modal coordinates) is
  ``"q:ID"``.

Units are the file's. A DMIG matrix is returned square on the union of its row and column DOFs
(symmetric storage fills the other triangle).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .matrices import MatrixReadError

NASTRAN_SUFFIXES = (".op4", ".pch", ".op2")
INSTALL_HINT = "pip install 'torchnnm[nastran]' (pyyeti)"


def split_reference(value: str) -> tuple[str, str] | None:
    """``("model.op4", "KAA")`` for ``"model.op4:KAA"``, or ``None`` if ``value`` names no NASTRAN file."""
    stem, colon, name = value.rpartition(":")
    if colon and stem.lower().endswith(NASTRAN_SUFFIXES):
        return stem, name
    return None


def _pyyeti():  # noqa: ANN202 - pyyeti's op4 and bulk modules
    try:
        from pyyeti.nastran import bulk, op4
    except ImportError:
        raise MatrixReadError(f"NASTRAN matrix files need pyyeti, which is not installed: {INSTALL_HINT}") from None
    return op4, bulk


def dof_label(grid: int, component: int) -> str:
    """``"grid:component"``, or ``"q:grid"`` for a scalar point (component 0)."""
    return f"q:{grid}" if int(component) == 0 else f"{int(grid)}:{int(component)}"


def read_nastran_matrix(path: Path, name: str) -> tuple[np.ndarray, list[str] | None]:
    """The matrix ``name`` of NASTRAN file ``path`` as a dense float64 array, with its DOF labels
    (``None`` for OP4, which has none). Raises :class:`MatrixReadError` naming the file and matrix."""
    if not path.is_file():
        raise MatrixReadError(f"matrix file not found: {path}")
    op4, bulk = _pyyeti()
    wanted = name.strip().lower()
    if not wanted:
        raise MatrixReadError(f"{path}: give the matrix name after the colon, as in '{path.name}:KAA'")
    try:
        if path.suffix.lower() == ".op4":
            found = {key.lower(): value for key, value in op4.read(str(path), sparse=False).items()}
        else:
            found = {key.lower(): value for key, value in bulk.rddmig(str(path), square=True).items()}
    except Exception as err:  # a damaged file surfaces as many exception types
        raise MatrixReadError(f"could not read NASTRAN file {path}: {err}") from None
    if wanted not in found:
        raise MatrixReadError(f"{path}: no matrix named {name!r}; the file holds {sorted(k.upper() for k in found)}")
    value = found[wanted]
    if path.suffix.lower() == ".op4":
        return np.array(value, dtype=np.float64), None
    rows = list(value.index)
    if list(value.columns) != rows:
        raise MatrixReadError(f"{path}: DMIG {name!r} is not square on one DOF set (rows {len(rows)}, "
                              f"columns {len(value.columns)}); mass and stiffness must be square")
    if np.iscomplexobj(value.to_numpy()):
        raise MatrixReadError(f"{path}: DMIG {name!r} is complex; mass and stiffness must be real")
    return value.to_numpy(dtype=np.float64, copy=True), [dof_label(grid, component) for grid, component in rows]

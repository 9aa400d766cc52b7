"""NASTRAN matrices as model-file entries, read with pyyeti (the optional ``nastran`` extra).

A model file names a matrix in a NASTRAN file as ``"FILE:NAME"`` (the name is case-insensitive):

- ``"model.op4:KAA"``: OUTPUT4 files, binary or ASCII (:func:`pyyeti.nastran.op4.read`). They carry
  no DOF identifiers: labels come from ``[model].dofs`` (or are the indices);
- ``"model.pch:KAAX"``: DMIG entries of a punch (bulk) file, and ``"model.op2:KAAX"``: DMIG data
  blocks of an OUTPUT2 file (:func:`pyyeti.nastran.bulk.rddmig`). Their row identifiers give the
  DOF labels ``"grid:component"`` (components 1-6 are T1, T2, T3, R1, R2, R3); a scalar point
  (component 0, e.g. the SPOINTs that carry a Craig-Bampton reduction's modal coordinates) is
  ``"q:ID"``;
- ``"model.op2:KAA"`` that is not a DMIG: a matrix data block written by ``OUTPUT2``
  (:func:`pyyeti.nastran.op2.rdmats`). Like OP4, it carries no DOF identifiers.

Units are the file's. A DMIG matrix is returned square on the union of its row and column DOFs
(symmetric storage fills the other triangle).

OP4 matrices get their labels from the file that holds the DOF set, named as ``[model].dofs``:

- ``"model.asm"``: the assembly bulk data of an external superelement (``EXTSEOUT`` with
  ``ASMBULK``), read with :func:`pyyeti.nastran.bulk.asm2uset`: the boundary grids' DOFs and the
  modal SPOINTs in the order of the ``SECONCT`` card, which is the order of ``KXX`` / ``MXX``;
- ``"nas2cam.op2"`` or ``"nas2cam.op2:SE"``: the USET table of a NAS2CAM run
  (:meth:`pyyeti.nastran.op2.OP2.rdn2cop2`), restricted to the a-set, which is the order of
  ``KAA`` / ``MAA``. ``SE`` picks the superelement (default: the residual, 0).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .matrices import MatrixReadError

NASTRAN_SUFFIXES = (".op4", ".pch", ".op2")
DOF_SET_SUFFIXES = (".asm", ".op2")
INSTALL_HINT = "pip install 'torchnnm[nastran]' (pyyeti)"


def split_reference(value: str) -> tuple[str, str] | None:
    """``("model.op4", "KAA")`` for ``"model.op4:KAA"``, or ``None`` if ``value`` names no NASTRAN file."""
    stem, colon, name = value.rpartition(":")
    if colon and stem.lower().endswith(NASTRAN_SUFFIXES):
        return stem, name
    return None


def split_dof_set_reference(value: str) -> tuple[str, int | None] | None:
    """``("run.op2", 102)`` for ``"run.op2:102"``, ``("se.asm", None)`` for ``"se.asm"``, or ``None``
    if ``value`` names no file that holds a NASTRAN DOF set."""
    if value.lower().endswith(DOF_SET_SUFFIXES):
        return value, None
    stem, colon, superelement = value.rpartition(":")
    if colon and stem.lower().endswith(".op2") and superelement.strip().lstrip("-").isdigit():
        return stem, int(superelement)
    return None


def _pyyeti():  # noqa: ANN202 - pyyeti's op4, bulk, op2 and n2p modules
    try:
        from pyyeti.nastran import bulk, n2p, op2, op4
    except ImportError:
        raise MatrixReadError(f"NASTRAN matrix files need pyyeti, which is not installed: {INSTALL_HINT}") from None
    return op4, bulk, op2, n2p


def dof_label(grid: int, component: int) -> str:
    """``"grid:component"``, or ``"q:grid"`` for a scalar point (component 0)."""
    return f"q:{grid}" if int(component) == 0 else f"{int(grid)}:{int(component)}"


def read_nastran_matrix(path: Path, name: str) -> tuple[np.ndarray, list[str] | None]:
    """The matrix ``name`` of NASTRAN file ``path`` as a dense float64 array, with its DOF labels
    (``None`` for OP4, which has none). Raises :class:`MatrixReadError` naming the file and matrix."""
    if not path.is_file():
        raise MatrixReadError(f"matrix file not found: {path}")
    op4, bulk, op2, _ = _pyyeti()
    wanted = name.strip().lower()
    if not wanted:
        raise MatrixReadError(f"{path}: give the matrix name after the colon, as in '{path.name}:KAA'")
    suffix = path.suffix.lower()
    try:
        if suffix == ".op4":
            found = {key.lower(): value for key, value in op4.read(str(path), sparse=False).items()}
        else:
            found = {key.lower(): value for key, value in bulk.rddmig(str(path), square=True).items()}
        if suffix == ".op2" and wanted not in found:
            # Not a DMIG: a matrix data block that OUTPUT2 wrote (KHH, MAA, ...), which has no DOF labels.
            blocks = {key.lower(): value for key, value in op2.rdmats(str(path)).items()}
            if wanted in blocks:
                return _real_square(path, name, np.asarray(blocks[wanted])), None
            found.update(blocks)
    except Exception as err:  # a damaged file surfaces as many exception types
        raise MatrixReadError(f"could not read NASTRAN file {path}: {err}") from None
    if wanted not in found:
        raise MatrixReadError(f"{path}: no matrix named {name!r}; the file holds {sorted(k.upper() for k in found)}")
    value = found[wanted]
    if suffix == ".op4":
        return np.array(value, dtype=np.float64), None
    rows = list(value.index)
    if list(value.columns) != rows:
        raise MatrixReadError(f"{path}: DMIG {name!r} is not square on one DOF set (rows {len(rows)}, "
                              f"columns {len(value.columns)}); mass and stiffness must be square")
    matrix = _real_square(path, name, value.to_numpy())
    return matrix, [dof_label(grid, component) for grid, component in rows]


def _real_square(path: Path, name: str, value: np.ndarray) -> np.ndarray:
    """``value`` as a float64 copy; complex matrices are refused (shape is checked by the caller)."""
    if np.iscomplexobj(value):
        raise MatrixReadError(f"{path}: matrix {name!r} is complex; mass and stiffness must be real")
    return np.array(value, dtype=np.float64)


def read_nastran_dofs(path: Path, superelement: int | None = None) -> list[str]:
    """The DOF labels, in matrix order, of the DOF set held by ``path``: an ``.asm`` file (the
    external superelement's boundary and modal DOFs) or the a-set of superelement ``superelement``
    (default 0, the residual) in a NAS2CAM ``.op2`` file. Raises :class:`MatrixReadError` naming the
    file and what is expected."""
    if not path.is_file():
        raise MatrixReadError(f"DOF set file not found: {path}")
    _, bulk, op2, n2p = _pyyeti()
    if path.suffix.lower() == ".asm":
        if superelement is not None:
            raise MatrixReadError(f"{path}: an .asm file holds one superelement; give the file without ':{superelement}'")
        try:
            uset = bulk.asm2uset(str(path))[0]
        except Exception as err:  # a damaged or foreign file surfaces as many exception types
            raise MatrixReadError(f"could not read the GRID, SPOINT and SECONCT cards of {path} "
                                  f"(an EXTSEOUT .asm file is expected): {err}") from None
        return [dof_label(grid, component) for grid, component in uset.index]
    try:
        with op2.OP2(str(path)) as handle:
            tables = handle.rdn2cop2()["uset"]
    except Exception as err:  # a PARAM,POST or DMIG op2 has no SUPERID / USET blocks
        raise MatrixReadError(f"{path}: no USET tables of a NAS2CAM run found (pyyeti rdn2cop2: {err}); give "
                              "the NAS2CAM .op2, the EXTSEOUT .asm file or a list of labels") from None
    chosen = 0 if superelement is None else superelement
    if chosen not in tables:
        raise MatrixReadError(f"{path}: no superelement {chosen}; the file holds {sorted(tables)}; "
                              f"name one as '{path.name}:SE'")
    uset = tables[chosen]
    in_a_set = n2p.mksetpv(uset, "g", "a")
    return [dof_label(grid, component) for grid, component in uset.index[in_a_set]]

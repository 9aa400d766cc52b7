"""Read structural matrices given inline, as Matrix Market (``.mtx``) or NumPy (``.npz``/``.npy``)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
import scipy.sparse

_SPARSE_NPZ_KEYS = {"format", "shape", "data"}


class MatrixReadError(ValueError):
    """A matrix value could not be read; the message says what was expected."""


def read_matrix(value: Any, base_dir: Path) -> np.ndarray:
    """Return a dense float64 matrix from an inline array or a path relative to ``base_dir``.

    Accepted: a list of rows; ``"*.mtx"`` (Matrix Market, dense or sparse); ``"*.npz"`` holding one
    dense array or a ``scipy.sparse.save_npz`` matrix; ``"*.npy"``.
    """
    if isinstance(value, str):
        return _read_matrix_file(base_dir / value)
    if isinstance(value, list):
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise MatrixReadError(f"inline matrix must be a list of numeric rows ({err})") from None
        if array.ndim != 2:
            raise MatrixReadError(
                f"inline matrix must be a list of equal-length rows, got {array.ndim}-D data"
            )
        return array
    raise MatrixReadError(
        f"expected an inline array of rows or a path to a .mtx/.npz/.npy file, got {value!r}"
    )


def _read_matrix_file(path: Path) -> np.ndarray:
    if not path.is_file():
        raise MatrixReadError(f"matrix file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".mtx":
            matrix = scipy.io.mmread(str(path))
        elif suffix == ".npy":
            matrix = np.load(path, allow_pickle=False)
        elif suffix == ".npz":
            matrix = _read_npz(path)
        else:
            raise MatrixReadError(f"unsupported matrix file type '{suffix}' ({path}); use .mtx, .npz or .npy")
    except MatrixReadError:
        raise
    except Exception as err:  # corrupt files surface as many exception types
        raise MatrixReadError(f"could not read matrix file {path}: {err}") from None
    if scipy.sparse.issparse(matrix):
        matrix = matrix.toarray()
    return np.asarray(matrix, dtype=np.float64)


def _read_npz(path: Path) -> Any:
    with np.load(path, allow_pickle=False) as archive:
        keys = set(archive.files)
        if _SPARSE_NPZ_KEYS <= keys:
            return scipy.sparse.load_npz(path)
        if len(keys) != 1:
            raise MatrixReadError(
                f"{path} must hold exactly one dense array or a scipy.sparse matrix, "
                f"found arrays {sorted(keys)}"
            )
        return archive[next(iter(keys))]

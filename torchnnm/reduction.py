"""Craig-Bampton reduction of large sparse models, its accuracy check, and an on-disk cache.

The full model ``M x'' + K x = 0`` (``N`` DOFs, sparse) is split into boundary DOFs ``b`` (kept
physically: the connection nodes where nonlinear elements act) and interior DOFs ``i``. The
reduction basis (Craig & Bampton 1968)

    x = T [x_b; q],   T = [[I, 0], [Psi, Phi]]  (rows: b, i),
    Psi = -K_ii^-1 K_ib  (static constraint modes),
    K_ii Phi = M_ii Phi Omega^2  (the lowest fixed-interface modes, Phi' M_ii Phi = I),

gives ``K_r = T' K T`` and ``M_r = T' M T`` with ``n_b + n_modes`` DOFs (boundary first). Sparse
factorisations use SuperLU with the symmetric-mode settings (``MMD_AT_PLUS_A``, no pivoting),
which take about a second on a 66k-DOF airframe where the defaults take minutes; eigenvalues
come from ARPACK in shift-invert mode at ``sigma = 0``.

:func:`check_accuracy` is the test of Kerschen et al. (2013), section IV.A: the LNMs of the
reduced model, expanded to the full model with ``T``, against the full model's own LNMs
(MAC and relative frequency error for every mode below ``max_hz``).

Results are cached under ``cache_dir`` keyed by a SHA-256 hash of the matrices and options, so
a second run with the same inputs reads them back instead of recomputing.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

_CACHE_VERSION = "cb-1"


class ReductionError(ValueError):
    """Invalid matrices or options for a reduction; the message names the argument."""


@dataclass(frozen=True)
class CraigBamptonResult:
    """A Craig-Bampton reduced model and the basis that maps it back to the full model.

    Attributes
    ----------
    stiffness, mass : (n_b + n_modes, n_b + n_modes) dense reduced matrices [N/m, kg]
    boundary_dofs : (n_b,) full-model indices of the retained physical DOFs, in reduced order
    interior_dofs : (N - n_b,) full-model indices of the interior DOFs
    static_modes : (N - n_b, n_b) ``Psi``
    fixed_interface_modes : (N - n_b, n_modes) ``Phi``, mass-normalised on ``M_ii``
    fixed_interface_hz : (n_modes,) frequencies of ``Phi`` [Hz]
    from_cache : whether this result was read from the cache
    """

    stiffness: np.ndarray
    mass: np.ndarray
    boundary_dofs: np.ndarray
    interior_dofs: np.ndarray
    static_modes: np.ndarray
    fixed_interface_modes: np.ndarray
    fixed_interface_hz: np.ndarray
    from_cache: bool = False

    @property
    def n_full_dofs(self) -> int:
        return len(self.boundary_dofs) + len(self.interior_dofs)

    @property
    def n_reduced_dofs(self) -> int:
        return self.stiffness.shape[0]

    def basis_rows(self, full_dofs: np.ndarray | list[int]) -> np.ndarray:
        """Rows of ``T`` (``x = T q``) for the full-model DOFs ``full_dofs``: ``(len(full_dofs), n_r)``."""
        full_dofs = np.asarray(full_dofs, dtype=np.int64)
        n_b = len(self.boundary_dofs)
        rows = np.zeros((len(full_dofs), self.n_reduced_dofs))
        boundary_position = {int(dof): k for k, dof in enumerate(self.boundary_dofs)}
        interior_position = np.full(self.n_full_dofs, -1, dtype=np.int64)
        interior_position[self.interior_dofs] = np.arange(len(self.interior_dofs))
        for row, dof in enumerate(full_dofs):
            if int(dof) in boundary_position:
                rows[row, boundary_position[int(dof)]] = 1.0
            else:
                k = interior_position[dof]
                rows[row, :n_b], rows[row, n_b:] = self.static_modes[k], self.fixed_interface_modes[k]
        return rows

    def expand(self, reduced: np.ndarray) -> np.ndarray:
        """Full-model vectors ``T @ reduced``: ``(n_r, k)`` or ``(n_r,)`` -> ``(N, k)`` or ``(N,)``."""
        reduced = np.asarray(reduced, dtype=np.float64)
        n_b = len(self.boundary_dofs)
        boundary, modal = reduced[:n_b], reduced[n_b:]
        full = np.zeros((self.n_full_dofs,) + reduced.shape[1:])
        full[self.boundary_dofs] = boundary
        full[self.interior_dofs] = self.static_modes @ boundary + self.fixed_interface_modes @ modal
        return full


@dataclass(frozen=True)
class AccuracyResult:
    """Reduced versus full LNMs below ``max_hz`` (mode by mode, in ascending order).

    Attributes
    ----------
    full_hz, reduced_hz : (k,) frequencies [Hz]
    mac : (k,) modal assurance criterion of the expanded reduced shape against the full shape
    freq_error : (k,) ``|f_reduced - f_full| / f_full``
    max_hz : the band limit [Hz]
    """

    full_hz: np.ndarray
    reduced_hz: np.ndarray
    mac: np.ndarray
    freq_error: np.ndarray
    max_hz: float

    @property
    def mac_min(self) -> float:
        return float(self.mac.min())

    @property
    def freq_error_max(self) -> float:
        return float(self.freq_error.max())

    def summary(self) -> str:
        return (f"{len(self.full_hz)} modes in 0-{self.max_hz:g} Hz: MAC min {self.mac_min:.6f}, "
                f"frequency error max {100 * self.freq_error_max:.4f} %")


def factorize(matrix: scipy.sparse.spmatrix) -> scipy.sparse.linalg.LinearOperator:
    """Sparse LU of a symmetric matrix as a solve operator (SuperLU, symmetric-mode ordering)."""
    lu = scipy.sparse.linalg.splu(
        scipy.sparse.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    return scipy.sparse.linalg.LinearOperator(matrix.shape, matvec=lu.solve, matmat=lu.solve,
                                              dtype=np.float64)


def lowest_modes(
    stiffness: scipy.sparse.spmatrix, mass: scipy.sparse.spmatrix, n_modes: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``n_modes`` lowest modes of ``(K, M)`` by shift-invert Lanczos at ``sigma = 0``.

    ``K`` must be positive definite (constrained or suspended model). Returns ``omega (k,)`` [rad/s]
    ascending and mass-normalised ``shapes (N, k)``, each with its largest entry positive. The
    Lanczos start vector is seeded, so the same inputs give the same shapes (ARPACK's default
    random start made nearly coincident modes mix differently from run to run).
    """
    operator = factorize(stiffness)
    start = np.random.default_rng(0).standard_normal(stiffness.shape[0])
    eigenvalues, shapes = scipy.sparse.linalg.eigsh(
        stiffness, k=n_modes, M=mass, sigma=0.0, OPinv=operator, which="LM", v0=start
    )
    order = np.argsort(eigenvalues)
    eigenvalues, shapes = eigenvalues[order], shapes[:, order]
    shapes = shapes / np.sqrt(np.einsum("ij,ij->j", shapes, mass @ shapes))
    largest = shapes[np.abs(shapes).argmax(axis=0), np.arange(shapes.shape[1])]
    shapes = shapes * np.sign(largest)
    return np.sqrt(np.clip(eigenvalues, 0.0, None)), shapes


def _check_inputs(stiffness, mass, boundary_dofs, n_modes) -> tuple:
    stiffness = scipy.sparse.csc_matrix(stiffness, dtype=np.float64)
    mass = scipy.sparse.csc_matrix(mass, dtype=np.float64)
    n = stiffness.shape[0]
    if stiffness.shape != (n, n) or mass.shape != (n, n):
        raise ReductionError(
            f"stiffness and mass must be square and of equal size, got {stiffness.shape} and {mass.shape}"
        )
    boundary = np.asarray(boundary_dofs, dtype=np.int64)
    if boundary.ndim != 1 or len(boundary) == 0:
        raise ReductionError("boundary_dofs must be a non-empty 1-D list of DOF indices")
    if len(np.unique(boundary)) != len(boundary) or boundary.min() < 0 or boundary.max() >= n:
        raise ReductionError(f"boundary_dofs must be distinct indices in 0..{n - 1}")
    if not 1 <= n_modes < n - len(boundary) - 1:
        raise ReductionError(
            f"n_modes must be between 1 and {n - len(boundary) - 2} (interior DOFs - 2), got {n_modes}"
        )
    return stiffness, mass, boundary


def _hash(stiffness, mass, boundary, *extra) -> str:
    digest = hashlib.sha256(_CACHE_VERSION.encode())
    for matrix in (stiffness, mass):
        matrix = matrix.copy()
        matrix.sort_indices()
        for array in (matrix.indptr, matrix.indices, matrix.data):
            digest.update(np.ascontiguousarray(array).tobytes())
    digest.update(boundary.tobytes())
    digest.update(repr(extra).encode())
    return digest.hexdigest()[:24]


def craig_bampton(
    stiffness: scipy.sparse.spmatrix,
    mass: scipy.sparse.spmatrix,
    boundary_dofs: np.ndarray | list[int],
    *,
    n_modes: int = 500,
    cache_dir: str | Path | None = None,
) -> CraigBamptonResult:
    """Reduce ``(K, M)`` (N x N, sparse, ``K_ii`` positive definite) keeping ``boundary_dofs``
    and ``n_modes`` fixed-interface modes; see the module docstring.

    With ``cache_dir`` the result is stored there (``cb-<hash>.npz``) and read back on the next
    call with identical inputs (``from_cache`` is then ``True``).
    """
    stiffness, mass, boundary = _check_inputs(stiffness, mass, boundary_dofs, n_modes)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"cb-{_hash(stiffness, mass, boundary, n_modes)}.npz"
        if path.is_file():
            with np.load(path) as stored:
                return CraigBamptonResult(**{k: stored[k] for k in stored.files}, from_cache=True)
    interior = np.setdiff1d(np.arange(stiffness.shape[0]), boundary)
    k_ii = stiffness[interior][:, interior].tocsc()
    k_ib = stiffness[interior][:, boundary].toarray()
    m_ii = mass[interior][:, interior].tocsc()
    m_ib = mass[interior][:, boundary].toarray()
    k_bb = stiffness[boundary][:, boundary].toarray()
    m_bb = mass[boundary][:, boundary].toarray()
    static = -factorize(k_ii).matmat(k_ib)
    omega, modes = lowest_modes(k_ii, m_ii, n_modes)
    n_b = len(boundary)
    m_psi = m_ii @ static
    reduced_k = np.zeros((n_b + n_modes, n_b + n_modes))
    reduced_k[:n_b, :n_b] = k_bb + k_ib.T @ static
    reduced_k[n_b:, n_b:] = np.diag(omega**2)
    reduced_m = np.zeros_like(reduced_k)
    reduced_m[:n_b, :n_b] = m_bb + m_ib.T @ static + static.T @ m_ib + static.T @ m_psi
    coupling = (m_ib + m_psi).T @ modes
    reduced_m[:n_b, n_b:] = coupling
    reduced_m[n_b:, :n_b] = coupling.T
    reduced_m[n_b:, n_b:] = modes.T @ (m_ii @ modes)
    result = CraigBamptonResult(
        stiffness=0.5 * (reduced_k + reduced_k.T),
        mass=0.5 * (reduced_m + reduced_m.T),
        boundary_dofs=boundary,
        interior_dofs=interior,
        static_modes=static,
        fixed_interface_modes=modes,
        fixed_interface_hz=omega / (2 * np.pi),
    )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(result, k) for k in (
            "stiffness", "mass", "boundary_dofs", "interior_dofs", "static_modes",
            "fixed_interface_modes", "fixed_interface_hz")}
        temporary = path.with_suffix(".tmp.npz")
        np.savez(temporary, **arrays)
        temporary.replace(path)
    return result


def full_modes_below(
    stiffness: scipy.sparse.spmatrix, mass: scipy.sparse.spmatrix, max_hz: float, *, start: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """All modes of the full model below ``max_hz`` [Hz]: ``(freq_hz (k,), shapes (N, k))``."""
    count = start
    while True:
        count = min(count, stiffness.shape[0] - 2)
        omega, shapes = lowest_modes(stiffness, mass, count)
        freq = omega / (2 * np.pi)
        if freq[-1] > max_hz or count == stiffness.shape[0] - 2:
            keep = freq <= max_hz
            return freq[keep], shapes[:, keep]
        count *= 2


def mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise modal assurance criterion ``(a_k' b_k)^2 / (|a_k|^2 |b_k|^2)`` of ``(N, k)`` arrays."""
    return np.einsum("ij,ij->j", a, b) ** 2 / (np.einsum("ij,ij->j", a, a) * np.einsum("ij,ij->j", b, b))


def check_accuracy(
    result: CraigBamptonResult,
    stiffness: scipy.sparse.spmatrix,
    mass: scipy.sparse.spmatrix,
    *,
    max_hz: float = 100.0,
    cache_dir: str | Path | None = None,
) -> AccuracyResult:
    """Compare the reduced LNMs, expanded with ``T``, to the full LNMs below ``max_hz`` [Hz].

    Cached like :func:`craig_bampton` (``acc-<hash>.json``) when ``cache_dir`` is given.
    """
    stiffness = scipy.sparse.csc_matrix(stiffness, dtype=np.float64)
    mass = scipy.sparse.csc_matrix(mass, dtype=np.float64)
    path = None
    if cache_dir is not None:
        key = _hash(stiffness, mass, result.boundary_dofs, result.n_reduced_dofs, max_hz)
        path = Path(cache_dir) / f"acc-{key}.json"
        if path.is_file():
            stored = json.loads(path.read_text())
            return AccuracyResult(**{k: np.asarray(v) for k, v in stored.items() if k != "max_hz"},
                                  max_hz=stored["max_hz"])
    full_hz, full_shapes = full_modes_below(stiffness, mass, max_hz)
    eigenvalues, reduced_shapes = scipy.linalg.eigh(result.stiffness, result.mass)
    reduced_hz = np.sqrt(np.clip(eigenvalues, 0.0, None)) / (2 * np.pi)
    k = len(full_hz)
    expanded = result.expand(reduced_shapes[:, :k])
    accuracy = AccuracyResult(
        full_hz=full_hz,
        reduced_hz=reduced_hz[:k],
        mac=mac(expanded, full_shapes),
        freq_error=np.abs(reduced_hz[:k] - full_hz) / full_hz,
        max_hz=float(max_hz),
    )
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({
            "full_hz": accuracy.full_hz.tolist(), "reduced_hz": accuracy.reduced_hz.tolist(),
            "mac": accuracy.mac.tolist(), "freq_error": accuracy.freq_error.tolist(),
            "max_hz": accuracy.max_hz}))
    return accuracy


def read_sparse_matrix(path: str | Path) -> scipy.sparse.csc_matrix:
    """A user's full-model matrix: Matrix Market ``.mtx`` or ``.npz`` (``scipy.sparse.save_npz``
    or one dense array). Raises :class:`ReductionError` naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ReductionError(f"matrix file not found: {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".mtx":
            return scipy.sparse.csc_matrix(scipy.io.mmread(str(path)), dtype=np.float64)
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as archive:
                if {"format", "shape", "data"} <= set(archive.files):
                    return scipy.sparse.load_npz(path).tocsc().astype(np.float64)
                if len(archive.files) == 1:
                    return scipy.sparse.csc_matrix(archive[archive.files[0]], dtype=np.float64)
                raise ReductionError(
                    f"{path} must hold one dense array or a scipy.sparse matrix, found {archive.files}"
                )
    except ReductionError:
        raise
    except Exception as err:  # corrupt files surface as many exception types
        raise ReductionError(f"could not read matrix file {path}: {err}") from None
    raise ReductionError(f"unsupported matrix file type '{suffix}' ({path}); use .mtx or .npz")

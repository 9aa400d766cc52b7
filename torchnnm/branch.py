"""Branch storage written point by point: ``branch.csv`` (one row per NNM) and ``branch.npz``.

Every accepted point is appended to the CSV and flushed to disk, then the npz is replaced
atomically, before the next step starts. A run killed at any moment therefore leaves valid files:
the CSV holds every converged point (a kill can at most leave its last line half-written) and the
npz every point but possibly the last CSV row. ``read_branch`` loads the points both hold;
``truncate_csv`` cuts the CSV to exactly those before a branch is continued, and ``resume_state``
rebuilds the continuation state of the last of them. The continuation being deterministic, a row
cut there is recomputed bit for bit, so a resumed branch neither loses nor repeats a point.
"""
from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .continuation import BranchPoint, ContinuationState, StepSizeConfig
from .continuation.controller import branch_curvature
from .continuation.step_size import next_step_size
from .newton import UnknownScaling

NPZ_KEYS = ("z0", "period", "energy", "freq_hz", "arclength", "tangent", "scaling")
"""Arrays every ``branch.npz`` holds (``scaling`` last)."""
NPZ_SCALARS = ("point", "harmonic", "residual", "newton_iters", "step_size", "rhs_evals", "rejected_steps")
"""Per-point CSV values the npz also keeps, so that a lost or damaged CSV can be rebuilt from it
(:mod:`torchnnm.repair`); stores written before they were kept lack them."""
_POINT_FIELD = {"point": "index", "rhs_evals": "n_rhs_evals"}

CSV_COLUMNS = (
    "point",
    "energy",
    "freq_hz",
    "period",
    "residual",
    "newton_iters",
    "step_size",
    "arclength",
    "harmonic",
    "rhs_evals",
    "rejected_steps",
)


@dataclass(frozen=True)
class Branch:
    """A stored branch as arrays, one entry per point.

    z0 : (points, 2n) initial states [m, m/s];  period, energy, freq_hz, arclength : (points,)
    tangent : (points, 2n + 1) scaled unit tangents;  scaling : (2n + 1,) scale of ``(z0, T)``
    table : the CSV columns as float arrays;  meta : run description (model, mode, stop reason)
    """

    z0: np.ndarray
    period: np.ndarray
    energy: np.ndarray
    freq_hz: np.ndarray
    arclength: np.ndarray
    tangent: np.ndarray
    scaling: np.ndarray
    table: dict[str, np.ndarray]
    meta: dict[str, Any]

    def __len__(self) -> int:
        return len(self.period)


class BranchWriter:
    """Appends points to ``DIR/branch.csv`` and rewrites ``DIR/branch.npz`` after each point.

    Parameters
    ----------
    directory : output folder (created)
    scaling : (2n + 1,) scale of the unknowns, stored for resuming
    meta : JSON-serialisable description stored in ``DIR/run.json``
    extra_columns : names of additional per-point CSV columns (e.g. stability), in order
    append : continue an existing branch instead of starting a new one; its points (after
        :func:`truncate_csv`) are then in ``stored``
    """

    def __init__(
        self,
        directory: str | Path,
        *,
        scaling: np.ndarray,
        meta: Mapping[str, Any],
        extra_columns: Sequence[str] = (),
        append: bool = False,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.columns = CSV_COLUMNS + tuple(extra_columns)
        self.scaling = np.asarray(scaling, dtype=np.float64)
        self.meta = dict(meta)
        self._arrays: dict[str, list[np.ndarray]] = {k: [] for k in NPZ_KEYS[:-1] + NPZ_SCALARS}
        csv_path = self.directory / "branch.csv"
        self.stored: Branch | None = None
        if append:
            self.stored = truncate_csv(self.directory)
            # The stored header decides the columns, so old and new rows always line up.
            self.columns = tuple(_complete_rows(csv_path)[0]) or self.columns
            for key in NPZ_KEYS[:-1]:
                self._arrays[key] = list(getattr(self.stored, key))
            for key in NPZ_SCALARS:
                self._arrays[key] = list(self.stored.table[key]) if key in self.stored.table else []
            self._csv = csv_path.open("a", newline="")
            self._writer = csv.writer(self._csv)
        else:
            self._csv = csv_path.open("w", newline="")
            self._writer = csv.writer(self._csv)
            self._writer.writerow(self.columns)
            self._flush()
        self.write_meta()

    def append(self, point: BranchPoint, extra: Mapping[str, Any] | None = None) -> None:
        """Store one converged point (CSV row flushed to disk, npz replaced atomically)."""
        extra = dict(extra or {})
        row = [
            point.index,
            repr(point.energy),
            repr(point.freq_hz),
            repr(point.period),
            f"{point.residual:.6e}",
            point.newton_iters,
            repr(point.step_size),
            repr(point.arclength),
            point.harmonic,
            point.n_rhs_evals,
            point.rejected_steps,
        ] + [extra.get(name, "") for name in self.columns[len(CSV_COLUMNS):]]
        self._writer.writerow(row)
        self._flush()
        self._arrays["z0"].append(point.z0.detach().numpy().copy())
        self._arrays["period"].append(np.float64(point.period))
        self._arrays["energy"].append(np.float64(point.energy))
        self._arrays["freq_hz"].append(np.float64(point.freq_hz))
        self._arrays["arclength"].append(np.float64(point.arclength))
        self._arrays["tangent"].append(point.tangent.detach().numpy().copy())
        for key in NPZ_SCALARS:
            self._arrays[key].append(np.float64(getattr(point, _POINT_FIELD.get(key, key))))
        self._write_npz()

    def write_meta(self, **updates: Any) -> None:
        """Update and atomically rewrite ``run.json`` (e.g. with the stop reason)."""
        self.meta.update(updates)
        _atomic_write_bytes(self.directory / "run.json", json.dumps(self.meta, indent=2).encode())

    def close(self) -> None:
        self._csv.close()

    def __enter__(self) -> BranchWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _flush(self) -> None:
        self._csv.flush()
        os.fsync(self._csv.fileno())

    def _write_npz(self) -> None:
        arrays = {key: np.asarray(values) for key, values in self._arrays.items()}
        # A store from before the per-point scalars were kept has them only in its CSV.
        arrays = {key: value for key, value in arrays.items() if len(value) == len(arrays["period"])}
        arrays["scaling"] = self.scaling
        temporary = self.directory / "branch.npz.tmp"
        with temporary.open("wb") as handle:
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, self.directory / "branch.npz")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_bytes(data)
    os.replace(temporary, path)


def _complete_rows(csv_path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and the complete rows of a branch CSV (a last line without its newline is dropped)."""
    with csv_path.open(newline="") as handle:
        text = handle.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(text.splitlines(keepends=True)))
    if not rows:
        return [], []
    header = rows[0]
    return header, [r for r in rows[1:] if len(r) == len(header)]


def read_branch(directory: str | Path) -> Branch:
    """Load ``branch.csv``, ``branch.npz`` and ``run.json`` from ``directory``.

    A half-written last CSV line is ignored; if a run was killed between writing the CSV row and
    the npz, the table is cut to the rows both files hold.
    """
    directory = Path(directory)
    csv_path = directory / "branch.csv"
    if not csv_path.is_file():
        raise FileNotFoundError(f"{csv_path}: no branch.csv in this folder")
    header, body = _complete_rows(csv_path)
    table = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        try:
            table[name] = np.array([float(v) if v != "" else np.nan for v in values])
        except ValueError:
            table[name] = np.array(values, dtype=object)
    npz_path = directory / "branch.npz"
    if npz_path.is_file():
        with np.load(npz_path) as archive:
            arrays = {key: archive[key] for key in archive.files}
    else:
        arrays = {}
    count = len(body)
    size = arrays["z0"].shape[1] if "z0" in arrays and arrays["z0"].ndim == 2 else 0
    if "period" in arrays:
        count = min(count, len(arrays["period"]))
    table = {key: value[:count] for key, value in table.items()}

    def cut(key: str, shape: tuple[int, ...]) -> np.ndarray:
        return arrays[key][:count] if key in arrays else np.zeros(shape)

    meta_path = directory / "run.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return Branch(
        z0=cut("z0", (0, size)),
        period=cut("period", (0,)),
        energy=cut("energy", (0,)),
        freq_hz=cut("freq_hz", (0,)),
        arclength=cut("arclength", (0,)),
        tangent=cut("tangent", (0, size + 1)),
        scaling=arrays.get("scaling", np.zeros(size + 1)),
        table=table,
        meta=meta,
    )


NUMERIC_COLUMNS = ("point", "energy", "freq_hz", "period")


def store_problems(directory: str | Path) -> list[str]:
    """What is damaged in the branch store of ``directory`` (empty when it can be resumed).

    Checked: ``branch.csv`` with its header and numbers in the core columns, ``branch.npz`` with
    every array, ``run.json`` readable, and both files holding the same points (a run killed
    between the CSV row and the npz leaves one row more in the CSV: that is repaired, not damage).
    """
    directory = Path(directory)
    csv_path, npz_path, meta_path = directory / "branch.csv", directory / "branch.npz", directory / "run.json"
    problems: list[str] = []
    rows = None
    if not csv_path.is_file():
        problems.append("branch.csv is missing")
    else:
        try:
            header, body = _complete_rows(csv_path)
        except (OSError, UnicodeDecodeError, csv.Error) as err:
            problems.append(f"branch.csv cannot be read ({err})")
        else:
            missing = [c for c in NUMERIC_COLUMNS if c not in header]
            if missing:
                problems.append(f"branch.csv has no header with the columns {list(NUMERIC_COLUMNS)} (missing {missing})")
            else:
                rows = len(body)
                for number, row in enumerate(body, start=2):
                    bad = [c for c in NUMERIC_COLUMNS if not _is_number(row[header.index(c)])]
                    if bad:
                        problems.append(f"branch.csv line {number}: column {bad[0]!r} is not a number "
                                        f"({row[header.index(bad[0])]!r})")
                        break
    points = None
    if not npz_path.is_file():
        problems.append("branch.npz is missing")
    else:
        try:
            with np.load(npz_path) as archive:
                absent = [k for k in NPZ_KEYS if k not in archive.files]
                points = len(archive["period"]) if "period" in archive.files else None
        except (OSError, ValueError, EOFError) as err:
            problems.append(f"branch.npz cannot be read ({err})")
        else:
            if absent:
                problems.append(f"branch.npz lacks {absent}")
    if rows is not None and points is not None and not 0 <= rows - points <= 1:
        problems.append(f"branch.csv holds {rows} points and branch.npz {points}")
    if meta_path.is_file():
        try:
            json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            problems.append(f"run.json cannot be read ({err})")
    return problems


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def truncate_csv(directory: str | Path) -> Branch:
    """Rewrite ``branch.csv`` to exactly the points :func:`read_branch` accepts, and return them.

    Removes what a killed run may have left: a half-written last line, or a last row whose npz
    entry was not written yet. Appending after this never duplicates a point.
    """
    directory = Path(directory)
    branch = read_branch(directory)
    csv_path = directory / "branch.csv"
    header, body = _complete_rows(csv_path)
    temporary = csv_path.with_name(csv_path.name + ".tmp")
    with temporary.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(body[: len(branch)])
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, csv_path)
    return branch


def stored_point(branch: Branch, index: int, *, monodromy: torch.Tensor) -> BranchPoint:
    """Point ``index`` of a stored branch as a :class:`BranchPoint`.

    The monodromy ``(2n, 2n)`` is not stored per point (it would dominate the files of large
    models); the caller recomputes it from ``z0`` and ``period``. The residual comes from the
    CSV (6 significant digits); every quantity the continuation uses is stored exactly.
    """
    table = branch.table
    return BranchPoint(
        index=int(table["point"][index]),
        z0=torch.as_tensor(branch.z0[index], dtype=torch.float64),
        period=float(branch.period[index]),
        energy=float(branch.energy[index]),
        freq_hz=float(branch.freq_hz[index]),
        harmonic=int(table["harmonic"][index]),
        residual=float(table["residual"][index]),
        newton_iters=int(table["newton_iters"][index]),
        step_size=float(table["step_size"][index]),
        arclength=float(branch.arclength[index]),
        tangent=torch.as_tensor(branch.tangent[index], dtype=torch.float64),
        monodromy=monodromy,
        n_rhs_evals=int(table["rhs_evals"][index]),
        rejected_steps=int(table["rejected_steps"][index]),
    )


def resume_state(branch: Branch, step: StepSizeConfig, *, monodromy: torch.Tensor) -> ContinuationState:
    """Continuation state after the last stored point, as the uninterrupted run would hold it.

    The next step size follows the same rule as the controller: ``step.ds`` after the first
    point, else :func:`~torchnnm.continuation.step_size.next_step_size` of the last accepted step.
    ``monodromy`` ``(2n, 2n)`` belongs to the last point (see :func:`stored_point`).
    """
    if len(branch) == 0:
        raise ValueError("cannot resume a branch without stored points")
    point = stored_point(branch, len(branch) - 1, monodromy=monodromy)
    ds = step.ds if point.index == 0 else next_step_size(point.step_size, point.newton_iters, step)
    size = branch.z0.shape[1]
    scaling = torch.as_tensor(branch.scaling, dtype=torch.float64)
    curvature = None
    if point.index > 0:  # the controller's, from the last step's end tangents and arclength
        before = torch.as_tensor(branch.tangent[-2], dtype=torch.float64)
        curvature = branch_curvature(before, point.tangent, float(branch.arclength[-1] - branch.arclength[-2]))
    return ContinuationState(point, ds, UnknownScaling(scaling[:size], float(scaling[size])), curvature=curvature)

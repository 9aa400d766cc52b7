"""Rebuild a damaged branch store from whichever of its files is intact.

A store is ``branch.csv`` (one row per point), ``branch.npz`` (the orbits' states and tangents, and
since the repair exists the CSV's per-point values) and ``run.json`` (settings and the model's
fingerprint). :func:`~torchnnm.branch.store_problems` says what is damaged; :func:`repair_store`
keeps every point that can be trusted:

- the rows of the CSV up to its first damaged one, where the npz holds their orbit;
- beyond them, the npz's points, with their CSV rows rebuilt from the npz (stability columns
  left empty: they are recomputed where needed) when the npz keeps the per-point values; an older
  npz without them is cut to the trusted rows, and ``--resume`` recomputes the rest bit for bit.

The orbits cannot be rebuilt from the CSV (it holds no states), and the fingerprint that guards a
resume cannot be rebuilt at all: a store whose npz or run.json is lost is reported as
unrepairable. Nothing is removed: the damaged files are copied into ``damaged-<UTC time>/`` inside
the store before any change.
"""
from __future__ import annotations

import csv
import enum
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .branch import CSV_COLUMNS, NPZ_KEYS, NPZ_SCALARS, NUMERIC_COLUMNS, _complete_rows, _is_number, store_problems


class RepairOutcome(str, enum.Enum):
    NOTHING_TO_REPAIR = "nothing to repair"
    REPAIRED = "repaired"
    UNREPAIRABLE = "unrepairable"


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair_store` found and did.

    problems : what was damaged (:func:`~torchnnm.branch.store_problems`)
    kept : points in the repaired store; rebuilt : CSV rows rebuilt from the npz; dropped : npz points
        cut because neither file held their CSV values
    backup : the folder holding copies of the damaged files (``None`` when nothing was changed)
    message : one paragraph for the user
    """

    outcome: RepairOutcome
    problems: list[str]
    kept: int = 0
    rebuilt: int = 0
    dropped: int = 0
    backup: Path | None = None
    message: str = ""


def _trusted_rows(csv_path: Path) -> tuple[list[str], list[list[str]]]:
    """The CSV's header and its rows up to the first incomplete or non-numeric one (none if unreadable)."""
    try:
        header, body = _complete_rows(csv_path)
    except (OSError, UnicodeDecodeError, csv.Error):
        return [], []
    if any(column not in header for column in NUMERIC_COLUMNS):
        return [], []
    columns = [header.index(c) for c in NUMERIC_COLUMNS]
    trusted = []
    for row in body:
        if not all(_is_number(row[i]) for i in columns):
            break
        trusted.append(row)
    return header, trusted


def _read_npz(npz_path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(npz_path) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, EOFError):
        return None
    return arrays if all(key in arrays for key in NPZ_KEYS) else None


def _row_from_npz(header: list[str], arrays: dict[str, np.ndarray], index: int) -> list[str]:
    values = {key: arrays[key][index] for key in ("energy", "freq_hz", "period", "arclength")}
    values.update({key: arrays[key][index] for key in NPZ_SCALARS})
    integers = {"point", "harmonic", "newton_iters", "rhs_evals", "rejected_steps"}
    out = []
    for name in header:
        if name not in values:
            out.append("")
        elif name in integers:
            out.append(str(int(values[name])))
        elif name == "residual":
            out.append(f"{float(values[name]):.6e}")
        else:
            out.append(repr(float(values[name])))
    return out


def repair_store(directory: str | Path, *, header_columns: tuple[str, ...] = ()) -> RepairResult:
    """Repair the branch store in ``directory`` (module docstring).

    header_columns : the CSV header to write when the CSV's own is lost (default: the core columns)
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: not a folder")
    if not any((directory / name).is_file() for name in ("branch.csv", "branch.npz", "run.json")):
        raise FileNotFoundError(f"{directory}: holds no branch store (no branch.csv, branch.npz or run.json)")
    problems = store_problems(directory)
    if not problems:
        return RepairResult(RepairOutcome.NOTHING_TO_REPAIR, [], message=f"{directory}: the store is intact")
    csv_path, npz_path, meta_path = directory / "branch.csv", directory / "branch.npz", directory / "run.json"
    arrays = _read_npz(npz_path) if npz_path.is_file() else None
    meta = None
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            meta = None
    if arrays is None or meta is None:
        lost = "branch.npz (the orbits' states)" if arrays is None else "run.json (the model's fingerprint)"
        return RepairResult(RepairOutcome.UNREPAIRABLE, problems, message=(
            f"{directory}: cannot be repaired: {lost} is lost or damaged and cannot be rebuilt from the other "
            f"files. Nothing was changed; branch.csv stays readable. To compute the branch again, pass "
            f"--overwrite without --resume (or use another --out)"))
    header, trusted = _trusted_rows(csv_path) if csv_path.is_file() else ([], [])
    header = header or list(header_columns or CSV_COLUMNS)
    points = len(arrays["period"])
    keep_csv = min(len(trusted), points)
    has_scalars = all(key in arrays and len(arrays[key]) == points for key in NPZ_SCALARS)
    total = points if has_scalars else keep_csv
    backup = directory / time.strftime("damaged-%Y%m%d-%H%M%S", time.gmtime())
    backup.mkdir()
    for path in (csv_path, npz_path, meta_path):
        if path.is_file():
            shutil.copy2(path, backup / path.name)
    rows = trusted[:keep_csv] + [_row_from_npz(header, arrays, i) for i in range(keep_csv, total)]
    temporary = csv_path.with_name("branch.csv.tmp")
    with temporary.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, csv_path)
    if total < points:
        cut = {key: (value if key == "scaling" else value[:total]) for key, value in arrays.items()}
        temporary = npz_path.with_name("branch.npz.tmp")
        with temporary.open("wb") as handle:
            np.savez(handle, **cut)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, npz_path)
    meta.setdefault("repairs", []).append({"at_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                           "problems": problems, "kept": total, "rebuilt_rows": total - keep_csv,
                                           "dropped": points - total, "backup": backup.name})
    if total < points:
        meta["complete"] = False
    temporary = meta_path.with_name("run.json.tmp")
    temporary.write_text(json.dumps(meta, indent=2))
    os.replace(temporary, meta_path)
    left = store_problems(directory)
    if left:  # a damage this repair does not know; the backup holds the originals
        return RepairResult(RepairOutcome.UNREPAIRABLE, problems, backup=backup, message=(
            f"{directory}: repair left problems: {'; '.join(left)}; the original files are in {backup}"))
    message = (f"{directory}: repaired ({'; '.join(problems)}): {total} points kept"
               + (f", {total - keep_csv} CSV rows rebuilt from branch.npz" if total > keep_csv else "")
               + (f", {points - total} points cut that only branch.npz held without their CSV values (--resume "
                  "recomputes them)" if points > total else "")
               + f"; the damaged files are kept in {backup}. Continue with the same command and --resume")
    return RepairResult(RepairOutcome.REPAIRED, problems, total, total - keep_csv, points - total, backup, message)

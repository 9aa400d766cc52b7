"""Compare two runs: overlay their frequency-energy plots, tabulate frequency differences.

A run is either a batch folder (with ``index.csv``, see :mod:`torchnnm.batch`) or a single branch
folder (with ``branch.csv``). Branches are matched by name, else by the model and mode stored in
their ``run.json``; two single branches match each other. A pair computed from different models
(their fingerprints, :mod:`torchnnm.fingerprint`) is said so.

Frequencies between stored points are interpolated by a monotone cubic (PCHIP) in ``log(energy)``.
The difference of a pair is taken at every stored point of either branch inside the common energy
range, each branch exact at its own points and interpolated at the other's, so swapping A and B
gives the same figure. The interpolation error is estimated by the largest gap between PCHIP and
the not-a-knot cubic spline at those energies (two interpolants of the same order whose errors
differ: their gap is of the size of the error): a difference below that bound is not resolved by
the stored points.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.interpolate

from .batch import read_index
from .branch import Branch, read_branch
from .fingerprint import fingerprint_changes
from .plotting import FepCurve, plot_comparison


@dataclass(frozen=True)
class BranchDifference:
    """Frequencies of one matched branch at common energies.

    energy : (k,) [J];  freq_a_hz, freq_b_hz : (k,) [Hz];  max_relative : max |f_b - f_a| / f_a
    over every stored point of either branch inside the common energy range (``nan`` when the
    ranges do not overlap);  interpolation_bound : bound of the interpolation's share of it [-]
    model_changes : what differs between the models of A and B (empty: the same model, or unknown)
    """

    name: str
    energy: np.ndarray
    freq_a_hz: np.ndarray
    freq_b_hz: np.ndarray
    max_relative: float
    interpolation_bound: float = float("nan")
    model_changes: tuple[str, ...] = ()

    @property
    def resolved(self) -> bool:
        """Whether the difference exceeds what interpolating the stored points could make of it."""
        return bool(self.max_relative > self.interpolation_bound)

    @property
    def difference_hz(self) -> np.ndarray:
        return self.freq_b_hz - self.freq_a_hz


@dataclass(frozen=True)
class ComparisonResult:
    """Matched branches and the names found in only one run."""

    differences: tuple[BranchDifference, ...]
    only_a: tuple[str, ...]
    only_b: tuple[str, ...]

    def table(self) -> str:
        """Plain-text table of the frequency differences (one block per branch)."""
        lines = []
        for diff in self.differences:
            verdict = "" if diff.max_relative != diff.max_relative else (
                f" (interpolation error <= {diff.interpolation_bound:.1e}"
                + ("" if diff.resolved else ": not resolved, the branches agree to within it") + ")")
            lines.append(f"{diff.name}: max |f_B - f_A| / f_A = {diff.max_relative:.3e}{verdict}")
            if diff.model_changes:
                lines.append(f"  note: A and B were computed from different models ({', '.join(diff.model_changes)})")
            if not diff.energy.size:
                lines.append("  (no common energy range)")
                continue
            lines.append(f"  {'energy [J]':>12}  {'f_A [Hz]':>14}  {'f_B [Hz]':>14}  {'f_B - f_A [Hz]':>15}  {'rel':>10}")
            for e, fa, fb in zip(diff.energy, diff.freq_a_hz, diff.freq_b_hz):
                lines.append(f"  {e:12.5g}  {fa:14.9g}  {fb:14.9g}  {fb - fa:15.6e}  {(fb - fa) / fa:10.3e}")
        for name in self.only_a:
            lines.append(f"{name}: only in run A")
        for name in self.only_b:
            lines.append(f"{name}: only in run B")
        return "\n".join(lines)


def load_run(path: str | Path) -> dict[str, Branch]:
    """Branches of a run folder (by name) or of a single branch folder (one entry)."""
    path = Path(path)
    if (path / "branch.csv").is_file():
        return {path.name: read_branch(path)}
    if (path / "index.csv").is_file():
        branches = {}
        for row in read_index(path):
            directory = path / row["directory"]
            if (directory / "branch.csv").is_file():
                branches[row["branch"]] = read_branch(directory)
        return branches
    raise FileNotFoundError(f"{path}: neither a run folder (index.csv) nor a branch folder (branch.csv)")


def frequency_at(branch: Branch, energy: np.ndarray, *,
                 method: Literal["pchip", "spline", "linear"] = "pchip") -> np.ndarray:
    """Frequency [Hz] at ``energy`` [J], interpolated in ``log(energy)`` by ``method``: ``"pchip"``,
    ``"spline"`` (not-a-knot cubic) or ``"linear"`` (the cubic ones need 4 points, else linear).

    Uses the points in the order of increasing energy; ``nan`` outside the stored range.
    """
    order = np.argsort(branch.energy, kind="stable")
    log_energy, freq = np.log(branch.energy[order]), branch.freq_hz[order]
    keep = np.concatenate([[True], np.diff(log_energy) > 0])  # PCHIP needs increasing abscissae
    log_energy, freq = log_energy[keep], freq[keep]
    query = np.log(np.asarray(energy, dtype=float))
    if method == "linear" or log_energy.size < 4:
        return np.interp(query, log_energy, freq, left=np.nan, right=np.nan)
    interpolant = (scipy.interpolate.PchipInterpolator(log_energy, freq, extrapolate=False) if method == "pchip"
                   else scipy.interpolate.CubicSpline(log_energy, freq, extrapolate=False))
    values = interpolant(query)
    return np.where((query >= log_energy[0]) & (query <= log_energy[-1]), values, np.nan)


def compare_branches(name: str, a: Branch, b: Branch, *, n_energies: int = 8) -> BranchDifference:
    """Frequencies of ``a`` and ``b`` at ``n_energies`` log-spaced energies of their common range,
    and the largest difference at the stored points (module docstring)."""
    changes = tuple(fingerprint_changes(a.meta.get("fingerprint", {}), b.meta.get("fingerprint", {})))
    if not (len(a) and len(b)) or max(a.energy.min(), b.energy.min()) > min(a.energy.max(), b.energy.max()):
        empty = np.zeros(0)
        return BranchDifference(name, empty, empty, empty, float("nan"), float("nan"), changes)
    low, high = max(a.energy.min(), b.energy.min()), min(a.energy.max(), b.energy.max())
    energy = np.geomspace(low, high, n_energies) if high > low else np.array([low])
    relative, bound = [], []
    for own, other in ((a, b), (b, a)):
        inside = (own.energy >= low) & (own.energy <= high)
        cubic = frequency_at(other, own.energy[inside])
        spline = frequency_at(other, own.energy[inside], method="spline")
        relative.append(np.abs(cubic - own.freq_hz[inside]) / own.freq_hz[inside])
        bound.append(np.abs(cubic - spline) / own.freq_hz[inside])
    relative, bound = np.concatenate(relative), np.concatenate(bound)
    return BranchDifference(name, energy, frequency_at(a, energy), frequency_at(b, energy),
                            float(np.nanmax(relative)) if relative.size else float("nan"),
                            float(np.nanmax(bound)) if bound.size else float("nan"), changes)


def _match(branches_a: dict[str, Branch], branches_b: dict[str, Branch]) -> list[tuple[str, str]]:
    """Pairs of names: equal names, else the same stored model and mode."""
    pairs = [(name, name) for name in branches_a if name in branches_b]
    if pairs:
        return pairs

    def key(branch: Branch) -> tuple:
        return branch.meta.get("model"), branch.meta.get("mode")

    by_key = {key(b): name for name, b in branches_b.items() if key(b) != (None, None)}
    return [(name, by_key[key(a)]) for name, a in branches_a.items() if key(a) in by_key]


def compare_runs(
    run_a: str | Path, run_b: str | Path, *, n_energies: int = 8, plot: str | Path | None = None
) -> ComparisonResult:
    """Match the branches of two runs, compare them, and optionally overlay their FEPs in ``plot``."""
    branches_a, branches_b = load_run(run_a), load_run(run_b)
    if len(branches_a) == 1 and len(branches_b) == 1:
        pairs = [(next(iter(branches_a)), next(iter(branches_b)))]
    else:
        pairs = _match(branches_a, branches_b)
    result = ComparisonResult(
        tuple(compare_branches(name_a if name_a == name_b else f"{name_a} ~ {name_b}", branches_a[name_a],
                               branches_b[name_b], n_energies=n_energies) for name_a, name_b in pairs),
        tuple(name for name in branches_a if name not in {a for a, _ in pairs}),
        tuple(name for name in branches_b if name not in {b for _, b in pairs}),
    )
    if plot is not None:
        plot_comparison([(FepCurve(f"A: {a}", branches_a[a].energy, branches_a[a].freq_hz),
                          FepCurve(f"B: {b}", branches_b[b].energy, branches_b[b].freq_hz), diff)
                         for (a, b), diff in zip(pairs, result.differences)],
                        plot, title=f"A = {Path(run_a).name}, B = {Path(run_b).name}")
    return result

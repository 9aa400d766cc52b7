"""Compare two runs: overlay their frequency-energy plots, tabulate frequency differences.

A run is either a batch folder (with ``index.csv``, see :mod:`torchnnm.batch`) or a single branch
folder (with ``branch.csv``). Branches are matched by name; two single branches match each other.
At matching energies the frequencies are interpolated linearly in ``log(energy)`` along each
branch, over the energy range both branches cover.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .batch import read_index
from .branch import Branch, read_branch
from .plotting import FepCurve, plot_fep


@dataclass(frozen=True)
class BranchDifference:
    """Frequencies of one matched branch at common energies.

    energy : (k,) [J];  freq_a_hz, freq_b_hz : (k,) [Hz];  max_relative : max |f_b - f_a| / f_a
    over every point of A inside the common energy range (``nan`` when the ranges do not overlap)
    """

    name: str
    energy: np.ndarray
    freq_a_hz: np.ndarray
    freq_b_hz: np.ndarray
    max_relative: float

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
            lines.append(f"{diff.name}: max |f_B - f_A| / f_A = {diff.max_relative:.3e}")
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


def frequency_at(branch: Branch, energy: np.ndarray) -> np.ndarray:
    """Frequency [Hz] at ``energy`` [J], linear in ``log(energy)`` between stored points.

    Uses the points in the order of increasing energy; ``nan`` outside the stored range.
    """
    order = np.argsort(branch.energy, kind="stable")
    log_energy = np.log(branch.energy[order])
    return np.interp(np.log(energy), log_energy, branch.freq_hz[order], left=np.nan, right=np.nan)


def compare_branches(name: str, a: Branch, b: Branch, *, n_energies: int = 8) -> BranchDifference:
    """Frequencies of ``a`` and ``b`` at ``n_energies`` log-spaced energies of their common range."""
    low = max(a.energy.min(), b.energy.min())
    high = min(a.energy.max(), b.energy.max())
    if not (len(a) and len(b)) or low > high:
        empty = np.zeros(0)
        return BranchDifference(name, empty, empty, empty, float("nan"))
    energy = np.geomspace(low, high, n_energies) if high > low else np.array([low])
    inside = (a.energy >= low) & (a.energy <= high)
    relative = np.abs(frequency_at(b, a.energy[inside]) - a.freq_hz[inside]) / a.freq_hz[inside]
    return BranchDifference(name, energy, frequency_at(a, energy), frequency_at(b, energy),
                            float(np.nanmax(relative)) if relative.size else float("nan"))


def compare_runs(
    run_a: str | Path, run_b: str | Path, *, n_energies: int = 8, plot: str | Path | None = None
) -> ComparisonResult:
    """Match the branches of two runs, compare them, and optionally overlay their FEPs in ``plot``."""
    branches_a, branches_b = load_run(run_a), load_run(run_b)
    if len(branches_a) == 1 and len(branches_b) == 1:
        (name, a), (_, b) = next(iter(branches_a.items())), next(iter(branches_b.items()))
        result = ComparisonResult((compare_branches(name, a, b, n_energies=n_energies),), (), ())
    else:
        result = ComparisonResult(
            tuple(compare_branches(name, a, branches_b[name], n_energies=n_energies)
                  for name, a in branches_a.items() if name in branches_b),
            tuple(name for name in branches_a if name not in branches_b),
            tuple(name for name in branches_b if name not in branches_a),
        )
    if plot is not None:
        curves: list[FepCurve] = []
        for tag, branches in (("A", branches_a), ("B", branches_b)):
            curves += [FepCurve(f"{tag}: {name}", b.energy, b.freq_hz) for name, b in branches.items() if len(b)]
        plot_fep(curves, plot, title=f"A = {Path(run_a).name}, B = {Path(run_b).name}")
    return result


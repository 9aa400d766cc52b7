"""The airframe's NNM study (Kerschen et al. 2013, section IV.B): which modes, where the tongue
is, what its harmonics are, and the figures of the report.

- :func:`find_mode` picks a linear mode from ``modes.csv`` by its description (the generator
  names modes heuristically, see :mod:`torchnnm.fem.describe`), so the study does not hard-code
  mode numbers that change when the airframe is retuned.
- :func:`locked_stretch` finds the end of a backbone where the frequency stops falling while the
  energy grows: the signature of a k:1 tongue (the seed's Fig. 13a), where the energy goes into
  a higher mode at ``k`` times the NNM frequency.
- :func:`resonating_mode` names that higher mode: the linear mode carrying most of harmonic ``k``
  of the orbit (modal amplitudes of the harmonic's displacement vector, ``Phi' M X_k``).
- :func:`locking_mode` names the mode a backbone locked onto from the initial displacements alone:
  the linear mode whose modal amplitude, relative to the NNM's own, grows most along the locked
  stretch (the tongue's transition from one mode to the other), with ``k = round(f_j / f)``.
- :func:`dof_harmonics` gives time series and Fourier amplitudes of chosen DOFs over one period
  (the seed's Fig. 13 b-d).
"""
from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import StructuralModel  # noqa: E402
from ..motion import HarmonicContent, OrbitSamples, harmonic_content  # noqa: E402
from ..plotting import save_figure  # noqa: E402


@dataclass(frozen=True)
class ModeRow:
    """One row of ``modes.csv``: 1-based mode number, frequency [Hz], heuristic description."""

    mode: int
    freq_hz: float
    description: str

    @property
    def kinetic_share(self) -> float:
        """Percentage of kinetic energy in the main component, from the description (0 if none)."""
        if "% kinetic energy" not in self.description:
            return 0.0
        return float(self.description.rsplit("(", 1)[1].split("%")[0])


def read_modes_csv(path: str | Path) -> list[ModeRow]:
    """Rows of a ``modes.csv`` (``mode, freq_hz, description``) written by the aircraft export."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no modes.csv (write it with experiments/aircraft_build.py)")
    with path.open(newline="") as handle:
        return [ModeRow(int(row["mode"]), float(row["freq_hz"]), row["description"])
                for row in csv.DictReader(handle)]


def find_mode(rows: Sequence[ModeRow], prefix: str, *, min_share: float = 50.0) -> ModeRow:
    """First mode whose description starts with ``prefix`` and whose main component holds more
    than ``min_share`` % of its kinetic energy."""
    for row in rows:
        if row.description.startswith(prefix) and row.kinetic_share > min_share:
            return row
    raise ValueError(f"no mode in modes.csv is described as {prefix!r} with > {min_share:g} % "
                     f"kinetic energy; pass the mode number explicitly")


def mode_row(rows: Sequence[ModeRow], mode: int, argument: str) -> ModeRow:
    """The row of mode ``mode``; the error names the command-line ``argument`` that asked for it."""
    for row in rows:
        if row.mode == mode:
            return row
    raise ValueError(f"{argument}: mode {mode} is not in modes.csv (modes 1 to {rows[-1].mode})")


def locked_stretch(energy: np.ndarray, freq_hz: np.ndarray, *, slope_ratio: float = 0.2) -> np.ndarray:
    """Indices of the final points of a backbone whose frequency is locked while energy grows.

    The softening slope ``|d ln f / d ln E|`` of each step is compared with the steepest one; the
    stretch is the run of points after the steepest step over which every step is flatter than
    ``slope_ratio`` times it. Empty when the last step is not flatter (no lock reached).
    energy [J], freq_hz [Hz] : (points,) along the branch.
    """
    energy, freq_hz = np.asarray(energy, float), np.asarray(freq_hz, float)
    if len(energy) < 3:
        return np.array([], dtype=int)
    slope = np.abs(np.diff(np.log(freq_hz)) / np.diff(np.log(energy)))
    steepest = int(np.argmax(slope))
    flat = slope < slope_ratio * slope[steepest]
    start = len(slope)
    while start > steepest + 1 and flat[start - 1]:
        start -= 1
    if start == len(slope):
        return np.array([], dtype=int)
    return np.arange(start, len(energy))


def harmonic_vector(displacement: np.ndarray, harmonic: int) -> np.ndarray:
    """Complex amplitude ``(dofs,)`` [m] of harmonic ``harmonic`` of ``displacement (samples, dofs)``
    sampled over one period at equal steps."""
    return 2.0 * np.fft.rfft(displacement, axis=0)[harmonic] / displacement.shape[0]


def resonating_mode(model: StructuralModel, samples: OrbitSamples, harmonic: int,
                    *, exclude: Sequence[int] = ()) -> tuple[int, float]:
    """Linear mode (1-based) carrying most of harmonic ``harmonic`` of an orbit, and its share of
    that harmonic's modal amplitudes ``|Phi' M X_k|^2`` (0-1). ``exclude``: mode numbers skipped."""
    modes = model.linear_modes()
    vector = harmonic_vector(samples.displacement, harmonic)
    modal = np.abs(modes.shapes.T @ (model.mass.detach().numpy() @ vector)) ** 2
    modal[[m - 1 for m in exclude]] = 0.0
    best = int(np.argmax(modal))
    return best + 1, float(modal[best] / modal.sum())


@dataclass(frozen=True)
class Locking:
    """The k:1 interaction a backbone locked onto: mode ``mode`` (1-based, linear ``mode_hz`` [Hz])
    at ``ratio`` times the NNM frequency; ``growth`` is the rise of ``|q_mode / q_own|`` over the
    locked stretch (modal amplitudes of the initial displacements)."""

    mode: int
    mode_hz: float
    ratio: int
    growth: float


def modal_amplitudes(model: StructuralModel, z0: np.ndarray) -> np.ndarray:
    """``|Phi' M x0|`` ``(n_modes, points)`` of the initial displacements of ``z0`` ``(points, 2n)``."""
    n = model.n_dofs
    return np.abs(model.linear_modes().shapes.T @ model.mass.detach().numpy() @ np.asarray(z0)[:, :n].T)


def locking_mode(model: StructuralModel, z0: np.ndarray, freq_hz: np.ndarray, stretch: np.ndarray,
                 own_mode: int) -> Locking:
    """The mode the branch locked onto along ``stretch`` (indices from :func:`locked_stretch`).

    z0 : (points, 2n) initial states of the branch;  freq_hz : (points,) [Hz];  own_mode : 1-based
    mode of the NNM. The stretch is compared with the point before it (its first point if none).
    """
    if len(stretch) == 0:
        raise ValueError("locking_mode needs a non-empty locked stretch")
    first, last = max(int(stretch[0]) - 1, 0), int(stretch[-1])
    modal = modal_amplitudes(model, np.asarray(z0)[[first, last]])
    relative = modal / modal[own_mode - 1]
    growth = relative[:, 1] - relative[:, 0]
    growth[own_mode - 1] = -np.inf
    best = int(np.argmax(growth))
    mode_hz = float(model.linear_modes().freq_hz[best])
    return Locking(best + 1, mode_hz, round(mode_hz / float(freq_hz[last])), float(growth[best]))


@dataclass(frozen=True)
class DofHarmonics:
    """Time series and Fourier amplitudes of a few DOFs over one period.

    time : (samples,) [s];  displacement : (samples, dofs) [m]
    content : amplitudes (dofs, n_harmonics + 1) [m] per harmonic (column 0 the mean)
    """

    time: np.ndarray
    displacement: np.ndarray
    content: HarmonicContent

    def ratio(self, dof: int, harmonic: int) -> float:
        """Amplitude of ``harmonic`` over that of the first harmonic at column ``dof``."""
        amplitudes = self.content.amplitudes[dof]
        return float(amplitudes[harmonic] / amplitudes[1])


def dof_harmonics(samples: OrbitSamples, rows: np.ndarray, *, n_harmonics: int = 9) -> DofHarmonics:
    """Displacements ``rows (dofs, n) @ x(t)`` of an orbit and their Fourier amplitudes."""
    displacement = samples.displacement @ np.asarray(rows).T
    projected = OrbitSamples(samples.time, displacement, samples.velocity @ np.asarray(rows).T)
    return DofHarmonics(samples.time, displacement, harmonic_content(projected, n_harmonics=n_harmonics))


@dataclass(frozen=True)
class BranchCurve:
    """A backbone for the combined FEP: label, linear frequency [Hz], energy [J], freq_hz [Hz]."""

    label: str
    linear_hz: float
    energy: np.ndarray
    freq_hz: np.ndarray


def plot_normalised_feps(curves: Sequence[BranchCurve], path: str | Path) -> Path:
    """All backbones on one FEP, frequency divided by each mode's linear frequency (PNG)."""
    figure, axes = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    for curve in curves:
        axes.plot(curve.energy, curve.freq_hz / curve.linear_hz, "-o", markersize=2.5,
                  label=f"{curve.label} ({curve.linear_hz:.3f} Hz)")
    axes.set_xscale("log")
    axes.set_xlabel("Energy [J] (log scale)")
    axes.set_ylabel("Frequency / linear frequency")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=8)
    return save_figure(figure, path)


def plot_tongue(
    energy: np.ndarray,
    freq_hz: np.ndarray,
    chosen: Sequence[int],
    harmonics: Sequence[DofHarmonics],
    labels: Sequence[str],
    path: str | Path,
    *,
    title: str = "",
) -> Path:
    """The seed's Fig. 13: close-up of the locked stretch with the ``chosen`` points marked, then
    per chosen point the time series of each DOF and its Fourier amplitudes (harmonics 1..k)."""
    names = "abcdefgh"
    figure = plt.figure(figsize=(4.2 * len(chosen), 8.5), dpi=110)
    grid = figure.add_gridspec(3, len(chosen))
    fep = figure.add_subplot(grid[0, :])
    fep.plot(energy, freq_hz, "k-o", markersize=3)
    for name, index in zip(names, chosen):
        fep.annotate(name, (energy[index], freq_hz[index]), textcoords="offset points", xytext=(4, 6))
        fep.plot(energy[index], freq_hz[index], "o", color="tab:red")
    fep.set_xscale("log")
    fep.set_xlabel("Energy [J] (log scale)")
    fep.set_ylabel("Frequency [Hz]")
    fep.set_title(title, fontsize=9)
    fep.grid(True, which="both", alpha=0.3)
    for column, (name, record) in enumerate(zip(names, harmonics)):
        series = figure.add_subplot(grid[1, column])
        bars = figure.add_subplot(grid[2, column])
        count = record.content.amplitudes.shape[1] - 1
        width = 0.8 / len(labels)
        for dof, label in enumerate(labels):
            series.plot(record.time, record.displacement[:, dof], label=label)
            bars.bar(np.arange(1, count + 1) + (dof - 0.5 * (len(labels) - 1)) * width,
                     record.content.amplitudes[dof, 1:], width=width, label=label)
        series.set_title(f"{name}) {energy[chosen[column]]:.3g} J, {freq_hz[chosen[column]]:.5g} Hz",
                         fontsize=9)
        series.set_xlabel("Time [s]")
        series.set_ylabel("Displacement [m]")
        bars.set_yscale("log")
        bars.set_xlabel("Harmonic i")
        bars.set_ylabel("Amplitude A_i [m]")
        bars.set_xticks(np.arange(1, count + 1))
        if column == 0:
            series.legend(fontsize=7)
    return save_figure(figure, path)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def json_ready(value: object) -> object:
    """``value`` with numpy scalars and arrays turned into Python numbers and lists (for JSON)."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value

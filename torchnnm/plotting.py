"""Frequency-energy plots (seed Fig. 1) with matplotlib, written without a display."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


@dataclass(frozen=True)
class FepCurve:
    """One branch on a frequency-energy plot: ``energy`` [J] and ``freq_hz`` [Hz], same length."""

    label: str
    energy: np.ndarray
    freq_hz: np.ndarray


def plot_fep(curves: Sequence[FepCurve], path: str | Path, *, title: str = "") -> Path:
    """Draw frequency [Hz] against energy [J] (log scale) and save it to ``path`` (PNG)."""
    figure, axes = plt.subplots(figsize=(7.0, 4.5), dpi=120)
    for curve in curves:
        axes.plot(curve.energy, curve.freq_hz, "-", marker=".", markersize=3, label=curve.label)
    axes.set_xscale("log")
    axes.set_xlabel("Energy [J] (log scale)")
    axes.set_ylabel("Frequency [Hz]")
    axes.grid(True, which="both", alpha=0.3)
    if title:
        axes.set_title(title)
    if len(curves) > 1 or any(c.label for c in curves):
        axes.legend()
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path)
    plt.close(figure)
    return path

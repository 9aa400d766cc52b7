"""Frequency-energy plots (seed Fig. 1 and Fig. 13a) with matplotlib, written without a display.

Stable segments are solid, unstable ones dashed; events are marked by type; tongues (branches
switched onto at a branch point) get their own colour, and an optional close-up panel zooms on
a region of the plot.
"""
from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

_EVENT_MARKERS = {"fold": ("s", "tab:purple"), "bp": ("o", "tab:red"),
                  "pd": ("^", "tab:green"), "ns": ("D", "tab:orange")}
_TONGUE_COLOURS = ("tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink")


@dataclass(frozen=True)
class FepCurve:
    """One branch on a frequency-energy plot.

    energy [J], freq_hz [Hz] : (points,) the branch (``freq_hz`` is ``1 / period`` of the
        continued family, so a family traversed k times appears at 1/k of its frequency)
    stable : (points,) booleans, or ``None`` when stability is unknown (drawn solid)
    tongue : drawn in a tongue colour instead of the backbone colour cycle
    """

    label: str
    energy: np.ndarray
    freq_hz: np.ndarray
    stable: np.ndarray | None = None
    tongue: bool = False


@dataclass(frozen=True)
class FepMarker:
    """An event to mark: ``type`` in fold / bp / pd / ns, at ``energy`` [J] and ``freq_hz`` [Hz]."""

    type: str
    energy: float
    freq_hz: float


@dataclass(frozen=True)
class CloseUp:
    """Region of a close-up panel: energy and frequency ranges (energy on a log axis)."""

    energy_range: tuple[float, float]
    freq_range: tuple[float, float]
    title: str = field(default="close-up")


@functools.cache
def _pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display), selected before pyplot is
    imported; imported on first use, so that importing this module (and the CLI) does not load matplotlib."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw(axes: Axes, curves: Sequence[FepCurve], markers: Sequence[FepMarker]) -> None:
    tongues = 0
    for number, curve in enumerate(curves):
        if curve.tongue:
            colour = _TONGUE_COLOURS[tongues % len(_TONGUE_COLOURS)]
            tongues += 1
        else:
            colour = f"C{number % 10}"
        energy, freq = np.asarray(curve.energy), np.asarray(curve.freq_hz)
        stable = np.ones(len(energy), bool) if curve.stable is None else np.asarray(curve.stable, bool)
        label = curve.label
        for start, stop, is_stable in _segments(stable):
            axes.plot(energy[start:stop], freq[start:stop], "-" if is_stable else "--",
                      color=colour, linewidth=1.4, label=label)
            label = None
    shown: set[str] = set()
    for marker in markers:
        symbol, colour = _EVENT_MARKERS.get(marker.type, ("x", "k"))
        axes.plot([marker.energy], [marker.freq_hz], symbol, color=colour, markersize=6,
                  markerfacecolor="none", label=None if marker.type in shown else marker.type)
        shown.add(marker.type)
    axes.set_xscale("log")
    axes.grid(True, which="both", alpha=0.3)


def _segments(stable: np.ndarray) -> list[tuple[int, int, bool]]:
    """Runs of equal stability as ``(start, stop, stable)``, overlapping by one point."""
    runs, start = [], 0
    for i in range(1, len(stable) + 1):
        if i == len(stable) or stable[i] != stable[start]:
            runs.append((start, min(i + 1, len(stable)), bool(stable[start])))
            start = i
    return runs


def plot_fep(
    curves: Sequence[FepCurve],
    path: str | Path,
    *,
    title: str = "",
    markers: Sequence[FepMarker] = (),
    close_up: CloseUp | None = None,
) -> Path:
    """Draw frequency [Hz] against energy [J] (log scale) and save it to ``path`` (PNG)."""
    columns = 2 if close_up is not None else 1
    figure, axes = _pyplot().subplots(1, columns, figsize=(7.0 * columns, 4.5), dpi=120, squeeze=False)
    main = axes[0, 0]
    _draw(main, curves, markers)
    main.set_xlabel("Energy [J] (log scale)")
    main.set_ylabel("Frequency [Hz]")
    if title:
        main.set_title(title)
    if any(curve.stable is not None for curve in curves):
        main.plot([], [], "k-", label="stable")
        main.plot([], [], "k--", label="unstable")
    main.legend(fontsize=8)
    if close_up is not None:
        zoom = axes[0, 1]
        _draw(zoom, curves, markers)
        zoom.set_xlim(*close_up.energy_range)
        zoom.set_ylim(*close_up.freq_range)
        zoom.set_xlabel("Energy [J] (log scale)")
        zoom.set_title(close_up.title)
        main.indicate_inset_zoom(zoom, edgecolor="0.4")
    return save_figure(figure, path)


def plot_comparison(pairs: Sequence[tuple[FepCurve, FepCurve, Any]], path: str | Path, *, title: str = "") -> Path:
    """Two runs' branches with their points marked (A circles, B crosses), and below them the
    relative frequency difference ``(f_B - f_A) / f_A`` at the common energies of each pair
    (``pairs``: curve A, curve B and the :class:`~torchnnm.compare.BranchDifference`)."""
    figure, (top, bottom) = _pyplot().subplots(2, 1, figsize=(7.0, 6.5), dpi=120, sharex=True,
                                              gridspec_kw={"height_ratios": [2, 1]})
    for number, (a, b, difference) in enumerate(pairs):
        colour = f"C{number % 10}"
        top.plot(a.energy, a.freq_hz, "-o", color=colour, markersize=3, markerfacecolor="none", label=a.label)
        top.plot(b.energy, b.freq_hz, "--x", color=colour, markersize=4, label=b.label)
        if difference.energy.size:
            bottom.plot(difference.energy, difference.difference_hz / difference.freq_a_hz, "-o", color=colour,
                        markersize=3)
            bottom.axhspan(-difference.interpolation_bound, difference.interpolation_bound, color=colour, alpha=0.1)
    top.set_xscale("log")
    top.set_ylabel("Frequency [Hz]")
    top.grid(True, which="both", alpha=0.3)
    top.legend(fontsize=8)
    if title:
        top.set_title(title)
    bottom.set_xlabel("Energy [J] (log scale)")
    bottom.set_ylabel("(f_B - f_A) / f_A")
    bottom.grid(True, which="both", alpha=0.3)
    return save_figure(figure, path)


def save_figure(figure: Figure, path: str | Path) -> Path:
    """Lay out ``figure``, write it to ``path`` (format from the suffix), close it; return the path."""
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path)
    _pyplot().close(figure)
    return path

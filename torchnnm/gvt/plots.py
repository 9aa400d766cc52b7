"""Matplotlib figures for the characterisation tools; each function returns its ``Figure``."""
from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .frf import ModalEstimate
from .hilbert import Backbone
from .records import UNITS, FrequencyResponse
from .restoring_force import RestoringForceSurface


def plot_frf_overlay(frfs: Sequence[FrequencyResponse], labels: Sequence[str]) -> Figure:
    """Magnitude and phase of FRFs of one channel pair at several levels (the homogeneity check)."""
    figure, (magnitude, phase) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for frf, label in zip(frfs, labels):
        magnitude.semilogy(frf.frequency, np.abs(frf.values), label=label)
        phase.plot(frf.frequency, np.degrees(np.angle(frf.values)))
    first = frfs[0]
    unit = f"{UNITS[first.response.quantity]}/N"
    magnitude.set_ylabel(f"|{first.response} / {first.reference}| [{unit}]")
    phase.set_ylabel("phase [deg]")
    phase.set_xlabel("frequency [Hz]")
    magnitude.legend()
    figure.tight_layout()
    return figure


def plot_modal_parameters(levels: Sequence[float], estimates: Sequence[ModalEstimate], level_unit: str = "N") -> Figure:
    """Natural frequency and damping ratio of one mode against excitation level."""
    figure, (frequency, damping) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    frequency.plot(levels, [e.frequency for e in estimates], "o-")
    damping.plot(levels, [100 * e.damping_ratio for e in estimates], "o-")
    frequency.set_ylabel("frequency [Hz]")
    damping.set_ylabel("damping ratio [%]")
    damping.set_xlabel(f"excitation level [{level_unit}]")
    figure.tight_layout()
    return figure


def plot_backbone(backbone: Backbone, amplitude_unit: str = "m") -> Figure:
    """Instantaneous frequency and damping against amplitude (Hilbert backbone)."""
    figure, (frequency, damping) = plt.subplots(1, 2, figsize=(9, 4))
    frequency.plot(backbone.frequency, backbone.amplitude)
    damping.plot(100 * backbone.damping_ratio, backbone.amplitude)
    frequency.set_xlabel("frequency [Hz]")
    damping.set_xlabel("damping ratio [%]")
    frequency.set_ylabel(f"amplitude [{amplitude_unit}]")
    figure.tight_layout()
    return figure


def plot_restoring_force_surface(surface: RestoringForceSurface, *, velocity_tolerance: float = 0.05) -> Figure:
    """3-D scatter of ``-x_c''`` over relative displacement and velocity, and its stiffness section
    (seed Fig. 8)."""
    figure = plt.figure(figsize=(11, 4.5))
    axes = figure.add_subplot(1, 2, 1, projection="3d")
    axes.scatter(surface.displacement, surface.velocity, surface.restoring, s=1, c=surface.restoring, cmap="viridis")
    axes.set_xlabel("relative displacement [m]")
    axes.set_ylabel("relative velocity [m/s]")
    axes.set_zlabel("-acceleration [m/s^2]")
    section = figure.add_subplot(1, 2, 2)
    d, f = surface.stiffness_section(velocity_tolerance)
    section.plot(d, f, ".", markersize=2)
    section.set_xlabel("relative displacement [m]")
    section.set_ylabel("-acceleration at zero relative velocity [m/s^2]")
    figure.tight_layout()
    return figure


def plot_harmonic_distortion(frequency: np.ndarray, distortion: dict[str, np.ndarray]) -> Figure:
    """Total harmonic distortion per channel against excitation frequency."""
    figure, axes = plt.subplots(figsize=(6, 4))
    for name, values in distortion.items():
        axes.semilogy(frequency, 100 * np.asarray(values), "o-", label=name)
    axes.set_xlabel("excitation frequency [Hz]")
    axes.set_ylabel("total harmonic distortion [%]")
    axes.legend()
    figure.tight_layout()
    return figure

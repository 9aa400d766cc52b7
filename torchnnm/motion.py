"""Characterising NNM motions: time series over one period, Fourier coefficients, MAC.

The seed's Fig. 13 (bottom) shows, for each DOF, the amplitude of harmonic ``k`` of its
displacement over one period; an internal resonance shows as a harmonic other than the first
becoming dominant. The MAC compares mode shapes (e.g. an NNM's initial displacement at low and
high energy; the seed quotes 0.99 / 0.98 / 0.97).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .flow import Flow


@dataclass(frozen=True)
class OrbitSamples:
    """One period sampled at ``n`` equal steps.

    time : (n,) [s];  displacement, velocity : (n, dofs) [m, m/s]
    """

    time: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class HarmonicContent:
    """Fourier amplitudes of the displacement of each DOF over one period.

    amplitudes : (dofs, n_harmonics + 1) single-sided amplitudes [m]; column ``k`` is harmonic
        ``k`` of the continued period (column 0 is the mean)
    dominant : (dofs,) index ``k >= 1`` of the largest harmonic per DOF
    """

    amplitudes: np.ndarray
    dominant: np.ndarray


def sample_orbit(flow: Flow, z0: torch.Tensor, period: float, *, n_samples: int = 128) -> OrbitSamples:
    """Integrate one period [s] from ``z0`` ``(2n,)`` and return ``n_samples`` equally spaced states."""
    if n_samples < 4:
        raise ValueError(f"n_samples must be >= 4, got {n_samples}")
    fractions = [k / n_samples for k in range(1, n_samples + 1)]
    result = flow.evaluate(z0, period, with_monodromy=False, fractions=fractions)
    states = torch.cat([z0.unsqueeze(0), result.samples[:-1]], dim=0).numpy()
    n = flow.model.n_dofs
    time = period * np.arange(n_samples) / n_samples
    return OrbitSamples(time, states[:, :n], states[:, n:])


def harmonic_content(samples: OrbitSamples, *, n_harmonics: int = 15) -> HarmonicContent:
    """Single-sided Fourier amplitudes of each DOF's displacement (harmonic index vs amplitude)."""
    count = samples.displacement.shape[0]
    if n_harmonics >= count // 2:
        raise ValueError(f"n_harmonics must be < n_samples / 2 = {count // 2}, got {n_harmonics}")
    spectrum = np.fft.rfft(samples.displacement, axis=0) / count
    amplitudes = np.abs(spectrum[: n_harmonics + 1]).T.copy()
    amplitudes[:, 1:] *= 2.0
    dominant = 1 + np.argmax(amplitudes[:, 1:], axis=1)
    return HarmonicContent(amplitudes, dominant)


def mac(shape_a: np.ndarray, shape_b: np.ndarray) -> float:
    """Modal assurance criterion ``|a'b|^2 / (a'a b'b)`` of two real or complex shapes (n,)."""
    a, b = np.asarray(shape_a).ravel(), np.asarray(shape_b).ravel()
    if a.shape != b.shape:
        raise ValueError(f"shapes must have the same length, got {a.shape} and {b.shape}")
    denominator = float(np.real(np.vdot(a, a) * np.vdot(b, b)))
    if denominator == 0.0:
        raise ValueError("MAC of a zero shape is undefined")
    return float(abs(np.vdot(a, b)) ** 2 / denominator)

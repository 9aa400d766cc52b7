"""Amplitude-dependent frequency and damping from the Hilbert transform of a decaying response."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


@dataclass(frozen=True)
class Backbone:
    """Instantaneous modal properties along a free decay (seed-style backbone curve).

    Attributes
    ----------
    time : (k,) [s]
    amplitude : (k,) envelope of the signal [signal units]
    frequency : (k,) undamped instantaneous natural frequency [Hz]
    damping_ratio : (k,) instantaneous viscous damping ratio [-]
    """

    time: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    damping_ratio: np.ndarray


def hilbert_backbone(
    signal: np.ndarray, sample_rate: float, *, smoothing_periods: float = 2.0, trim_periods: float = 8.0
) -> Backbone:
    """Envelope ``A(t)`` and phase ``phi(t)`` of the analytic signal, then per sample

        w_d = dphi/dt,  sigma = -d ln A / dt,  w_n = sqrt(w_d^2 + sigma^2),  zeta = sigma / w_n,

    which are exact for a linear mode ``A exp(-sigma t) cos(w_d t)``. Derivatives are least-squares
    slopes over ``smoothing_periods`` periods; ``trim_periods`` at both ends are dropped (the
    Hilbert transform's end effects). ``signal`` must be dominated by one mode (band-pass first).
    """
    signal = np.asarray(signal, dtype=float)
    analytic = scipy.signal.hilbert(signal - signal.mean())
    envelope = np.abs(analytic)
    phase = np.unwrap(np.angle(analytic))
    mean_frequency = (phase[-1] - phase[0]) / (2.0 * np.pi) * sample_rate / (phase.size - 1)
    if not mean_frequency > 0:
        raise ValueError("signal has no oscillation to track")
    samples_per_period = sample_rate / mean_frequency
    half = max(2, int(round(0.5 * smoothing_periods * samples_per_period)))
    trim = max(half, int(round(trim_periods * samples_per_period)))
    if signal.size <= 2 * trim + 2:
        raise ValueError(f"signal of {signal.size} samples is too short for trim_periods={trim_periods}")
    kernel_t = np.arange(-half, half + 1) / sample_rate
    weights = kernel_t / np.sum(kernel_t**2)
    slope_phase = np.correlate(phase, weights, mode="same")
    slope_log = np.correlate(np.log(envelope), weights, mode="same")
    keep = slice(trim, signal.size - trim)
    omega_d, sigma = slope_phase[keep], -slope_log[keep]
    omega_n = np.sqrt(omega_d**2 + sigma**2)
    time = np.arange(signal.size) / sample_rate
    return Backbone(time[keep], envelope[keep], omega_n / (2.0 * np.pi), sigma / omega_n)

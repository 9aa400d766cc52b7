"""Harmonic distortion of periodic (steady sine) responses, per channel."""
from __future__ import annotations

import numpy as np

from .records import TimeHistory


def harmonic_amplitudes(
    signal: np.ndarray, sample_rate: float, frequency: float, n_harmonics: int
) -> np.ndarray:
    """Complex amplitudes ``X_1 .. X_K`` of ``x(t) ~ sum Re(X_k exp(2 pi i k f t))``, shape ``(K,)``.

    The DFT is taken over the largest whole number of periods at the end of ``signal``, so it is
    exact for a periodic signal whose period holds an integer number of samples.
    """
    samples_per_period = sample_rate / frequency
    n_periods = int(np.floor(signal.size / samples_per_period + 1e-9))
    n = int(round(n_periods * samples_per_period))
    if n_periods < 1 or abs(n - n_periods * samples_per_period) > 1e-6:
        raise ValueError(
            f"need whole periods with whole samples: {signal.size} samples at {sample_rate} Hz "
            f"hold {signal.size / samples_per_period:.3f} periods of {frequency} Hz"
        )
    tail = np.asarray(signal[-n:], dtype=float)
    t = np.arange(n) / sample_rate
    orders = np.arange(1, n_harmonics + 1)
    return 2.0 / n * (np.exp(-2j * np.pi * frequency * np.outer(orders, t)) @ tail)


def harmonic_distortion(
    record: TimeHistory, frequency: float, *, n_harmonics: int = 5
) -> dict[str, float]:
    """Total harmonic distortion ``sqrt(sum_{k>=2} |X_k|^2) / |X_1|`` of each channel.

    Keys are ``str(channel)`` (``"acceleration@2:3"``); ``frequency`` [Hz] is the excitation.
    """
    out = {}
    for channel, row in zip(record.channels, record.data):
        amplitudes = np.abs(harmonic_amplitudes(row, record.sample_rate, frequency, n_harmonics))
        out[str(channel)] = float(np.sqrt(np.sum(amplitudes[1:] ** 2)) / amplitudes[0])
    return out

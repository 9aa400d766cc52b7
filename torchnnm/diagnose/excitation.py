"""Which frequencies a campaign excites, which model modes it observes, and its noise floor.

A GVT run only tells about the band its force drives: a swept sine from 10 to 38 Hz says nothing of
a 1.3 Hz rigid-body-like mode or a 90 Hz mode, and fitting those bands fits noise. So before any
comparison:

- **excited band**: the lines of the force's power spectral density (Welch) within
  ``EXCITED_FRACTION`` of its 95th percentile, per run; the analysis band is the hull of the lines
  excited in every time-history run (the band all runs share);
- **observed modes**: a model mode is observed when it lies in the analysis band and the ordinary
  coherence between the force and some response channel at its frequency reaches
  ``MIN_COHERENCE``; the others are reported as not observed, never as discrepancies;
- **noise floor**: per run and channel, the measured spectrum's level on the lines outside the
  excited band (their median, robust to a few harmonics and unexcited resonances), carried over to
  the analysis band. A model that reproduced the structure exactly would still leave this gap.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import math

import numpy as np
import scipy.signal

from ..model import StructuralModel
from .measurements import MeasuredRun

EXCITED_FRACTION = 1e-2
"""A line is excited when its force PSD is at least this fraction of the 95th percentile of the PSD."""
MIN_COHERENCE = 0.5
OUT_OF_BAND_MARGIN = 1.25
"""Lines within this factor of the excited band's edges are left out of the noise estimate (leakage)."""


@dataclass(frozen=True)
class ExcitationSummary:
    """What a set of runs excites.

    band_hz : (f_low, f_high) the analysis band: excited in every run [Hz]
    run_bands_hz : the excited band of each run [Hz]
    unexcited_hz : intervals of ``[0, fs / 2]`` outside the analysis band [Hz]
    modes : per model mode ``(mode number (1-based), frequency [Hz], observed, coherence)``
    """

    band_hz: tuple[float, float]
    run_bands_hz: tuple[tuple[float, float], ...]
    unexcited_hz: tuple[tuple[float, float], ...]
    modes: tuple[tuple[int, float, bool, float], ...]

    def as_dict(self) -> dict:
        return {
            "band_hz": list(self.band_hz),
            "run_bands_hz": [list(b) for b in self.run_bands_hz],
            "unexcited_bands_hz": [list(b) for b in self.unexcited_hz],
            "modes": [{"mode": m, "freq_hz": f, "observed": o, "coherence": c} for m, f, o, c in self.modes],
        }


def _segment(run: MeasuredRun) -> int:
    return int(min(run.n_samples, max(256, round(4.0 * run.sample_rate))))


def excited_band(run: MeasuredRun) -> tuple[float, float]:
    """Hull ``(f_low, f_high)`` [Hz] of the lines the run's force excites (module docstring)."""
    force = run.excitation[:, int(np.argmax(np.sqrt(np.mean(run.excitation**2, axis=0))))]
    freq, psd = scipy.signal.welch(force, fs=run.sample_rate, nperseg=_segment(run))
    excited = psd >= EXCITED_FRACTION * np.percentile(psd, 95)
    excited[0] = False
    if not excited.any():
        raise ValueError(f"{run.name}: the force channel carries no excitation (its spectrum is flat zero)")
    lines = freq[excited]
    return float(lines.min()), float(lines.max())


def summarise(model: StructuralModel, runs: Sequence[MeasuredRun], band: tuple[float, float] | None = None
              ) -> ExcitationSummary:
    """Excited band of each run, the shared analysis band (``band`` when given) and the observed modes."""
    run_bands = tuple(excited_band(run) for run in runs)
    if band is None:
        low, high = max(b[0] for b in run_bands), min(b[1] for b in run_bands)
        if not low < high:
            raise ValueError(f"the runs share no excited band (their bands: {[list(b) for b in run_bands]} Hz); "
                             "pass --band to choose one")
        band = (low, high)
    nyquist = min(run.sample_rate for run in runs) / 2.0
    unexcited = tuple(b for b in ((0.0, band[0]), (band[1], nyquist)) if b[1] > b[0])
    modes = []
    for j, f in enumerate(model.linear_modes().freq_hz):
        coherence = max((_coherence_at(run, float(f)) for run in runs), default=0.0) if band[0] <= f <= band[1] else 0.0
        modes.append((j + 1, float(f), bool(band[0] <= f <= band[1] and coherence >= MIN_COHERENCE), coherence))
    return ExcitationSummary(band, run_bands, unexcited, tuple(modes))


def _coherence_at(run: MeasuredRun, frequency: float) -> float:
    """Largest ordinary coherence between the force and a response channel at ``frequency`` [Hz]."""
    force = run.excitation[:, int(np.argmax(np.sqrt(np.mean(run.excitation**2, axis=0))))]
    freq, coherence = scipy.signal.coherence(force[None], run.response, fs=run.sample_rate,
                                             nperseg=_segment(run), axis=-1)
    line = int(np.argmin(np.abs(freq - frequency)))
    return float(np.nanmax(coherence[:, line]))


def noise_gaps(runs: Sequence[MeasuredRun], raw: Sequence[np.ndarray], band: tuple[float, float],
               run_bands: Sequence[tuple[float, float]]) -> list[float | None]:
    """Expected gap of an exact model on each run: ``sqrt(mean over channels of noise / measured energy)``
    in ``band``, the noise level taken on the lines outside the run's excited band (module docstring).

    raw : each run's response channels ``(n_channels, T)`` before band-limiting. ``None`` for a run
    whose force excites nearly every line (no line left to see the noise on).
    """
    out: list[float | None] = []
    for run, signal, excited in zip(runs, raw, run_bands):
        spectrum = np.abs(np.fft.rfft(signal, axis=-1)) ** 2
        freq = np.fft.rfftfreq(signal.shape[-1], 1.0 / run.sample_rate)
        quiet = ((freq < excited[0] / OUT_OF_BAND_MARGIN) | (freq > excited[1] * OUT_OF_BAND_MARGIN)) & (freq > 0)
        inside = (freq >= band[0]) & (freq <= band[1])
        if quiet.sum() < 32 or not inside.any():
            out.append(None)
            continue
        # |X_k|^2 of noise is exponentially distributed: its median is ln 2 times its mean.
        level = np.median(spectrum[:, quiet], axis=1) / math.log(2.0)
        ratio = level * inside.sum() / np.maximum(spectrum[:, inside].sum(axis=1), 1e-300)
        out.append(float(np.sqrt(np.mean(np.minimum(ratio, 1.0)))))
    return out

"""Unit-level excitation waveforms of a GVT: linear swept sine and multisine.

A waveform ``s(t)`` is scaled by each excitation level; ``force(t) = level * s(t)`` [N].
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class SweptSine:
    """``s(t) = sin(2 pi (f_start t + rate_signed t^2 / 2))``: a sine swept at a linear rate.

    ``f_start``, ``f_end`` [Hz]; ``rate`` [Hz/s] > 0. ``f_end < f_start`` sweeps down (as the F-16
    benchmark's 15 -> 2 Hz at 0.05 Hz/s).
    """

    f_start: float
    f_end: float
    rate: float

    def __post_init__(self) -> None:
        if not (self.f_start > 0 and self.f_end > 0):
            raise ValueError(f"f_start and f_end must be positive [Hz], got {self.f_start}, {self.f_end}")
        if not self.rate > 0:
            raise ValueError(f"rate must be positive [Hz/s], got {self.rate}")
        if self.f_start == self.f_end:
            raise ValueError("f_start and f_end must differ")

    @property
    def duration(self) -> float:
        """Time to sweep from ``f_start`` to ``f_end`` [s]."""
        return abs(self.f_end - self.f_start) / self.rate

    def frequency(self, t: np.ndarray | float) -> np.ndarray:
        """Instantaneous frequency [Hz] at time ``t`` [s]."""
        return self.f_start + math.copysign(self.rate, self.f_end - self.f_start) * np.asarray(t)

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        signed = math.copysign(self.rate, self.f_end - self.f_start)
        return torch.sin(2.0 * math.pi * (self.f_start * t + 0.5 * signed * t * t))


@dataclass(frozen=True)
class Multisine:
    """``s(t) = sum_k cos(2 pi f_k t + phi_k)`` scaled to unit RMS; periodic with ``period`` [s].

    ``frequencies`` [Hz] must be multiples of ``1 / period``; ``phases`` [rad] one per line.
    Build one with :meth:`random_phase`.
    """

    frequencies: tuple[float, ...]
    phases: tuple[float, ...]
    period: float

    def __post_init__(self) -> None:
        if len(self.frequencies) != len(self.phases) or not self.frequencies:
            raise ValueError("frequencies and phases must be non-empty and of equal length")
        lines = np.asarray(self.frequencies) * self.period
        if np.abs(lines - np.round(lines)).max() > 1e-9:
            raise ValueError("every frequency must be a multiple of 1 / period")

    @classmethod
    def random_phase(cls, f_min: float, f_max: float, period: float, *, seed: int = 0) -> Multisine:
        """Full grid of lines ``k / period`` in ``[f_min, f_max]`` [Hz] with seeded random phases."""
        lines = np.arange(math.ceil(f_min * period - 1e-9), math.floor(f_max * period + 1e-9) + 1)
        if lines.size == 0:
            raise ValueError(f"no frequency line k / period lies in [{f_min}, {f_max}] Hz")
        phases = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, lines.size)
        return cls(tuple(float(x) for x in lines / period), tuple(float(p) for p in phases), float(period))

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        f = torch.tensor(self.frequencies, dtype=torch.float64)
        phi = torch.tensor(self.phases, dtype=torch.float64)
        terms = torch.cos(2.0 * math.pi * f * t.unsqueeze(-1) + phi)
        return terms.sum(-1) / math.sqrt(0.5 * len(self.frequencies))

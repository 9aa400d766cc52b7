"""Simulate measured runs on a model with the measured excitation, and the response gap.

The measured force (band-limited, sampled) is resampled by FFT to the RK4 half steps (exact for a
band-limited signal), the model is integrated by :func:`torchnnm.gvt.integrate.integrate_sampled`
(fixed-step RK4, all runs of equal length batched), and the sensor channels are read out and
band-limited like the measurement. Everything stays in torch, so the simulated response is differentiable
with respect to element parameters held as tensors.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.signal
import torch

from ..elements import AbstractElement
from ..gvt.integrate import integrate_sampled
from ..model import StructuralModel
from .measurements import MeasuredRun

DTYPE = torch.float64


@dataclass(frozen=True)
class SimulationConfig:
    """How runs are simulated and compared.

    band : analysis band [Hz] (measurement and simulation band-limited alike)
    substeps : RK4 steps per sample interval
    transient : seconds at the start of each run left out of the gap (initial-state mismatch)
    """

    band: tuple[float, float]
    substeps: int = 2
    transient: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.band[0] < self.band[1]:
            raise ValueError(f"band must be (f_low, f_high) with 0 <= f_low < f_high [Hz], got {self.band}")
        if self.substeps < 1 or self.transient < 0:
            raise ValueError(f"substeps must be >= 1 and transient >= 0, got {self.substeps}, {self.transient}")


def with_elements(model: StructuralModel, elements: Sequence[AbstractElement]) -> StructuralModel:
    """A copy of ``model`` (same M, K, C, labels) with ``elements`` appended."""
    return StructuralModel(
        model.mass, model.stiffness, list(model.elements) + list(elements),
        dof_labels=model.dof_labels, name=model.name, damping=model.damping,
    )


def _band_limit(signal: torch.Tensor, sample_rate: float, band: tuple[float, float]) -> torch.Tensor:
    spectrum = torch.fft.rfft(signal, dim=-1)
    freq = torch.fft.rfftfreq(signal.shape[-1], 1.0 / sample_rate, dtype=DTYPE)
    keep = ((freq >= band[0]) & (freq <= band[1])).to(DTYPE)
    return torch.fft.irfft(spectrum * keep, n=signal.shape[-1], dim=-1)


def _groups(runs: Sequence[MeasuredRun]) -> dict[tuple, list[int]]:
    groups: dict[tuple, list[int]] = {}
    for i, run in enumerate(runs):
        groups.setdefault((run.n_samples, run.sample_rate, run.channels), []).append(i)
    return groups


def simulate_runs(
    model: StructuralModel, runs: Sequence[MeasuredRun], config: SimulationConfig
) -> list[torch.Tensor]:
    """Band-limited simulated responses ``(n_channels, T)`` of each run, in ``runs`` order."""
    out: list[torch.Tensor | None] = [None] * len(runs)
    n = model.n_dofs
    for (n_samples, fs, channels), members in _groups(runs).items():
        fine = 2 * config.substeps
        forces = np.stack([runs[i].force for i in members], axis=1)  # (T, B, n)
        # Periodic FFT resampling to n_samples * fine points keeps the spacing exactly 1 / (fs * fine).
        table = torch.as_tensor(scipy.signal.resample(forces, n_samples * fine, axis=0), dtype=DTYPE)
        z0 = torch.zeros(len(members), 2 * n, dtype=DTYPE)
        for b, i in enumerate(members):
            if runs[i].states is not None:
                z0[b, :n] = torch.as_tensor(runs[i].states[0][0])
                z0[b, n:] = torch.as_tensor(runs[i].states[1][0])

        def force(t: torch.Tensor, table: torch.Tensor = table, fs: float = fs, fine: int = fine) -> torch.Tensor:
            index = torch.round(t * fs * fine).long().clamp(0, table.shape[0] - 1)
            return table[index]

        states = integrate_sampled(model, force, z0, n_samples=n_samples, sample_rate=fs, substeps=config.substeps)
        sampled_force = table[::fine][:n_samples]
        accel = None
        columns = []
        for channel in channels:
            index = model.dof_index(channel.label)
            if channel.quantity == "displacement":
                columns.append(states[..., index])
            elif channel.quantity == "velocity":
                columns.append(states[..., n + index])
            else:
                if accel is None:
                    accel = model.forced_vector_field(states, sampled_force)[..., n:]
                columns.append(accel[..., index])
        signals = _band_limit(torch.stack(columns, dim=0).permute(2, 0, 1), fs, config.band)  # (B, C, T)
        for b, i in enumerate(members):
            out[i] = signals[b]
    return out  # type: ignore[return-value]


def weighted_residuals(
    simulated: Sequence[torch.Tensor], runs: Sequence[MeasuredRun], config: SimulationConfig
) -> torch.Tensor:
    """Residual vector ``(sim - meas) / ||meas||`` per run and channel, concatenated.

    Its squared norm divided by the number of (run, channel) pairs is ``gap ** 2``.
    """
    parts = []
    for sim, run in zip(simulated, runs):
        start = int(round(config.transient * run.sample_rate))
        measured = torch.as_tensor(run.response[:, start:], dtype=DTYPE)
        scale = measured.pow(2).sum(-1, keepdim=True).sqrt().clamp_min(1e-300)
        parts.append(((sim[:, start:] - measured) / scale).reshape(-1))
    return torch.cat(parts)


def gap(simulated: Sequence[torch.Tensor], runs: Sequence[MeasuredRun], config: SimulationConfig) -> float:
    """Normalised RMS response error: ``sqrt(mean over runs and channels of ||e||^2 / ||y||^2)``."""
    if not runs:
        return float("nan")
    residual = weighted_residuals(simulated, runs, config).detach()
    pairs = sum(len(run.channels) for run in runs)
    return float(residual.pow(2).sum().div(pairs).sqrt())


def run_gaps(simulated: Sequence[torch.Tensor], runs: Sequence[MeasuredRun], config: SimulationConfig) -> list[float]:
    """The gap of each run alone."""
    return [gap([s], [r], config) for s, r in zip(simulated, runs)]

"""Virtual ground vibration tests: what a GVT records, simulated on a damped, forced model.

Every test runs all excitation levels as one batch (a leading batch dimension of the state), with
the fixed-step RK4 of :mod:`torchnnm.gvt.integrate`, and returns torch tensors that keep their
autograd graph, so element parameters can later be fitted through a simulation.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..model import StructuralModel
from .integrate import integrate_sampled
from .records import Channel, FrequencyResponse, TimeHistory
from .signals import Multisine, SweptSine

DTYPE = torch.float64


@dataclass(frozen=True)
class Noise:
    """Seeded Gaussian measurement noise of ``relative_rms`` times each channel's RMS."""

    relative_rms: float
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.relative_rms >= 0:
            raise ValueError(f"relative_rms must be >= 0, got {self.relative_rms}")


@dataclass(frozen=True)
class GvtConfig:
    """Where a test pushes and what it measures.

    Attributes
    ----------
    excitation_dofs : DOF labels where the shaker force acts (the same signal at each)
    sensors : response channels (displacement, velocity or acceleration at DOF labels)
    sample_rate : acquisition rate [Hz]; the RK4 step is ``1 / (sample_rate * substeps)``
    substeps : RK4 steps per sample interval
    noise : optional measurement noise added to every recorded channel
    """

    excitation_dofs: tuple[str, ...]
    sensors: tuple[Channel, ...]
    sample_rate: float
    substeps: int = 1
    noise: Noise | None = None

    def __post_init__(self) -> None:
        if not self.excitation_dofs:
            raise ValueError("excitation_dofs must name at least one DOF label")
        if any(s.quantity == "force" for s in self.sensors):
            raise ValueError("sensors are responses; force channels come from excitation_dofs")
        if not self.sample_rate > 0 or self.substeps < 1:
            raise ValueError(f"sample_rate must be > 0 and substeps >= 1, got {self.sample_rate}, {self.substeps}")

    @property
    def force_channels(self) -> tuple[Channel, ...]:
        return tuple(Channel(label, "force") for label in self.excitation_dofs)


@dataclass(frozen=True)
class VirtualRecording:
    """Time histories of a batch of excitation levels.

    Attributes
    ----------
    sample_rate : [Hz]
    channels : force channels first, then the sensors
    data : (n_levels, n_channels, n_samples) torch tensor [SI units], differentiable
    levels : (n_levels,) excitation level of each batch member (force amplitude [N], or RMS [N]
        for a multisine, or initial modal amplitude [m] for a free decay)
    """

    sample_rate: float
    channels: tuple[Channel, ...]
    data: torch.Tensor
    levels: tuple[float, ...]

    def time_histories(self) -> list[TimeHistory]:
        """One numpy :class:`TimeHistory` per level (detached)."""
        data = self.data.detach().numpy()
        return [TimeHistory(self.sample_rate, self.channels, data[i].copy()) for i in range(len(self.levels))]


@dataclass(frozen=True)
class SteppedSineResult:
    """First-harmonic steady-state response of a stepped-sine test.

    The force at step ``j`` is ``level * cos(2 pi f_j t)``; a channel's first harmonic ``X`` is the
    complex amplitude with ``x(t) ~ Re(X exp(2 pi i f_j t))``, so ``X / level`` is the FRF.

    Attributes
    ----------
    frequency : (n_steps,) [Hz], in the order they were applied
    levels : (n_levels,) force amplitudes [N]
    sensors : the response channels
    harmonics : (n_levels, n_steps, n_sensors) complex first harmonics [SI units], differentiable
    distortion : (n_levels, n_steps, n_sensors) total harmonic distortion of each channel
        ``sqrt(sum_{k>=2} |X_k|^2) / |X_1|`` over the measured periods
    """

    frequency: np.ndarray
    levels: tuple[float, ...]
    sensors: tuple[Channel, ...]
    excitation: Channel
    harmonics: torch.Tensor
    distortion: np.ndarray

    @property
    def amplitude(self) -> torch.Tensor:
        """(n_levels, n_steps, n_sensors) first-harmonic amplitudes [SI units]."""
        return self.harmonics.abs()

    @property
    def phase(self) -> torch.Tensor:
        """(n_levels, n_steps, n_sensors) phase [rad] relative to the force."""
        return torch.angle(self.harmonics)

    def frfs(self, level_index: int) -> list[FrequencyResponse]:
        """First-harmonic FRFs ``X / level`` of one level, one per sensor, ascending in frequency."""
        order = np.argsort(self.frequency, kind="stable")
        values = self.harmonics[level_index].detach().numpy() / self.levels[level_index]
        return [
            FrequencyResponse(self.frequency[order].copy(), values[order, s].copy(), sensor, self.excitation)
            for s, sensor in enumerate(self.sensors)
        ]


def _force_pattern(model: StructuralModel, labels: Sequence[str]) -> torch.Tensor:
    pattern = torch.zeros(model.n_dofs, dtype=DTYPE)
    for label in labels:
        pattern[model.dof_index(label)] = 1.0
    return pattern


def _levels(levels: Sequence[float], name: str = "levels") -> torch.Tensor:
    values = torch.as_tensor(np.asarray(levels, dtype=float), dtype=DTYPE).reshape(-1)
    if values.numel() == 0 or not torch.isfinite(values).all():
        raise ValueError(f"{name} must be a non-empty sequence of finite numbers, got {levels!r}")
    return values


def _read_sensors(
    model: StructuralModel, sensors: Sequence[Channel], states: torch.Tensor, forces: torch.Tensor
) -> torch.Tensor:
    """Sensor signals ``(..., n_sensors)`` from states ``(..., 2n)`` and forces ``(..., n)``."""
    n = model.n_dofs
    columns = []
    accel = None
    for sensor in sensors:
        index = model.dof_index(sensor.label)
        if sensor.quantity == "displacement":
            columns.append(states[..., index])
        elif sensor.quantity == "velocity":
            columns.append(states[..., n + index])
        else:
            if accel is None:
                accel = model.forced_vector_field(states, forces)[..., n:]
            columns.append(accel[..., index])
    return torch.stack(columns, dim=-1)


def _add_noise(data: torch.Tensor, noise: Noise | None) -> torch.Tensor:
    """Add seeded noise to ``data`` ``(n_levels, n_channels, n_samples)``."""
    if noise is None or noise.relative_rms == 0:
        return data
    generator = torch.Generator().manual_seed(noise.seed)
    rms = data.detach().pow(2).mean(-1, keepdim=True).sqrt()
    return data + noise.relative_rms * rms * torch.randn(data.shape, generator=generator, dtype=DTYPE)


def _record(
    model: StructuralModel,
    setup: GvtConfig,
    waveform: Callable[[torch.Tensor], torch.Tensor],
    amplitudes: torch.Tensor,
    z0: torch.Tensor,
    n_samples: int,
    levels: torch.Tensor,
) -> VirtualRecording:
    pattern = _force_pattern(model, setup.excitation_dofs)

    def force(t: torch.Tensor) -> torch.Tensor:
        return torch.outer(waveform(t), amplitudes).unsqueeze(-1) * pattern

    states = integrate_sampled(
        model, force, z0, n_samples=n_samples, sample_rate=setup.sample_rate, substeps=setup.substeps
    )
    forces = force(torch.arange(n_samples, dtype=DTYPE) / setup.sample_rate)
    responses = _read_sensors(model, setup.sensors, states, forces)
    force_columns = forces[..., [model.dof_index(label) for label in setup.excitation_dofs]]
    data = torch.cat([force_columns, responses], dim=-1).permute(1, 2, 0)
    return VirtualRecording(
        setup.sample_rate,
        setup.force_channels + tuple(setup.sensors),
        _add_noise(data, setup.noise),
        tuple(float(a) for a in levels),
    )


def swept_sine(
    model: StructuralModel, setup: GvtConfig, sweep: SweptSine, levels: Sequence[float]
) -> VirtualRecording:
    """Swept-sine test from rest: force ``level * sweep(t)`` [N] over ``sweep.duration``, all levels batched."""
    amplitudes = _levels(levels)
    n_samples = int(round(sweep.duration * setup.sample_rate)) + 1
    z0 = torch.zeros(amplitudes.numel(), 2 * model.n_dofs, dtype=DTYPE)
    return _record(model, setup, sweep, amplitudes, z0, n_samples, amplitudes)


def multisine(
    model: StructuralModel, setup: GvtConfig, signal: Multisine, levels: Sequence[float], *, n_periods: int
) -> VirtualRecording:
    """Multisine test from rest over ``n_periods`` periods; ``levels`` are force RMS values [N].

    ``signal.period * sample_rate`` must be an integer so each period holds whole samples.
    """
    per_period = signal.period * setup.sample_rate
    if abs(per_period - round(per_period)) > 1e-9 or n_periods < 1:
        raise ValueError(
            f"signal.period * sample_rate must be an integer and n_periods >= 1, got {per_period}, {n_periods}"
        )
    amplitudes = _levels(levels)
    z0 = torch.zeros(amplitudes.numel(), 2 * model.n_dofs, dtype=DTYPE)
    return _record(
        model, setup, signal, amplitudes, z0, int(round(per_period)) * n_periods, amplitudes
    )


def free_decay(
    model: StructuralModel, setup: GvtConfig, *, mode: int, amplitudes: Sequence[float], duration: float
) -> VirtualRecording:
    """Free decay after a perfectly appropriated linear mode is released.

    Force appropriation tunes the shakers until the structure vibrates in one normal mode; the
    idealised result is the initial state ``x0 = a * phi / max|phi|``, ``v0 = 0``, where ``phi`` is
    linear mode ``mode`` (0-based, ascending) and ``a`` [m] each of ``amplitudes``. The shaker is
    then disconnected, so the recorded force channels are zero.
    """
    shapes = model.linear_modes().shapes
    if not 0 <= mode < shapes.shape[1]:
        raise ValueError(f"mode must be in 0..{shapes.shape[1] - 1}, got {mode}")
    shape = torch.as_tensor(shapes[:, mode] / np.abs(shapes[:, mode]).max(), dtype=DTYPE)
    peaks = _levels(amplitudes, "amplitudes")
    x0 = peaks.unsqueeze(-1) * shape
    z0 = torch.cat([x0, torch.zeros_like(x0)], dim=-1)
    n_samples = int(round(duration * setup.sample_rate)) + 1
    return _record(model, setup, torch.zeros_like, torch.zeros_like(peaks), z0, n_samples, peaks)


def stepped_sine(
    model: StructuralModel,
    *,
    excitation_dof: str,
    sensors: Sequence[Channel],
    frequencies: Sequence[float],
    levels: Sequence[float],
    settle_periods: int = 60,
    measure_periods: int = 4,
    steps_per_period: int = 64,
    n_harmonics: int = 5,
    carry_state: bool = True,
) -> SteppedSineResult:
    """Stepped-sine test: at each frequency (in the given order, so up or down), dwell until steady.

    The state carries over from one step to the next, as on a real shaker, so jumps of a nonlinear
    resonance appear where they would in the lab. At each step the model is integrated in the
    normalised time ``tau = f t`` (RK4, ``steps_per_period`` steps per period) for
    ``settle_periods`` then ``measure_periods`` periods; the first harmonic is the DFT of the
    measured periods at the forcing frequency (exact for harmonics below ``steps_per_period / 2``).
    ``carry_state=False`` instead starts every step from rest and runs all of them as one batch
    (much faster; right for linear or weakly nonlinear models without coexisting solutions).
    """
    if settle_periods < 0 or measure_periods < 1 or steps_per_period < 2 * (n_harmonics + 1):
        raise ValueError(
            "need settle_periods >= 0, measure_periods >= 1 and steps_per_period > 2 (n_harmonics + 1), "
            f"got {settle_periods}, {measure_periods}, {steps_per_period}"
        )
    freq = np.asarray(frequencies, dtype=float).reshape(-1)
    if freq.size == 0 or not np.all(freq > 0):
        raise ValueError(f"frequencies must be positive [Hz], got {frequencies!r}")
    amplitudes = _levels(levels)
    pattern = _force_pattern(model, [excitation_dof])
    n_measure = measure_periods * steps_per_period
    tau = torch.arange(n_measure, dtype=DTYPE) / steps_per_period
    harmonic_order = torch.arange(1, n_harmonics + 1, dtype=DTYPE)
    kernel = torch.exp(-2j * math.pi * torch.outer(tau, harmonic_order)) * (2.0 / n_measure)

    def force(t: torch.Tensor) -> torch.Tensor:
        """``(T, n_levels, 1, n)`` force at normalised times ``t`` ``(T,)`` (one per step batch)."""
        return torch.outer(torch.cos(2.0 * math.pi * t), amplitudes)[..., None, None] * pattern

    chunks = [freq[j : j + 1] for j in range(freq.size)] if carry_state else [freq]
    z = torch.zeros(amplitudes.numel(), 1, 2 * model.n_dofs, dtype=DTYPE)
    harmonics, distortion = [], []
    for chunk in chunks:
        if not carry_state:
            z = torch.zeros(amplitudes.numel(), chunk.size, 2 * model.n_dofs, dtype=DTYPE)
        period = torch.as_tensor(1.0 / chunk, dtype=DTYPE).unsqueeze(-1)
        trajectory = integrate_sampled(
            model,
            force,
            z,
            n_samples=(settle_periods + measure_periods) * steps_per_period + 1,
            sample_rate=steps_per_period,
            scale=period,
        )
        z = trajectory[-1]
        # States integrated in tau = f t are physical [m, m/s]: dz/dtau = period * dz/dt.
        states = trajectory[-n_measure - 1 : -1]
        forces = force(tau)
        signals = _read_sensors(model, sensors, states, forces)
        spectrum = torch.einsum("tlfs,tk->lfsk", signals.to(torch.complex128), kernel)
        harmonics.append(spectrum[..., 0])
        higher = spectrum[..., 1:].abs().pow(2).sum(-1).sqrt()
        distortion.append((higher / spectrum[..., 0].abs()).detach().numpy())
    return SteppedSineResult(
        freq,
        tuple(float(a) for a in amplitudes),
        tuple(sensors),
        Channel(excitation_dof, "force"),
        torch.cat(harmonics, dim=1),
        np.concatenate(distortion, axis=1),
    )


"""Simulate measured runs on a model with the measured excitation, and the response gap.

The force as recorded is resampled by FFT to the RK4 half steps, the model is integrated by
:func:`torchnnm.gvt.integrate.integrate_sampled` (fixed-step RK4, all runs of equal length batched)
from the run's initial state, and the sensor channels are read out and band-limited like the
measurement.

Initial state: ``"rest"`` (the default: a GVT record starts before the excitation),
``"fitted"`` (the free response of the near-band modes fitted to the record by linear least squares,
:mod:`torchnnm.diagnose.free_response`: for records cut from a longer test) or
``"measured"``, the state reconstructed from the band-limited channels at the first sample, projected
onto the model's modes within 5 % of the band. The projection matters: a mode outside the band has
no measured content, and the full inverse of the mode-shape matrix amplifies the noise by its
condition number (2.4e4 on the aircraft case's 30 sensors), which made the response gap of an exact
model 0.47 instead of the noise floor. Everything stays in torch, so the simulated response is differentiable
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
from .choices import INITIAL_STATES
from .free_response import BAND_MARGIN, add_fitted_free_response, free_response_basis
from .localised import LocalisedSimulator, NotConverged, supported
from .measurements import MeasuredRun

DTYPE = torch.float64


@dataclass(frozen=True)
class SimulationConfig:
    """How runs are simulated and compared.

    band : analysis band [Hz] (measurement and simulation band-limited alike)
    substeps : RK4 steps per sample interval
    transient : seconds at the start of each run left out of the gap (initial-state mismatch)
    initial_state : ``"rest"``, ``"measured"`` or ``"fitted"`` (module docstring)
    excited_band : the band the force excites [Hz], where it differs from ``band`` (lines above it
        that carry only nonlinear harmonics): its modes' decay sets the frequency-domain solver's
        padding, so a simulation on such lines is that of the excited band, read out elsewhere
    """

    band: tuple[float, float]
    substeps: int = 2
    transient: float = 0.0
    initial_state: str = "rest"
    excited_band: tuple[float, float] | None = None

    @property
    def padding_band(self) -> tuple[float, float]:
        return self.band if self.excited_band is None else self.excited_band

    def __post_init__(self) -> None:
        if not 0 <= self.band[0] < self.band[1]:
            raise ValueError(f"band must be (f_low, f_high) with 0 <= f_low < f_high [Hz], got {self.band}")
        if self.substeps < 1 or self.transient < 0:
            raise ValueError(f"substeps must be >= 1 and transient >= 0, got {self.substeps}, {self.transient}")
        if self.initial_state not in INITIAL_STATES:
            raise ValueError(f"initial_state must be one of {INITIAL_STATES}, got {self.initial_state!r}")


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


def near_band_shapes(model: StructuralModel, band: tuple[float, float]) -> np.ndarray:
    """Mass-normalised shapes ``(n, k)`` of the model's linear modes within ``BAND_MARGIN`` of ``band``."""
    modes = model.linear_modes()
    near = (modes.freq_hz >= band[0] * (1 - BAND_MARGIN)) & (modes.freq_hz <= band[1] * (1 + BAND_MARGIN))
    return modes.shapes[:, near]


def measured_initial_state(run: MeasuredRun, shapes: np.ndarray) -> np.ndarray:
    """``[x0; v0]`` (2n,) [m, m/s]: the run's reconstructed first state, least-squares projected onto
    ``shapes`` (:func:`near_band_shapes`); zeros without a reconstructed state."""
    if run.states is None:
        return np.zeros(2 * shapes.shape[0])
    x0, v0 = run.states[0][0], run.states[1][0]
    return np.concatenate([shapes @ np.linalg.lstsq(shapes, x0, rcond=None)[0],
                           shapes @ np.linalg.lstsq(shapes, v0, rcond=None)[0]])


def simulate_runs(
    model: StructuralModel, runs: Sequence[MeasuredRun], config: SimulationConfig
) -> list[torch.Tensor]:
    """Band-limited simulated responses ``(n_channels, T)`` of each run, in ``runs`` order."""
    out: list[torch.Tensor | None] = [None] * len(runs)
    n = model.n_dofs
    for (n_samples, fs, channels), members in _groups(runs).items():
        fine = 2 * config.substeps
        forces = np.stack([runs[i].excitation for i in members], axis=1)  # (T, B, n)
        # Periodic FFT resampling to n_samples * fine points keeps the spacing exactly 1 / (fs * fine).
        table = torch.as_tensor(scipy.signal.resample(forces, n_samples * fine, axis=0), dtype=DTYPE)
        z0 = torch.zeros(len(members), 2 * n, dtype=DTYPE)
        if config.initial_state == "measured":
            shapes = near_band_shapes(model, config.band)
            for b, i in enumerate(members):
                z0[b] = torch.as_tensor(measured_initial_state(runs[i], shapes))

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


def effective_samples(runs: Sequence[MeasuredRun], config: SimulationConfig, rows_per_sample: int | None = None) -> float:
    """Independent samples in the band-limited residuals of ``runs``: each run's compared samples
    (times its channels, or ``rows_per_sample``) times the band's share ``2 (f_high - f_low) / fs``
    of the sampled bandwidth. A residual band-limited to that share has that many degrees of freedom,
    so likelihoods and the BIC penalty count these, not the (correlated) samples."""
    total = 0.0
    for run in runs:
        start = int(round(config.transient * run.sample_rate))
        share = min(1.0, 2.0 * (config.band[1] - config.band[0]) / run.sample_rate)
        rows = len(run.channels) if rows_per_sample is None else rows_per_sample
        total += (run.n_samples - start) * rows * share
    return total


def run_gaps(simulated: Sequence[torch.Tensor], runs: Sequence[MeasuredRun], config: SimulationConfig) -> list[float]:
    """The gap of each run alone."""
    return [gap([s], [r], config) for s, r in zip(simulated, runs)]


SEGMENT_SECONDS = 1.0
"""Length of the time windows that group residual rows for the sandwich covariance (:mod:`.fit`)."""


def residual_segments(runs: Sequence[MeasuredRun], config: SimulationConfig, offset: int = 0) -> np.ndarray:
    """Segment id of each row of :func:`weighted_residuals` (a run's ``SEGMENT_SECONDS`` window, all channels)."""
    parts, next_id = [], offset
    for run in runs:
        start = int(round(config.transient * run.sample_rate))
        window = max(1, int(round(SEGMENT_SECONDS * run.sample_rate)))
        ids = next_id + np.arange(run.n_samples - start) // window
        parts.append(np.tile(ids, len(run.channels)))
        next_id = int(ids.max()) + 1
    return np.concatenate(parts) if parts else np.zeros(0, dtype=int)


class Simulator:
    """Band-limited responses of ``runs`` on ``model`` with added elements.

    With connection elements only, the frequency-domain Newton solver of
    :mod:`torchnnm.diagnose.localised` (no time stepping); otherwise, or where it does not converge,
    the RK4 of :func:`simulate_runs`. ``fallbacks`` counts the calls that needed RK4.

    fallback : whether a call where the Newton solver fails falls back to RK4 (the show stage), or
        raises :class:`~torchnnm.diagnose.localised.NotConverged` (the fits: a candidate whose
        response has no solution there, a softening spring that lets the structure escape, is a bad
        candidate, and a time-stepping retry would cost 10-100 times more)
    motions_of : a simulator of the same runs (on another band) whose converged connection motions
        start the Newton solves here
    """

    def __init__(self, model: StructuralModel, runs: Sequence[MeasuredRun], config: SimulationConfig, *,
                 fallback: bool = True, motions_of: Simulator | None = None) -> None:
        self.model, self.runs, self.config, self.fallback = model, list(runs), config, fallback
        initial = None
        if config.initial_state == "measured":
            shapes = near_band_shapes(model, config.band)
            initial = [measured_initial_state(run, shapes) for run in runs]
        self.localised = LocalisedSimulator(model, runs, config.band, initial, padding_band=config.padding_band)
        if motions_of is not None and motions_of.localised is not None:
            self.localised.share_motions(motions_of.localised)
        # The nominal model's near-band modes: a candidate changes them little, and one basis keeps
        # the fits comparable.
        self.free_bases = ([free_response_basis(model, run, config.band) for run in runs]
                           if config.initial_state == "fitted" else None)
        self.fallbacks = 0
        self.calls = 0

    def __call__(self, elements: Sequence[AbstractElement] = ()) -> list[torch.Tensor]:
        self.calls += 1
        signals = None
        if self.localised is not None and supported(self.model, elements):
            try:
                signals = [torch.as_tensor(s) for s in self.localised.simulate(elements)]
            except NotConverged:
                # A hysteretic element has no time-stepping form (its law needs the history).
                if not self.fallback or any(getattr(e, "has_memory", False)
                                              for e in list(self.model.elements) + list(elements)):
                    raise
                self.fallbacks += 1
        if signals is None:
            with torch.no_grad():
                signals = simulate_runs(with_elements(self.model, elements) if elements else self.model, self.runs,
                                        self.config)
        if self.free_bases is None:
            return signals
        return [torch.as_tensor(add_fitted_free_response(s.numpy(), run, basis,
                                                         int(round(self.config.transient * run.sample_rate))))
                for s, run, basis in zip(signals, self.runs, self.free_bases)]

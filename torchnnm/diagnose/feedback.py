"""The nominal linear model's response at the sensors to a force history, by FFT.

Used by the screening's output-error residual: a nonlinear element acting on the measured motion
is a force fed back into the linear structure (nonlinear identification through feedback of outputs,
NIFO; Adams and Allemang 2000), so its effect on the measured channels is, to first order, the
linear model's response to that force, and each candidate's column is that response, band-limited
and weighted like the response gap. Unlike the equation error ``f - M a - C v - K x``, this
residual carries the measurement noise as it is: the equation error multiplies the noise on the
reconstructed states by the dynamic stiffness and by the inverse of the mode-shape matrix at the
sensors (a factor up to its condition number, 2.4e4 on the aircraft case).

The response is computed in modal coordinates, from rest, by zero-padded FFT (a linear convolution):
``X(w) = Phi (Omega^2 - w^2 + i w Phi' C Phi)^-1 Phi' G(w)``, then read out as displacement,
velocity or acceleration (``i w``, ``-w^2``) at the channels. The padding covers the decay of the
modes near the band (to ``exp(-DECAY)``), capped at ``MAX_PADDING`` record lengths for a lightly
damped or undamped model. The static (zero-frequency) line is left out.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..gvt.records import Channel
from ..model import StructuralModel
from .measurements import band_limit

DECAY = 7.0  # the padding lets the near-band modes decay to exp(-DECAY) = 1e-3
MAX_PADDING = 8  # at most this many record lengths of zeros
_DERIVATIVE = {"displacement": 0, "velocity": 1, "acceleration": 2}


class LinearResponse:
    """Band-limited response ``(..., n_channels, T)`` of a model's linear part to forces ``(..., T, n)`` [N].

    model : its ``M, C, K`` are used (nonlinear elements are not)
    channels : response channels at model DOF labels; n_samples, sample_rate [Hz] : the record
    band : analysis band [Hz] the response is limited to, like the measurement
    """

    def __init__(
        self,
        model: StructuralModel,
        channels: Sequence[Channel],
        n_samples: int,
        sample_rate: float,
        band: tuple[float, float],
    ) -> None:
        modes = model.linear_modes()
        shapes, omega = modes.shapes, modes.omega
        modal_damping = shapes.T @ model.damping.numpy() @ shapes
        near = (modes.freq_hz >= 0.95 * band[0]) & (modes.freq_hz <= 1.05 * band[1]) & (omega > 0)
        ratios = np.diag(modal_damping)[near] / (2.0 * omega[near]) if near.any() else np.zeros(0)
        decay_rates = ratios * omega[near]
        tail = DECAY / decay_rates.min() if decay_rates.size and decay_rates.min() > 0 else np.inf
        self.n_samples, self.sample_rate, self.band = n_samples, sample_rate, band
        self.n_fft = int(n_samples + min(np.ceil(tail * sample_rate), MAX_PADDING * n_samples))
        w = 2.0 * np.pi * np.fft.rfftfreq(self.n_fft, 1.0 / sample_rate)
        dynamic = (np.diag(omega**2)[None] - (w**2)[:, None, None] * np.eye(len(omega))[None]
                   + 1j * w[:, None, None] * modal_damping[None])
        dynamic[0] = np.eye(len(omega))  # replaced by zero below: no static line
        rows = np.stack([shapes[model.dof_index(c.label)] for c in channels])  # (C, modes)
        readout = np.stack([(1j * w) ** _DERIVATIVE[c.quantity] for c in channels], axis=1)  # (F, C)
        # (F, C, n): channel rows of Phi (dynamic)^-1 Phi', times the readout derivative.
        transfer = np.linalg.solve(np.transpose(dynamic, (0, 2, 1)), np.broadcast_to(rows.T, (len(w),) + rows.T.shape))
        self.transfer = np.transpose(transfer, (0, 2, 1)) @ shapes.T[None] * readout[..., None]
        self.transfer[0] = 0.0

    def __call__(self, force: np.ndarray) -> np.ndarray:
        spectrum = np.fft.rfft(force, n=self.n_fft, axis=-2)  # (..., F, n)
        response = np.einsum("fcn,...fn->...cf", self.transfer, spectrum)
        signal = np.fft.irfft(response, n=self.n_fft, axis=-1)[..., : self.n_samples]
        return band_limit(signal, self.sample_rate, self.band)

"""FRF estimation and modal parameters: H1 estimator, per-level overlays, single-mode fits."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.signal

from .records import FrequencyResponse, TimeHistory


def h1_frf(
    record: TimeHistory,
    *,
    reference: str | None = None,
    segment_length: int | None = None,
    window: str = "hann",
    band: tuple[float, float] | None = None,
) -> list[FrequencyResponse]:
    """H1 estimates ``S_fy / S_ff`` (Welch averaging) of every response channel of ``record``.

    ``reference`` is the DOF label of the force channel (default: the only force channel);
    ``segment_length`` samples per segment (default: the whole record, one segment), 50 % overlap;
    ``window`` any :func:`scipy.signal.get_window` name (``"boxcar"`` for periodic data over whole
    periods). ``band`` = ``(f_min, f_max)`` [Hz] keeps only that part of the grid.
    """
    forces = [i for i, c in enumerate(record.channels) if c.quantity == "force"]
    if reference is not None:
        forces = [i for i in forces if record.channels[i].label == reference]
    if len(forces) != 1:
        raise ValueError(
            f"need exactly one force channel{'' if reference is None else ' at ' + reference}, "
            f"found {[str(record.channels[i]) for i in forces]}"
        )
    force = record.data[forces[0]]
    n = segment_length or force.size
    options = dict(fs=record.sample_rate, window=window, nperseg=n, noverlap=n // 2, detrend=False)
    frequency, s_ff = scipy.signal.welch(force, **options)
    keep = slice(None) if band is None else (frequency >= band[0]) & (frequency <= band[1])
    out = []
    for i, channel in enumerate(record.channels):
        if channel.quantity == "force":
            continue
        _, s_fy = scipy.signal.csd(force, record.data[i], **options)
        out.append(FrequencyResponse(frequency[keep], (s_fy / s_ff)[keep], channel, record.channels[forces[0]]))
    return out


@dataclass(frozen=True)
class ModalEstimate:
    """One mode identified from an FRF band.

    Attributes
    ----------
    frequency : undamped natural frequency [Hz]
    damping_ratio : viscous damping ratio [-]
    residual : relative RMS misfit of the rational fit over the band [-]
    """

    frequency: float
    damping_ratio: float
    residual: float


def fit_mode(frf: FrequencyResponse, band: tuple[float, float], *, iterations: int = 10) -> ModalEstimate:
    """Single-mode rational fit ``H = (a0 + a1 s + a2 s^2) / (s^2 + b1 s + b0)`` over ``band`` [Hz].

    Levy's linearised least squares (real coefficients, ``s = i w``, frequency normalised by the
    band centre) refined by Sanathanan-Koerner iterations (each equation weighted by the previous
    ``1 / |denominator|``, which removes Levy's bias); ``w_n = sqrt(b0)``, ``zeta = b1 / (2 w_n)``.
    Mobilities and inertances are first divided by ``s`` or ``s^2`` (from the response channel's
    quantity), so the fit is on the receptance, where the quadratic numerator absorbs the residual
    contribution of the other modes.
    """
    mask = (frf.frequency >= band[0]) & (frf.frequency <= band[1])
    if mask.sum() < 6:
        raise ValueError(f"band {band} Hz holds {mask.sum()} FRF lines; need at least 6")
    centre = 2.0 * np.pi * 0.5 * (band[0] + band[1])
    s = 1j * 2.0 * np.pi * frf.frequency[mask] / centre
    order = {"displacement": 0, "velocity": 1, "acceleration": 2}[frf.response.quantity]
    h = frf.values[mask] / (s * centre) ** order
    weight = np.full(s.shape, 1.0 / np.abs(h).max())
    for _ in range(iterations + 1):
        columns = np.stack([np.ones_like(s), s, s * s, -h * s, -h], axis=1) * weight[:, None]
        target = h * s * s * weight
        system = np.concatenate([columns.real, columns.imag])
        rhs = np.concatenate([target.real, target.imag])
        (a0, a1, a2, b1, b0), *_ = np.linalg.lstsq(system, rhs, rcond=None)
        weight = 1.0 / np.abs(s * s + b1 * s + b0)
    if b0 <= 0:
        raise ValueError(f"no resonance found in band {band} Hz (fitted b0 = {b0:.3g} <= 0)")
    omega = np.sqrt(b0)
    fitted = (a0 + a1 * s + a2 * s * s) / (s * s + b1 * s + b0)
    residual = float(np.linalg.norm(fitted - h) / np.linalg.norm(h))
    return ModalEstimate(float(omega * centre / (2.0 * np.pi)), float(b1 / (2.0 * omega)), residual)


def modal_parameters_per_level(
    frfs: Sequence[FrequencyResponse], band: tuple[float, float]
) -> list[ModalEstimate]:
    """:func:`fit_mode` of each FRF (one per excitation level) over the same ``band`` [Hz]."""
    return [fit_mode(frf, band) for frf in frfs]


def homogeneity_deviation(frfs: Sequence[FrequencyResponse]) -> np.ndarray:
    """Max relative deviation ``max_w |H_k - H_0| / max_w |H_0|`` of each FRF from the first.

    FRFs of one channel pair at increasing levels on a common grid; a linear structure gives zeros
    (homogeneity), a nonlinear one grows with level. Returns ``(len(frfs),)``.
    """
    reference = frfs[0]
    for frf in frfs[1:]:
        if frf.frequency.shape != reference.frequency.shape or not np.allclose(frf.frequency, reference.frequency):
            raise ValueError("FRFs must share one frequency grid for the homogeneity check")
    scale = np.abs(reference.values).max()
    return np.array([np.abs(frf.values - reference.values).max() / scale for frf in frfs])

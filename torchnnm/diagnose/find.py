"""Find: where simulation and measurement disagree, per resonance band and per level.

For each run the FRF ``Y / F`` (H1, one segment) of measurement and simulation is taken in a band
around each linear mode of the model; a single-mode rational fit (:func:`torchnnm.gvt.fit_mode`)
of each gives frequency and damping. Reported per band and level: the relative frequency shift,
the damping-ratio change, the peak-amplitude ratio and the band FRF error, and whether the shift
is significant against the noise: the frequency of a mode is known to about
``sigma_f / f = max(zeta * residual, 1 / (4 f T))`` (half-power width times the fit's relative
misfit, or a quarter of a frequency line), and a shift beyond ``3 sigma_f`` is significant.
A band whose shifts or damping changes vary across levels beyond the noise is amplitude-dependent
(a missing nonlinearity); one that disagrees alike at every level is amplitude-independent (a
linear model error).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..gvt.frf import fit_mode, h1_frf
from ..gvt.records import Channel, TimeHistory
from ..model import StructuralModel
from .measurements import MeasuredRun


@dataclass(frozen=True)
class BandSummary:
    """One resonance band: ``kind`` over levels, frequency and damping trends with amplitude."""

    band_hz: tuple[float, float]
    mode: int
    kind: str
    frequency_trend: float
    damping_trend: float
    sensor: str


def affected_band(bands: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The report band that carries the discrepancy: amplitude-dependent first, then the steepest trend."""
    if not bands:
        return None
    rank = {"amplitude_dependent": 0, "amplitude_independent": 1, "none": 2}
    return min(bands, key=lambda b: (rank[b["kind"]], -abs(b["freq_shift_trend_per_log_amplitude"])))


def mode_bands(model: StructuralModel, analysis_band: tuple[float, float], record_seconds: float) -> list[tuple[int, tuple[float, float]]]:
    """Bands ``f_j (1 -+ w)`` around the linear modes inside the analysis band, split at midpoints."""
    freq = model.linear_modes().freq_hz
    bands = []
    for j, f in enumerate(freq):
        if not analysis_band[0] < f < analysis_band[1]:
            continue
        half = max(0.12 * f, 8.0 / record_seconds)
        low = max(f - half, 0.5 * (freq[j - 1] + f) if j > 0 else 0.0, analysis_band[0])
        high = min(f + half, 0.5 * (freq[j + 1] + f) if j + 1 < freq.size else np.inf, analysis_band[1])
        bands.append((j, (float(low), float(high))))
    return bands


def _frfs(model: StructuralModel, run: MeasuredRun, response: np.ndarray, band: tuple[float, float]) -> list:
    """FRFs of every response channel over the force at the most excited DOF."""
    excitation = int(np.argmax(np.sqrt(np.mean(run.force**2, axis=0))))
    force_channel = Channel(model.dof_labels[excitation], "force")
    record = TimeHistory(run.sample_rate, (force_channel,) + run.channels,
                         np.vstack([run.force[:, excitation], response]))
    # The force is band-limited: outside the analysis band S_ff is zero and those lines are dropped.
    with np.errstate(invalid="ignore", divide="ignore"):
        return h1_frf(record, band=band)


def find_discrepancies(
    model: StructuralModel, runs: Sequence[MeasuredRun], simulated: Sequence[np.ndarray],
    analysis_band: tuple[float, float],
) -> tuple[list[dict[str, Any]], list[BandSummary]]:
    """Per band and level discrepancy records (report entries) and one summary per band."""
    seconds = min(run.n_samples / run.sample_rate for run in runs)
    order = np.argsort([run.amplitude for run in runs], kind="stable")
    records: list[dict[str, Any]] = []
    summaries = []
    for mode, band in mode_bands(model, analysis_band, seconds):
        rows = []
        for i in order:
            run = runs[i]
            measured = _frfs(model, run, run.response, band)
            predicted = _frfs(model, run, simulated[i], band)
            if measured[0].frequency.size < 6:
                continue
            peaks = [np.abs(h.values).max() for h in measured]
            s = int(np.argmax(peaks))
            try:
                fit_meas = fit_mode(measured[s], band)
                fit_sim = fit_mode(predicted[s], band)
            except ValueError:
                continue
            seconds_run = run.n_samples / run.sample_rate
            sigma = max(abs(fit_meas.damping_ratio) * fit_meas.residual, 0.25 / (fit_sim.frequency * seconds_run))
            shift = (fit_meas.frequency - fit_sim.frequency) / fit_sim.frequency
            sensor_errors = {
                str(m.response): float(np.linalg.norm(m.values - p.values) / np.linalg.norm(m.values))
                for m, p in zip(measured, predicted)
            }
            rows.append({
                "band_hz": [round(band[0], 4), round(band[1], 4)],
                "mode": mode + 1,
                "level": run.level,
                "run": run.name,
                "use": run.use,
                "sensor": str(measured[s].response),
                "freq_measured_hz": fit_meas.frequency,
                "freq_simulated_hz": fit_sim.frequency,
                "freq_shift_rel": shift,
                "freq_sigma_rel": sigma,
                "damping_measured": fit_meas.damping_ratio,
                "damping_simulated": fit_sim.damping_ratio,
                "damping_change": fit_meas.damping_ratio - fit_sim.damping_ratio,
                "peak_ratio": float(peaks[s] / np.abs(predicted[s].values).max()),
                "response_error": sensor_errors[str(measured[s].response)],
                "sensor_errors": sensor_errors,
                "significant": bool(abs(shift) > 3.0 * sigma or sensor_errors[str(measured[s].response)] > 0.1),
                "amplitude": run.amplitude,
            })
        if not rows:
            continue
        shifts = np.array([r["freq_shift_rel"] for r in rows])
        dampings = np.array([r["damping_change"] for r in rows])
        sigmas = np.array([r["freq_sigma_rel"] for r in rows])
        zeta = np.array([abs(r["damping_measured"]) for r in rows])
        amplitude = np.log(np.array([r["amplitude"] for r in rows]))
        varies = (shifts.max() - shifts.min() > 3.0 * sigmas.max()) or (
            dampings.max() - dampings.min() > 3.0 * max(zeta.max() * 0.05, 1e-4)
        )
        significant = any(r["significant"] for r in rows)
        kind = "amplitude_dependent" if varies and significant else (
            "amplitude_independent" if significant else "none")
        trend = lambda y: float(np.polyfit(amplitude, y, 1)[0]) if len(rows) > 1 and np.ptp(amplitude) > 0 else 0.0
        for r in rows:
            r["kind"] = kind
        records += rows
        summaries.append(BandSummary(band, mode + 1, kind, trend(shifts), trend(dampings), rows[-1]["sensor"]))
    return records, summaries

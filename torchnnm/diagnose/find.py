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

Stepped-sine (FRF) runs get the same table from their measured first-harmonic FRFs against the
model's at the same force amplitude (:func:`find_frf_discrepancies`): there a frequency is known to
a quarter of the local line spacing, and the trends are against the controlled force amplitude.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..gvt.frf import fit_mode, h1_frf
from ..gvt.records import Channel, FrequencyResponse, TimeHistory
from ..model import StructuralModel
from .frf_runs import FrfRun
from .measurements import MeasuredRun
from .relative_motion import LevelResponses, RelativeMotionTrend, measured_pairs, relative_motion_trend


@dataclass(frozen=True)
class BandSummary:
    """One resonance band: ``kind`` over levels, frequency and damping trends with amplitude."""

    band_hz: tuple[float, float]
    mode: int
    kind: str
    frequency_trend: float
    damping_trend: float
    sensor: str

    def as_dict(self) -> dict[str, Any]:
        """The report's ``bands`` / ``frf_bands`` entry."""
        return {"band_hz": list(self.band_hz), "mode": self.mode, "kind": self.kind, "sensor": self.sensor,
                "freq_shift_trend_per_log_amplitude": self.frequency_trend,
                "damping_trend_per_log_amplitude": self.damping_trend}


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


def _row(band: tuple[float, float], mode: int, run: MeasuredRun | FrfRun, measured: list, predicted: list,
         resolution_hz: float) -> dict[str, Any] | None:
    """One report row: single-mode fits of the most responsive channel's measured and model FRFs;
    None when the band holds too few lines or no resonance. ``resolution_hz``: the frequency
    resolution (1 / record length, or the local line spacing)."""
    if measured[0].frequency.size < 6:
        return None
    peaks = [np.abs(h.values).max() for h in measured]
    s = int(np.argmax(peaks))
    try:
        fit_meas = fit_mode(measured[s], band)
        fit_sim = fit_mode(predicted[s], band)
    except ValueError:
        return None
    sigma = max(abs(fit_meas.damping_ratio) * fit_meas.residual, 0.25 * resolution_hz / fit_sim.frequency)
    shift = (fit_meas.frequency - fit_sim.frequency) / fit_sim.frequency
    sensor_errors = {
        str(m.response): float(np.linalg.norm(m.values - p.values) / np.linalg.norm(m.values))
        for m, p in zip(measured, predicted)
    }
    return {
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
    }


def _summary(rows: list[dict[str, Any]], band: tuple[float, float], mode: int) -> BandSummary:
    """Band kind over the levels (rows in ascending level) and the trends per log amplitude; sets
    each row's ``kind``."""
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
    return BandSummary(band, mode + 1, kind, trend(shifts), trend(dampings), rows[-1]["sensor"])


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
            row = _row(band, mode, run, _frfs(model, run, run.response, band), _frfs(model, run, simulated[i], band),
                       run.sample_rate / run.n_samples)
            if row is not None:
                rows.append(row)
        if rows:
            summaries.append(_summary(rows, band, mode))
            records += rows
    return records, summaries


def _band_frfs(model: StructuralModel, run: FrfRun, values: np.ndarray, band: tuple[float, float]) -> list:
    inside = (run.frequency >= band[0]) & (run.frequency <= band[1])
    reference = Channel(model.dof_labels[run.excitation_dof], "force")
    return [FrequencyResponse(run.frequency[inside], row[inside], channel, reference)
            for channel, row in zip(run.channels, values)]


def find_frf_discrepancies(
    model: StructuralModel, runs: Sequence[FrfRun], predicted: Sequence[np.ndarray],
    analysis_band: tuple[float, float],
) -> tuple[list[dict[str, Any]], list[BandSummary]]:
    """:func:`find_discrepancies` for FRF runs: ``predicted[i]`` (n_channels, k) is the model's
    first-harmonic FRF of ``runs[i]`` at its force amplitude, in each channel's quantity. Levels are
    the force amplitudes [N]; rows carry ``amplitude`` = that amplitude. A level whose measured fit
    has no positive damping or no frequency inside the band gives no row (the lines miss that mode)."""
    if not runs:
        return [], []
    spacing = min(float(np.median(np.diff(run.frequency))) for run in runs if run.n_lines > 1)
    order = np.argsort([run.amplitude for run in runs], kind="stable")
    records: list[dict[str, Any]] = []
    summaries = []
    for mode, band in mode_bands(model, analysis_band, 1.0 / spacing):
        rows = []
        for i in order:
            run = runs[i]
            inside = run.frequency[(run.frequency >= band[0]) & (run.frequency <= band[1])]
            if inside.size < 2:
                continue
            row = _row(band, mode, run, _band_frfs(model, run, run.values, band),
                       _band_frfs(model, run, predicted[i], band),
                       float(np.median(np.diff(inside))))
            # The stepped lines cluster where the test engineer expected modes: a model mode whose
            # band they miss gives a fit of a neighbour's tail, not a resonance of its own.
            if row is not None and row["damping_measured"] > 0 and band[0] < row["freq_measured_hz"] < band[1]:
                rows.append({**row, "force_amplitude_n": run.amplitude})
        if rows:
            summaries.append(_summary(rows, band, mode))
            records += rows
    return records, summaries


def find_relative_motion(
    model: StructuralModel, locations: Sequence[Sequence[str]], analysis_band: tuple[float, float], *,
    runs: Sequence[MeasuredRun] = (), simulated: Sequence[np.ndarray] = (),
    frf_runs: Sequence[FrfRun] = (), frf_predicted: Sequence[np.ndarray] = (),
) -> list[RelativeMotionTrend]:
    """Per band, the relative motion across every measured two-DOF connection among ``locations``,
    over the levels of each kind of run (:mod:`~torchnnm.diagnose.relative_motion`); ``simulated`` /
    ``frf_predicted`` are the nominal model's responses to ``runs`` / ``frf_runs``."""
    trends: list[RelativeMotionTrend] = []
    if runs:
        seconds = min(run.n_samples / run.sample_rate for run in runs)
        levels = [LevelResponses(run.name, run.amplitude, _frfs(model, run, run.response, analysis_band),
                                 _frfs(model, run, sim, analysis_band)) for run, sim in zip(runs, simulated)]
        for mode, band in mode_bands(model, analysis_band, seconds):
            trends += _trends(model, locations, "time_history", mode, band, levels)
    if frf_runs:
        spacing = min(float(np.median(np.diff(run.frequency))) for run in frf_runs if run.n_lines > 1)
        levels = [LevelResponses(run.name, run.amplitude, _band_frfs(model, run, run.values, analysis_band),
                                 _band_frfs(model, run, predicted, analysis_band))
                  for run, predicted in zip(frf_runs, frf_predicted)]
        for mode, band in mode_bands(model, analysis_band, 1.0 / spacing):
            trends += _trends(model, locations, "frf", mode, band, levels)
    return trends


def _trends(model: StructuralModel, locations: Sequence[Sequence[str]], kind: Literal["frf", "time_history"],
            mode: int, band: tuple[float, float], levels: list[LevelResponses]) -> list[RelativeMotionTrend]:
    levels = sorted((level for level in levels if level.measured and level.measured[0].frequency.size >= 3),
                    key=lambda level: level.amplitude)
    if len(levels) < 2:
        return []
    found = (relative_motion_trend(model, pair, kind, mode + 1, band, levels)
             for pair in measured_pairs(locations, levels[0].measured))
    return [t for t in found if t is not None]

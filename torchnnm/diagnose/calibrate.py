"""Linear calibration on the lowest level, and whether the discrepancy depends on the level.

A GVT engineer updates the linear model on the lowest force level, where the joints behave
linearly, before looking for a nonlinearity at the higher ones: an FE model is rarely within the
noise of a test (a few per cent of stiffness spread over the structure), and a nonlinear candidate
fitted on top of such errors absorbs them and is misnamed. The calibration here changes the natural
frequency and the damping ratio of every model mode inside the analysis band and keeps the mode
shapes:

    K' = K + sum_j w_j^2 (s_j^2 - 1) (M phi_j)(M phi_j)',
    C' = C + sum_j 2 zeta_j w_j (s_j z_j - 1) (M phi_j)(M phi_j)',

with mass-normalised shapes ``phi_j``, so that mode ``j`` has the frequency ``s_j w_j`` and the
damping ratio ``z_j zeta_j`` (exactly, for the modal part of ``C``). The factors ``s_j``, ``z_j``
are fitted by Levenberg-Marquardt on the estimation run of the lowest force level.

The calibrated model then tells a linear discrepancy from a nonlinear one: a linear model error
leaves every level with about the same relative gap, a nonlinear effect leaves the higher levels
with more. :data:`LEVEL_FACTOR` is the line between them.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model import StructuralModel
from .fit import FitResult, FitStatus, fit_parameters
from .free_response import BAND_MARGIN
from .frf_runs import FrfRun, frf_gap, frf_residuals, frf_segments
from .localised import NotConverged
from .measurements import MeasuredRun
from .simulate import SimulationConfig, Simulator, residual_segments, run_gaps, weighted_residuals

FREQUENCY_FACTORS = (0.8, 1.25)
DAMPING_FACTORS = (0.1, 10.0)
"""Plausible linear-model corrections. A mode the lowest level hardly excites takes any value in the
fit (a damping factor of 1e5 was seen on the test bed) and then dominates the higher levels'
residual; such a mode is left as it is and the others are refitted."""
LEVEL_FACTOR = 2.0
"""A run whose calibrated gap exceeds this factor times the calibration run's (and its own noise
floor's ``NONE_FACTOR``) shows a level-dependent, i.e. nonlinear, discrepancy."""
CALIBRATION_ITERATIONS = 6


@dataclass(frozen=True)
class LinearCalibration:
    """The lowest level's linear calibration and the calibrated gaps of every estimation run.

    modes : 0-based model modes calibrated; frequency_factors, damping_factors : ``s_j``, ``z_j``
    run : the calibration run's name; gap_before, gap_after : its gap on the nominal and calibrated model
    run_gaps : calibrated gap of each estimation run (time histories, then FRF runs), by name
    level_dependent : whether some run's calibrated gap lies beyond :data:`LEVEL_FACTOR` of the
        calibration run's (module docstring)
    model : the calibrated model
    """

    modes: tuple[int, ...]
    frequency_factors: np.ndarray
    damping_factors: np.ndarray
    run: str
    gap_before: float
    gap_after: float
    run_gaps: dict[str, float]
    level_dependent: bool
    model: StructuralModel

    def as_dict(self, model: StructuralModel) -> dict[str, Any]:
        freq = model.linear_modes().freq_hz
        return {"run": self.run, "gap_before": self.gap_before, "gap_after": self.gap_after,
                "level_dependent": self.level_dependent, "run_gaps": self.run_gaps,
                "modes": [{"mode": j + 1, "freq_hz_nominal": float(freq[j]), "freq_hz": float(freq[j] * s),
                           "frequency_factor": float(s), "damping_factor": float(z)}
                          for j, s, z in zip(self.modes, self.frequency_factors, self.damping_factors)]}


def in_band_modes(model: StructuralModel, band: tuple[float, float]) -> list[int]:
    """0-based elastic modes within ``BAND_MARGIN`` of ``band`` [Hz]."""
    freq = model.linear_modes().freq_hz
    return [j for j, f in enumerate(freq) if f > 0 and band[0] * (1 - BAND_MARGIN) <= f <= band[1] * (1 + BAND_MARGIN)]


def calibrated_model(model: StructuralModel, modes: Sequence[int], frequency_factors: Sequence[float],
                     damping_factors: Sequence[float]) -> StructuralModel:
    """``model`` with modes ``modes`` at ``s_j`` times their frequency and ``z_j`` times their damping ratio."""
    linear = model.linear_modes()
    modes = list(modes)
    left = model.mass.numpy() @ linear.shapes[:, modes]
    omega = linear.omega[modes]
    s, z = np.asarray(frequency_factors, dtype=float), np.asarray(damping_factors, dtype=float)
    modal_damping = np.diag(linear.shapes[:, modes].T @ model.damping.numpy() @ linear.shapes[:, modes])
    stiffness = model.stiffness.numpy() + (left * (omega**2 * (s**2 - 1.0))) @ left.T
    damping = model.damping.numpy() + (left * (modal_damping * (s * z - 1.0))) @ left.T
    return StructuralModel(model.mass, stiffness, list(model.elements), dof_labels=model.dof_labels,
                           name=model.name, damping=damping)


class _Gaps:
    """Gaps and weighted residuals of a model on time-history and FRF runs."""

    def __init__(self, runs: Sequence[MeasuredRun], frf_runs: Sequence[FrfRun], config: SimulationConfig) -> None:
        self.runs, self.frf_runs, self.config = list(runs), list(frf_runs), config

    def residual(self, model: StructuralModel) -> np.ndarray:
        parts = []
        if self.runs:
            parts.append(weighted_residuals(Simulator(model, self.runs, self.config, fallback=False)(), self.runs,
                                            self.config).numpy())
        if self.frf_runs:
            parts.append(frf_residuals(model, [], self.frf_runs))
        return np.concatenate(parts)

    def gaps(self, model: StructuralModel) -> list[float]:
        time = run_gaps(Simulator(model, self.runs, self.config)(), self.runs, self.config) if self.runs else []
        return list(time) + [frf_gap(model, [], [run]) for run in self.frf_runs]

    @property
    def segments(self) -> np.ndarray:
        time = residual_segments(self.runs, self.config)
        offset = int(time.max()) + 1 if time.size else 0
        return np.concatenate([time, frf_segments(self.frf_runs, offset)]).astype(int)

    @property
    def n_pairs(self) -> int:
        return sum(len(r.channels) for r in self.runs) + sum(len(r.channels) for r in self.frf_runs)


def _fit_factors(model: StructuralModel, modes: Sequence[int], lowest: _Gaps) -> FitResult | None:
    """Frequency and damping factors of ``modes`` fitted on the calibration run (``None`` if it diverges)."""
    m = len(modes)

    def residual(values: np.ndarray) -> np.ndarray:
        try:
            return lowest.residual(calibrated_model(model, modes, values[:m], values[m:]))
        except (np.linalg.LinAlgError, ValueError) as err:  # a factor that makes K or C unusable
            raise NotConverged(f"calibration factors {values.tolist()}: {err}") from None

    fit = fit_parameters(residual, np.ones(2 * m), n_pairs=lowest.n_pairs, segments=lowest.segments,
                         max_iterations=CALIBRATION_ITERATIONS)
    return None if fit.status == FitStatus.DIVERGED else fit


def calibrate_lowest_level(
    model: StructuralModel,
    runs: Sequence[MeasuredRun],
    frf_runs: Sequence[FrfRun],
    noise_floors: Sequence[float | None],
    config: SimulationConfig,
    *,
    none_factor: float,
    observed: Sequence[int] | None = None,
) -> LinearCalibration | None:
    """Calibrate on the lowest-level estimation run and judge the level dependence (module docstring).

    runs, frf_runs : the estimation runs; noise_floors : per time-history run (``None`` unknown)
    none_factor : a run within this factor of its noise floor needs no explanation
    observed : 0-based modes the excitation analysis found excited and coherent (default: every
        in-band mode); only these are calibrated

    Returns ``None`` when there is nothing to calibrate: fewer than two force levels, no mode in the
    band, or a lowest level the nominal model already reproduces to within ``none_factor`` of its
    noise floor.
    """
    levels = [(run.amplitude, "time", i) for i, run in enumerate(runs)]
    levels += [(run.amplitude, "frf", i) for i, run in enumerate(frf_runs)]
    if len({round(a, 12) for a, _, _ in levels}) < 2:
        return None
    modes = [j for j in in_band_modes(model, config.band) if observed is None or j in observed]
    if not modes:
        return None
    _, kind, index = min(levels)
    lowest = _Gaps([runs[index]] if kind == "time" else [], [frf_runs[index]] if kind == "frf" else [], config)
    floor = noise_floors[index] if kind == "time" else None
    nominal_gap = lowest.gaps(model)[0]
    if floor is not None and nominal_gap <= none_factor * floor:
        return None
    while True:
        fit = _fit_factors(model, modes, lowest)
        if fit is None:
            return None
        m = len(modes)
        plausible = [(FREQUENCY_FACTORS[0] <= s <= FREQUENCY_FACTORS[1]) and (DAMPING_FACTORS[0] <= z <= DAMPING_FACTORS[1])
                     for s, z in zip(fit.values[:m], fit.values[m:])]
        if all(plausible):
            break
        modes = [j for j, ok in zip(modes, plausible) if ok]
        if not modes:
            return None
    calibrated = calibrated_model(model, modes, fit.values[:m], fit.values[m:])
    every = _Gaps(runs, frf_runs, config)
    gaps = every.gaps(calibrated)
    calibration_gap = gaps[index if kind == "time" else len(runs) + index]
    floors = list(noise_floors) + [None] * len(frf_runs)
    reference = max(calibration_gap, floor or 0.0)
    level_dependent = any(g > max(LEVEL_FACTOR * reference, none_factor * (f or 0.0)) for g, f in zip(gaps, floors))
    names = [r.name for r in runs] + [r.name for r in frf_runs]
    return LinearCalibration(tuple(modes), fit.values[:m].copy(), fit.values[m:].copy(),
                             names[index if kind == "time" else len(runs) + index], nominal_gap, calibration_gap,
                             dict(zip(names, gaps)), level_dependent, calibrated)

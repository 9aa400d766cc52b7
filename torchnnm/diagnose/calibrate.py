"""Linear calibration on the lowest level, and whether the discrepancy depends on the level.

A GVT engineer updates the linear model on the lowest force level, where the joints behave
linearly, before looking for a nonlinearity at the higher ones: an FE model is rarely within the
noise of a test (a few per cent of stiffness spread over the structure), and a nonlinear candidate
fitted on top of such errors absorbs them and is misnamed. The calibration here is a sensitivity
update of the physical stiffness of every connection and of the damping ratio of every observed
in-band mode:

    K' = K + sum_c (f_c - 1) k_c b_c b_c',
    C' = C + sum_j 2 zeta_j w_j (z_j - 1) (M phi_j)(M phi_j)',

with ``k_c`` the nominal stiffness of connection ``c`` (``b_c`` its localisation vector) and the
nominal mass-normalised shapes ``phi_j``. A change of frequencies alone cannot do: spring errors
also change the mode shapes, and at 2 % errors per spring the shapes alone left a gap of 10-100
times the noise. The factors are fitted by Levenberg-Marquardt on the estimation run of the lowest
force level; a connection or mode whose factor leaves the plausible range is left as it is.

The calibrated model then tells a linear discrepancy from a nonlinear one: a linear model error
leaves every level with about the same relative gap, before the calibration and after it; a
nonlinear effect does not. :data:`LEVEL_FACTOR` and :data:`LEVEL_SPREAD` are the lines between them,
drawn between runs of one kind (time histories, stepped-sine FRFs), whose gaps are different measures.
"""
from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model import StructuralModel
from .fit import FitResult, FitStatus, fit_parameters
from .free_response import BAND_MARGIN
from .frf_runs import FrfRun, frf_gap, frf_residuals, frf_segments
from .candidates import LINEAR_DAMPING, LINEAR_STIFFNESS, Location
from .candidates import connections as connections_of
from .localised import NotConverged
from .measurements import MeasuredRun
from .update import modal_damping_ratios
from .simulate import SimulationConfig, Simulator, residual_segments, run_gaps, weighted_residuals

STIFFNESS_FACTORS = (0.5, 2.0)
DAMPING_FACTORS = (0.1, 10.0)
"""Plausible linear-model corrections. A parameter the lowest level hardly constrains takes any
value in the fit (a damping factor of 1e5 was seen on the test bed) and then dominates the higher
levels' residual; such a parameter is left as it is and the others are refitted."""
OWN_SIGMAS = 4.0
"""A calibrated factor is a candidate localised error only this many of its own standard deviations
away from the others (a 0.8 % damping change with a 38 % uncertainty stood out of equally small ones)."""
LEVEL_SPREAD = 0.1
"""A linear model error leaves the same relative gap at every level: nominal gaps that differ by more
than this share from the calibration run's make the discrepancy level-dependent (a Coulomb joint's
gap fell from 0.33 to 0.21 with the level, and the linear calibration could not explain its lowest
level better than 30x its noise floor)."""
LEVEL_FACTOR = 2.0
"""A run whose calibrated gap exceeds this factor times the calibration run's (and its own noise
floor's ``NONE_FACTOR``) shows a level-dependent, i.e. nonlinear, discrepancy."""
CALIBRATION_ITERATIONS = 6


@dataclass(frozen=True)
class LinearCalibration:
    """The lowest level's linear calibration and the calibrated gaps of every estimation run.

    stiffness_terms, stiffness_factors : calibrated stiffness terms (connections, or modes on a model with
        too many connections) and their factors ``f``
    modes, damping_factors : 0-based model modes and their damping-ratio factors ``z_j``
    run : the calibration run's name; gap_before, gap_after : its gap on the nominal and calibrated model
    run_gaps : calibrated gap of each estimation run (time histories, then FRF runs), by name
    level_dependent : whether some run's calibrated gap lies beyond :data:`LEVEL_FACTOR` of the
        calibration run's, or its nominal gap differs by more than :data:`LEVEL_SPREAD` from the
        calibration run's (module docstring)
    model : the calibrated model
    """

    stiffness_terms: tuple[StiffnessTerm, ...]
    stiffness_factors: np.ndarray
    modes: tuple[int, ...]
    damping_factors: np.ndarray
    stiffness_sigma: np.ndarray
    damping_sigma: np.ndarray
    run: str
    gap_before: float
    gap_after: float
    run_gaps: dict[str, float]
    level_dependent: bool
    model: StructuralModel

    def localised_error(self) -> LocalisedError | None:
        """The calibrated factor that stands out most from the others of its kind (stiffness terms,
        damping factors): its distance from their median in robust standard deviations (1.4826 MAD)
        of them, among the factors at least :data:`OWN_SIGMAS` of their own standard deviations from
        that median; ``None`` when there is no such factor with 3 others to compare with."""
        best = None
        for kind, names, factors, sigmas in (
                (LINEAR_STIFFNESS, [t.name for t in self.stiffness_terms], self.stiffness_factors,
                 self.stiffness_sigma),
                (LINEAR_DAMPING, list(self.modes), self.damping_factors, self.damping_sigma)):
            factors = np.asarray(factors, dtype=float)
            for position in range(factors.size):
                others = np.delete(factors, position)
                if others.size < 3:
                    continue
                spread = 1.4826 * float(np.median(np.abs(others - np.median(others))))
                deviation = abs(float(factors[position]) - float(np.median(others)))
                if not deviation >= OWN_SIGMAS * float(sigmas[position]):
                    continue  # not significant against the factor's own uncertainty
                score = float("inf") if spread == 0.0 else deviation / spread
                if best is None or score > best.sigmas:
                    best = LocalisedError(kind, names[position], float(factors[position]), float(sigmas[position]),
                                          score, self.stiffness_terms[position] if kind == LINEAR_STIFFNESS else None)
        return best

    def as_dict(self, model: StructuralModel) -> dict[str, Any]:
        freq, calibrated = model.linear_modes().freq_hz, self.model.linear_modes().freq_hz
        return {"run": self.run, "gap_before": self.gap_before, "gap_after": self.gap_after,
                "level_dependent": self.level_dependent, "run_gaps": self.run_gaps,
                "stiffness": [{"term": t.name, "stiffness_nominal": t.nominal, "factor": float(f)}
                              for t, f in zip(self.stiffness_terms, self.stiffness_factors)],
                "modes": [{"mode": j + 1, "freq_hz_nominal": float(freq[j]), "freq_hz": float(calibrated[j]),
                           "damping_factor": float(z)} for j, z in zip(self.modes, self.damping_factors)]}


def in_band_modes(model: StructuralModel, band: tuple[float, float]) -> list[int]:
    """0-based elastic modes within ``BAND_MARGIN`` of ``band`` [Hz]."""
    freq = model.linear_modes().freq_hz
    return [j for j, f in enumerate(freq) if f > 0 and band[0] * (1 - BAND_MARGIN) <= f <= band[1] * (1 + BAND_MARGIN)]


@dataclass(frozen=True)
class LocalisedError:
    """A calibrated factor that may be a localised linear error.

    kind : ``linear_stiffness_error`` or ``linear_damping_error``; name : its term (a connection name,
    ``"mode j"``) or 0-based mode; factor, sigma : the calibrated factor and its standard deviation;
    sigmas : its distance from 1 in robust standard deviations of the others; term : the stiffness term
    """

    kind: str
    name: str | int
    factor: float
    sigma: float
    sigmas: float
    term: StiffnessTerm | None = None

    def effect(self, model: StructuralModel) -> dict[str, Any]:
        """The report's effect entry: a stiffness change ``k`` [N/m] or a damping-ratio change ``dzeta``."""
        if self.kind == LINEAR_STIFFNESS:
            labels = self.term.name.split("-") if not self.term.name.startswith("mode ") else []
            value, sigma, key = (self.factor - 1.0) * self.term.nominal, self.sigma * self.term.nominal, "k"
            entry = {"type": self.kind, "dofs": labels}
            if not labels:
                entry["mode"] = int(self.term.name.split()[1])
        else:
            zeta = float(modal_damping_ratios(model)[self.name])
            value, sigma, key = (self.factor - 1.0) * zeta, self.sigma * zeta, "dzeta"
            entry = {"type": self.kind, "dofs": [], "mode": self.name + 1}
        return {**entry, "parameters": {key: value}, "uncertainty": {key: sigma},
                "factor": self.factor, "robust_sigmas": self.sigmas, "fixed": {}}


MAX_CONNECTIONS = 40
"""Above this many connections (a reduced, dense model couples every pair of DOFs) the stiffness is
calibrated mode by mode instead: ``w_j^2`` times ``f_j``, shapes kept."""


@dataclass(frozen=True)
class StiffnessTerm:
    """One calibrated stiffness: ``K' = K + (f - 1) nominal v v'``.

    name : a connection's name (``"a-b"``) or ``"mode j"`` (1-based); vector : ``b_c`` or ``M phi_j`` (n,);
    nominal : the connection's stiffness [N/m], or ``w_j^2`` [1/s^2] of a mass-normalised mode
    """

    name: str
    vector: np.ndarray
    nominal: float


def connection_stiffness(model: StructuralModel, connection: Location) -> float:
    """Nominal stiffness [N/m] of a connection: ``-K_ij`` between two DOFs, the row sum to ground."""
    stiffness = model.stiffness.detach().numpy()
    index = connection.indices(model)
    return float(-stiffness[index[0], index[1]] if len(index) == 2 else stiffness[index[0]].sum())


def stiffness_terms(model: StructuralModel, modes: Sequence[int]) -> list[StiffnessTerm]:
    """Every connection with a positive stiffness, or the ``modes`` when there are more than :data:`MAX_CONNECTIONS`."""
    connections = [c for c in connections_of(model) if connection_stiffness(model, c) > 0]
    if len(connections) <= MAX_CONNECTIONS:
        return [StiffnessTerm(c.name, c.vector(model), connection_stiffness(model, c)) for c in connections]
    linear = model.linear_modes()
    return [StiffnessTerm(f"mode {j + 1}", model.mass.detach().numpy() @ linear.shapes[:, j], float(linear.omega[j] ** 2))
            for j in modes]


def calibrated_model(model: StructuralModel, terms: Sequence[StiffnessTerm], stiffness_factors: Sequence[float],
                     modes: Sequence[int], damping_factors: Sequence[float]) -> StructuralModel:
    """``model`` with each stiffness term times ``f`` and each mode's damping ratio times ``z_j``."""
    stiffness = model.stiffness.detach().numpy().copy()
    for term, factor in zip(terms, stiffness_factors):
        stiffness += (float(factor) - 1.0) * term.nominal * np.outer(term.vector, term.vector)
    linear = model.linear_modes()
    shapes = linear.shapes[:, list(modes)]
    left = model.mass.detach().numpy() @ shapes
    modal_damping = np.diag(shapes.T @ model.damping.numpy() @ shapes)
    damping = model.damping.numpy() + (left * (modal_damping * (np.asarray(damping_factors, dtype=float) - 1.0))) @ left.T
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


def _fit_factors(model: StructuralModel, connections: Sequence[StiffnessTerm], modes: Sequence[int], lowest: _Gaps
                 ) -> FitResult | None:
    """Stiffness and damping factors fitted on the calibration run (``None`` if the fit diverges)."""
    k = len(connections)

    def residual(values: np.ndarray) -> np.ndarray:
        try:
            return lowest.residual(calibrated_model(model, connections, values[:k], modes, values[k:]))
        except (np.linalg.LinAlgError, ValueError) as err:  # a factor that makes K or C unusable
            raise NotConverged(f"calibration factors {values.tolist()}: {err}") from None

    fit = fit_parameters(residual, np.ones(k + len(modes)), n_pairs=lowest.n_pairs, segments=lowest.segments,
                         max_iterations=CALIBRATION_ITERATIONS)
    return None if fit.status == FitStatus.DIVERGED else fit


def _level_dependent(levels: Sequence[tuple[float, str, int]], gaps: Sequence[float], nominal_gaps: Sequence[float],
                     floors: Sequence[float | None], *, none_factor: float) -> bool:
    """Whether a run's gap grows with the level against the lowest-level run of its own kind.

    levels : ``(amplitude, kind, index)`` per run, time histories then FRF runs (the order of
    ``gaps``, ``nominal_gaps`` and ``floors``). Time-history and FRF gaps are different measures
    (a stepped-sine FRF's normalised error has another noise floor than a response history's), so a
    run is compared with its own kind only: its calibrated gap against :data:`LEVEL_FACTOR` x the
    lowest run's of that kind (or ``none_factor`` x its noise floor), and its nominal gap against the
    lowest run's to within :data:`LEVEL_SPREAD`.
    """
    positions = {"time": 0, "frf": sum(1 for _, k, _ in levels if k == "time")}
    lowest: dict[str, int] = {}
    for amplitude, kind, index in sorted(levels):
        lowest.setdefault(kind, positions[kind] + index)
    for amplitude, kind, index in levels:
        at, reference_at = positions[kind] + index, lowest[kind]
        reference = max(gaps[reference_at], floors[reference_at] or 0.0)
        if gaps[at] > max(LEVEL_FACTOR * reference, none_factor * (floors[at] or 0.0)):
            return True
        if abs(nominal_gaps[at] - nominal_gaps[reference_at]) > LEVEL_SPREAD * nominal_gaps[reference_at]:
            return True
    return False


class CalibrationSkipped(enum.Enum):
    """Why no linear calibration was made; the value is the report's sentence."""

    AT_NOISE = "the nominal model reproduces every time-history run to within its noise: nothing to calibrate"
    ONE_LEVEL = "the estimation runs have fewer than two force levels: a level dependence cannot be judged"
    NO_MODE = "no observed mode lies in the analysis band"
    LOWEST_AT_NOISE = "the nominal model reproduces the lowest level to within its noise"
    LOWEST_MISSED_MOST = (f"the nominal model misses the lowest level most, by more than {LEVEL_SPREAD:.0%} of the "
                          "others' smallest gap: the effect is strongest there (a Coulomb joint), and a linear "
                          "calibration would absorb it")
    NO_PLAUSIBLE_FACTORS = "no connection or mode keeps a plausible factor, or the calibration's fit failed"


def lowest_missed_most(lowest_gap: float, gaps: Sequence[float]) -> bool:
    """Whether the lowest level's nominal gap is the largest of ``gaps`` (the runs of its kind, itself
    included) and exceeds the smallest by more than :data:`LEVEL_SPREAD`."""
    return lowest_gap >= max(gaps) and lowest_gap > (1.0 + LEVEL_SPREAD) * min(gaps)


def calibrate_lowest_level(
    model: StructuralModel,
    runs: Sequence[MeasuredRun],
    frf_runs: Sequence[FrfRun],
    noise_floors: Sequence[float | None],
    nominal_gaps: Sequence[float],
    config: SimulationConfig,
    *,
    none_factor: float,
    observed: Sequence[int] | None = None,
) -> LinearCalibration | CalibrationSkipped:
    """Calibrate on the lowest-level estimation run and judge the level dependence (module docstring).

    runs, frf_runs : the estimation runs; noise_floors : per time-history run (``None`` unknown)
    nominal_gaps : the nominal model's gap of each run, time histories then FRF runs (the Find stage's)
    none_factor : a run within this factor of its noise floor needs no explanation
    observed : 0-based modes the excitation analysis found excited and coherent (default: every
        in-band mode); only these are calibrated

    Returns why not (:class:`CalibrationSkipped`) when there is nothing to calibrate: fewer than two
    force levels, no mode in the band, or a lowest level the nominal model already reproduces to
    within ``none_factor`` of its noise floor; and when the lowest level is the one the nominal model
    misses most of its kind, by more than :data:`LEVEL_SPREAD` over the smallest gap: the effect is
    strongest there (a Coulomb joint), and a linear calibration would absorb it. Where a higher level
    is missed more, the effect grows with the level and the lowest is the most linear: 2 % spring
    errors under a hardening cubic that offsets them at mid level left gaps 0.216, 0.182, 0.318.
    """
    levels = [(run.amplitude, "time", i) for i, run in enumerate(runs)]
    levels += [(run.amplitude, "frf", i) for i, run in enumerate(frf_runs)]
    if len({round(a, 12) for a, _, _ in levels}) < 2:
        return CalibrationSkipped.ONE_LEVEL
    modes = [j for j in in_band_modes(model, config.band) if observed is None or j in observed]
    if not modes:
        return CalibrationSkipped.NO_MODE
    _, kind, index = min(levels)
    lowest = _Gaps([runs[index]] if kind == "time" else [], [frf_runs[index]] if kind == "frf" else [], config)
    floor = noise_floors[index] if kind == "time" else None
    nominal_gap = nominal_gaps[index if kind == "time" else len(runs) + index]
    if floor is not None and nominal_gap <= none_factor * floor:
        return CalibrationSkipped.LOWEST_AT_NOISE
    same_kind = nominal_gaps[:len(runs)] if kind == "time" else nominal_gaps[len(runs):]
    if lowest_missed_most(nominal_gap, same_kind):
        return CalibrationSkipped.LOWEST_MISSED_MOST
    connections = stiffness_terms(model, modes)
    while True:
        if not connections and not modes:
            return CalibrationSkipped.NO_PLAUSIBLE_FACTORS
        fit = _fit_factors(model, connections, modes, lowest)
        if fit is None:
            return CalibrationSkipped.NO_PLAUSIBLE_FACTORS
        k = len(connections)
        stiff_ok = [STIFFNESS_FACTORS[0] <= f <= STIFFNESS_FACTORS[1] for f in fit.values[:k]]
        damp_ok = [DAMPING_FACTORS[0] <= z <= DAMPING_FACTORS[1] for z in fit.values[k:]]
        if all(stiff_ok) and all(damp_ok):
            break
        connections = [c for c, ok in zip(connections, stiff_ok) if ok]
        modes = [j for j, ok in zip(modes, damp_ok) if ok]
    calibrated = calibrated_model(model, connections, fit.values[:k], modes, fit.values[k:])
    gaps = _Gaps(runs, frf_runs, config).gaps(calibrated)
    calibration_gap = gaps[index if kind == "time" else len(runs) + index]
    floors = list(noise_floors) + [None] * len(frf_runs)
    level_dependent = _level_dependent(levels, gaps, list(nominal_gaps), floors, none_factor=none_factor)
    names = [r.name for r in runs] + [r.name for r in frf_runs]
    return LinearCalibration(tuple(connections), fit.values[:k].copy(), tuple(modes), fit.values[k:].copy(),
                             fit.sigma[:k].copy(), fit.sigma[k:].copy(),
                             names[index if kind == "time" else len(runs) + index], nominal_gap, calibration_gap,
                             dict(zip(names, gaps)), level_dependent, calibrated)

"""Fit the added element's parameters to the measured frequency-amplitude points, by Gauss-Newton.

The residual of measured point ``i`` is ``F(A_i; p) - f_i`` [Hz]: the model's NNM frequency at the
measured first-harmonic deformation amplitude ``A_i`` (:func:`~torchnnm.fixed_amplitude.nnm_at_amplitude`)
minus the frequency identified at that level. Its Jacobian ``dF/dp`` **at fixed amplitude** is the
implicit derivative of the converged orbit (no re-continuation, no finite differences). Steps are
Gauss-Newton, halved while the sum of squares does not fall. The estimation levels are fitted; the
validation levels are predicted with the start and the fitted parameters.

The fit is a second, independent estimate next to the time-domain fit that named the effect (which
uses every sample, not one frequency per level): it checks that the named law also explains how
the resonance moves with amplitude. Nominally identical members of a location (a group) share
their parameters. Parameters of a smoothed law's shape (``regularisation``) stay fixed.
"""
from __future__ import annotations

import copy
import enum
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..differentiable_orbit import OrbitNotConverged
from ..fixed_amplitude import FirstHarmonicAmplitude, FixedAmplitudeError, nnm_at_amplitude
from ..integrators import AbstractIntegrator, IntegrationError
from ..model import StructuralModel

FIXED_SHAPE_PARAMETERS = ("regularisation",)
_FAILURES = (FixedAmplitudeError, IntegrationError, OrbitNotConverged)


class BackboneFitOutcome(enum.Enum):
    """How the fit ended."""

    CONVERGED = "converged"
    STEP_LIMIT = "iteration limit reached"
    NO_DESCENT = "no step lowered the sum of squares"
    TOO_FEW_POINTS = "fewer estimation points on the backbone than parameters"
    NOT_CORRECTED = "no orbit at a measured amplitude"


class ValidationVerdict(enum.Enum):
    """How the fitted parameters predict the validation levels' points, against the start (time-domain) ones."""

    BETTER = "the backbone fit predicts the validation levels better than the time-domain fit"
    WORSE = ("the backbone fit predicts the validation levels worse than the time-domain fit: the measured "
             "points are biased backbone estimates (sweep rate, damping, a jump past a fold); keep the time-domain fit")
    UNCHANGED = "the backbone fit left the parameters where the time-domain fit put them"
    NOT_MEASURED = "no validation level on the backbone"


@dataclass(frozen=True)
class BackboneFitConfig:
    """max_iterations : Gauss-Newton iterations at most;  step_rtol : converged when every
    parameter moves by less than this, relative;  step_sigmas : converged when every parameter
    moves by less than this many of its standard errors (what is left is below what the points
    can tell);  cost_rtol : converged when the full step would
    lower the sum of squares by less than this fraction of it (the residual left is out of the
    parameters' reach);  halvings : step halvings per iteration at most;  n_samples : samples per
    period of the first-harmonic amplitude;  orbit_tol : the corrector's tolerance on ``|H| / |z0|``
    and on the amplitude, relative (measured frequencies are known to 1e-4 at best);
    max_relative_step : a step changes no parameter by more than this fraction of its current value
    (the orbits of the last iterate stay good guesses, and a gap stays positive)."""

    max_iterations: int = 8
    step_rtol: float = 1e-6
    step_sigmas: float = 0.1
    cost_rtol: float = 1e-6
    halvings: int = 3
    n_samples: int = 64
    orbit_tol: float = 1e-7
    max_relative_step: float = 0.5

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.halvings < 0 or self.n_samples < 8:
            raise ValueError(f"need max_iterations >= 1, halvings >= 0, n_samples >= 8; got {self.max_iterations}, "
                             f"{self.halvings}, {self.n_samples}")
        if not min(self.step_rtol, self.step_sigmas, self.cost_rtol, self.orbit_tol, self.max_relative_step) > 0:
            raise ValueError(f"step_rtol, step_sigmas, cost_rtol, orbit_tol and max_relative_step must be > 0, got "
                             f"{self.step_rtol}, {self.step_sigmas}, {self.cost_rtol}, {self.orbit_tol}, "
                             f"{self.max_relative_step}")


@dataclass(frozen=True)
class FitVariable:
    """One fitted number: ``name`` as reported, and the ``(element index, attribute, component)``
    entries of the model it sets (several for a group's shared parameter; component ``None`` for a
    scalar attribute)."""

    name: str
    entries: tuple[tuple[int, str, int | None], ...]


def fit_variables(model: StructuralModel, elements: Sequence[int]) -> list[FitVariable]:
    """The conservative parameters of ``model.elements[i]`` for ``i`` in ``elements``, shared by
    elements of the same type (a group)."""
    shared: dict[tuple[str, str, int | None], list[tuple[int, str, int | None]]] = {}
    for index in elements:
        element = model.elements[index]
        if not element.conservative:
            continue
        for attribute in type(element).parameter_names:
            if attribute in FIXED_SHAPE_PARAMETERS:
                continue
            value = getattr(element, attribute)
            components = [None] if value.dim() == 0 else list(range(value.numel()))
            for component in components:
                shared.setdefault((element.type_name, attribute, component), []).append((index, attribute, component))
    variables = []
    for (type_name, attribute, component), entries in shared.items():
        label = attribute if component is None else f"{attribute}[{component}]"
        variables.append(FitVariable(f"{type_name}.{label}", tuple(entries)))
    return variables


@dataclass(frozen=True)
class MeasuredPoint:
    """amplitude_m : first-harmonic deformation amplitude [m];  freq_hz : identified frequency [Hz];
    use : ``"estimation"`` or ``"validation"``;  level : the run's level label."""

    amplitude_m: float
    freq_hz: float
    use: str
    level: Any


@dataclass(frozen=True)
class BackboneFit:
    """Outcome of :func:`fit_backbone`; frequencies per point in the order of ``points``."""

    outcome: BackboneFitOutcome
    variables: tuple[str, ...]
    start: tuple[float, ...]
    values: tuple[float, ...]
    std: tuple[float, ...] | None
    iterations: int
    points: tuple[MeasuredPoint, ...]
    freq_start_hz: tuple[float | None, ...]
    freq_fitted_hz: tuple[float | None, ...]
    message: str
    seconds: float

    def rms_hz(self, use: str, fitted: bool) -> float | None:
        """Root-mean-square frequency residual [Hz] of the points of ``use``."""
        model = self.freq_fitted_hz if fitted else self.freq_start_hz
        residuals = [m - p.freq_hz for p, m in zip(self.points, model) if p.use == use and m is not None]
        return float(np.sqrt(np.mean(np.square(residuals)))) if residuals else None

    @property
    def validation(self) -> ValidationVerdict:
        start, fitted = self.rms_hz("validation", False), self.rms_hz("validation", True)
        if self.values == self.start:
            return ValidationVerdict.UNCHANGED
        if start is None or fitted is None:
            return ValidationVerdict.NOT_MEASURED
        return ValidationVerdict.BETTER if fitted < start else ValidationVerdict.WORSE

    def as_dict(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome.value, "message": self.message, "iterations": self.iterations,
            "validation": self.validation.value,
            "method": "Gauss-Newton on the NNM frequency at the measured amplitudes; Jacobian by implicit "
                      "differentiation at fixed first-harmonic amplitude",
            "parameters": {name: {"start": s, "value": v, "std": None if self.std is None else d}
                           for name, s, v, d in zip(self.variables, self.start, self.values,
                                                    self.std or [None] * len(self.values))},
            "rms_hz": {use: {"start": self.rms_hz(use, False), "fitted": self.rms_hz(use, True)}
                       for use in ("estimation", "validation")},
            "points": [{"level": p.level, "use": p.use, "amplitude_m": p.amplitude_m, "freq_measured_hz": p.freq_hz,
                        "freq_start_hz": s, "freq_fitted_hz": f}
                       for p, s, f in zip(self.points, self.freq_start_hz, self.freq_fitted_hz)],
            "seconds": self.seconds,
        }


def _guess(amplitudes: np.ndarray, orbits: Sequence[tuple[torch.Tensor, float]], target: float
           ) -> tuple[torch.Tensor, float] | None:
    """``(z0, T)`` interpolated linearly in amplitude on the first rising stretch of a branch."""
    turning = np.flatnonzero(np.diff(amplitudes) <= 0)
    end = int(turning[0]) + 1 if turning.size else amplitudes.size
    if end < 2 or not amplitudes[0] <= target <= amplitudes[end - 1]:
        return None
    j = min(int(np.searchsorted(amplitudes[:end], target)), end - 1)
    j = max(j, 1)
    weight = (target - amplitudes[j - 1]) / (amplitudes[j] - amplitudes[j - 1])
    (z_a, t_a), (z_b, t_b) = orbits[j - 1], orbits[j]
    return (1.0 - weight) * z_a + weight * z_b, (1.0 - weight) * t_a + weight * t_b


class _Evaluator:
    """Frequencies and their fixed-amplitude derivatives of one model copy at the measured points."""

    def __init__(self, model: StructuralModel, variables: Sequence[FitVariable], direction: np.ndarray,
                 phase_dof: int, integrator: AbstractIntegrator, n_samples: int, tol: float) -> None:
        self.model = copy.deepcopy(model.conservative_part())
        self.model.requires_grad_(False)
        self.variables = variables
        self.leaves = {}
        for variable in variables:
            for index, attribute, _ in variable.entries:
                element = self.model.elements[index]
                value = getattr(element, attribute)
                if not isinstance(value, torch.nn.Parameter):  # a diagnose fit's trial tensor: make it a parameter
                    setattr(element, attribute, value.detach().tolist())
                name = f"nonlinearity.{index}.{attribute}"
                self.leaves[name] = self.model.get_parameter(name).requires_grad_(True)
        self.amplitude = FirstHarmonicAmplitude(direction, n_samples=n_samples)
        self.phase_dof, self.integrator, self.tol = phase_dof, integrator, tol

    def values(self) -> np.ndarray:
        return np.array([self._entry(*v.entries[0]) for v in self.variables])

    def _entry(self, index: int, attribute: str, component: int | None) -> float:
        value = getattr(self.model.elements[index], attribute).detach()
        return float(value if component is None else value[component])

    def set(self, values: np.ndarray) -> None:
        with torch.no_grad():
            for variable, value in zip(self.variables, values):
                for index, attribute, component in variable.entries:
                    parameter = getattr(self.model.elements[index], attribute)
                    (parameter if component is None else parameter[component]).fill_(float(value))

    def __call__(self, targets: Sequence[float], guesses: Sequence[tuple[torch.Tensor, float]], *,
                 derivatives: bool) -> tuple[np.ndarray, np.ndarray | None, list[tuple[torch.Tensor, float]]]:
        """``F`` (m,) [Hz], ``dF/dtheta`` (m, P) or ``None``, and the converged orbits (next guesses)."""
        freqs, rows, orbits = [], [], []
        names = list(self.leaves)
        for target, guess in zip(targets, guesses):
            with torch.set_grad_enabled(derivatives):
                point = nnm_at_amplitude(self.model, self.amplitude, target, guess, phase_dof=self.phase_dof,
                                         integrator=self.integrator, parameters=names if derivatives else [],
                                         tol=self.tol)
            freqs.append(float(point.freq_hz.detach()))
            orbits.append((point.z0.detach(), float(point.period.detach())))
            if derivatives:
                grads = dict(zip(names, torch.autograd.grad(point.freq_hz, list(self.leaves.values()))))
                rows.append([sum(float(grads[f"nonlinearity.{i}.{a}"].reshape(-1)[0 if c is None else c])
                                 for i, a, c in v.entries) for v in self.variables])
        return np.array(freqs), (np.array(rows) if derivatives else None), orbits


def _standard_errors(jacobian: np.ndarray, residual: np.ndarray, dof: int) -> np.ndarray | None:
    """Standard errors of the parameters [their units] from the residual's variance, ``None`` without
    degrees of freedom."""
    if dof <= 0:
        return None
    variance = float(residual @ residual) / dof
    return np.sqrt(np.diag(variance * np.linalg.pinv(jacobian.T @ jacobian)))


def fit_backbone(
    model: StructuralModel, elements: Sequence[int], points: Sequence[MeasuredPoint], direction: np.ndarray,
    branch: tuple[np.ndarray, Sequence[tuple[torch.Tensor, float]]], *, phase_dof: int,
    integrator: AbstractIntegrator, config: BackboneFitConfig = BackboneFitConfig(),
) -> BackboneFit:
    """Gauss-Newton fit of the conservative parameters of ``model.elements[i]``, ``i in elements``.

    points : the measured frequency-amplitude points (estimation ones are fitted)
    direction : (n,) localisation vector of the amplitude's deformation
    branch : ``(amplitudes (k,), orbits)`` of ``model``'s backbone, each orbit ``(z0, T)`` (guesses)
    phase_dof : the branch's phase-condition DOF;  integrator : the shooting integrator
    """
    began = time.perf_counter()
    variables = fit_variables(model, elements)
    evaluator = _Evaluator(model, variables, direction, phase_dof, integrator, config.n_samples, config.orbit_tol)
    start = evaluator.values()
    amplitudes, orbits = branch
    located = [(p, _guess(np.asarray(amplitudes), orbits, p.amplitude_m)) for p in points]
    on_branch = [(p, g) for p, g in located if g is not None]
    estimation = [(p, g) for p, g in on_branch if p.use == "estimation"]
    names = tuple(v.name for v in variables)

    def finish(outcome: BackboneFitOutcome, values: np.ndarray, std, iterations: int, message: str,  # noqa: ANN001
               start_freqs: Mapping[int, float], fitted_freqs: Mapping[int, float]) -> BackboneFit:
        return BackboneFit(outcome, names, tuple(float(v) for v in start), tuple(float(v) for v in values),
                           None if std is None else tuple(float(s) for s in std), iterations, tuple(points),
                           tuple(start_freqs.get(id(p)) for p in points), tuple(fitted_freqs.get(id(p)) for p in points),
                           message, time.perf_counter() - began)

    if len(estimation) < max(1, len(variables)):
        return finish(BackboneFitOutcome.TOO_FEW_POINTS, start, None, 0,
                      f"{len(estimation)} estimation points on the backbone for {len(variables)} parameters", {}, {})
    try:
        freqs, jacobian, estimation_orbits = evaluator([p.amplitude_m for p, _ in estimation],
                                                       [g for _, g in estimation], derivatives=True)
        start_all, _, _ = evaluator([p.amplitude_m for p, _ in on_branch], [g for _, g in on_branch],
                                    derivatives=False)
    except _FAILURES as error:
        return finish(BackboneFitOutcome.NOT_CORRECTED, start, None, 0, str(error), {}, {})
    start_freqs = {id(p): float(f) for (p, _), f in zip(on_branch, start_all)}
    measured = np.array([p.freq_hz for p, _ in estimation])
    scale = np.where(start != 0.0, np.abs(start), 1.0)
    values, residual = start.copy(), freqs - measured
    outcome, iteration, message = BackboneFitOutcome.STEP_LIMIT, 0, ""
    for iteration in range(1, config.max_iterations + 1):
        step = np.linalg.lstsq(jacobian * scale, -residual, rcond=None)[0] * scale
        cost = float(residual @ residual)
        predicted = cost - float(np.sum((residual + jacobian @ step) ** 2))
        reach = config.max_relative_step * np.where(values != 0.0, np.abs(values), scale)
        step = step * min(1.0, float(np.min(reach / np.maximum(np.abs(step), 1e-300))))
        # the last step: it moves every parameter by less than step_rtol or step_sigmas of its standard
        # error, or cannot lower the cost by more than cost_rtol
        std = _standard_errors(jacobian, residual, len(estimation) - len(variables))
        last = (predicted <= config.cost_rtol * cost or bool(np.all(np.abs(step) <= config.step_rtol * scale))
                or (std is not None and bool(np.all(np.abs(step) <= config.step_sigmas * std))))
        accepted = False
        for _ in range(config.halvings + 1):
            evaluator.set(values + step)
            try:
                trial = evaluator([p.amplitude_m for p, _ in estimation], estimation_orbits, derivatives=True)
            except _FAILURES:
                step = 0.5 * step
                continue
            trial_residual = trial[0] - measured
            if float(trial_residual @ trial_residual) < cost:
                accepted = True
                break
            step = 0.5 * step
        if accepted:
            values = values + step
            freqs, jacobian, estimation_orbits = trial
            residual = trial_residual
        else:
            evaluator.set(values)
        if last:
            outcome = BackboneFitOutcome.CONVERGED
            message = (f"the last Gauss-Newton step moved every parameter by less than {config.step_rtol:g} of its "
                       f"start value or {config.step_sigmas:g} of its standard error, or could lower the sum of "
                       f"squares by less than {config.cost_rtol:g} of it")
            break
        if not accepted:
            outcome, message = BackboneFitOutcome.NO_DESCENT, "no halving of the Gauss-Newton step lowered the sum of squares"
            break
    std = _standard_errors(jacobian, residual, len(estimation) - len(variables))
    if np.array_equal(values, start):
        fitted_freqs = dict(start_freqs)
    else:
        try:
            fitted_all, _, _ = evaluator([p.amplitude_m for p, _ in on_branch], [g for _, g in on_branch],
                                         derivatives=False)
            fitted_freqs = {id(p): float(f) for (p, _), f in zip(on_branch, fitted_all)}
        except _FAILURES:
            fitted_freqs = {id(p): float(f) for (p, _), f in zip(estimation, freqs)}
    return finish(outcome, values, std, iteration, message, start_freqs, fitted_freqs)

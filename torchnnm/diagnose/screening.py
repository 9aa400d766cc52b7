"""Name the effect: rank the candidate library by a linear least-squares residual, penalised for
parameters (BIC).

A candidate effect at unit amplitude is a force history ``g(t)`` computed on the measured motion
(every model DOF measured). Its amplitude ``theta`` and the residual sum of squares come from a
linear least-squares fit of one of two residuals (``method``):

- ``"output"``: the weighted response residual of the Find stage,
  ``(y_meas - y_model) / ||y_meas||`` per run and channel, whose mean square is the gap squared,
  against the nominal linear model's response to ``-g`` (:mod:`torchnnm.diagnose.feedback`). The
  noise is the measurement noise on the channels, as in the gap and the fit.
- ``"equation"``: the equation error ``r(t) = f - M a - C v - K x - f_nl(x, v)``, a generalised
  restoring force surface (seed Eq. 14), against ``g``; rows whitened as ``M^-1 r`` per DOF over
  that DOF's acceleration RMS. It needs no simulation, but multiplies the noise on the reconstructed
  states by the dynamic stiffness and the inverse mode-shape matrix at the sensors: on the aircraft
  case (cond 2.4e4) the true effect explained only 1.4 % of it.

:func:`choose_method` picks one for ``"auto"`` (the default of the workflow).

Each candidate is scored by the Bayesian information criterion ``N log(RSS / N) + p log N``, with
``N`` the residual's independent samples (:func:`~torchnnm.diagnose.simulate.effective_samples`:
the rows times the band's share of the sampled bandwidth, since both residuals are band-limited), alone
and together with a *linear background* (stiffness changes at every connection and damping changes
of every mode), so an effect is still found when the nominal model has linear errors of its own;
scores are the BIC weights ``exp(-dBIC / 2)`` normalised over the library.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..model import StructuralModel
from .candidates import (
    LINEAR_DAMPING,
    LINEAR_STIFFNESS,
    NONE,
    CandidateSpec,
    LinearSpring,
    Location,
    ModalDampingChange,
    build_elements,
    candidate_specs,
    resolved_fixed,
)
from .choices import METHODS
from .feedback import LinearResponse
from .measurements import MeasuredRun
from .simulate import SimulationConfig, effective_samples, weighted_residuals

AUTO_CONDITION = 1e6  # cond(M) above which "auto" ranks on the output error


def choose_method(model: StructuralModel, requested: str, *, unmeasured: int = 0) -> tuple[str, str]:
    """The screening method for ``requested`` (``"auto"`` or one of :data:`METHODS`) and why.

    ``"auto"`` takes the equation error, which needs no simulation, unless

    - ``unmeasured`` model DOFs have no sensor: their motion is expanded on the near-band modes,
      and the expansion's error enters the equation error at them and at every DOF coupled to them,
      so the screening points at the connections around the unmeasured DOFs. Measured on the test
      bed's campaigns with three unmeasured grid DOFs: a cubic and a clearance were both placed at
      a connection touching one (estimation gaps 0.049 and 0.20 left); the output error, whose rows
      are the measured channels only, placed both right (0.009, 0.014);
    - or ``cond(M)`` exceeds :data:`AUTO_CONDITION`: a modal model ``M = (Phi Phi')^-1`` at
      near-dependent sensors amplifies the noise on the reconstructed states by up to
      ``sqrt(cond(M))``. Measured: on the aircraft case (cond 5.7e8) the true effect explained 1.4 %
      of the equation error and 99.96 % of the output error; on the 4-DOF chain (cond 1.9) the
      equation error named the effects (the output error's columns are driven by band-limited states
      whose record edges wrap, which confused linear stiffness errors on the chain).
    """
    if requested != "auto":
        if requested not in METHODS:
            raise ValueError(f"screening must be 'auto' or one of {METHODS}, got {requested!r}")
        return requested, "as requested"
    if unmeasured:
        return "output", f"auto: {unmeasured} model DOFs have no sensor, and their expansion would bias the equation error"
    condition = float(np.linalg.cond(model.mass.detach().numpy()))
    if condition > AUTO_CONDITION:
        return "output", f"auto: cond(M) = {condition:.2g} > {AUTO_CONDITION:.0e} amplifies the state noise"
    return "equation", f"auto: cond(M) = {condition:.2g} <= {AUTO_CONDITION:.0e}"


@dataclass(frozen=True)
class Hypothesis:
    """One scored candidate: effect ``type`` at ``location`` (or linear ``mode``), best variant.

    parameters : least-squares amplitude and shape values (spec keys)
    fixed : further spec entries used to build the element
    with_background : whether the linear background was fitted with it
    rss_reduction : ``1 - RSS / RSS_none`` [-]
    """

    type: str
    location: Location | None
    mode: int | None
    spec: CandidateSpec | None
    parameters: dict[str, float]
    fixed: dict[str, Any]
    n_parameters: int
    bic: float
    rss_reduction: float
    with_background: bool
    score: float = 0.0

    @property
    def dofs(self) -> list[str]:
        """DOF labels of the (first) connection; ``[]`` for a modal damping change."""
        return [] if self.location is None else list(self.location.labels)

    @property
    def connections(self) -> list[list[str]]:
        """DOF labels of every connection of the location (several for a group)."""
        return [] if self.location is None else [list(m.labels) for m in self.location.members]


@dataclass(frozen=True)
class Screening:
    """Result of the screening: hypotheses best first, the background estimate, localisation."""

    hypotheses: list[Hypothesis]
    background: dict[str, Any]
    localisation: list[dict[str, Any]]
    n_rows: int
    n_samples: float
    skipped_types: list[str] = field(default_factory=list)


def _stack(runs: Sequence[MeasuredRun], transient: float) -> tuple[np.ndarray, ...]:
    parts = [[], [], [], []]
    for run in runs:
        start = int(round(transient * run.sample_rate))
        x, v, a = run.states
        for store, values in zip(parts, (x, v, a, run.force)):
            store.append(values[start:])
    return tuple(np.concatenate(p) for p in parts)


def _force(elements, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Summed force ``(T, n)`` [N] of ``elements`` on the measured states of one record (time on the
    first axis: a hysteretic element runs along it from rest)."""
    total = np.zeros(np.shape(x))
    with torch.no_grad():
        x_t, v_t = torch.as_tensor(x), torch.as_tensor(v)
        for element in elements:
            if getattr(element, "has_memory", False):
                slip = element.history_law(element.deformation(x_t).numpy())
                total += slip[:, None] * element.localisation.numpy()[None]
            else:
                total += element.force(x_t, v_t).numpy()
    return total


def _stacked_force(elements, runs: Sequence[MeasuredRun], transient: float) -> np.ndarray:
    """:func:`_force` per run over its whole record, stacked past ``transient`` [s] like :func:`_stack`."""
    parts = []
    for run in runs:
        start = int(round(transient * run.sample_rate))
        parts.append(_force(elements, run.states[0], run.states[1])[start:])
    return np.concatenate(parts)


def _fit(columns: list[np.ndarray], target: np.ndarray) -> tuple[np.ndarray, float]:
    if not columns:
        return np.zeros(0), float(target @ target)
    design = np.stack(columns, axis=1)
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    coefficients, *_ = np.linalg.lstsq(design / norms, target, rcond=None)
    residual = target - (design / norms) @ coefficients
    return coefficients / norms, float(residual @ residual)


class _Background:
    """Least squares with the linear background columns, by projection (Frisch-Waugh-Lovell).

    The background is orthonormalised once (SVD, rank-revealing like ``lstsq``), so the joint fit of
    a candidate column with it costs two products with the basis instead of a fresh
    ``(N, 1 + p)`` least-squares solve: the candidate's coefficient and the joint RSS are those of
    the projected column against the projected target.
    """

    def __init__(self, columns: list[np.ndarray], target: np.ndarray) -> None:
        design = np.stack(columns, axis=1)
        norms = np.linalg.norm(design, axis=0)
        norms[norms == 0] = 1.0
        basis, singular, _ = np.linalg.svd(design / norms, full_matrices=False)
        rank = int(np.sum(singular > singular.max() * max(design.shape) * np.finfo(float).eps))
        self.basis = basis[:, :rank]
        self.target = self.project(target)

    def project(self, column: np.ndarray) -> np.ndarray:
        return column - self.basis @ (self.basis.T @ column)

    def fit(self, column: np.ndarray) -> tuple[float, float]:
        """Coefficient of ``column`` fitted together with the background, and the joint RSS."""
        projected = self.project(column)
        square = float(projected @ projected)
        cross = float(projected @ self.target)
        rss = float(self.target @ self.target)
        if square == 0.0:
            return 0.0, rss
        return cross / square, rss - cross * cross / square


class _EquationError:
    """Whitened equation error ``M^-1 r`` per DOF over its acceleration RMS (module docstring)."""

    def __init__(self, model: StructuralModel, runs: Sequence[MeasuredRun], transient: float) -> None:
        x, v, a, f = _stack(runs, transient)
        self.runs, self.transient = list(runs), transient
        existing = self._force(list(model.elements), x, v)
        mass, damping, stiffness = (t.numpy() for t in (model.mass, model.damping, model.stiffness))
        self.mass_inverse = model.mass_inverse.numpy()
        self.whitening = 1.0 / np.sqrt(np.mean(a**2, axis=0)).clip(1e-300)
        self.x, self.v = x, v
        self.target = self._whiten(f - a @ mass.T - v @ damping.T - x @ stiffness.T - existing)

    def _whiten(self, force: np.ndarray) -> np.ndarray:
        return ((force @ self.mass_inverse.T) * self.whitening).reshape(-1)

    def _force(self, elements, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        if any(getattr(e, "has_memory", False) for e in elements):
            return _stacked_force(elements, self.runs, self.transient)  # histories do not stack
        return _force(elements, x, v)

    def column(self, elements) -> np.ndarray:
        return self._whiten(self._force(elements, self.x, self.v))


class _OutputError:
    """The Find stage's weighted response residual against the linear responses to ``-g``."""

    def __init__(
        self, model: StructuralModel, runs: Sequence[MeasuredRun], simulated: Sequence[np.ndarray],
        config: SimulationConfig,
    ) -> None:
        self.runs, self.config = list(runs), config
        residual = weighted_residuals([torch.as_tensor(s) for s in simulated], runs, config)
        self.target = -residual.numpy()
        self.responses: dict[tuple, LinearResponse] = {}
        for run in runs:
            key = (run.n_samples, run.sample_rate, run.channels)
            if key not in self.responses:
                self.responses[key] = LinearResponse(model, run.channels, run.n_samples, run.sample_rate, config.band)
        self.x, self.v, _, _ = _stack(runs, config.transient)
        self.starts = [int(round(config.transient * run.sample_rate)) for run in runs]
        self.scales = [np.sqrt(np.sum(run.response[:, start:] ** 2, axis=-1, keepdims=True)).clip(1e-300)
                       for run, start in zip(runs, self.starts)]

    def column(self, elements) -> np.ndarray:
        parts = []
        for run, start, scale in zip(self.runs, self.starts, self.scales):
            force = _force(elements, run.states[0], run.states[1])
            response = self.responses[(run.n_samples, run.sample_rate, run.channels)](-force)
            parts.append((response[:, start:] / scale).reshape(-1))
        return np.concatenate(parts)


def screen(
    model: StructuralModel,
    runs: Sequence[MeasuredRun],
    locations: Sequence[Location],
    config: SimulationConfig,
    *,
    method: str = "output",
    simulated: Sequence[np.ndarray] | None = None,
    background: bool = False,
) -> Screening:
    """Score every candidate of the library at every location on the estimation ``runs``.

    config : how the runs are simulated and compared (band, transient)
    method : ``"output"`` (needs ``simulated``, the nominal model's band-limited responses
        ``(n_channels, T)`` to ``runs``) or ``"equation"``
    background : also fit each nonlinear candidate together with the linear background. Off by
        default: with it, a linear error at one connection is absorbed by the background and any
        nonlinear candidate scores like the linear one (all locations reached the same RSS reduction
        on independent campaigns), so the location could not be told.
    """
    if any(run.states is None for run in runs):
        raise ValueError("screening needs every model DOF measured in every estimation run")
    if method not in METHODS:
        raise ValueError(f"screening method must be one of {METHODS}, got {method!r}")
    if method == "output":
        if simulated is None:
            raise ValueError("the output-error screening needs the nominal model's simulated responses")
        residual = _OutputError(model, runs, simulated, config)
        n_samples = effective_samples(runs, config)
    else:
        residual = _EquationError(model, runs, config.transient)
        n_samples = effective_samples(runs, config, rows_per_sample=model.n_dofs)
    x, v = residual.x, residual.v  # the measured motion, stacked over the runs (localisation)
    column_of = residual.column
    target = residual.target
    n_rows = target.size
    log_n = math.log(n_samples)

    def bic(rss: float, p: int) -> float:
        return n_samples * math.log(max(rss, 1e-300) / n_rows) + p * log_n

    rss_none = float(target @ target)
    n = model.n_dofs
    background_columns, background_names = [], []
    for location in locations:
        springs = [LinearSpring(n, member.indices(model), 1.0) for member in location.members]
        background_columns.append(column_of(springs))
        background_names.append((LINEAR_STIFFNESS, location, None))
    for mode in range(n):
        element = ModalDampingChange(model, [mode], [torch.tensor(1.0, dtype=torch.float64)])
        background_columns.append(column_of([element]))
        background_names.append((LINEAR_DAMPING, None, mode))
    background_coefficients, _ = _fit(background_columns, target)
    p_background = len(background_columns)
    joint = _Background(background_columns, target) if background else None

    hypotheses = [Hypothesis(NONE, None, None, None, {}, {}, 0, bic(rss_none, 0), 0.0, False)]
    for column, (kind, location, mode) in zip(background_columns, background_names):
        coefficient, rss = _fit([column], target)
        key = "k" if kind == LINEAR_STIFFNESS else "dzeta"
        hypotheses.append(Hypothesis(kind, location, mode, None, {key: float(coefficient[0])}, {}, 1,
                                     bic(rss, 1), 1.0 - rss / rss_none, False))
    localisation = []
    for location in locations:
        d = np.stack([member.deformation(model, x) for member in location.members], axis=-1)
        d_dot = np.stack([member.deformation(model, v) for member in location.members], axis=-1)
        d_max, v_max = float(np.abs(d).max()), float(np.abs(d_dot).max())
        best_here = 0.0
        for spec in candidate_specs():
            fixed = resolved_fixed(spec, d_max, v_max)
            shapes = [None] if spec.shape is None else [
                value * (d_max if spec.shape[2] == "displacement" else v_max) for value in spec.shape[1]
            ]
            best: Hypothesis | None = None
            for shape in shapes:
                extra = {} if shape is None else {spec.shape[0]: shape}
                elements = build_elements(model, spec, location, {spec.amplitude: 1.0, **extra}, fixed)
                column = column_of(elements)
                p_own = 1 + (shape is not None)
                alone, rss_alone = _fit([column], target)
                variants = [(False, (float(alone[0]), rss_alone))]
                if joint is not None:
                    variants.append((True, joint.fit(column)))
                for with_background, (coefficient, rss) in variants:
                    p = p_own + (p_background if with_background else 0)
                    candidate = Hypothesis(
                        spec.effect, location, None, spec, {spec.amplitude: coefficient, **extra},
                        fixed, p, bic(rss, p), 1.0 - rss / rss_none, with_background,
                    )
                    if best is None or candidate.bic < best.bic:
                        best = candidate
            hypotheses.append(best)
            best_here = max(best_here, best.rss_reduction)
        localisation.append({"dofs": list(location.labels), "location": location.name, "rss_reduction": best_here,
                             "max_deformation": d_max, "max_deformation_rate": v_max})
    bics = np.array([h.bic for h in hypotheses])
    weights = np.exp(-(bics - bics.min()) / 2.0)
    weights /= weights.sum()
    scored = sorted(
        (Hypothesis(**{**h.__dict__, "score": float(w)}) for h, w in zip(hypotheses, weights)),
        key=lambda h: h.bic,
    )
    background = {
        "stiffness": {"+".join("|".join(m.labels) for m in loc.members): float(c) for (kind, loc, _), c in
                      zip(background_names, background_coefficients) if kind == LINEAR_STIFFNESS},
        "damping_ratio": [float(c) for (kind, _, _), c in zip(background_names, background_coefficients)
                          if kind == LINEAR_DAMPING],
    }
    localisation.sort(key=lambda item: -item["rss_reduction"])
    return Screening(scored, background, localisation, n_rows, n_samples)

"""Name the effect: rank the candidate library by equation error, penalised for parameters (BIC).

With every model DOF measured, the measured states give the residual force of the nominal model

    r(t) = f(t) - M a(t) - C v(t) - K x(t) - f_nl(x, v)

(a generalised restoring force surface, seed Eq. 14). A candidate effect explains it when ``r``
is close to ``theta * g(x, v)``, its force at unit amplitude: linear least squares, instantaneous
for the whole library. Rows are whitened (``M^-1 r`` per DOF over that DOF's acceleration RMS).
Each candidate is scored by the Bayesian information criterion ``N log(RSS / N) + p log N``, alone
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
from .measurements import MeasuredRun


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
    """Summed force ``(T, n)`` [N] of ``elements`` on the measured states."""
    with torch.no_grad():
        x, v = torch.as_tensor(x), torch.as_tensor(v)
        return sum(element.force(x, v) for element in elements).numpy()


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


def screen(
    model: StructuralModel,
    runs: Sequence[MeasuredRun],
    locations: Sequence[Location],
    *,
    transient: float = 0.0,
) -> Screening:
    """Score every candidate of the library at every location on the estimation ``runs``."""
    if any(run.states is None for run in runs):
        raise ValueError("screening needs every model DOF measured in every estimation run")
    x, v, a, f = _stack(runs, transient)
    with torch.no_grad():
        existing = model.nonlinear_force(torch.as_tensor(x), torch.as_tensor(v)).numpy()
    mass, damping, stiffness = (t.numpy() for t in (model.mass, model.damping, model.stiffness))
    mass_inverse = model.mass_inverse.numpy()
    whitening = 1.0 / np.sqrt(np.mean(a**2, axis=0)).clip(1e-300)

    def whiten(force: np.ndarray) -> np.ndarray:
        return ((force @ mass_inverse.T) * whitening).reshape(-1)

    target = whiten(f - a @ mass.T - v @ damping.T - x @ stiffness.T - existing)
    n_rows = target.size
    log_n = math.log(n_rows)

    def bic(rss: float, p: int) -> float:
        return n_rows * math.log(max(rss, 1e-300) / n_rows) + p * log_n

    rss_none = float(target @ target)
    n = model.n_dofs
    background_columns, background_names = [], []
    for location in locations:
        springs = [LinearSpring(n, member.indices(model), 1.0) for member in location.members]
        background_columns.append(whiten(_force(springs, x, v)))
        background_names.append((LINEAR_STIFFNESS, location, None))
    for mode in range(n):
        element = ModalDampingChange(model, [mode], [torch.tensor(1.0, dtype=torch.float64)])
        background_columns.append(whiten(_force([element], x, v)))
        background_names.append((LINEAR_DAMPING, None, mode))
    background_coefficients, _ = _fit(background_columns, target)
    p_background = len(background_columns)
    joint = _Background(background_columns, target)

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
                column = whiten(_force(elements, x, v))
                p_own = 1 + (shape is not None)
                alone, rss_alone = _fit([column], target)
                for with_background, (coefficient, rss) in ((False, (float(alone[0]), rss_alone)),
                                                            (True, joint.fit(column))):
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
    return Screening(scored, background, localisation, n_rows)

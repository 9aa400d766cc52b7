"""Name the effect: fit a shortlist of screened candidates through the simulation and compare them.

The screening (:mod:`torchnnm.diagnose.screening`, :func:`~torchnnm.diagnose.frf_runs.screen_frf`)
ranks every type at every location by a linear least-squares residual: cheap, but its residual is
not the response gap and its noise is not the measurement noise. So the best candidate of each
type, and the runners-up locations of the best type, are fitted by output error (the simulated
response of the model with the effect against the measured one), and compared on what a user
judges a model by: the estimation gap.

Comparing two fitted candidates. The difference of their costs is compared with what the noise
alone could make of it (:func:`paired_t`: the noise enters the difference only through its cross
term with the difference of the residuals, whose variance is estimated by batch means over
segments, a run's time window over all channels or an FRF run's few lines). A candidate
whose cost is not above the best one's by two standard errors (``t < TIE_T``) cannot be told from
it with this data: it is reported in the tie set. A candidate's probability is proportional to
``exp(-t^2 / 2)`` over the fitted set (the best has ``t = 0``); within a tie the simplest (fewest
parameters) is named.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..elements import ELEMENT_TYPES, AbstractElement, ElementSpecError
from ..model import StructuralModel
from .candidates import LINEAR_DAMPING, LINEAR_STIFFNESS, NONE, LinearSpring, ModalDampingChange, build_elements
from .fit import FitResult, FitStatus, fit_parameters
from .localised import NotConverged
from .screening import Hypothesis

TIE_T = 2.0
"""Paired cost difference, in standard errors, below which two fitted candidates are tied."""
START_SCALES = (1.0, 0.1, 0.01)
"""Scalings of the screened amplitude tried as a fit's start; the lowest cost starts Levenberg-Marquardt.
The screening's linear estimate can overshoot by orders of magnitude where its residual is not the
response gap (a swept resonance whose passage has moved), and LM only descends from its start."""

ElementFactory = Callable[[list[torch.Tensor]], list[AbstractElement]]


@dataclass(frozen=True)
class FittedCandidate:
    """A shortlisted hypothesis after its output-error fit.

    keys : fitted parameter keys (spec keys); fit : the fit; t_to_best : paired cost difference to
    the best candidate in standard errors (0 for the best); probability : normalised ``exp(-t^2/2)``
    """

    hypothesis: Hypothesis
    keys: tuple[str, ...]
    fit: FitResult
    t_to_best: float = 0.0
    probability: float = 0.0

    @property
    def n_parameters(self) -> int:
        return len(self.keys)


def factory_of(model: StructuralModel, hypothesis: Hypothesis) -> tuple[ElementFactory, list[str], list[float]]:
    """Element factory of ``hypothesis``, its fitted parameter keys and their initial values."""
    n = model.n_dofs
    if hypothesis.type == LINEAR_STIFFNESS:
        members = hypothesis.location.members
        return (lambda p: [LinearSpring(n, m.indices(model), p[0]) for m in members]), ["k"], \
            [hypothesis.parameters["k"]]
    if hypothesis.type == LINEAR_DAMPING:
        mode = hypothesis.mode
        return (lambda p: [ModalDampingChange(model, [mode], [p[0]])]), ["dzeta"], [hypothesis.parameters["dzeta"]]
    spec = hypothesis.spec
    keys = [spec.amplitude] + ([spec.shape[0]] if spec.shape is not None and spec.fit_shape else [])
    constant = {k: v for k, v in hypothesis.parameters.items() if k not in keys}
    location, fixed = hypothesis.location, hypothesis.fixed
    return (lambda p: build_elements(model, spec, location, {**constant, **dict(zip(keys, p))}, fixed)), keys, \
        [hypothesis.parameters[k] for k in keys]


def shortlist(hypotheses: Sequence[Hypothesis], *, per_type: int = 1, extra_locations: int = 2,
              max_types: int | None = None) -> list[Hypothesis]:
    """The screened hypotheses worth a fit: the best ``per_type`` of each type (best types first, at most
    ``max_types``) and ``extra_locations`` more locations of the best type. ``none`` is not listed."""
    ranked = [h for h in hypotheses if h.type != NONE and _physical(h)]
    chosen: list[Hypothesis] = []
    counts: dict[str, int] = {}
    for h in ranked:
        if counts.get(h.type, 0) < per_type and (max_types is None or h.type in counts or len(counts) < max_types):
            counts[h.type] = counts.get(h.type, 0) + 1
            chosen.append(h)
    if ranked:
        best_type = ranked[0].type
        seen = {_where(h) for h in chosen if h.type == best_type}
        for h in ranked:
            if len(seen) >= 1 + extra_locations:
                break
            if h.type == best_type and _where(h) not in seen:
                seen.add(_where(h))
                chosen.append(h)
    return chosen


def at_location(hypotheses: Sequence[Hypothesis], where: FittedCandidate, fitted: Sequence[FittedCandidate]
                ) -> list[Hypothesis]:
    """Every screened type at the location of the fitted candidate ``where`` that is not fitted there yet.

    The fits place an effect better than the screening types it: a type whose best screened location
    is elsewhere (noise on expanded, unmeasured DOFs) is still a candidate where the best fit sits.
    """
    top = _where(where.hypothesis)
    done = {(c.hypothesis.type, _where(c.hypothesis)) for c in fitted}
    chosen, seen = [], set()
    for h in hypotheses:
        if h.type != NONE and _physical(h) and _where(h) == top and (h.type, top) not in done and h.type not in seen:
            seen.add(h.type)
            chosen.append(h)
    return chosen


def _physical(h: Hypothesis) -> bool:
    """A dissipative element (friction, a damper) with a negative amplitude would feed energy in: not a candidate."""
    if h.spec is None:
        return True
    dissipative = not ELEMENT_TYPES[h.spec.element_type].conservative
    return not dissipative or float(np.ravel(h.parameters[h.spec.amplitude])[0]) > 0.0


def _where(h: Hypothesis) -> str:
    return h.location.name if h.location is not None else f"mode {h.mode}"


def paired_t(residual: np.ndarray, reference: np.ndarray, segments: np.ndarray) -> float:
    """How many standard errors the cost of ``residual`` lies above that of ``reference`` (module docstring).

    With ``r = n + e`` and ``r_ref = n + e_ref`` (``n`` the noise, common to both), the cost difference is
    ``||e||^2 - ||e_ref||^2 + 2 n' (e - e_ref)``: only the cross term is random. Its variance is
    estimated by batch means over the segments, with the reference residual standing in for the noise
    (conservative: a model-form error left in it counts as noise).
    """
    difference = residual - reference
    cross = np.bincount(segments, weights=reference * difference, minlength=int(segments.max()) + 1)
    total = float(residual @ residual - reference @ reference)
    spread = 2.0 * float(np.sqrt(np.sum(cross**2)))
    if spread == 0.0:
        return 0.0 if total == 0.0 else float(np.sign(total) * np.inf)
    return total / spread


def fit_shortlist(
    model: StructuralModel,
    candidates: Sequence[Hypothesis],
    residual_of: Callable[[list[AbstractElement]], np.ndarray],
    *,
    n_pairs: int,
    segments: np.ndarray,
    max_iterations: int,
    on_fit: Callable[[Hypothesis, FitResult], None] | None = None,
) -> list[FittedCandidate]:
    """Fit every candidate by output error; returns them best (lowest cost) first, with ``t`` and probabilities.

    residual_of : added elements -> weighted residual (N,) on the estimation runs
    """
    fitted = []
    for hypothesis in candidates:
        factory, keys, initial = factory_of(model, hypothesis)

        def residual(values: np.ndarray, factory: ElementFactory = factory) -> np.ndarray:
            return residual_of(factory([torch.tensor(float(v), dtype=torch.float64) for v in values]))

        fit = fit_parameters(residual, best_start(residual, initial), n_pairs=n_pairs, segments=segments,
                             max_iterations=max_iterations)
        if on_fit is not None:
            on_fit(hypothesis, fit)
        if fit.status != FitStatus.DIVERGED:
            fitted.append(FittedCandidate(hypothesis, tuple(keys), fit))
    return rank(fitted, segments)


def best_start(residual: Callable[[np.ndarray], np.ndarray], initial: Sequence[float]) -> list[float]:
    """``initial`` with its first (amplitude) entry scaled by the ``START_SCALES`` entry of lowest cost."""
    best, best_cost = list(initial), np.inf
    for scale in START_SCALES:
        trial = [initial[0] * scale, *initial[1:]]
        try:
            r = residual(np.asarray(trial, dtype=float))
        except (ElementSpecError, NotConverged):
            continue
        cost = float(r @ r) if np.all(np.isfinite(r)) else np.inf
        if cost < best_cost:
            best, best_cost = trial, cost
    return best


def rank(fitted: Sequence[FittedCandidate], segments: np.ndarray) -> list[FittedCandidate]:
    """Sort by cost, attach ``t`` to the best and the probabilities (module docstring)."""
    if not fitted:
        return []
    ordered = sorted(fitted, key=lambda c: c.fit.cost)
    best = ordered[0].fit.residual
    ts = [max(paired_t(c.fit.residual, best, segments), 0.0) for c in ordered]
    weights = np.exp(-0.5 * np.minimum(np.square(ts), 1400.0))
    weights /= weights.sum()
    return [FittedCandidate(c.hypothesis, c.keys, c.fit, float(t), float(w))
            for c, t, w in zip(ordered, ts, weights)]


def named(ranked: Sequence[FittedCandidate], segments: np.ndarray,
          validates: Callable[[FittedCandidate], bool] | None = None
          ) -> tuple[FittedCandidate, list[FittedCandidate], list[FittedCandidate]]:
    """The candidate to name, its tie set and the better-ranked candidates it replaced.

    Within ``TIE_T`` of the best, the fewest-parameter candidate is named. ``validates`` (a candidate
    -> whether it does not make the validation runs worse than the nominal model) rejects an
    explanation that fits the estimation runs but fails on the levels it was not fitted to (a
    hardening cubic standing in for a contact that only the top level reaches); the next candidate
    in the ranking is then tried. When none validates, the best is named and the caller says so.
    """
    rejected: list[FittedCandidate] = []
    pool = list(ranked)
    while pool:
        best_cost = pool[0].fit.cost
        ties = [c for c in pool if c.t_to_best < TIE_T or c.fit.cost == best_cost]
        choice = min(ties, key=lambda c: (c.n_parameters, c.fit.cost))
        if validates is None or validates(choice):
            return choice, ties, rejected
        rejected.append(choice)
        pool = rank([c for c in pool if c is not choice], segments)
    ties = [c for c in ranked if c.t_to_best < TIE_T]
    return min(ties, key=lambda c: (c.n_parameters, c.fit.cost)), ties, rejected

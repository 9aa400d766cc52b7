"""``diagnose``: find -> name -> add -> show, on a model file and a campaign manifest."""
from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from ..elements import AbstractElement
from ..io.campaign import FRF_KINDS, read_campaign
from ..io.model_file import load_model
from ..model import StructuralModel
from . import even_term
from .backbone import BackboneConfig, show_backbone
from .calibrate import CalibrationSkipped, calibrate_lowest_level
from .candidates import LINEAR_DAMPING, LINEAR_STIFFNESS, NONE, Location, connections
from .excitation import noise_gaps, summarise
from .find import find_discrepancies, find_frf_discrepancies, find_relative_motion
from .localised import NotConverged
from .fit import FitResult, FitStatus, fit_parameters
from .frf_runs import (FrfRun, frf_residuals, frf_segments, predicted_frfs, prediction_gap,
                       prepare_frf_runs, screen_frf)
from .measurements import MeasuredRun, prepare_runs, split_uses
from .relative_motion import RelativeMotionTrend, strongest_trend
from .report import write_report
from .screening import METHODS, Hypothesis, choose_method, screen
from .select import (
    TIE_T,
    FittedCandidate,
    at_location,
    factory_of,
    fit_shortlist,
    named,
    paired_t,
    rank,
    shortlist,
)
from .simulate import (
    INITIAL_STATES,
    SimulationConfig,
    Simulator,
    residual_segments,
    run_gaps,
    weighted_residuals,
    with_elements,
)
from .update import write_updated_model

GAP_METRIC = "normalised RMS response error over all runs"
OUTLIER_SIGMAS = 4.0
"""A level-independent discrepancy is named a localised linear error (one connection's stiffness, one
mode's damping) when the calibration's factor there lies at least this many robust standard
deviations (1.4826 x the median absolute deviation) of the other factors away from 1; otherwise the
nominal model's linear errors are spread over the structure and the answer is ``none``."""
SHORTLIST_SHARE = 0.1
"""A screened candidate is fitted only if it explains at least this share of what the best one explains."""
NONE_FACTOR = 2.0
"""A campaign whose every run the nominal model reproduces to within this factor of the run's noise
floor has nothing to explain: the answer is ``none``. Beyond it the best explanation is always given."""


@dataclass(frozen=True)
class DiagnoseConfig:
    """Options of :func:`diagnose`.

    band : analysis band [Hz]; default: the band every run's force excites
        (:mod:`torchnnm.diagnose.excitation`)
    substeps : RK4 steps per sample; transient : seconds left out at the start of each run
    initial_state : ``"rest"`` (records that start before the excitation), ``"measured"`` (records
        cut from a longer test: the first reconstructed state on the modes near the band) or
        ``"fitted"`` (the near-band modes' free response fitted to each record: cut records with
        fewer sensors than near-band modes), see :mod:`torchnnm.diagnose.simulate`
    screening : residual the candidates are ranked on, ``"output"``, ``"equation"`` or ``"auto"``
        (:func:`torchnnm.diagnose.screening.choose_method`)
    locations : candidate locations, each 1 or 2 DOF labels (a connection) or a tuple of such connections
        (a group of identical joints sharing one effect); default every connection of ``K``
    min_improvement : smallest RSS reduction [-] of the screening residual for a candidate to be fitted
    max_iterations : Levenberg-Marquardt iterations of the named effect's final fit
    shortlist_iterations : iterations of each shortlisted candidate's fit (:mod:`.select`)
    shortlist_types : how many effect types (best screened first) are fitted
    linear_background : screen nonlinear candidates also together with linear changes at every
        connection and mode (for nominal models with distributed linear errors)
    backbone : how the NNM backbone of the affected mode is continued (Show stage)
    """

    band: tuple[float, float] | None = None
    substeps: int = 2
    transient: float = 0.0
    initial_state: str = "rest"
    screening: str = "auto"
    locations: tuple[tuple[str, ...], ...] | None = None
    min_improvement: float = 0.0
    max_iterations: int = 8
    shortlist_iterations: int = 4
    shortlist_types: int = 7
    linear_background: bool = False
    backbone: BackboneConfig = BackboneConfig()

    def __post_init__(self) -> None:
        if self.band is not None and not (len(self.band) == 2 and 0 <= self.band[0] < self.band[1]):
            raise ValueError(f"band must be (f_low, f_high) with 0 <= f_low < f_high [Hz], got {self.band!r}")
        if self.substeps < 1 or self.transient < 0 or self.max_iterations < 1 or self.shortlist_iterations < 1 \
                or self.shortlist_types < 1:
            raise ValueError("substeps, max_iterations, shortlist_iterations and shortlist_types must be >= 1 and "
                             f"transient >= 0, got {self.substeps}, {self.max_iterations}, "
                             f"{self.shortlist_iterations}, {self.shortlist_types}, {self.transient}")
        if not 0 <= self.min_improvement < 1:
            raise ValueError(f"min_improvement must be in [0, 1), got {self.min_improvement}")
        if self.screening not in METHODS + ("auto",) or self.initial_state not in INITIAL_STATES:
            raise ValueError(f"screening must be 'auto' or one of {METHODS} and initial_state one of "
                             f"{INITIAL_STATES}, got {self.screening!r}, {self.initial_state!r}")
        for location in self.locations or ():
            Location.parse(location)


class Progress:
    """A line per stage / run on ``stream`` (stderr); silent when ``CI`` is true or disabled."""

    def __init__(self, enabled: bool | None = None, stream: TextIO | None = None) -> None:
        ci = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")
        self.enabled = (not ci) if enabled is None else enabled
        self.stream = stream or sys.stderr
        self.began = time.perf_counter()

    def __call__(self, stage: str, message: str) -> None:
        if self.enabled:
            self.stream.write(f"[diagnose {time.perf_counter() - self.began:6.1f} s] {stage}: {message}\n")
            self.stream.flush()


FRF_LINES_PER_SEGMENT = 3
"""Adjacent frequency lines of an FRF run grouped into one segment of the uncertainty and tie tests."""


class EstimationResidual:
    """Weighted residual of the estimation runs (time histories and FRFs stacked) for added elements.

    ``segments`` gives each row's segment (a run's time window over all channels, an FRF run's few
    adjacent lines over all channels); ``n_pairs`` the (run, channel) pairs, so that
    ``sqrt(||r||^2 / n_pairs)`` is the gap.
    """

    def __init__(self, model: StructuralModel, runs: Sequence[MeasuredRun], frf_runs: Sequence[FrfRun],
                 config: SimulationConfig) -> None:
        self.model, self.runs, self.frf_runs, self.config = model, list(runs), list(frf_runs), config
        self.simulator = Simulator(model, runs, config, fallback=False) if runs else None
        time_segments = residual_segments(runs, config)
        offset = int(time_segments.max()) + 1 if time_segments.size else 0
        self.segments = np.concatenate([time_segments, frf_segments(frf_runs, offset, FRF_LINES_PER_SEGMENT)]
                                       ).astype(int)
        self.n_pairs = sum(len(r.channels) for r in runs) + sum(len(r.channels) for r in frf_runs)

    def __call__(self, elements: Sequence[AbstractElement]) -> np.ndarray:
        parts = []
        if self.simulator is not None:
            parts.append(weighted_residuals(self.simulator(elements), self.runs, self.config).numpy())
        if self.frf_runs:
            parts.append(frf_residuals(self.model, elements, self.frf_runs))
        return np.concatenate(parts)

    def gap(self, residual: np.ndarray) -> float:
        return float(np.sqrt(residual @ residual / self.n_pairs))


def _effect_entry(model: StructuralModel, candidate: FittedCandidate, values: np.ndarray, sigma: np.ndarray
                  ) -> tuple[dict[str, Any], list[dict[str, Any]], list[tuple[list[str], float]], np.ndarray | None]:
    """The report's effect, the [[nonlinearity]] tables, stiffness and damping changes of the updated model."""
    h = candidate.hypothesis
    names = (lambda k: h.spec.report_name(k)) if h.spec else (lambda k: k)
    effect: dict[str, Any] = {"type": h.type, "dofs": h.dofs, "parameters": {}, "uncertainty": {},
                              "probability": candidate.probability}
    if len(h.connections) > 1:
        effect["connections"] = h.connections
    for key, value, s in zip(candidate.keys, values, sigma):
        effect["parameters"][names(key)] = float(value)
        effect["uncertainty"][names(key)] = float(s)
    for key, value in h.parameters.items():
        if key not in candidate.keys:
            effect["parameters"][names(key)] = float(value)
    effect["fixed"] = dict(h.fixed)
    tables, stiffness_changes, damping_changes = [], [], None
    if h.mode is not None:
        effect["mode"] = h.mode + 1
    if h.type == LINEAR_STIFFNESS:
        stiffness_changes = [(labels, float(values[0])) for labels in h.connections]
    elif h.type == LINEAR_DAMPING:
        damping_changes = np.zeros(model.n_dofs)
        damping_changes[h.mode] = float(values[0])
    else:
        parameters = {**h.parameters, **dict(zip(candidate.keys, (float(v) for v in values)))}
        entries = {key: [value] if key == "coefficients" else value for key, value in parameters.items()}
        tables = [{"type": h.spec.element_type, "dofs": labels, **h.fixed, **entries} for labels in h.connections]
        effect["element_type"] = h.spec.element_type
    return effect, tables, stiffness_changes, damping_changes


def _candidate_entry(c: FittedCandidate, gap_of: Callable[[np.ndarray], float]) -> dict[str, Any]:
    h = c.hypothesis
    names = (lambda k: h.spec.report_name(k)) if h.spec else (lambda k: k)
    return {"type": h.type, "dofs": h.dofs, **({"connections": h.connections} if len(h.connections) > 1 else {}),
            **({"mode": h.mode + 1} if h.mode is not None else {}),
            "estimation_gap": gap_of(c.fit.residual), "t_to_best": c.t_to_best, "probability": c.probability,
            "parameters": {names(k): float(v) for k, v in zip(c.keys, c.fit.values)},
            "uncertainty": {names(k): float(s) for k, s in zip(c.keys, c.fit.sigma)},
            "fit_status": c.fit.status.value, "screening_rss_reduction": h.rss_reduction}


def _refit_on(model: StructuralModel, choice: FittedCandidate, start: FitResult, runs: Sequence[MeasuredRun],
              frf_runs: Sequence[FrfRun], sim_config: SimulationConfig, config: DiagnoseConfig
              ) -> tuple[Callable[[Sequence[torch.Tensor]], list[AbstractElement]], FitResult] | None:
    """The named candidate refitted on ``model`` from ``start``: its element factory and fit (``None`` if it diverges)."""
    residual_of = EstimationResidual(model, runs, frf_runs, sim_config)
    factory, _, _ = factory_of(model, choice.hypothesis)

    def residual(values: np.ndarray) -> np.ndarray:
        return residual_of(factory([torch.tensor(float(v), dtype=torch.float64) for v in values]))

    fit = fit_parameters(residual, start.values, n_pairs=residual_of.n_pairs, segments=residual_of.segments,
                         max_iterations=config.max_iterations)
    return None if fit.status == FitStatus.DIVERGED else (factory, fit)


def _frf_band(frf_runs: Sequence[FrfRun], config: DiagnoseConfig) -> tuple[float, float]:
    """The analysis band of FRF runs alone: the given one, else their lines' span [Hz]."""
    lines = np.concatenate([run.frequency for run in frf_runs])
    return config.band or (float(lines.min()), float(lines.max()))


def _report_rows(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Find rows for the report: without the internal ``amplitude`` key."""
    return [{k: v for k, v in d.items() if k != "amplitude"} for d in records]


def _strongest_entry(trend: RelativeMotionTrend | None, effect: dict[str, Any]) -> dict[str, Any] | None:
    """The report's ``relative_motion_strongest``: the connection whose two sides part most with the
    level beyond the model (a fact of the data, not a localisation: a changing mode shape moves the
    relative motion across other connections too), and whether the named effect sits there."""
    if trend is None:
        return None
    note = (f"the relative motion across {'-'.join(trend.dofs)} (mode {trend.mode}) grows "
            f"{trend.growth_measured:.3g}x from the lowest to the highest level (the model's {trend.growth_model:.3g}x); "
            f"the model's receptance across it is {trend.receptance_ratio:.2g} of that at either side to ground")
    return {"dofs": list(trend.dofs), "kind": trend.kind, "mode": trend.mode, "growth_measured": trend.growth_measured,
            "growth_model": trend.growth_model, "receptance_ratio": trend.receptance_ratio,
            "named_effect_there": sorted(trend.dofs) == sorted(effect["dofs"]), "note": note}


def _check_locations(locations: Sequence | None, model: StructuralModel, model_path: Path) -> None:
    """Refuse candidate locations that name DOFs the model does not have (before any data is read)."""
    for entry in locations or ():
        unknown = [label for member in Location.parse(entry).members for label in member.labels
                   if label not in model.dof_labels]
        if unknown:
            raise ValueError(f"--location / locations: {', '.join(unknown)} is not a DOF of {model_path} "
                             f"(its DOFs: {', '.join(model.dof_labels)})")


def diagnose(
    model_path: str | Path,
    campaign_path: str | Path,
    out_dir: str | Path,
    config: DiagnoseConfig = DiagnoseConfig(),
    *,
    progress: bool | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Find, name, add, show; write ``report.json``, ``report.md``, ``model_updated.toml`` in ``out_dir``.

    Every input is read and checked before anything is written; an ``out_dir`` that holds a report
    already is refused unless ``overwrite``. Returns the report (the content of ``report.json``).
    """
    say = Progress(progress)
    model_path, campaign_path, out = Path(model_path), Path(campaign_path), Path(out_dir)
    if (out / "report.json").exists() and not overwrite:
        raise ValueError(f"{out}: holds a diagnosis already (report.json); choose another --out or pass --overwrite")
    started = time.perf_counter()
    model = load_model(model_path)
    _check_locations(config.locations, model, model_path)
    campaign = read_campaign(campaign_path, dof_labels=model.dof_labels)
    uses, split = split_uses(campaign)
    frf_pairs = [(run, use) for run, use in zip(campaign.runs, uses) if run.kind in FRF_KINDS]
    frf_runs = prepare_frf_runs(model, [r for r, _ in frf_pairs], [u for _, u in frf_pairs]) if frf_pairs else []
    has_time = len(frf_pairs) < len(campaign.runs)
    excitation = None
    if has_time:
        rates = {run.data.sample_rate for run in campaign.runs if run.kind not in FRF_KINDS}
        provisional, unusable, _ = prepare_runs(model, campaign, (0.0, max(rates) / 2.0))
        if not provisional and not frf_runs:
            raise ValueError(f"{campaign_path}: no run can be used: " + "; ".join(unusable))
        excitation = summarise(model, provisional, config.band) if provisional else None
        band = excitation.band_hz if excitation else _frf_band(frf_runs, config)
    else:
        band = _frf_band(frf_runs, config)
    sim_config = SimulationConfig(tuple(float(b) for b in band), config.substeps, config.transient,
                                  config.initial_state)
    runs, skipped, _ = prepare_runs(model, campaign, sim_config.band) if has_time else ([], [], split)
    estimation = [r for r in runs if r.use == "estimation"]
    estimation_frf = [r for r in frf_runs if r.use == "estimation"]
    if not estimation and not estimation_frf:
        raise ValueError(f"{campaign_path}: no estimation run (use keys: {uses})")
    noise = noise_gaps(runs, [r.raw for r in runs], sim_config.band, excitation.run_bands_hz) if runs else []
    out.mkdir(parents=True, exist_ok=True)
    say("setup", f"{len(runs)} time-history and {len(frf_runs)} FRF runs ({split}), band {band[0]:.3g}-{band[1]:.3g} Hz"
                 + (f"; not observed: modes {[m for m, _, o, _ in excitation.modes if not o]}" if excitation else ""))

    # 1. Find
    simulator = Simulator(model, runs, sim_config) if runs else None
    before = [s.numpy() for s in simulator()] if simulator else []
    gaps_before = run_gaps([torch.as_tensor(s) for s in before], runs, sim_config)
    frf_before = [predicted_frfs(model, [], r) for r in frf_runs]
    frf_gaps_before = [prediction_gap(r, p) for r, p in zip(frf_runs, frf_before)]
    for run, value, floor in zip(runs, gaps_before, noise):
        say("find", f"{run.name} ({run.level}, {run.use}): gap {value:.4f}"
                    + (f", noise floor {floor:.4f}" if floor else ""))
    for run, value in zip(frf_runs, frf_gaps_before):
        say("find", f"{run.name} ({run.level}, {run.use}): FRF gap {value:.4f}")
    discrepancies, bands = find_discrepancies(model, runs, before, sim_config.band) if runs else ([], [])
    frf_discrepancies, frf_bands = find_frf_discrepancies(model, frf_runs, frf_before, sim_config.band)
    locations = ([Location.parse(entry) for entry in config.locations] if config.locations is not None
                 else connections(model))
    relative_motion = find_relative_motion(model, [m.labels for loc in locations for m in loc.members], sim_config.band,
                                           runs=runs, simulated=before, frf_runs=frf_runs, frf_predicted=frf_before)
    if (strongest := strongest_trend(relative_motion)) is not None:
        say("find", f"relative motion across {'-'.join(strongest.dofs)} (mode {strongest.mode}) grows "
                    f"{strongest.growth_measured:.3g}x with level, the model's {strongest.growth_model:.3g}x")
    at_noise = bool(runs) and not frf_runs and all(f is not None and g <= NONE_FACTOR * f
                                                    for g, f in zip(gaps_before, noise))
    calibration_outcome = CalibrationSkipped.AT_NOISE if at_noise else calibrate_lowest_level(
        model, estimation, estimation_frf, [f for r, f in zip(runs, noise) if r.use == "estimation"],
        [g for r, g in zip(runs, gaps_before) if r.use == "estimation"]
        + [g for r, g in zip(frf_runs, frf_gaps_before) if r.use == "estimation"], sim_config,
        none_factor=NONE_FACTOR,
        observed=None if excitation is None else [m - 1 for m, _, seen, _ in excitation.modes if seen])
    calibration = None if isinstance(calibration_outcome, CalibrationSkipped) else calibration_outcome
    if calibration is None:
        say("calibrate", f"not made: {calibration_outcome.value}")
    # A level-dependent discrepancy is looked for on the calibrated linear model; a level-independent
    # one is a linear model error, named from the calibration's factors (stage 3).
    working = calibration.model if calibration is not None and calibration.level_dependent else model
    linear_only = calibration is not None and not calibration.level_dependent
    if calibration is not None:
        say("calibrate", f"{calibration.run}: gap {calibration.gap_before:.4f} -> {calibration.gap_after:.4f} with the "
                         f"stiffness of {len(calibration.stiffness_terms)} connections (or modes) and the damping of modes "
                         f"{[j + 1 for j in calibration.modes]}; the estimation runs "
                         + ", ".join(f"{g:.4f}" for g in calibration.run_gaps.values())
                         + (": level-dependent, a nonlinear effect is looked for on the calibrated model"
                            if calibration.level_dependent else ": no level dependence, a linear model error"))

    # 2. Name
    if linear_only:  # the calibration has estimated every connection and mode: name from its factors
        method, method_reason = "calibration", "a level-independent discrepancy: the lowest level's linear calibration"
        hypotheses, localisation = [], []
    elif estimation and all(r.states is not None for r in estimation):
        unmeasured = len(set(working.dof_labels) - {c.label for r in estimation for c in r.channels})
        method, method_reason = choose_method(working, config.screening, unmeasured=unmeasured)
        working_before = before if working is model else [s.numpy() for s in Simulator(working, runs, sim_config)()]
        screened = screen(working, estimation, locations, sim_config, method=method,
                          background=config.linear_background,
                          simulated=[b for b, r in zip(working_before, runs) if r.use == "estimation"])
        hypotheses, localisation = screened.hypotheses, screened.localisation
    elif estimation_frf:
        method, method_reason = "frf", "first-harmonic FRF residual of the stepped-sine runs"
        hypotheses, localisation = screen_frf(working, estimation_frf, locations), []
    else:
        raise ValueError(f"{campaign_path}: the estimation runs measure only some DOFs and there are more modes "
                         "in the band than sensors, so the motion at the connections cannot be reconstructed")
    say("name", f"screened on the {method} error ({method_reason}): "
                + ", ".join(f"{h.type}@{h.location.name if h.location else h.mode}" for h in hypotheses[:4]))
    residual_of = EstimationResidual(working, estimation, estimation_frf, sim_config)
    none_residual = residual_of([])
    fitted: list[FittedCandidate] = []
    if not at_noise and not linear_only:
        best_reduction = max((h.rss_reduction for h in hypotheses), default=0.0)
        pool = [h for h in hypotheses if h.rss_reduction >= max(config.min_improvement,
                                                                 SHORTLIST_SHARE * best_reduction)]
        def fit_all(candidates: list[Hypothesis]) -> list[FittedCandidate]:
            return fit_shortlist(
                working, candidates, residual_of, n_pairs=residual_of.n_pairs, segments=residual_of.segments,
                max_iterations=config.shortlist_iterations,
                on_fit=lambda h, f: say("name", f"fitted {h.type}@{h.location.name if h.location else h.mode}: "
                                                f"estimation gap {f.gaps[-1] if f.gaps else float('nan'):.4f} "
                                                f"({f.status.value})"))

        fitted = fit_all(shortlist(pool, max_types=config.shortlist_types))
        if fitted:  # second round: every type where the best fit sits
            fitted = rank(fitted + fit_all(at_location(pool, fitted[0], fitted)), residual_of.segments)
    # 3. Add
    effect: dict[str, Any] = {"type": NONE, "dofs": [], "parameters": {}, "uncertainty": {}}
    added: list[AbstractElement] = []
    tables, stiffness_changes, damping_changes = [], [], None
    ties: list[FittedCandidate] = []
    final = None
    even: even_term.EvenTermCheck | None = None
    even_not_made: even_term.EvenTermSkipped | even_term.EvenTermScreen = even_term.EvenTermSkipped.NO_CONNECTION_EFFECT
    calibration_note = ""
    if at_noise:
        decision = (f"the nominal model reproduces every run to within {NONE_FACTOR:g} x its noise floor: "
                    "there is nothing to explain")
    elif linear_only:
        working = calibration.model  # the update: every connection and mode as calibrated
        localised = calibration.localised_error()
        where = None if localised is None else (
            f"mode {localised.name + 1}" if localised.kind == LINEAR_DAMPING else localised.name)
        if localised is None or localised.sigmas < OUTLIER_SIGMAS:
            decision = ("no localised effect: the discrepancy does not depend on the level, and no factor of the "
                        "lowest level's calibration stands out from the others"
                        + ("" if localised is None else f" (largest: {where}, {localised.sigmas:.1f} robust "
                                                        f"standard deviations < {OUTLIER_SIGMAS:g})")
                        + ": the nominal model has linear errors spread over the structure; the updated model is the "
                          "calibrated one")
        else:
            effect = localised.effect(model)
            decision = (f"accepted: {effect['type']} at {where}: the discrepancy does not depend on the level, "
                        f"and this factor of the lowest level's calibration lies {localised.sigmas:.1f} robust standard "
                        f"deviations (>= {OUTLIER_SIGMAS:g}) from the others; the updated model is the calibrated one")
    elif not fitted:
        decision = "no candidate could be fitted (every simulation diverged); the gap is left unexplained"
    elif not (useful := rank([c for c in fitted if c.fit.cost < float(none_residual @ none_residual)],
                             residual_of.segments)):
        decision = (f"no fitted candidate lowers the estimation gap below the nominal model's "
                    f"({residual_of.gap(none_residual):.4f}; best {fitted[0].hypothesis.type}: "
                    f"{residual_of.gap(fitted[0].fit.residual):.4f}): the gap is left unexplained, the library "
                    "may lack the law")
    else:  # only candidates that beat the nominal model on the estimation runs explain anything
        validation = [r for r in runs if r.use == "validation"]
        validation_frf = [r for r in frf_runs if r.use == "validation"]
        check = EstimationResidual(working, validation, validation_frf, sim_config) if validation or validation_frf \
            else None
        nominal_validation = check([]) if check is not None else None

        def validates(candidate: FittedCandidate) -> bool:
            """Not significantly worse than the nominal model on the validation runs (the paired noise test)."""
            factory, _, _ = factory_of(working, candidate.hypothesis)
            elements = factory([torch.tensor(float(v), dtype=torch.float64) for v in candidate.fit.values])
            try:
                return paired_t(check(elements), nominal_validation, check.segments) < TIE_T
            except NotConverged:
                return False

        choice, ties, replaced = named(useful, residual_of.segments, validates if check is not None else None)
        t_none = paired_t(none_residual, choice.fit.residual, residual_of.segments)
        if not noise or any(f is None for f in noise):
            significant = t_none >= 3.0
        else:
            significant = True  # the gap is above the noise floor: the best explanation is always given
        if not significant:
            decision = (f"the best candidate, {choice.hypothesis.type}, does not lower the estimation gap "
                        f"significantly (paired test over segments: {t_none:.1f} standard errors < 3)")
        else:
            factory, keys, _ = factory_of(working, choice.hypothesis)

            def residual(values: np.ndarray) -> np.ndarray:
                return residual_of(factory([torch.tensor(float(v), dtype=torch.float64) for v in values]))

            final = fit_parameters(residual, choice.fit.values, n_pairs=residual_of.n_pairs,
                                   segments=residual_of.segments, max_iterations=config.max_iterations,
                                   on_iteration=lambda i, g: say("add", f"iteration {i}: estimation gap {g:.4f}"))
            if final.status == FitStatus.DIVERGED or final.cost > choice.fit.cost:
                final = choice.fit
            if working is not model:  # is the calibration needed, or did it absorb part of the effect?
                on_nominal = _refit_on(model, choice, final, estimation, estimation_frf, sim_config, config)
                if on_nominal is not None and paired_t(on_nominal[1].residual, final.residual,
                                                       residual_of.segments) < TIE_T:
                    working, (factory, final) = model, on_nominal
                    calibration_note = (f"; the effect fitted on the nominal model is within {TIE_T:g} standard "
                                        "errors of the calibrated one, so the calibration is not kept")
            added = factory([torch.tensor(float(v), dtype=torch.float64) for v in final.values])
            effect, tables, stiffness_changes, damping_changes = _effect_entry(working, choice, final.values, final.sigma)
            even_note = ""
            if choice.hypothesis.location is not None and not estimation:
                even_not_made = even_term.EvenTermSkipped.NO_TIME_HISTORY
            if choice.hypothesis.location is not None and estimation:
                location = choice.hypothesis.location
                tested = even_term.check_even_term(working, campaign, location, added, estimation, residual_of,
                                                   residual_of.segments, residual_of.n_pairs, sim_config,
                                                   max_iterations=config.shortlist_iterations,
                                                   final_iterations=config.max_iterations,
                                                   motions_of=residual_of.simulator)
                if isinstance(tested, even_term.EvenTermSkipped):
                    even_not_made = tested
                    say("name", f"second-harmonic test skipped: {tested.value}")
                elif isinstance(tested, even_term.EvenTermScreen):
                    even_not_made = tested
                    say("name", f"second-harmonic test screened out: {tested.summary()}")
                else:
                    even = tested
                if even is not None:
                    say("name", f"second-harmonic test on {even.band_hz[0]:.3g}-{even.band_hz[1]:.3g} Hz: "
                                f"k2 d^2 + k3 d^3 is {even.t:.1f} standard errors better there than a symmetric law, "
                                f"{even.t_named:.1f} better than {choice.hypothesis.type} with the band")
                if even is not None and even.significant:
                    final = even_term.fit_on_band(working, location, even, residual_of, residual_of.n_pairs,
                                                  residual_of.segments, max_iterations=config.max_iterations)
                    added = even_term.polynomial_elements(working, location, *(float(v) for v in final.values))
                    effect, tables = even_term.effect_entry(location, final, even, choice.probability)
                    even_note = "; then " + even.note(choice.hypothesis.type)
            tie_note = ("" if len(ties) == 1 else
                        f"; tied within {TIE_T:g} standard errors with " + ", ".join(
                            f"{c.hypothesis.type}@{c.hypothesis.location.name if c.hypothesis.location else c.hypothesis.mode}"
                            f" (p {c.probability:.2f})" for c in ties if c is not choice)
                        + " (the fewest-parameter one is named)")
            validated = choice not in replaced
            replaced_note = "" if validated else (
                "; no fitted candidate leaves the validation runs closer than the nominal model, so the best on "
                "the estimation runs is named: the library may lack the law (a contact reached only at some levels?)")
            replaced_note += "".join(
                f"; {c.hypothesis.type}@{c.hypothesis.location.name if c.hypothesis.location else c.hypothesis.mode}"
                " fitted the estimation runs better but made the validation runs worse than the nominal model"
                for c in replaced if validated)
            decision = (f"accepted: {choice.hypothesis.type} has the lowest estimation gap of the fitted candidates"
                        f"{' that validate' if replaced and validated else ''} (probability {choice.probability:.2f}; 'none' is "
                        f"{t_none:.1f} standard errors worse){tie_note}{replaced_note}{calibration_note}{even_note}")
    say("add", decision)
    comment = (f"Updated by torchnnm diagnose from {model_path.name} and {campaign_path.name}.\n"
               f"Effect: {effect['type']} at {effect.get('connections', effect['dofs'])} ({decision}).")
    write_updated_model(model_path, out / "model_updated.toml", working, elements=tables,
                        stiffness_changes=stiffness_changes, damping_changes=damping_changes, comment=comment,
                        calibrated=working is not model)
    updated = with_elements(working, added) if added else working

    # 4. Show
    changed = bool(added) or working is not model
    shown = simulator if working is model or not runs else Simulator(working, runs, sim_config)
    after = [s.numpy() for s in shown(added)] if shown and changed else before
    gaps_after = run_gaps([torch.as_tensor(s) for s in after], runs, sim_config)
    frf_after = [predicted_frfs(working, added, r) for r in frf_runs] if changed else frf_before
    frf_gaps_after = [prediction_gap(r, p) for r, p in zip(frf_runs, frf_after)]
    for run, b, a in zip(runs, gaps_before, gaps_after):
        say("show", f"{run.name} ({run.use}): gap {b:.4f} -> {a:.4f}")
    after_discrepancies = (find_discrepancies(working, runs, after, sim_config.band)[0] if changed and runs
                           else discrepancies)
    frf_after_discrepancies = (find_frf_discrepancies(working, frf_runs, frf_after, sim_config.band)[0] if changed
                               else frf_discrepancies)

    def subset_gap(time_gaps: Sequence[float], frf_gaps: Sequence[float], use: str | None) -> float:
        rows = [(g, len(r.channels)) for g, r in zip(time_gaps, runs) if use is None or r.use == use]
        rows += [(g, len(r.channels)) for g, r in zip(frf_gaps, frf_runs) if use is None or r.use == use]
        pairs = sum(n for _, n in rows)
        return float(np.sqrt(sum(g * g * n for g, n in rows) / pairs)) if pairs else float("nan")

    run_entries = [{"run": r.name, "level": r.level, "use": r.use, "kind": "time_history", "gap_before": b,
                    "gap_after": a, "noise_floor": f} for r, b, a, f in zip(runs, gaps_before, gaps_after, noise)]
    run_entries += [{"run": r.name, "level": r.level, "use": r.use, "kind": "frf", "gap_before": b, "gap_after": a,
                     "noise_floor": None} for r, b, a in zip(frf_runs, frf_gaps_before, frf_gaps_after)]
    floors = [f for f in noise if f is not None]
    report = {
        "discrepancies": _report_rows(discrepancies),
        "effect": effect,
        "ties": [_candidate_entry(c, residual_of.gap) for c in ties],
        "not_separated": [twin] if (twin := even_term.untested_twin(effect, even_not_made)) else [],
        "fitted_candidates": [_candidate_entry(c, residual_of.gap) for c in fitted],
        "candidates": [
            {"type": h.type, "dofs": h.dofs, **({"connections": h.connections} if len(h.connections) > 1 else {}),
             "score": h.score, "bic": h.bic, "delta_bic": h.bic - hypotheses[0].bic,
             "rss_reduction": h.rss_reduction, "with_linear_background": h.with_background,
             "parameters": {(h.spec.report_name(k) if h.spec else k): v for k, v in h.parameters.items()},
             **({"mode": h.mode + 1} if h.mode is not None else {})}
            for h in hypotheses
        ],
        "gap_before": subset_gap(gaps_before, frf_gaps_before, None),
        "gap_after": subset_gap(gaps_after, frf_gaps_after, None),
        "gap_metric": GAP_METRIC,
        "noise_floor": float(np.sqrt(np.mean(np.square(floors)))) if floors else None,
        "validation": {"gap_before": subset_gap(gaps_before, frf_gaps_before, "validation"),
                       "gap_after": subset_gap(gaps_after, frf_gaps_after, "validation")},
        "estimation": {"gap_before": subset_gap(gaps_before, frf_gaps_before, "estimation"),
                       "gap_after": subset_gap(gaps_after, frf_gaps_after, "estimation")},
        "runs": run_entries,
        "excitation": excitation.as_dict() if excitation else None,
        "bands": [s.as_dict() for s in bands],
        "discrepancies_after": _report_rows(after_discrepancies),
        "frf_discrepancies": _report_rows(frf_discrepancies),
        "frf_discrepancies_after": _report_rows(frf_after_discrepancies),
        "frf_bands": [s.as_dict() for s in frf_bands],
        "localisation": localisation,
        "relative_motion": [t.as_dict() for t in relative_motion],
        "relative_motion_strongest": _strongest_entry(strongest, effect),
        "linear_calibration": None if calibration is None else {
            **calibration.as_dict(model), "used": (("the nonlinear effect was fitted on the calibrated model"
                                                    if working is not model else "not kept: the effect on the "
                                                    "nominal model fits as well")
                                                   if calibration.level_dependent else
                                                   "linear candidates only, on the nominal model"
                                                   + ("; the calibrated model is the update" if working is not model
                                                      else ""))},
        "linear_calibration_skipped": calibration_outcome.value if calibration is None else None,
        "decision": decision,
        "even_term_test": even_not_made.as_dict() if even is None else {"status": "made", **even.as_dict()},
        "split": split,
        "skipped_runs": skipped,
        "analysis_band_hz": list(sim_config.band),
        "initial_state": sim_config.initial_state,
        "screening": method,
        "screening_reason": method_reason,
        "fit": None if final is None else {
            "status": final.status.value, "message": final.message, "iterations": final.iterations,
            "estimation_gap_per_iteration": final.gaps,
            "method": "Levenberg-Marquardt, forward-difference Jacobian through the simulation; batch-means "
                      f"sandwich covariance over {int(residual_of.segments.max()) + 1} segments"},
        "simulation": {"estimation_calls": residual_of.simulator.calls if residual_of.simulator else 0,
                       "time_stepping_fallbacks": simulator.fallbacks if simulator else 0},
        "model": str(model_path), "campaign": str(campaign_path),
        "seconds": time.perf_counter() - started,
    }
    report["backbone"] = (show_backbone(model, updated, effect, report["bands"], discrepancies, runs, config.backbone,
                                        added)
                          if runs else {"status": "skipped", "note": "no time-history run to measure amplitudes on"})
    say("show", f"backbone: {report['backbone']['status']} ({report['backbone']['note']})")
    write_report(out, report, runs, before, after, model, updated)
    report["seconds"] = time.perf_counter() - started
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    say("show", f"gap {report['gap_before']:.4f} -> {report['gap_after']:.4f}; report in {out}")
    return report

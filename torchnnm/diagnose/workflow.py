"""``diagnose``: find -> name -> add -> show, on a model file and a campaign manifest."""
from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from ..io.campaign import read_campaign
from ..io.model_file import load_model
from .backbone import BackboneConfig, show_backbone
from .candidates import (
    LINEAR_DAMPING,
    LINEAR_STIFFNESS,
    NONE,
    LinearSpring,
    Location,
    ModalDampingChange,
    build_elements,
    connections,
)
from .find import find_discrepancies
from .fit import FitDiverged, FitResult, fit_parameters
from .measurements import prepare_runs
from .report import write_report
from .screening import METHODS, Hypothesis, choose_method, screen
from .simulate import (
    INITIAL_STATES,
    SimulationConfig,
    effective_samples,
    gap,
    run_gaps,
    simulate_runs,
    with_elements,
)
from .update import write_updated_model

GAP_METRIC = "normalised RMS response error over all runs"


@dataclass(frozen=True)
class DiagnoseConfig:
    """Options of :func:`diagnose`.

    band : analysis band [Hz]; default ``(0.5 f_1, 0.45 fs)`` (``f_1`` the lowest model mode)
    substeps : RK4 steps per sample; transient : seconds left out at the start of each run
    initial_state : ``"rest"`` (records that start before the excitation) or ``"measured"`` (records
        cut from a longer test: the first reconstructed state on the modes near the band), see
        :mod:`torchnnm.diagnose.simulate`
    screening : residual the candidates are ranked on, ``"output"``, ``"equation"`` or ``"auto"``
        (:func:`torchnnm.diagnose.screening.choose_method`)
    locations : candidate locations, each 1 or 2 DOF labels (a connection) or a tuple of such connections
        (a group of identical joints sharing one effect); default every connection of ``K``
    min_improvement : smallest RSS reduction [-] of the screening residual for an effect to be added
    max_iterations : Levenberg-Marquardt iterations of the fit
    backbone : how the NNM backbone of the affected mode is continued (Show stage)
    """

    band: tuple[float, float] | None = None
    substeps: int = 2
    transient: float = 0.0
    initial_state: str = "rest"
    screening: str = "auto"
    locations: tuple[tuple[str, ...], ...] | None = None
    min_improvement: float = 0.01
    max_iterations: int = 8
    backbone: BackboneConfig = BackboneConfig()

    def __post_init__(self) -> None:
        if self.band is not None and not (len(self.band) == 2 and 0 <= self.band[0] < self.band[1]):
            raise ValueError(f"band must be (f_low, f_high) with 0 <= f_low < f_high [Hz], got {self.band!r}")
        if self.substeps < 1 or self.transient < 0 or self.max_iterations < 1:
            raise ValueError("substeps and max_iterations must be >= 1 and transient >= 0, got "
                             f"{self.substeps}, {self.max_iterations}, {self.transient}")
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


def _factory(model, hypothesis: Hypothesis):
    """Element factory of the hypothesis, the names of its fitted parameters and their initial values."""
    n = model.n_dofs
    if hypothesis.type == LINEAR_STIFFNESS:
        keys = ["k"]
        make = lambda p: [LinearSpring(n, member.indices(model), p[0]) for member in hypothesis.location.members]
    elif hypothesis.type == LINEAR_DAMPING:
        keys = ["dzeta"]
        make = lambda p: [ModalDampingChange(model, [hypothesis.mode], [p[0]])]
    else:
        spec = hypothesis.spec
        keys = [spec.amplitude] + ([spec.shape[0]] if spec.shape is not None and spec.fit_shape else [])
        constant = {k: v for k, v in hypothesis.parameters.items() if k not in keys}
        make = lambda p: build_elements(model, spec, hypothesis.location, {**constant, **dict(zip(keys, p))},
                                        hypothesis.fixed)
    initial = [hypothesis.parameters[k] for k in keys]
    return make, keys, initial


def _significant(fitted_gap: float, nominal_gap: float, n_parameters: int, runs, config: SimulationConfig) -> bool:
    """Whether the fitted effect lowers the BIC of the response residual on ``runs``: the gap is the RMS
    of the residual, whose independent samples :func:`effective_samples` counts."""
    n = effective_samples(runs, config)
    return n * math.log(fitted_gap**2 / nominal_gap**2) + n_parameters * math.log(n) < 0.0


def diagnose(
    model_path: str | Path,
    campaign_path: str | Path,
    out_dir: str | Path,
    config: DiagnoseConfig = DiagnoseConfig(),
    *,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Run the four stages and write ``report.json``, ``report.md``, ``model_updated.toml`` in ``out_dir``.

    Returns the report (the content of ``report.json``).
    """
    say = Progress(progress)
    model_path, campaign_path, out = Path(model_path), Path(campaign_path), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    model = load_model(model_path)
    campaign = read_campaign(campaign_path, dof_labels=model.dof_labels)
    fs = min(run.data.sample_rate for run in campaign.runs if hasattr(run.data, "sample_rate"))
    band = config.band or (0.5 * float(model.linear_modes().freq_hz[0]), 0.45 * fs)
    sim_config = SimulationConfig(tuple(float(b) for b in band), config.substeps, config.transient,
                                  config.initial_state)
    runs, skipped, split = prepare_runs(model, campaign, sim_config.band)
    estimation = [r for r in runs if r.use == "estimation"]
    validation = [r for r in runs if r.use == "validation"]
    if not estimation:
        raise ValueError(f"{campaign_path}: no estimation run (use keys: {[r.use for r in runs]})")
    say("setup", f"{len(runs)} runs ({len(estimation)} estimation, {len(validation)} validation; split {split}), "
                 f"band {band[0]:.3g}-{band[1]:.3g} Hz")

    # 1. Find
    with torch.no_grad():
        before = [s.numpy() for s in simulate_runs(model, runs, sim_config)]
    gaps_before = run_gaps([torch.as_tensor(s) for s in before], runs, sim_config)
    for run, value in zip(runs, gaps_before):
        say("find", f"{run.name} ({run.level}, {run.use}): gap {value:.4f}")
    discrepancies, bands = find_discrepancies(model, runs, before, sim_config.band)
    for summary in bands:
        say("find", f"mode {summary.mode} band {summary.band_hz[0]:.3g}-{summary.band_hz[1]:.3g} Hz: {summary.kind}")

    # 2. Name
    locations = ([Location.parse(entry) for entry in config.locations] if config.locations is not None
                 else connections(model))
    method, method_reason = choose_method(model, config.screening)
    say("name", f"ranking on the {method} error ({method_reason})")
    screening = screen(model, estimation, locations, sim_config, method=method,
                       simulated=[b for b, r in zip(before, runs) if r.use == "estimation"])
    say("name", "ranking: " + ", ".join(f"{h.type}@{h.location.name if h.location else h.mode} {h.score:.2f}"
                                         for h in screening.hypotheses[:4]))
    # A nonlinear effect must answer an amplitude-dependent disagreement: where Find saw none, the
    # winner is the best linear hypothesis (or none), whatever the nonlinear candidates score.
    amplitude_dependent = any(summary.kind == "amplitude_dependent" for summary in bands)
    eligible = [h for h in screening.hypotheses
                if amplitude_dependent or h.type in (NONE, LINEAR_STIFFNESS, LINEAR_DAMPING)]
    winner = eligible[0]
    accepted = winner.type != NONE and winner.rss_reduction >= config.min_improvement
    decision = ("accepted" if accepted else
                f"no candidate reduces the {method}-error residual by {config.min_improvement:.0%} or more" if winner.type != NONE
                else "'none' has the best score")
    if not amplitude_dependent and winner is not screening.hypotheses[0]:
        decision += (f" (Find flagged no amplitude-dependent band, so the nonlinear candidates, best "
                     f"{screening.hypotheses[0].type}, were not eligible)")

    # 3. Add
    effect: dict[str, Any] = {"type": NONE, "dofs": [], "parameters": {}, "uncertainty": {},
                              "score": float(next(h.score for h in screening.hypotheses if h.type == NONE))}
    updated = model
    fit: FitResult | None = None
    element_tables: list[dict[str, Any]] = []
    stiffness_changes: list[tuple[list[str], float]] = []
    damping_changes = None
    if accepted:
        # The linear background only guards the naming against linear model errors: its equation-error
        # estimate trades off against the effect at the same connection, so it is reported, not applied.
        base = model
        factory, keys, initial = _factory(base, winner)
        say("add", f"fitting {winner.type} at {winner.dofs or winner.mode}: {dict(zip(keys, initial))}")
        try:
            fit = fit_parameters(base, factory, initial, estimation, sim_config, max_iterations=config.max_iterations,
                                 on_iteration=lambda i, g: say("add", f"iteration {i}: estimation gap {g:.4f}"))
        except FitDiverged as error:
            fit, accepted, decision = None, False, f"the {winner.type} fit could not start: {error}"
        nominal_gap = gap([torch.as_tensor(b) for b, r in zip(before, runs) if r.use == "estimation"], estimation,
                          sim_config)
        if fit is not None and not _significant(fit.gaps[-1], nominal_gap, len(keys), estimation, sim_config):
            accepted = False
            decision = (f"the fitted {winner.type} does not lower the estimation gap significantly "
                        f"({fit.gaps[-1]:.4f} against {nominal_gap:.4f} without it; BIC of the response residual)")
    if accepted:
        values = [torch.tensor(v, dtype=torch.float64) for v in fit.values]
        updated = with_elements(base, factory(values))
        names = (lambda k: winner.spec.report_name(k)) if winner.spec else (lambda k: k)
        effect = {"type": winner.type, "dofs": winner.dofs, "parameters": {}, "uncertainty": {}, "score": winner.score}
        if len(winner.connections) > 1:
            effect["connections"] = winner.connections
        for key, value, sigma in zip(keys, fit.values, fit.sigma):
            effect["parameters"][names(key)] = float(value)
            effect["uncertainty"][names(key)] = float(sigma)
        for key, value in winner.parameters.items():
            if key not in keys:
                effect["parameters"][names(key)] = float(value)
        effect["fixed"] = {k: v for k, v in winner.fixed.items()}
        if winner.mode is not None:
            effect["mode"] = winner.mode + 1
        if winner.with_background:
            effect["linear_background_equation_error"] = screening.background
        if winner.type == LINEAR_STIFFNESS:
            stiffness_changes += [(labels, float(fit.values[0])) for labels in winner.connections]
        elif winner.type == LINEAR_DAMPING:
            changes = np.zeros(model.n_dofs) if damping_changes is None else damping_changes.copy()
            changes[winner.mode] += float(fit.values[0])
            damping_changes = changes
        else:
            parameters = {**winner.parameters, **dict(zip(keys, (float(v) for v in fit.values)))}
            values = {key: [value] if key == "coefficients" else value for key, value in parameters.items()}
            element_tables = [{"type": winner.spec.element_type, "dofs": labels, **winner.fixed, **values}
                              for labels in winner.connections]
            effect["element_type"] = winner.spec.element_type
    comment = (f"Updated by torchnnm diagnose from {model_path.name} and {campaign_path.name}.\n"
               f"Effect: {effect['type']} at {effect.get('connections', effect['dofs'])} ({decision}).")
    write_updated_model(model_path, out / "model_updated.toml", model, elements=element_tables,
                        stiffness_changes=stiffness_changes, damping_changes=damping_changes, comment=comment)

    # 4. Show
    with torch.no_grad():
        after = [s.numpy() for s in simulate_runs(updated, runs, sim_config)] if accepted else before
    gaps_after = run_gaps([torch.as_tensor(s) for s in after], runs, sim_config)
    for run, b, a in zip(runs, gaps_before, gaps_after):
        say("show", f"{run.name} ({run.use}): gap {b:.4f} -> {a:.4f}")
    after_discrepancies, _ = find_discrepancies(updated, runs, after, sim_config.band) if accepted else (discrepancies, None)

    def subset_gap(values: Sequence[np.ndarray], use: str) -> float:
        chosen = [(torch.as_tensor(v), r) for v, r in zip(values, runs) if r.use == use]
        return gap([v for v, _ in chosen], [r for _, r in chosen], sim_config) if chosen else float("nan")

    all_before = gap([torch.as_tensor(v) for v in before], runs, sim_config)
    all_after = gap([torch.as_tensor(v) for v in after], runs, sim_config)
    report = {
        "discrepancies": [{k: v for k, v in d.items() if k != "amplitude"} for d in discrepancies],
        "effect": effect,
        "candidates": [
            {"type": h.type, "dofs": h.dofs, **({"connections": h.connections} if len(h.connections) > 1 else {}),
             "score": h.score, "bic": h.bic, "delta_bic": h.bic - winner.bic,
             "rss_reduction": h.rss_reduction, "with_linear_background": h.with_background,
             "parameters": {(h.spec.report_name(k) if h.spec else k): v for k, v in h.parameters.items()},
             **({"mode": h.mode + 1} if h.mode is not None else {})}
            for h in screening.hypotheses
        ],
        "gap_before": all_before,
        "gap_after": all_after,
        "gap_metric": GAP_METRIC,
        "validation": {"gap_before": subset_gap(before, "validation"), "gap_after": subset_gap(after, "validation")},
        "estimation": {"gap_before": subset_gap(before, "estimation"), "gap_after": subset_gap(after, "estimation")},
        "runs": [{"run": r.name, "level": r.level, "use": r.use, "gap_before": b, "gap_after": a}
                 for r, b, a in zip(runs, gaps_before, gaps_after)],
        "bands": [{"band_hz": list(s.band_hz), "mode": s.mode, "kind": s.kind, "sensor": s.sensor,
                   "freq_shift_trend_per_log_amplitude": s.frequency_trend,
                   "damping_trend_per_log_amplitude": s.damping_trend} for s in bands],
        "discrepancies_after": [{k: v for k, v in d.items() if k != "amplitude"} for d in after_discrepancies],
        "localisation": screening.localisation,
        "decision": decision,
        "split": split,
        "skipped_runs": skipped,
        "analysis_band_hz": list(sim_config.band),
        "initial_state": sim_config.initial_state,
        "screening": method,
        "screening_reason": method_reason,
        "fit": None if fit is None else {"status": fit.status, "message": fit.message, "iterations": fit.iterations,
                                         "estimation_gap_per_iteration": fit.gaps,
                                         "method": "Levenberg-Marquardt, forward-difference Jacobian through RK4; "
                                                   "Gauss-Newton covariance"},
        "model": str(model_path), "campaign": str(campaign_path),
        "seconds": time.perf_counter() - started,
    }
    report["backbone"] = show_backbone(model, updated, effect, report["bands"], discrepancies, runs, config.backbone)
    say("show", f"backbone: {report['backbone']['status']} ({report['backbone']['note']})")
    write_report(out, report, runs, before, after, model, updated)
    report["seconds"] = time.perf_counter() - started
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    say("show", f"gap {all_before:.4f} -> {all_after:.4f}; report in {out}")
    return report

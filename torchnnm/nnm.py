"""High-level entry point: compute an NNM branch from a linear mode and store it as it goes."""
from __future__ import annotations

import copy
import shutil
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from .branch import BranchWriter, read_branch, resume_state, store_problems
from .continuation import (
    BranchPoint,
    Continuation,
    ContinuationConfig,
    ContinuationState,
    StartGuess,
    linear_mode_start,
)
from .continuation.controller import harmonic_fractions
from .floquet import floquet_analysis
from .flow import Flow
from .integrators import DEFAULT_INTEGRATOR, AbstractIntegrator, make_integrator
from .integrators.base import state_scale
from .model import StructuralModel
from .fingerprint import fingerprint_changes, model_fingerprint
from .newton import NewtonConfig, UnknownScaling
from .events import EVENT_STORE, read_event_store, read_events_csv, write_event_store, write_events_csv
from .plotting import CloseUp, FepCurve, FepMarker, plot_fep
from .brake_shooting import BrakeShootingProblem
from .shooting import AbstractPhaseCondition, OrthogonalPhase, ShootingProblem, VelocityPhase
from .tongue_lock import TongueLock
from .tongues import StoredTongue, SwitchedBranch, follow_branch_points, resonance_ratio

PhaseName = Literal["velocity", "orthogonal"]
ShootingName = Literal["whole", "brake"]
"""``whole``: the residual ``z(T) - z0`` (any periodic orbit); ``brake``: ``[v0; 2 v(T/2)]`` on half
the period (:mod:`torchnnm.brake_shooting`), for orbits that start at rest (on the 548-DOF aircraft one
evaluation costs 0.58 of a whole-period one)."""


@dataclass(frozen=True)
class BranchResult:
    """A computed branch: its points in order, why it stopped, and the cost.

    After a resume, ``points`` holds the newly computed points and ``n_resumed`` the number of
    points that were already stored (read them with :func:`~torchnnm.branch.read_branch`).
    """

    points: list[BranchPoint]
    stop_reason: str
    start: StartGuess
    seconds: float
    n_rhs_evals: int = 0
    out: Path | None = field(default=None)
    n_resumed: int = 0
    tongues: list[SwitchedBranch] = field(default_factory=list)
    left_out: tuple[str, ...] = ()  # dissipative elements of the model, not part of the conservative NNM

    @property
    def energy(self) -> np.ndarray:
        return np.array([p.energy for p in self.points])

    @property
    def freq_hz(self) -> np.ndarray:
        return np.array([p.freq_hz for p in self.points])

    @property
    def period(self) -> np.ndarray:
        return np.array([p.period for p in self.points])

    def summary(self) -> str:
        """Human-readable multi-line summary of the branch."""
        note = ("the conservative NNM: left out the dissipative " + ", ".join(self.left_out) + "\n"
                if self.left_out else "")
        return note + self._points_summary()

    def _points_summary(self) -> str:
        resumed = f" after {self.n_resumed} stored points" if self.n_resumed else ""
        if not self.points:
            if self.n_resumed:
                return f"mode {self.start.mode}: no new point{resumed}; stopped: {self.stop_reason}"
            return f"no point converged: {self.stop_reason}"
        first, last = self.points[0], self.points[-1]
        iters = np.mean([p.newton_iters for p in self.points[1:]] or [first.newton_iters])
        new = " new" if self.n_resumed else ""
        return "\n".join([
            f"mode {self.start.mode}: {len(self.points)}{new} points{resumed} in {self.seconds:.1f} s "
            f"({self.n_rhs_evals} vector-field evaluations, {iters:.2f} Newton iterations/point)",
            f"  energy  {first.energy:.4g} J -> {last.energy:.4g} J (max {self.energy.max():.4g} J)",
            f"  freq    {first.freq_hz:.6g} Hz -> {last.freq_hz:.6g} Hz",
            f"  stopped: {self.stop_reason}",
            *[f"  event {e.type:4s} ({e.status}) at energy {e.energy:.6g} J, {e.freq_hz:.6g} Hz: {e.detail}"
              for p in self.points for e in p.events],
            *[f"  switched branch {t.number} at {t.event.energy:.6g} J: {len(t.points)} points, "
              f"stopped: {t.stop_reason}" for t in self.tongues],
        ])


def make_phase(
    name: PhaseName, start: StartGuess, model: StructuralModel
) -> AbstractPhaseCondition:
    """Phase condition by name; see :mod:`torchnnm.shooting` for their definitions."""
    if name == "velocity":
        return VelocityPhase(start.phase_dof, model.n_dofs)
    if name == "orthogonal":
        return OrthogonalPhase.at(start.z0, model)
    raise ValueError(f"phase must be 'velocity' or 'orthogonal', got {name!r}")


def make_problem(name: ShootingName, flow: Flow, phase: AbstractPhaseCondition) -> ShootingProblem:
    """Shooting problem by name (:data:`ShootingName`)."""
    if name == "whole":
        return ShootingProblem(flow, phase)
    if name == "brake":
        return BrakeShootingProblem(flow, phase)
    raise ValueError(f"shooting must be 'whole' or 'brake', got {name!r}")


#: Per-point CSV columns after the core ones; ``nan`` where Floquet analysis is disabled.
#: ``event`` lists the types of the events located since the previous point (space-separated).
STABILITY_COLUMNS = ("stable", "event", "max_abs_multiplier", "trivial_drift", "n_events")


def stability_columns(point: BranchPoint) -> dict[str, object]:
    """Values of :data:`STABILITY_COLUMNS` for one point (``n_events``: events since the last)."""
    floquet = point.floquet
    events = " ".join(event.type for event in point.events)
    if floquet is None:
        return {"stable": "nan", "event": events, "max_abs_multiplier": "nan",
                "trivial_drift": "nan", "n_events": len(point.events)}
    return {"stable": int(floquet.stable), "event": events,
            "max_abs_multiplier": repr(floquet.max_modulus),
            "trivial_drift": f"{floquet.trivial_drift:.6e}", "n_events": len(point.events)}


def _with_floquet(state: ContinuationState, model: StructuralModel,
                  config: ContinuationConfig) -> ContinuationState:
    """Give the resumed point the Floquet result the uninterrupted run had (events compare it)."""
    if not config.detection.enabled:
        return state
    point = state.point
    floquet = floquet_analysis(model, point.z0, point.monodromy,
                               point.tangent[:-1] * state.scaling.state, config.floquet)
    return replace(state, point=replace(point, floquet=floquet))


def _branch_meta(model: StructuralModel, mode: int, phase: str, shooting: str, integrator: AbstractIntegrator,
                 newton: NewtonConfig) -> dict:
    return {"model": model.name, "mode": mode, "phase": phase, "shooting": shooting, "n_dofs": model.n_dofs,
            "dof_labels": list(model.dof_labels), "integrator": repr(integrator),
            "fingerprint": {**model_fingerprint(model), "integrator": repr(integrator),
                            "newton": repr(newton)},
            "stop_reason": None, "complete": False}


def _check_resumable(out: Path, stored_meta: dict, meta: dict) -> None:
    # stores from before sensitivities and brake shooting had none and shot over the whole period
    stored = {"sensitivities": [], "shooting": "whole", **stored_meta}
    for key in ("model", "mode", "phase", "shooting", "n_dofs", "sensitivities"):
        if key in stored and stored[key] != meta[key]:
            raise ValueError(
                f"{out}: cannot resume: the folder holds a branch with {key}={stored[key]!r}, "
                f"this run asks for {key}={meta[key]!r}; use another output folder"
            )
    changed = fingerprint_changes(stored_meta.get("fingerprint", {}), meta["fingerprint"])
    if changed:
        raise ValueError(f"{out}: cannot resume: the stored branch was computed with other "
                         f"{', '.join(changed)} (fingerprint in {out / 'run.json'}); resuming would mix two models "
                         "in one branch. Use another output folder, or --overwrite without --resume to start again")


BRANCH_FILES = ("branch.csv", "branch.npz", "run.json", "events.csv", EVENT_STORE, "fep.png")


def _prepare_folder(out: Path, *, resume: bool, overwrite: bool) -> bool:
    """Check ``out`` before anything is written; ``True`` when a stored branch is to be continued.

    Refuses to replace a stored branch unless ``overwrite`` (then the branch files and its
    ``tongue_*`` folders are removed, nothing else), and to resume a damaged one.
    """
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, not a folder")
    held = [name for name in BRANCH_FILES[:3] if (out / name).exists()]
    if not held:
        return False
    if resume:
        if not (out / "branch.npz").exists() and (out / "branch.csv").is_file() \
                and len((out / "branch.csv").read_text().splitlines()) <= 1:
            return False  # stopped before its first point: nothing stored to continue or to lose
        problems = store_problems(out)
        if problems:
            raise ValueError(f"{out}: cannot resume: the stored branch is damaged: {'; '.join(problems)}. Nothing "
                             f"was changed; 'torchnnm repair {out}' rebuilds it from the intact file (keeping the "
                             "damaged ones), or pass --overwrite without --resume to start again")
        return True
    if not overwrite:
        raise ValueError(f"{out} already holds a branch ({', '.join(held)}); pass --resume to continue it, "
                         "--overwrite to replace it, or choose another --out")
    for name in BRANCH_FILES:
        (out / name).unlink(missing_ok=True)
    for tongue in out.glob("tongue_*"):
        if tongue.is_dir():
            shutil.rmtree(tongue)
    return False


def compute_branch(
    model: StructuralModel,
    *,
    mode: int,
    config: ContinuationConfig,
    integrator: AbstractIntegrator | None = None,
    phase: PhaseName = "velocity",
    energy_start: float | None = None,
    out: str | Path | None = None,
    on_point: Callable[[BranchPoint], None] | None = None,
    resume: bool = False,
    follow_tongues: int = 0,
    tongue_ratios: Collection[int] | None = None,
    tongue_config: ContinuationConfig | None = None,
    start: StartGuess | None = None,
    overwrite: bool = False,
    sensitivities: Sequence[str] = (),
    shooting: ShootingName = "whole",
) -> BranchResult:
    """Continue the NNM branch of linear mode ``mode`` (1-based) until a stop criterion.

    With ``out`` the branch is written point by point to ``out/branch.csv`` and ``branch.npz``
    and the frequency-energy plot to ``out/fep.png`` at the end. ``on_point`` is called with each
    accepted point (progress display, logging).

    With ``resume=True`` and an ``out`` folder that already holds points, the branch continues
    from its last stored point with the state the uninterrupted run would have had (see
    :func:`~torchnnm.branch.resume_state`): the stored points are kept, none is recomputed or
    repeated, and the continuation is deterministic, so the result equals an uninterrupted run.
    ``BranchResult.points`` then holds the new points only and ``n_resumed`` the stored ones.
    Without stored points it starts afresh.

    Located events go to ``out/events.csv`` as they are found. With ``follow_tongues = N > 0``
    the branch bifurcating at every branch point located in this run is followed for up to ``N``
    points afterwards and stored in ``out/tongue_K/`` (K = 1, 2, ...), drawn in its own colour;
    ``tongue_ratios`` limits that to the internal resonances k:1 with k in it, and
    ``tongue_config`` (default ``config``) is the tongues' continuation settings.

    ``start`` replaces the linear-mode start by a given orbit of mode ``mode``'s branch (e.g. the
    backbone beyond a tongue from :func:`torchnnm.detour.past_tongue`); its ``phase_dof`` sets the
    velocity phase condition.

    ``sensitivities`` names scalar parameters (``nonlinearity.0.k3``, or ``k3`` where unique): each
    point then gets a column ``dfreq_d_<name>``, the derivative of its frequency at fixed energy
    [Hz per unit of the parameter] (:class:`~torchnnm.sensitivity.BranchSensitivity`; tongues do
    not get them).

    ``shooting = "brake"`` shoots on half the period (:data:`ShootingName`): it finds the orbits
    that start at rest (the backbones; the tongues entered by continuing the branch) at less cost.
    Branches switched onto at located events (``follow_tongues``) are shot over the
    whole period, as they need not be of that symmetry.
    """
    from .sensitivity import BranchSensitivity

    integrator = integrator if integrator is not None else make_integrator(DEFAULT_INTEGRATOR)
    sensitivity = BranchSensitivity(model, sensitivities, integrator) if sensitivities else None
    if any(p.requires_grad for p in model.parameters()):  # the solver builds no graphs
        model = copy.deepcopy(model).requires_grad_(False)
    left_out = tuple(f"{e.type_name} ({e.extra_repr()})" for e in model.elements if not e.conservative)
    fingerprinted = model
    if left_out:  # the NNM is a periodic orbit of the conservative part
        model = model.conservative_part()
    if start is None:
        start = linear_mode_start(model, mode, energy=energy_start)
    elif energy_start is not None or start.mode != mode:
        raise ValueError(f"start: give either energy_start or a start orbit of mode {mode}, "
                         f"not energy_start={energy_start} with a start of mode {start.mode}")
    problem = make_problem(shooting, Flow(model, integrator), make_phase(phase, start, model))
    meta = {**_branch_meta(fingerprinted, mode, phase, shooting, integrator, config.newton), "left_out": list(left_out),
            "sensitivities": list(sensitivity.names) if sensitivity else []}
    columns = STABILITY_COLUMNS + (sensitivity.columns if sensitivity else ())
    writer, state, n_resumed, watch_origin, stored_events = None, None, 0, None, []
    if out is not None:
        out = Path(out)
        existing = read_branch(out) if _prepare_folder(out, resume=resume, overwrite=overwrite) else None
        if existing is not None:
            _check_resumable(out, existing.meta, meta)
            writer = BranchWriter(out, scaling=existing.scaling, meta=meta, append=True, extra_columns=columns)
            stored = writer.stored
            last = len(stored) - 1
            monodromy = problem.flow.evaluate(
                torch.as_tensor(stored.z0[last]), float(stored.period[last]),
                fractions=harmonic_fractions(config.max_harmonic)).monodromy
            state = _with_floquet(resume_state(stored, config.step, monodromy=monodromy), model, config)
            n_resumed = len(stored)
            watch_origin = (torch.as_tensor(stored.z0[0]), float(stored.freq_hz[0]))
            stored_events = _kept_events(out, n_resumed)
        else:
            scaling = UnknownScaling(state_scale(model, start.z0, start.period), start.period).vector
            writer = BranchWriter(out, scaling=scaling.numpy(), meta=meta, extra_columns=columns)
            write_events_csv([], out / "events.csv")
            write_event_store([], out)
    continuation = Continuation(problem, start.z0, start.period, config, resume=state, watch_origin=watch_origin)
    lock = TongueLock(model, folds=config.stop.tongue_folds, band=config.stop.tongue_band)
    if state is not None:  # a resumed branch is watched from its first stored point, as uninterrupted
        for k in range(n_resumed):
            lock.add(stored.z0[k], float(stored.energy[k]), float(stored.freq_hz[k]))
    points: list[BranchPoint] = []
    locked = None
    began = time.perf_counter()
    try:
        for point in continuation:
            points.append(point)
            if writer is not None:
                # Events first: a point stored without its events could not get them back on a resume;
                # events stored without their point are dropped by the resume (_kept_events).
                if point.events:
                    write_event_store(stored_events + [e for p in points for e in p.events], out)
                    write_events_csv(point.events, out / "events.csv", append=True)
                writer.append(point, {**stability_columns(point), **(sensitivity(point) if sensitivity else {})})
            if on_point is not None:
                on_point(point)
            locked = lock.add(point.z0.numpy(), point.energy, point.freq_hz)
            if locked is not None:
                break
    finally:
        stop_reason = locked or continuation.stop_reason or "interrupted"
        complete = locked is not None or continuation.stop_reason is not None
        if writer is not None:
            writer.write_meta(stop_reason=stop_reason, complete=complete)
            writer.close()
    tongues = []
    if follow_tongues and complete:
        events = stored_events + [event for point in points for event in point.events]
        if tongue_ratios is not None:
            events = [e for e in events if e.mode is not None and resonance_ratio(model, e) in tongue_ratios]
        if isinstance(continuation.problem, BrakeShootingProblem):  # switched branches need not start at rest
            continuation.problem = continuation.problem.whole_period()
        tongues = list(_follow_tongues(continuation, events, tongue_config or config, follow_tongues, out, meta,
                                       resume=n_resumed > 0))
    seconds = time.perf_counter() - began
    result = BranchResult(points, stop_reason, start, seconds,
                          sum(p.n_rhs_evals for p in points), out, n_resumed, tongues, left_out)
    if out is not None and (points or n_resumed):
        plot_branch_folder(out, title=f"{model.name}: NNM of mode {mode}")
    return result


def _kept_events(out: Path, n_points: int) -> list:
    """The stored events of a branch resumed with ``n_points`` points, its event files cut to them.

    An event belongs to the point after it (``after_point + 1``); a point cut by the resume is
    recomputed with its events, so theirs are dropped here.
    """
    kept = [e for e in read_event_store(out) if e.after_point + 1 < n_points]
    if (out / EVENT_STORE).is_file():
        write_event_store(kept, out)
        write_events_csv(kept, out / "events.csv")
    return kept


def _stored_tongue(folder: Path, parent: Continuation, config: ContinuationConfig) -> StoredTongue | None:
    """What ``folder`` (a ``tongue_N``) holds for a resume; ``None`` when there is no point to keep."""
    if not (folder / "branch.csv").is_file():
        return None
    problems = store_problems(folder)
    if problems:
        raise ValueError(f"{folder}: cannot resume this switched branch: {'; '.join(problems)}; 'torchnnm repair "
                         f"{folder}' rebuilds it from the intact file, or pass --overwrite without --resume")
    stored = read_branch(folder)
    if not len(stored):
        return None
    if stored.meta.get("complete"):
        return StoredTongue(len(stored), True, str(stored.meta.get("stop_reason", "")))
    last = len(stored) - 1
    monodromy = parent.problem.flow.evaluate(torch.as_tensor(stored.z0[last]), float(stored.period[last]),
                                             fractions=harmonic_fractions(config.max_harmonic)).monodromy
    state = _with_floquet(resume_state(stored, config.step, monodromy=monodromy), parent.problem.model, config)
    return StoredTongue(len(stored), False, state=state,
                        watch_origin=(torch.as_tensor(stored.z0[0]), float(stored.freq_hz[0])))


def _follow_tongues(
    parent: Continuation,
    events: list,
    config: ContinuationConfig,
    max_points: int,
    out: Path | None,
    meta: dict,
    *,
    resume: bool = False,
) -> list[SwitchedBranch]:
    """Follow the branches switched onto at located branch points, storing each in ``out/tongue_N``
    (N = 1, 2, ... in the order found; its ``run.json`` records the k:1 ``ratio``). With ``resume``,
    a complete stored one is kept as it is and an incomplete one continues from its last point."""
    writers: dict[int, BranchWriter] = {}
    scaling = parent.scaling.vector.numpy() if parent.scaling is not None else None
    resumed: dict[int, StoredTongue] = {}

    def stored(number: int) -> StoredTongue | None:
        if not resume or out is None:
            return None
        kept = _stored_tongue(out / f"tongue_{number}", parent, config)
        if kept is not None:
            resumed[number] = kept
        return kept

    def store(number: int, point: BranchPoint) -> None:
        if out is None:
            return
        if number not in writers:
            folder = out / f"tongue_{number}"
            writers[number] = BranchWriter(folder, scaling=scaling, extra_columns=STABILITY_COLUMNS,
                                           append=number in resumed,
                                           meta={**meta, "switched_from": str(out), "tongue": number,
                                                 "complete": False})
            if number not in resumed:
                write_events_csv([], folder / "events.csv")
        writers[number].append(point, stability_columns(point))
        if point.events:
            write_events_csv(point.events, out / f"tongue_{number}" / "events.csv", append=True)

    tongues = []
    try:
        for tongue in follow_branch_points(parent, events, config, max_points=max_points, on_point=store,
                                           stored=stored):
            tongues.append(tongue)
            if tongue.number in writers and tongue.stop_reason != "interrupted":
                writers[tongue.number].write_meta(stop_reason=tongue.stop_reason, complete=True,
                                                  branch_point_energy=tongue.event.energy,
                                                  event=tongue.event.detail, side=tongue.side,
                                                  tongue_mode=tongue.event.mode,
                                                  ratio=(resonance_ratio(parent.problem.model, tongue.event)
                                                         if tongue.event.mode is not None else None))
    finally:
        for writer in writers.values():
            writer.close()
    return tongues


def plot_branch_folder(out: str | Path, *, title: str = "") -> Path:
    """Draw ``out/fep.png`` from the stored branch, its events and any ``tongue_K`` folders.

    Stable segments solid, unstable dashed, events marked; tongues in their own colours with a
    close-up panel around them.
    """
    out = Path(out)
    curves, markers = [], []
    folders = [out] + sorted(out.glob("tongue_*"), key=lambda p: int(p.name.split("_")[1]))
    for folder in folders:
        if not (folder / "branch.csv").is_file():
            continue
        stored = read_branch(folder)
        if not len(stored):
            continue
        stable = stored.table.get("stable")
        stable = None if stable is None or np.isnan(stable.astype(float)).any() else stable.astype(bool)
        tongue = folder != out
        curves.append(FepCurve(folder.name if tongue else "branch", stored.energy,
                               1.0 / stored.period, stable, tongue=tongue))
        markers += [FepMarker(row["type"], float(row["energy"]), float(row["freq_hz"]))
                    for row in read_events_csv(folder / "events.csv")]
    close_up = None
    tongue_curves = [c for c in curves if c.tongue]
    if tongue_curves:
        energy = np.concatenate([c.energy for c in tongue_curves])
        freq = np.concatenate([c.freq_hz for c in tongue_curves])
        margin = max(float(freq.max() - freq.min()), 1e-3 * float(freq.mean()))
        close_up = CloseUp((float(energy.min()) / 1.5, float(energy.max()) * 1.5),
                           (float(freq.min()) - 0.2 * margin, float(freq.max()) + 0.2 * margin),
                           "switched branches (close-up)")
    return plot_fep(curves, out / "fep.png", title=title, markers=markers, close_up=close_up)

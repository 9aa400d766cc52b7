"""Stepped-sine FRF runs in the diagnose workflow: arrange them on the model, predict them with the
first-harmonic balance of :mod:`~torchnnm.diagnose.harmonic`, compare, screen and fit.

The residual of a run and channel is ``(H_model - H_meas) / ||H_meas||`` over the run's frequency
lines, real and imaginary parts stacked, so ``sum(r^2) / n_pairs`` (pairs: runs x channels) is the
gap squared, as for time histories (:func:`~torchnnm.diagnose.simulate.weighted_residuals`).

Counting independent values for the BIC: the channels of one run at one line are one response
shape driven by one force, so they are strongly correlated (a shape error of one mode moves all
of them together). Each line of a run therefore counts as two independent real values (real and
imaginary part), whatever the number of channels: ``N = sum over runs of 2 x lines``; the RSS is
still summed over every channel. This is the FRF analogue of the band-limited sample count of
:func:`~torchnnm.diagnose.simulate.effective_samples`.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..elements import AbstractElement, ElementSpecError
from ..gvt.records import Channel, FrequencyResponse
from ..io.campaign import FRF_KINDS, USES, Run
from ..model import StructuralModel
from .candidates import (
    LINEAR_DAMPING,
    LINEAR_STIFFNESS,
    NONE,
    CandidateSpec,
    LinearSpring,
    Location,
    build_elements,
    candidate_specs,
    resolved_fixed,
)
from .fit import FitResult, fit_parameters
from .harmonic import (
    QUANTITY_ORDER,
    ColumnBatch,
    DescribingTables,
    Law,
    LinearSystem,
    column_scales,
    element_columns,
    first_harmonic,
    modal_law,
    sweep_lines,
)
from .localised import NotConverged
from .screening import Hypothesis

ElementFactory = Callable[[list[torch.Tensor]], list[AbstractElement]]
"""Builds the added elements from the parameter values (0-d tensors), as in :mod:`~torchnnm.diagnose.fit`."""

THETA_GRID = np.logspace(-4.0, 1.0, 11)
"""Screening grid of ``|amplitude|`` relative to the value whose force at the location's largest
nominal deformation equals the top level's force amplitude."""
SCREEN_GIVE_UP = 2
"""A screened parameter value whose balance fails to converge on more lines than this is dropped
(infinite RSS): such values are far outside the plausible range and would dominate the run time."""
GOLDEN_ITERATIONS = 12
"""Golden-section refinements of ``ln |amplitude|`` within the best grid interval (one decade, to 0.3 %)."""


@dataclass(frozen=True, eq=False)
class FrfRun:
    """One stepped-sine (or FRF) run on the model DOFs.

    Attributes
    ----------
    name : the run's file name (report key); level : free-text level
    amplitude : controlled force amplitude [N] at ``excitation_dof``
    use : ``"estimation"`` or ``"validation"``
    excitation_dof : model DOF index of the force
    frequency : (k,) lines [Hz], ascending (the stepping order of an up sweep)
    channels : response channels; values : (n_channels, k) complex FRFs as measured
        [(m, m/s or m/s^2) / N], first harmonic of the response over the force amplitude
    """

    name: str
    level: str
    amplitude: float
    use: str
    excitation_dof: int
    frequency: np.ndarray
    channels: tuple[Channel, ...]
    values: np.ndarray

    @property
    def n_lines(self) -> int:
        return self.frequency.size


def prepare_frf_runs(model: StructuralModel, campaign_runs: Sequence[Run], uses: Sequence[str]) -> list[FrfRun]:
    """Arrange the FRF runs of a campaign (``kind`` in :data:`~torchnnm.io.campaign.FRF_KINDS`) on ``model``.

    uses : one ``"estimation"`` / ``"validation"`` per run (e.g. from
    :func:`~torchnnm.diagnose.measurements.split_uses`). Raises ``ValueError`` naming the run's file
    and the FRF when a run holds no FRFs, a label is not a model DOF, references differ, the
    frequency grids of one run differ, or a channel appears twice.
    """
    if len(uses) != len(campaign_runs):
        raise ValueError(f"uses must give one use per run ({len(campaign_runs)}), got {len(uses)}")
    labels = set(model.dof_labels)
    out = []
    for run, use in zip(campaign_runs, uses):
        where = run.file
        if run.kind not in FRF_KINDS or not isinstance(run.data, tuple):
            raise ValueError(f"{where}: kind = {run.kind!r} holds time histories; prepare_frf_runs takes "
                             f"kinds {list(FRF_KINDS)}")
        if use not in USES:
            raise ValueError(f"{where}: use must be one of {list(USES)}, got {use!r}")
        frfs: tuple[FrequencyResponse, ...] = tuple(run.data)
        if not frfs:
            raise ValueError(f"{where}: the run holds no FRF")
        reference = frfs[0].reference
        if reference.quantity != "force" or reference.label not in labels:
            raise ValueError(f"{where}: FRF 0 ({frfs[0].response}): the reference {reference} must be a force at a "
                             f"model DOF; model DOFs: {list(model.dof_labels)[:20]}")
        frequency = frfs[0].frequency
        if not (np.all(np.isfinite(frequency)) and np.all(frequency > 0)):
            raise ValueError(f"{where}: FRF 0 ({frfs[0].response}): frequencies must be positive and finite [Hz]")
        seen: set[Channel] = set()
        for number, frf in enumerate(frfs):
            name = f"{where}: FRF {number} ({frf.response})"
            if frf.response.label not in labels:
                raise ValueError(f"{name}: the channel is at a label the model lacks; model DOFs: "
                                 f"{list(model.dof_labels)[:20]}")
            if frf.response.quantity not in QUANTITY_ORDER:
                raise ValueError(f"{name}: the response must be one of {list(QUANTITY_ORDER)}, "
                                 f"got {frf.response.quantity!r}")
            if frf.reference != reference:
                raise ValueError(f"{name}: reference {frf.reference} differs from FRF 0's {reference}; one run "
                                 "has one excitation")
            if not np.array_equal(frf.frequency, frequency):
                raise ValueError(f"{name}: its frequency grid ({frf.frequency.size} lines) differs from FRF 0's "
                                 f"({frequency.size} lines); the FRFs of one run share the stepped lines")
            if frf.response in seen:
                raise ValueError(f"{name}: the channel appears twice in the run")
            if not np.all(np.isfinite(frf.values)):
                raise ValueError(f"{name}: values must be finite")
            seen.add(frf.response)
        order = np.argsort(frequency, kind="stable")
        if np.any(np.diff(frequency[order]) == 0):
            raise ValueError(f"{where}: the frequency lines must be distinct")
        values = np.array([frf.values for frf in frfs])[:, order]
        out.append(FrfRun(run.file, run.level, float(run.force_amplitude), use, model.dof_index(reference.label),
                          frequency[order].copy(), tuple(frf.response for frf in frfs), values))
    return out


def _readout_factors(run: FrfRun) -> np.ndarray:
    """(n_channels, k) ``(i w)^order`` of each channel's quantity."""
    orders = np.array([QUANTITY_ORDER[c.quantity] for c in run.channels])
    return (2j * math.pi * run.frequency[None, :]) ** orders[:, None]


def _outputs(model: StructuralModel, run: FrfRun) -> list[int]:
    return [model.dof_index(c.label) for c in run.channels]


def _systems(
    model: StructuralModel, runs: Sequence[FrfRun], vectors: np.ndarray
) -> tuple[list[LinearSystem], DescribingTables, list[np.ndarray], np.ndarray]:
    """Each run's linear system on ``vectors`` (n, c), tables over all their lines, each run's lines in
    the tables, and the (c,) largest linear deformation of each column over the runs [m]."""
    systems = [LinearSystem(model, 2.0 * math.pi * run.frequency, run.excitation_dof, _outputs(model, run), vectors)
               for run in runs]
    tables = DescribingTables(2.0 * math.pi * np.concatenate([run.frequency for run in runs]))
    offsets = np.cumsum([0] + [run.n_lines for run in runs])
    lines = [np.arange(offsets[i], offsets[i + 1]) for i in range(len(runs))]
    scales = np.max([column_scales(system, run.amplitude) for system, run in zip(systems, runs)], axis=0)
    return systems, tables, lines, scales


def _predict_batch(
    model: StructuralModel, element_lists: Sequence[Sequence[AbstractElement]], runs: Sequence[FrfRun]
) -> tuple[list[np.ndarray], np.ndarray]:
    """Per run, (B, n_channels, k) predicted FRFs of the model plus each list of elements, and (B,)
    whether the balance converged on every line of every run."""
    keyed: dict[bytes, int] = {}
    vectors, members = [], []
    for elements in element_lists:
        columns, laws = element_columns(model, list(model.elements) + list(elements))
        index = []
        for vector, law in zip(columns.T, laws):
            key = vector.tobytes()
            if key not in keyed:
                keyed[key] = len(vectors)
                vectors.append(vector)
            index.append((keyed[key], law))
        members.append(index)
    systems, tables, lines, scales = _systems(model, runs, np.array(vectors).reshape(-1, model.n_dofs).T)
    n_runs = len(runs)
    out = [np.zeros((len(element_lists), len(run.channels), run.n_lines), dtype=complex) for run in runs]
    converged = np.ones(len(element_lists), dtype=bool)
    by_size: dict[int, list[int]] = {}
    for b, index in enumerate(members):
        by_size.setdefault(len(index), []).append(b)
    for size, group in by_size.items():
        columns = np.array([[c for c, _ in members[b]] for b in group], dtype=int).reshape(len(group), size)
        ids = np.array([[tables.add(law, scales[c]) for c, law in members[b]] for b in group],
                       dtype=int).reshape(len(group), size)
        batch = ColumnBatch(np.repeat(np.arange(n_runs), len(group)), np.tile(columns, (n_runs, 1)),
                            np.tile(ids, (n_runs, 1)), np.ones((n_runs * len(group), size)))
        result = sweep_lines(systems, tables, batch, [run.amplitude for run in runs], lines)
        for s, (system, run) in enumerate(zip(systems, runs)):
            force = result.force[s * len(group):(s + 1) * len(group), :run.n_lines]
            gathered = system.x_columns[:, :, columns]  # (L, n_out, B, m)
            response = run.amplitude * system.x_linear.T[None] - np.einsum("lobm,blm->bol", gathered, force)
            out[s][group] = response / run.amplitude * _readout_factors(run)[None]
            converged[group] &= result.converged[s * len(group):(s + 1) * len(group), :run.n_lines].all(axis=1)
    return out, converged


def predicted_frfs(model: StructuralModel, elements: Sequence[AbstractElement], run: FrfRun) -> np.ndarray:
    """(n_channels, k) first-harmonic FRFs of ``model`` plus ``elements`` at ``run``'s force amplitude,
    each channel in its quantity, swept up through the lines (:mod:`~torchnnm.diagnose.harmonic`)."""
    return _predict_batch(model, [elements], [run])[0][0][0]


def _scales(run: FrfRun) -> np.ndarray:
    return np.sqrt(np.sum(np.abs(run.values) ** 2, axis=1)).clip(1e-300)


def _residual_batch(
    model: StructuralModel, element_lists: Sequence[Sequence[AbstractElement]], runs: Sequence[FrfRun]
) -> tuple[np.ndarray, np.ndarray]:
    """(B, N) residuals of :func:`frf_residuals` for each list of elements, and (B,) convergence."""
    predictions, converged = _predict_batch(model, element_lists, runs)
    parts = []
    for run, predicted in zip(runs, predictions):
        error = (predicted - run.values[None]) / _scales(run)[None, :, None]
        parts.append(np.concatenate([error.real, error.imag], axis=1).reshape(len(element_lists), -1))
    return np.concatenate(parts, axis=1), converged


def frf_residuals(model: StructuralModel, elements: Sequence[AbstractElement], runs: Sequence[FrfRun]) -> np.ndarray:
    """Real residual vector: per run and channel ``(H_model - H_meas) / ||H_meas||``, real then imaginary
    parts, concatenated over runs; ``sum(r^2) / n_pairs = gap^2`` (module docstring)."""
    return _residual_batch(model, [elements], runs)[0][0]


def prediction_gap(run: FrfRun, predicted: np.ndarray) -> float:
    """:func:`frf_gap` of one run from its prediction ``predicted`` (n_channels, k)."""
    error = np.sum(np.abs(predicted - run.values) ** 2, axis=1) / _scales(run) ** 2
    return float(np.sqrt(error.sum() / len(run.channels)))


def frf_gap(model: StructuralModel, elements: Sequence[AbstractElement], runs: Sequence[FrfRun]) -> float:
    """Normalised RMS FRF error ``sqrt(mean over runs and channels of ||e||^2 / ||H_meas||^2)``."""
    if not runs:
        return float("nan")
    residual = frf_residuals(model, elements, runs)
    return float(np.sqrt(residual @ residual / sum(len(run.channels) for run in runs)))


def frf_segments(runs: Sequence[FrfRun], offset: int = 0, lines_per_segment: int = 1) -> np.ndarray:
    """Segment id of each row of :func:`frf_residuals`: one segment per run and ``lines_per_segment``
    adjacent frequency lines (all their channels, real and imaginary parts), the independent draws of
    the sandwich covariance of :mod:`~torchnnm.diagnose.fit`; ids start at ``offset``."""
    parts = []
    for run in runs:
        groups = np.arange(run.n_lines) // lines_per_segment
        parts.append(np.tile(offset + groups, 2 * len(run.channels)))
        offset += int(groups.max()) + 1
    return np.concatenate(parts) if parts else np.zeros(0, dtype=int)


def fit_frf(
    model: StructuralModel,
    factory: ElementFactory,
    initial: Sequence[float],
    runs: Sequence[FrfRun],
    *,
    max_iterations: int = 20,
) -> FitResult:
    """Fit the parameters of ``factory`` to ``runs``: Levenberg-Marquardt of
    :func:`~torchnnm.diagnose.fit.fit_parameters` on :func:`frf_residuals`, from ``initial``.

    Parameter values where the balance does not converge on every line raise
    :class:`~torchnnm.diagnose.localised.NotConverged` inside, so the fit treats them as outside
    the valid range. The sigma are the batch-means sandwich over the frequency lines
    (:func:`frf_segments`).
    """
    if not runs:
        raise ValueError("fit_frf needs at least one FRF run")

    def residual_of(values: np.ndarray) -> np.ndarray:
        elements = factory([torch.tensor(v, dtype=torch.float64) for v in values])
        residual, converged = _residual_batch(model, [elements], runs)
        if not converged[0]:
            raise NotConverged(f"the first-harmonic balance with parameters {values.tolist()} did not converge "
                               "on every line")
        return residual[0]

    return fit_parameters(residual_of, initial, n_pairs=sum(len(run.channels) for run in runs),
                          segments=frf_segments(runs), max_iterations=max_iterations)


@dataclass(frozen=True)
class _Variant:
    """One screened law: unit ``law`` along ``columns``, amplitude ``theta`` to fit."""

    type: str
    location: Location | None
    mode: int | None
    spec: CandidateSpec | None
    key: str
    shape: dict[str, float]
    fixed: dict[str, Any]
    law: Law
    columns: tuple[int, ...]
    theta_ref: float
    signs: tuple[float, ...]


class _ScreenRuns:
    """The estimation runs condensed on every screened column (the model's own first), stepped together."""

    def __init__(self, model: StructuralModel, runs: Sequence[FrfRun], vectors: np.ndarray,
                 own_laws: Sequence[Law]) -> None:
        self.runs = list(runs)
        self.systems, self.tables, self.lines, scales = _systems(model, runs, vectors)
        self.own = [self.tables.add(law, scales[c]) for c, law in enumerate(own_laws)]
        self.factors = [_readout_factors(run) for run in runs]
        self.weights = [1.0 / _scales(run) ** 2 for run in runs]

    def sweep(self, columns: np.ndarray, tables: np.ndarray, gains: np.ndarray) -> list[np.ndarray]:
        """Per run, the (B, L, m) column forces of problems ``columns``, ``tables``, ``gains`` (B, m)."""
        n_runs, size = len(self.runs), columns.shape[0]
        batch = ColumnBatch(np.repeat(np.arange(n_runs), size), np.tile(columns, (n_runs, 1)),
                            np.tile(tables, (n_runs, 1)), np.tile(gains, (n_runs, 1)))
        force = sweep_lines(self.systems, self.tables, batch, [run.amplitude for run in self.runs], self.lines,
                            give_up=SCREEN_GIVE_UP).force
        return [force[s * size:(s + 1) * size, :run.n_lines] for s, run in enumerate(self.runs)]

    def nominal(self) -> tuple[list[np.ndarray], float]:
        """Per run the (L, c) deformation of every column under the nominal model [m], and the total RSS."""
        own = len(self.own)
        columns = np.arange(own)[None]
        forces = self.sweep(columns, np.array(self.own, dtype=int).reshape(1, own), np.ones((1, own)))
        deformations = [run.amplitude * system.q_linear - np.einsum("lcm,lm->lc", system.coupling[:, :, :own], f[0])
                        for run, system, f in zip(self.runs, self.systems, forces)]
        return deformations, float(self.rss(columns, forces)[0])

    def rss(self, columns: np.ndarray, forces: list[np.ndarray]) -> np.ndarray:
        """(B,) weighted residual sum of squares over the runs of the responses to the column forces."""
        total = np.zeros(columns.shape[0])
        for run, system, force, factors, weights in zip(self.runs, self.systems, forces, self.factors, self.weights):
            chunk = max(1, int(4e6 // (len(run.channels) * force.size / run.n_lines + 1)))
            for first in range(0, run.n_lines, chunk):
                lines = slice(first, first + chunk)
                response = (run.amplitude * system.x_linear[lines, :, None]
                            - np.einsum("lobm,blm->lob", system.x_columns[lines][:, :, columns], force[:, lines]))
                predicted = response * (factors[:, lines].T / run.amplitude)[:, :, None]
                error = np.abs(predicted - run.values[:, lines].T[:, :, None]) ** 2
                total += np.einsum("o,lob->b", weights, error)
        return total


def _signs(model: StructuralModel, spec: CandidateSpec, location: Location, shape: dict[str, float],
           fixed: dict[str, Any]) -> tuple[float, ...]:
    try:
        build_elements(model, spec, location, {spec.amplitude: -1.0, **shape}, fixed)
    except ElementSpecError:
        return (1.0,)
    return (1.0, -1.0)


def screen_frf(
    model: StructuralModel,
    runs: Sequence[FrfRun],
    locations: Sequence[Location],
    *,
    specs: Sequence[CandidateSpec] | None = None,
) -> list[Hypothesis]:
    """Score every candidate at every location, and the linear model errors, on the estimation FRF runs.

    Candidates: each spec of ``specs`` (default :func:`~torchnnm.diagnose.candidates.candidate_specs`)
    at each location with each shape value of its grid, relative to the location's largest nominal
    deformation (or rate) at the top level (the estimation run of largest force); a
    :class:`~torchnnm.diagnose.candidates.LinearSpring` at each location; a modal damping change of
    each mode inside the runs' band; and ``none``. Each amplitude is fitted by a bounded 1-D
    minimisation of the RSS of :func:`frf_residuals`: the grid :data:`THETA_GRID` (both signs where
    the element accepts a negative amplitude) then golden-section search of ``ln |amplitude|`` in
    the best grid interval, all candidates at once (one batched sweep per step; a scipy
    ``minimize_scalar`` per candidate would run its own sequential sweep each time). The nominal
    model's own elements are kept in every candidate's balance.

    Returns the hypotheses sorted by ``bic = N ln(RSS / n_rows) + p ln N`` (``N`` independent values,
    2 per line and run, module docstring; ``n_rows`` the residual's length), with
    ``score`` the normalised BIC weights ``exp(-dBIC / 2)``. A law without first harmonic (an even
    polynomial: a quadratic spring only shifts the mean and adds a second harmonic) cannot change
    the FRFs and scores as ``none`` plus its parameters. No linear background is fitted jointly
    (``with_background`` is ``False``).
    """
    runs = [run for run in runs if run.use == "estimation"]
    if not runs:
        raise ValueError("screen_frf needs at least one FRF run with use = 'estimation'")
    specs = candidate_specs() if specs is None else list(specs)
    own_vectors, own_laws = element_columns(model, list(model.elements))
    own = len(own_laws)
    member_columns, vectors = [], [own_vectors.T]
    count = own
    for location in locations:
        members = [member.vector(model) for member in location.members]
        member_columns.append(tuple(range(count, count + len(members))))
        vectors.append(np.array(members))
        count += len(members)
    linear = model.linear_modes()
    low = min(run.frequency.min() for run in runs)
    high = max(run.frequency.max() for run in runs)
    modes = [j for j, f in enumerate(linear.freq_hz) if low <= f <= high]
    modal = model.mass.detach().numpy() @ linear.shapes[:, modes]
    mode_columns = list(range(count, count + len(modes)))
    vectors.append(modal.T)
    vectors = np.concatenate(vectors, axis=0).T

    context = _ScreenRuns(model, runs, vectors, own_laws)
    tables = context.tables
    deformations, rss_none = context.nominal()
    top = int(np.argmax([run.amplitude for run in runs]))
    top_deformation = np.abs(deformations[top])  # (L, c)
    top_omega = 2.0 * math.pi * runs[top].frequency
    force_top = runs[top].amplitude

    def scales(columns: Sequence[int]) -> tuple[float, float, float]:
        d = top_deformation[:, list(columns)]
        line = int(np.unravel_index(np.argmax(d), d.shape)[0])
        return float(d.max()), float((d * top_omega[:, None]).max()), float(top_omega[line])

    def theta_ref(law: Law, d_max: float, omega: float) -> float:
        force = abs(first_harmonic(law, d_max, omega, n_samples=256))
        return force_top / force if force > 1e-12 * force_top else float("nan")

    variants: list[_Variant] = []
    n = model.n_dofs
    for location, columns in zip(locations, member_columns):
        d_max, v_max, omega_peak = scales(columns)
        for spec in specs:
            fixed = resolved_fixed(spec, d_max, v_max)
            shapes = [{}] if spec.shape is None else [
                {spec.shape[0]: value * (d_max if spec.shape[2] == "displacement" else v_max)}
                for value in spec.shape[1]]
            for shape in shapes:
                unit = build_elements(model, spec, location, {spec.amplitude: 1.0, **shape}, fixed)[0]
                variants.append(_Variant(spec.effect, location, None, spec, spec.amplitude, shape, fixed, unit.harmonic_law,
                                         columns, theta_ref(unit.harmonic_law, d_max, omega_peak),
                                         _signs(model, spec, location, shape, fixed)))
        spring = LinearSpring(n, location.indices(model), 1.0)
        variants.append(_Variant(LINEAR_STIFFNESS, location, None, None, "k", {}, {}, spring.law, columns,
                                 theta_ref(spring.law, d_max, omega_peak), (1.0, -1.0)))
    for mode, column in zip(modes, mode_columns):
        d_max, _, omega_peak = scales([column])
        law = modal_law(2.0 * float(linear.omega[mode]))
        variants.append(_Variant(LINEAR_DAMPING, None, mode, None, "dzeta", {}, {}, law, (column,),
                                 theta_ref(law, d_max, omega_peak), (1.0, -1.0)))
    variant_tables: dict[int, int] = {}

    def table_of(i: int) -> int:
        if i not in variant_tables:
            variant_tables[i] = tables.add(variants[i].law, scales(variants[i].columns)[0])
        return variant_tables[i]

    def rss_of(indices: np.ndarray, theta: np.ndarray) -> np.ndarray:
        out = np.zeros(indices.size)
        sizes = np.array([len(variants[i].columns) for i in indices])
        for size in np.unique(sizes):
            pick = np.flatnonzero(sizes == size)
            chosen = indices[pick]
            columns = np.array([list(range(own)) + list(variants[i].columns) for i in chosen], dtype=int)
            gains = np.concatenate([np.ones((pick.size, own)), np.repeat(theta[pick, None], size, axis=1)], axis=1)
            ids = np.array([context.own + [table_of(i)] * size for i in chosen], dtype=int)
            out[pick] = context.rss(columns, context.sweep(columns, ids, gains))
        return np.where(np.isfinite(out), out, np.inf)

    visible = [i for i, v in enumerate(variants) if np.isfinite(v.theta_ref)]
    theta = np.zeros(len(variants))
    rss = np.full(len(variants), rss_none)
    if visible:
        grid_index, grid_theta = [], []
        for i in visible:
            for sign in variants[i].signs:
                grid_index.extend([i] * THETA_GRID.size)
                grid_theta.extend(sign * variants[i].theta_ref * THETA_GRID)
        grid_index, grid_theta = np.array(grid_index), np.array(grid_theta)
        grid_rss = rss_of(grid_index, grid_theta)
        lower, upper, sign, best_rss, best_theta = [], [], [], [], []
        for i in visible:
            mine = np.flatnonzero(grid_index == i)
            k = mine[np.argmin(grid_rss[mine])]
            position = (k - mine[0]) % THETA_GRID.size
            log_ref = math.log(variants[i].theta_ref)
            lower.append(log_ref + math.log(THETA_GRID[max(position - 1, 0)]))
            upper.append(log_ref + math.log(THETA_GRID[min(position + 1, THETA_GRID.size - 1)]))
            sign.append(math.copysign(1.0, grid_theta[k]))
            best_rss.append(grid_rss[k])
            best_theta.append(grid_theta[k])
        visible_index = np.array(visible)
        lower, upper, sign = np.array(lower), np.array(upper), np.array(sign)
        best_rss, best_theta = np.array(best_rss), np.array(best_theta)
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        inner_low, inner_high = upper - ratio * (upper - lower), lower + ratio * (upper - lower)
        both = rss_of(np.concatenate([visible_index, visible_index]),
                      np.concatenate([sign * np.exp(inner_low), sign * np.exp(inner_high)]))
        rss_low, rss_high = both[: len(visible)], both[len(visible):]
        for _ in range(GOLDEN_ITERATIONS):
            for point, value in ((inner_low, rss_low), (inner_high, rss_high)):
                improved = value < best_rss
                best_rss = np.where(improved, value, best_rss)
                best_theta = np.where(improved, sign * np.exp(point), best_theta)
            left = rss_low < rss_high
            upper = np.where(left, inner_high, upper)
            lower = np.where(left, lower, inner_low)
            new_point = np.where(left, upper - ratio * (upper - lower), lower + ratio * (upper - lower))
            new_rss = rss_of(visible_index, sign * np.exp(new_point))
            inner_low, inner_high = (np.where(left, new_point, inner_high), np.where(left, inner_low, new_point))
            rss_low, rss_high = np.where(left, new_rss, rss_high), np.where(left, rss_low, new_rss)
        for point, value in ((inner_low, rss_low), (inner_high, rss_high)):
            improved = value < best_rss
            best_rss = np.where(improved, value, best_rss)
            best_theta = np.where(improved, sign * np.exp(point), best_theta)
        theta[visible_index], rss[visible_index] = best_theta, best_rss

    n_independent = float(sum(2 * run.n_lines for run in runs))
    n_rows = sum(2 * run.n_lines * len(run.channels) for run in runs)
    log_n = math.log(n_independent)

    def bic(value: float, p: int) -> float:
        return n_independent * math.log(max(value, 1e-300) / n_rows) + p * log_n

    hypotheses = [Hypothesis(NONE, None, None, None, {}, {}, 0, bic(rss_none, 0), 0.0, False)]
    best: dict[tuple[Any, ...], Hypothesis] = {}
    for i, variant in enumerate(variants):
        p = 1 + len(variant.shape)
        candidate = Hypothesis(variant.type, variant.location, variant.mode, variant.spec,
                               {variant.key: float(theta[i]), **variant.shape}, dict(variant.fixed), p,
                               bic(rss[i], p), 1.0 - rss[i] / rss_none if rss_none > 0 else 0.0, False)
        key = (variant.type, variant.location, variant.mode)
        if key not in best or candidate.bic < best[key].bic:
            best[key] = candidate
    hypotheses.extend(best.values())
    bics = np.array([h.bic for h in hypotheses])
    weights = np.exp(-(bics - bics.min()) / 2.0)
    weights /= weights.sum()
    return sorted((Hypothesis(**{**h.__dict__, "score": float(w)}) for h, w in zip(hypotheses, weights)),
                  key=lambda h: h.bic)

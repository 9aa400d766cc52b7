"""Pseudo-arclength continuation of an NNM family (seed Sec. III.B), written as an iterator.

Each step runs predictor (seed Eq. 7, tangent from Eq. 8) -> orthogonal Moore-Penrose corrector
(Eq. 9) -> branch-jumping guard -> step-size control, and yields every accepted point at once so
callers can store it before the next step starts.
"""
from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
import torch

from ..events import Event, Probe, detect, locate
from ..floquet import FloquetResult, floquet_analysis
from ..integrators.base import state_scale
from ..model import StructuralModel
from ..newton import CorrectionResult, UnknownScaling, correct, correct_at_period, scaled_jacobian
from ..resonance import ResonanceWatch, bracketed_resonance, locate_resonance
from ..shooting import ShootingEvaluation, ShootingProblem
from .config import ContinuationConfig
from .step_size import next_step_size, retry_step_size

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BranchPoint:
    """One converged NNM on a branch.

    Attributes
    ----------
    index : position on the branch (0 = first point)
    z0 : (2n,) initial state [m, m/s];  period : continued period T [s]
    energy : total energy [J];  freq_hz : 1 / minimal period [Hz]
    harmonic : ``T / minimal period`` (1 on a backbone, k where the family repeats k times)
    residual : final ``||H|| / ||z0||``;  newton_iters : corrections used
    step_size : relative step ``ds`` that produced this point (0 for the first point)
    arclength : accumulated distance in scaled unknowns
    tangent : (2n + 1,) unit tangent in scaled unknowns, oriented along the continuation
    monodromy : (2n, 2n) ``dz(T)/dz0`` at the converged point
    n_rhs_evals : vector-field evaluations spent on this point (including rejected tries and
        the localisation of the events it carries)
    rejected_steps : failed tries before this point was accepted
    floquet : non-trivial multipliers and stability (``None`` when detection is disabled)
    events : special points located between the previous point and this one
    saddle_proximity : over the orbit's sampled instants, the smallest of ``max(kinetic share,
        restoring force / linear force)`` (see :class:`~torchnnm.continuation.config.StopConfig`)
    """

    index: int
    z0: torch.Tensor
    period: float
    energy: float
    freq_hz: float
    harmonic: int
    residual: float
    newton_iters: int
    step_size: float
    arclength: float
    tangent: torch.Tensor
    monodromy: torch.Tensor
    n_rhs_evals: int
    rejected_steps: int
    floquet: FloquetResult | None = None
    events: tuple[Event, ...] = ()
    saddle_proximity: float | None = None

    @property
    def stable(self) -> bool | None:
        """Linear stability from the Floquet multipliers, ``None`` when not computed."""
        return None if self.floquet is None else self.floquet.stable


@dataclass(frozen=True)
class ContinuationState:
    """Everything needed to take the next step, also used to resume a stored branch.

    at_branch_point : ``point`` is a branch point where a switched branch starts; its tangent is
        one of two null vectors and the energy slope there is zero, so no fold is reported from it
    curvature : ``(2n + 1,)`` change of the scaled unit tangent per scaled arclength over the last
        step (:func:`branch_curvature`), for the second-order predictor; ``None`` at a branch's
        first point
    """

    point: BranchPoint
    ds: float
    scaling: UnknownScaling
    at_branch_point: bool = False
    curvature: torch.Tensor | None = None


def branch_curvature(tangent_before: torch.Tensor, tangent: torch.Tensor, arclength_step: float) -> torch.Tensor:
    """``(t1 - t0) / (s1 - s0)``: the curvature vector of the branch over one step, from the scaled
    unit tangents at its ends and the scaled arclength between them."""
    return (tangent - tangent_before) / arclength_step


def predict(y: torch.Tensor, tangent: torch.Tensor, curvature: torch.Tensor | None, length: float) -> torch.Tensor:
    """Second-order predictor ``y + h t + h^2 / 2 k`` in scaled unknowns (``k`` the curvature of
    the last step): on a bending branch it lands an order closer than the tangent alone (measured
    on S11+ above 1 J: 4 Newton iterations per point with the tangent). The curvature term is
    left out when it would move the guess by more than half the tangent step (a sharp change of
    direction, where the last step's curvature says nothing about the next)."""
    guess = y + length * tangent
    if curvature is None:
        return guess
    bend = 0.5 * length**2 * curvature
    if float(bend.norm()) > 0.5 * length:
        return guess
    return guess + bend


def saddle_proximity(model: StructuralModel, states: torch.Tensor, energy: float) -> float:
    """Smallest ``max(kinetic energy / energy, |K x + f_nl(x)| / |K x|)`` over the rows of ``states``
    ``(k, 2n)``: near 0 only where the motion passes close to an equilibrium other than rest."""
    with torch.no_grad():
        x, v = states.split(model.n_dofs, dim=-1)
        kinetic = 0.5 * ((v @ model.mass) * v).sum(-1) / energy
        linear = x @ model.stiffness
        restoring = (linear + model.nonlinear_force(x, torch.zeros_like(v))).norm(dim=-1)
        share = restoring / linear.norm(dim=-1).clamp_min(torch.finfo(states.dtype).tiny)
        return float(torch.maximum(kinetic.abs(), share).min())


def harmonic_fractions(max_harmonic: int) -> tuple[float, ...]:
    """Sample fractions ``1/k`` (k = max..2) and 1 requested from the flow for period detection."""
    return tuple(1.0 / k for k in range(max_harmonic, 1, -1)) + (1.0,)


class Continuation:
    """Iterator over the points of one NNM branch.

    After iteration ends, ``stop_reason`` says why (a bound reached, or the step fell below
    ``ds_min`` with the corrector's last message).

    resume : state to continue from instead of correcting ``(z0, period)`` (a stored branch)
    watch_origin : ``(z0 (2n,), frequency [Hz])`` of the orbit whose nonlinear force chooses the
        modes of the internal-resonance watch; default the first point seen. A resumed branch
        passes its first stored point, so it watches what the uninterrupted run watched.
    """

    def __init__(
        self,
        problem: ShootingProblem,
        z0: torch.Tensor,
        period: float,
        config: ContinuationConfig,
        *,
        resume: ContinuationState | None = None,
        watch_origin: tuple[torch.Tensor, float] | None = None,
    ) -> None:
        fractions = harmonic_fractions(config.max_harmonic)
        if problem.fractions != fractions:
            problem = problem.with_fractions(fractions)
        self.problem = problem
        self.config = config
        self.stop_reason: str | None = None
        self._guess = (z0, float(period))
        self._resume = resume
        self.scaling: UnknownScaling | None = None if resume is None else resume.scaling
        self._watch: ResonanceWatch | None = None
        self._watch_built = False
        self._watch_origin = watch_origin

    def __iter__(self) -> Iterator[BranchPoint]:
        config = self.config
        if self._resume is None:
            z0, period = self._guess
            scaling = UnknownScaling(state_scale(self.problem.model, z0, period), period)
            self.scaling = scaling
            first = correct(self.problem, z0, period, scaling=scaling, config=config.newton)
            if not first.converged:
                self.stop_reason = f"the first point did not converge: {first.message}"
                return
            tangent = self._tangent(first.evaluation, scaling, previous=None)
            point = self._point(first, 0, tangent, 0.0, 0.0, first.n_rhs_evals, 0, scaling)
            self.stop_reason = _other_family(self.problem.model, z0, point)
            if self.stop_reason is not None:
                return
            yield point
            state = ContinuationState(point, config.step.ds, scaling)
        else:
            state = self._resume
        while (reason := self._stop_reason(state.point)) is None:
            state = yield from self._step(state)
            if state is None:
                return
        self.stop_reason = reason

    def _step(self, state: ContinuationState) -> Iterator[BranchPoint]:
        """Take one accepted step from ``state``; return the new state, or ``None`` on failure."""
        point, ds, scaling = state.point, state.ds, state.scaling
        problem = self.problem.with_phase(self.problem.phase.anchored(point.z0, self.problem.model))
        y = scaling.to_scaled(point.z0, point.period)
        spent, rejected = 0, 0
        cos_limit = math.cos(math.radians(self.config.max_turn_deg))
        cos_half_limit = math.cos(math.radians(self.config.max_turn_deg / 2))
        while True:
            step_length = ds * float(y.norm())
            z_guess, period_guess = scaling.from_scaled(predict(y, point.tangent, state.curvature, step_length))
            result = correct(problem, z_guess, period_guess, scaling=scaling,
                             config=self.config.newton, tangent=point.tangent)
            spent += result.n_rhs_evals
            message = result.message
            if result.converged:
                tangent = self._tangent(result.evaluation, scaling, previous=point.tangent)
                turn = float(tangent @ point.tangent)
                y_new = scaling.to_scaled(result.evaluation.z0, result.evaluation.period)
                secant = (y_new - y) / (y_new - y).norm()
                # on a smooth arc the chord deviates from each end tangent by half the turn; a
                # corrector that lands on a neighbouring family shows a chord far off both
                # (measured on S11+ at 1577 J: tangents 2 deg apart, chord 25 deg off)
                chord = min(float(secant @ point.tangent), float(secant @ tangent))
                if turn >= cos_limit and chord >= cos_half_limit:
                    arclength = point.arclength + float((y_new - y).norm())
                    new_point = self._point(result, point.index + 1, tangent, ds, arclength,
                                            spent, rejected, scaling)
                    if point.energy < self.config.stop.energy_max < new_point.energy:
                        new_point = self._end_at_energy_max(problem, point, new_point, scaling) or new_point
                    if new_point.floquet is not None:
                        events, located_cost = self._events(point, new_point, problem, scaling,
                                                            step_length, folds=not state.at_branch_point)
                        new_point = replace(new_point, events=tuple(events),
                                            n_rhs_evals=new_point.n_rhs_evals + located_cost)
                    yield new_point
                    self.problem = problem
                    ds_next = next_step_size(ds, result.iterations, self.config.step)
                    curvature = branch_curvature(point.tangent, new_point.tangent,
                                                 new_point.arclength - point.arclength)
                    return ContinuationState(new_point, ds_next, scaling, curvature=curvature)
                message = (f"tangent turned by {math.degrees(math.acos(max(-1.0, turn))):.1f} deg and the "
                           f"chord is {math.degrees(math.acos(max(-1.0, min(1.0, chord)))):.1f} deg off a "
                           f"tangent (limits max_turn_deg={self.config.max_turn_deg:g} and half of it): "
                           "possible branch jump")
            rejected += 1
            logger.info("step from point %d with ds=%.3g rejected: %s", point.index, ds, message)
            retry = retry_step_size(ds, self.config.step)
            if retry is None:
                self.stop_reason = (f"step size fell below ds_min={self.config.step.ds_min:g} "
                                    f"after point {point.index}: {message}")
                return None
            ds = retry

    def _end_at_energy_max(self, problem: ShootingProblem, point: BranchPoint, beyond: BranchPoint,
                           scaling: UnknownScaling) -> BranchPoint | None:
        """The orbit at exactly ``energy_max`` between ``point`` and the step's point ``beyond`` it:
        corrected with the energy condition from the guess interpolated in energy between the two;
        ``None`` when that does not converge (the run then ends on ``beyond``, and says so)."""
        target = self.config.stop.energy_max
        share = (target - point.energy) / (beyond.energy - point.energy)
        y = scaling.to_scaled(point.z0, point.period)
        z_guess, period_guess = scaling.from_scaled(y + share * (scaling.to_scaled(beyond.z0, beyond.period) - y))
        result = correct(problem, z_guess, period_guess, scaling=scaling, config=self.config.newton, energy=target)
        if not result.converged:
            logger.info("no orbit corrected at energy_max=%g: %s", target, result.message)
            return None
        tangent = self._tangent(result.evaluation, scaling, previous=point.tangent)
        y_end = scaling.to_scaled(result.evaluation.z0, result.evaluation.period)
        return self._point(result, beyond.index, tangent, beyond.step_size,
                           point.arclength + float((y_end - y).norm()),
                           beyond.n_rhs_evals + result.n_rhs_evals, beyond.rejected_steps, scaling)

    def switch_state(self, event: Event, *, direction: int = 1) -> ContinuationState | None:
        """Start of the branch that bifurcates at the located branch point ``event``.

        At a branch point the augmented Jacobian has a two-dimensional null space holding the
        current tangent; the new branch starts along the null vector orthogonal to it (``direction``
        +1 or -1 picks the half-branch). Returns ``None`` when the point does not re-converge.
        """
        if self.scaling is None:
            raise ValueError("switch_state needs a continuation that has produced its first point")
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction}")
        scaling = self.scaling
        problem = self.problem.with_phase(self.problem.phase.anchored(event.z0, self.problem.model))
        result = correct(problem, event.z0, event.period, scaling=scaling, config=self.config.newton,
                         tangent=event.tangent)
        if not result.converged:
            return None
        _, _, vh = torch.linalg.svd(scaled_jacobian(result.evaluation, scaling))
        null_space = vh[-2:]
        along = null_space @ event.tangent
        branch = null_space.T @ torch.stack([-along[1], along[0]])
        branch = direction * branch / branch.norm()
        point = self._point(result, 0, branch, 0.0, 0.0, result.n_rhs_evals, 0, scaling)
        return ContinuationState(point, self.config.step.ds, scaling, at_branch_point=True)

    def tongue_state(self, event: Event, *, energy_share: float, sign: int = 1) -> ContinuationState | None:
        """Start of the internal-resonance tongue at the resonance ``event`` (``event.mode`` set).

        A k:1 tongue is a family at nearly the fixed frequency ``f_j / k`` along which mode ``j``
        takes up energy (``f_j`` its Floquet frequency on the backbone). Where the passage of the
        mode's multiplier pair through +1 is imperfect, the tongue does not meet the backbone and no
        null vector points onto it, so the start is a jump: the located orbit plus ``sign`` times
        mode ``j``'s mass-normalised shape with the potential energy ``energy_share * E``
        (``1/2 w_j^2 a^2``), corrected at the period ``k / f_j`` (the corrector's extra row fixes
        the period). ``f_j = (k + theta / 2 pi) / T`` comes from the rotation ``theta`` of the
        mode's block of the monodromy at the event (:class:`~torchnnm.resonance.ResonanceWatch`).
        Returns ``None`` when that does not converge, or converges back onto an orbit with less
        than a quarter of the seeded modal amplitude (the backbone). The tangent there points to
        growing energy.
        """
        if event.mode is None:
            raise ValueError(f"tongue_state needs a resonance event with its mode, got {event.type!r}: {event.detail}")
        if not energy_share > 0 or sign not in (1, -1):
            raise ValueError(f"energy_share must be > 0 and sign +1 or -1, got {energy_share}, {sign}")
        if self.scaling is None:
            raise ValueError("tongue_state needs a continuation that has produced its first point")
        model, scaling, n = self.problem.model, self.scaling, self.problem.model.n_dofs
        # A resumed branch that took no step yet has its watch's origin but has not built it.
        watch = self._watch if self._watch_built or self._watch_origin is None else self._resonance_watch(None)
        if watch is None or event.mode not in watch.numbers:
            raise ValueError(f"mode {event.mode} of the event is not watched on this branch")
        position = int(np.flatnonzero(watch.numbers == event.mode)[0])
        at_event = self.problem.evaluate(event.z0, event.period)
        sine, cosine = watch.rotation(at_event.monodromy)
        theta = math.atan2(float(sine[position]), float(cosine[position]))
        ratio = round(float(watch.freq_hz[position]) * event.period)
        period = event.period * ratio / (ratio + theta / (2.0 * math.pi))
        modes = model.linear_modes()
        shape = torch.as_tensor(modes.shapes[:, event.mode - 1])
        amplitude = math.sqrt(2.0 * energy_share * event.energy) / float(modes.omega[event.mode - 1])
        seed = event.z0.clone()
        seed[:n] += sign * amplitude * shape
        result = correct_at_period(self.problem, seed, period, config=self.config.newton, scaling=scaling)
        if not result.converged:
            logger.info("tongue seed at %.4g J (mode %d, sign %+d) did not converge: %s",
                        event.energy, event.mode, sign, result.message)
            return None
        mass_shape = model.mass.mv(shape)
        taken = abs(float(mass_shape @ (result.evaluation.z0[:n] - event.z0[:n])))
        if taken < 0.25 * amplitude:
            logger.info("tongue seed at %.4g J (mode %d) fell back onto the backbone (modal amplitude "
                        "%.3g of %.3g seeded)", event.energy, event.mode, taken, amplitude)
            return None
        tangent = self._tangent(result.evaluation, scaling, previous=None)
        spent = at_event.flow.n_rhs_evals + result.n_rhs_evals
        point = self._point(result, 0, tangent, 0.0, 0.0, spent, 0, scaling)
        return ContinuationState(point, self.config.step.ds, scaling)

    def _tangent(
        self, evaluation: ShootingEvaluation, scaling: UnknownScaling, previous: torch.Tensor | None
    ) -> torch.Tensor:
        """Unit null vector of the augmented Jacobian (seed Eq. 8) in scaled unknowns.

        With a ``previous`` tangent it solves the bordered system ``[J; previous'] t = [0; 1]`` by
        QR (full column rank away from branch points, where the null space is one-dimensional);
        the first point takes the last right singular vector of ``J``.
        """
        jacobian = scaled_jacobian(evaluation, scaling)
        if previous is None:
            tangent = torch.linalg.svd(jacobian)[2][-1]
            orientation = self._energy_slope(evaluation.z0, tangent, scaling)
        else:
            bordered = torch.cat([jacobian, previous.unsqueeze(0)])
            rhs = torch.zeros(bordered.shape[0], 1, dtype=bordered.dtype)
            rhs[-1] = 1.0
            tangent = torch.linalg.lstsq(bordered, rhs, driver="gels").solution.squeeze(-1)
            tangent = tangent / tangent.norm()
            orientation = float(tangent @ previous)
        return -tangent if orientation < 0 else tangent

    def _energy_slope(self, z0: torch.Tensor, tangent: torch.Tensor, scaling: UnknownScaling) -> float:
        """``dE/ds`` along the scaled tangent (sign gives the direction of growing energy)."""
        _, energy_gradient = self.problem.model.energy_gradient(z0)
        return float(energy_gradient @ (tangent[:-1] * scaling.state))

    @property
    def watched_modes(self) -> np.ndarray:
        """1-based numbers of the modes the internal-resonance watch follows (empty before the
        first event check, or when nothing is watched)."""
        return np.array([], dtype=int) if self._watch is None else np.asarray(self._watch.numbers)

    def _resonance_watch(self, point: BranchPoint) -> ResonanceWatch | None:
        """The internal-resonance watch of this branch, chosen at ``watch_origin`` or else at the
        first point it sees."""
        if not self._watch_built:
            detection = self.config.detection
            z0, freq_hz = self._watch_origin if self._watch_origin is not None else (point.z0, point.freq_hz)
            self._watch = ResonanceWatch.for_branch(
                self.problem.model, z0, freq_hz, max_ratio=detection.resonance_max_ratio,
                coupling_tol=detection.resonance_coupling_tol)
            self._watch_built = True
        return self._watch

    def _probe(self, point: BranchPoint, scaling: UnknownScaling) -> Probe:
        watch = self._resonance_watch(point)
        return Probe(
            energy=point.energy,
            freq_hz=1.0 / point.period,
            period=point.period,
            arclength=point.arclength,
            energy_slope=self._energy_slope(point.z0, point.tangent, scaling),
            period_slope=float(point.tangent[-1]),
            floquet=point.floquet,
            z0=point.z0,
            tangent=point.tangent,
            y=scaling.to_scaled(point.z0, point.period),
            resonance=None if watch is None else watch.rotation(point.monodromy),
        )

    def _events(
        self,
        a: BranchPoint,
        b: BranchPoint,
        problem: ShootingProblem,
        scaling: UnknownScaling,
        sigma_b: float,
        *,
        folds: bool,
    ) -> tuple[list[Event], int]:
        """Events between consecutive points ``a`` and ``b``, and the evaluations spent locating them."""
        detection = self.config.detection
        if not detection.enabled:
            return [], 0
        if b.floquet is not None and not b.floquet.reliable:
            warnings.warn(
                f"point {b.index}: trivial Floquet multipliers drift by {b.floquet.trivial_drift:.2e} "
                f"> drift_tol={self.config.floquet.drift_tol:g}; stability events are not detected "
                "here (tighten the integrator or Newton tolerance)",
                stacklevel=3,
            )
        probe_a, probe_b = self._probe(a, scaling), self._probe(b, scaling)
        y_a = scaling.to_scaled(a.z0, a.period)
        spent = [0]

        def probe_at(sigma: float, guess: torch.Tensor, with_floquet: bool) -> Probe | None:
            z_guess, period_guess = scaling.from_scaled(guess)
            result = correct(problem, z_guess, period_guess, scaling=scaling,
                             config=self.config.newton, tangent=a.tangent)
            spent[0] += result.n_rhs_evals
            if not result.converged:
                return None
            tangent = self._tangent(result.evaluation, scaling, previous=a.tangent)
            y = scaling.to_scaled(result.evaluation.z0, result.evaluation.period)
            point = self._point(result, a.index, tangent, 0.0, a.arclength + float((y - y_a).norm()),
                                0, 0, scaling, with_floquet=with_floquet)
            return self._probe(point, scaling)

        kinds = detect(probe_a, probe_b)
        events = [
            locate(kind, probe_a, probe_b, sigma_b, probe_at, scale=float(y_a.norm()), after_point=a.index,
                   config=detection)
            for kind in kinds
            if folds or not kind.endswith("fold")
        ]
        watch = self._watch
        trusted = (probe_a.floquet is not None and probe_b.floquet is not None
                   and probe_a.floquet.reliable and probe_b.floquet.reliable)
        # a pair that left and returned inside the step leaves the counts unchanged; one the
        # counts already saw is located above (and an energy fold moves the NNM's own pair)
        if watch is not None and trusted and "bp" not in kinds and "energy fold" not in kinds:
            assert probe_a.resonance is not None and probe_b.resonance is not None
            for position in watch.crossings(*probe_a.resonance, *probe_b.resonance):
                if not detection.locate_resonances:
                    events.append(bracketed_resonance(position, watch, probe_a, probe_b, after_point=a.index))
                    continue
                event = locate_resonance(position, watch, probe_a, probe_b, sigma_b, probe_at,
                                         scale=float(y_a.norm()), after_point=a.index, config=detection)
                if event is not None:
                    events.append(event)
        return _merge_fold_crossings(events, detection.locate_tol), spent[0]

    def _point(
        self,
        result: CorrectionResult,
        index: int,
        tangent: torch.Tensor,
        ds: float,
        arclength: float,
        spent: int,
        rejected: int,
        scaling: UnknownScaling,
        *,
        with_floquet: bool = True,
    ) -> BranchPoint:
        evaluation = result.evaluation
        with torch.no_grad():
            energy = float(self.problem.model.energy(evaluation.z0))
        harmonic = self._harmonic(evaluation)
        floquet = None
        if self.config.detection.enabled and with_floquet:
            floquet = floquet_analysis(self.problem.model, evaluation.z0, evaluation.monodromy,
                                       tangent[:-1] * scaling.state, self.config.floquet,
                                       flow_direction=evaluation.flow.velocity_end)
        return BranchPoint(
            index=index,
            z0=evaluation.z0,
            period=evaluation.period,
            energy=energy,
            freq_hz=harmonic / evaluation.period,
            harmonic=harmonic,
            residual=evaluation.relative_residual,
            newton_iters=result.iterations,
            step_size=ds,
            arclength=arclength,
            tangent=tangent,
            monodromy=evaluation.monodromy,
            n_rhs_evals=spent,
            rejected_steps=rejected,
            floquet=floquet,
            saddle_proximity=saddle_proximity(self.problem.model, evaluation.flow.samples, energy),
        )

    def _harmonic(self, evaluation: ShootingEvaluation) -> int:
        """Largest ``k`` with ``z(T/k) = z0`` to ``harmonic_tol``: the orbit repeats ``k`` times."""
        z0 = evaluation.z0
        scale = state_scale(self.problem.model, z0, evaluation.period)
        size = float((z0 / scale).norm())
        samples = evaluation.flow.samples
        for position, k in enumerate(range(self.config.max_harmonic, 1, -1)):
            distance = float(((samples[position] - z0) / scale).norm())
            if distance < self.config.harmonic_tol * size:
                return k
        return 1

    def _stop_reason(self, point: BranchPoint) -> str | None:
        stop = self.config.stop
        if point.energy >= stop.energy_max * (1.0 - ENERGY_MAX_TOL):
            if point.energy <= stop.energy_max * (1.0 + ENERGY_MAX_TOL):
                return f"energy_max={stop.energy_max:g} reached"
            return f"energy_max={stop.energy_max:g} passed (energy {point.energy:.6g})"
        if point.energy < stop.energy_min:
            return f"energy fell below energy_min={stop.energy_min:g}"
        if not stop.freq_min_hz <= point.freq_hz <= stop.freq_max_hz:
            return f"frequency {point.freq_hz:.6g} Hz left [{stop.freq_min_hz:g}, {stop.freq_max_hz:g}] Hz"
        if point.index + 1 >= stop.max_points:
            return f"max_points={stop.max_points} reached"
        if point.saddle_proximity is not None and point.saddle_proximity < stop.saddle_proximity:
            return (f"the orbit passes within {point.saddle_proximity:.2g} (< saddle_proximity="
                    f"{stop.saddle_proximity:g}) of an equilibrium of the potential: the branch nears a homoclinic "
                    f"orbit, whose period is unbounded (period {point.period:.6g} s here)")
        return None


ENERGY_MAX_TOL = 1e-6
"""Relative distance from ``energy_max`` within which a point ends the branch there (the orbit
corrected at ``energy_max`` has it to the Newton tolerance)."""

START_MAC = 0.5
"""Smallest mass-weighted MAC between the start guess's displacement and the first converged orbit's:
below it the corrector has left the guessed family (a high start energy on another NNM)."""


def _other_family(model: StructuralModel, guess: torch.Tensor, point: BranchPoint) -> str | None:
    """Why the first point is not on the guessed branch, or ``None``: its shape (MAC against the
    guess) or its harmonic (a start is the branch's fundamental, harmonic 1)."""
    n = model.n_dofs
    a, b = guess[:n], point.z0[:n]
    mass_a, mass_b = model.mass.mv(a), model.mass.mv(b)
    denominator = float((a @ mass_a) * (b @ mass_b))
    mac = float((a @ mass_b) ** 2) / denominator if denominator > 0 else 1.0
    if mac < START_MAC or point.harmonic != 1:
        return (f"the first point converged onto another family of orbits (MAC {mac:.2f} with the start's "
                f"shape, limit {START_MAC}; harmonic {point.harmonic}, expected 1) at {point.energy:.4g} J: "
                "start at a lower energy (the default) and let the continuation go up")
    return None


def _merge_fold_crossings(events: list[Event], tol: float) -> list[Event]:
    """Drop a ``bp`` that sits on an energy fold of the same step.

    On a conservative family a non-trivial multiplier pair passes through +1 exactly where the
    energy turns (the family direction and the energy direction exchange roles), so the stability
    change there is the fold itself, not a branch point to switch at.
    """
    folds = [e for e in events if e.type == "fold" and e.detail == "energy fold"]
    kept = []
    for event in events:
        on_fold = any(abs(event.energy - f.energy) <= 10 * tol * abs(f.energy) for f in folds)
        if event.type == "bp" and on_fold:
            continue
        kept.append(event)
    if len(kept) < len(events):
        kept = [replace(e, detail="energy fold (stability changes here)")
                if any(e is f for f in folds) else e for e in kept]
    return kept

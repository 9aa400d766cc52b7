"""Pseudo-arclength continuation of an NNM family (seed Sec. III.B), written as an iterator.

Each step runs predictor (seed Eq. 7, tangent from Eq. 8) -> orthogonal Moore-Penrose corrector
(Eq. 9) -> branch-jumping guard -> step-size control, and yields every accepted point at once so
callers can store it before the next step starts.
"""
from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch

from ..integrators.base import state_scale
from ..newton import CorrectionResult, UnknownScaling, correct, scaled_jacobian
from ..shooting import ShootingEvaluation, ShootingProblem
from .config import ContinuationConfig
from .step_size import next_step_size, retry_step_size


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
    n_rhs_evals : vector-field evaluations spent on this point (including rejected tries)
    rejected_steps : failed tries before this point was accepted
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


@dataclass(frozen=True)
class ContinuationState:
    """Everything needed to take the next step, also used to resume a stored branch."""

    point: BranchPoint
    ds: float
    scaling: UnknownScaling


def harmonic_fractions(max_harmonic: int) -> tuple[float, ...]:
    """Sample fractions ``1/k`` (k = max..2) and 1 requested from the flow for period detection."""
    return tuple(1.0 / k for k in range(max_harmonic, 1, -1)) + (1.0,)


class Continuation:
    """Iterator over the points of one NNM branch.

    After iteration ends, ``stop_reason`` says why (a bound reached, or the step fell below
    ``ds_min`` with the corrector's last message).
    """

    def __init__(
        self,
        problem: ShootingProblem,
        z0: torch.Tensor,
        period: float,
        config: ContinuationConfig,
        *,
        resume: ContinuationState | None = None,
    ) -> None:
        fractions = harmonic_fractions(config.max_harmonic)
        if problem.fractions != fractions:
            problem = ShootingProblem(problem.flow, problem.phase, fractions=fractions)
        self.problem = problem
        self.config = config
        self.stop_reason: str | None = None
        self._guess = (z0, float(period))
        self._resume = resume

    def __iter__(self) -> Iterator[BranchPoint]:
        config = self.config
        if self._resume is None:
            z0, period = self._guess
            scaling = UnknownScaling(state_scale(self.problem.model, z0, period), period)
            first = correct(self.problem, z0, period, scaling=scaling, config=config.newton)
            if not first.converged:
                self.stop_reason = f"the first point did not converge: {first.message}"
                return
            tangent = self._tangent(first.evaluation, scaling, previous=None)
            point = self._point(first, 0, tangent, 0.0, 0.0, first.n_rhs_evals, 0)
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
        while True:
            step_length = ds * float(y.norm())
            z_guess, period_guess = scaling.from_scaled(y + step_length * point.tangent)
            result = correct(problem, z_guess, period_guess, scaling=scaling,
                             config=self.config.newton, tangent=point.tangent)
            spent += result.n_rhs_evals
            message = result.message
            if result.converged:
                tangent = self._tangent(result.evaluation, scaling, previous=point.tangent)
                turn = float(tangent @ point.tangent)
                if turn >= cos_limit:
                    y_new = scaling.to_scaled(result.evaluation.z0, result.evaluation.period)
                    arclength = point.arclength + float((y_new - y).norm())
                    new_point = self._point(result, point.index + 1, tangent, ds, arclength,
                                            spent, rejected)
                    yield new_point
                    self.problem = problem
                    ds_next = next_step_size(ds, result.iterations, self.config.step)
                    return ContinuationState(new_point, ds_next, scaling)
                message = (f"tangent turned by {math.degrees(math.acos(max(-1.0, turn))):.1f} deg "
                           f"> max_turn_deg={self.config.max_turn_deg:g} (possible branch jump)")
            rejected += 1
            retry = retry_step_size(ds, self.config.step)
            if retry is None:
                self.stop_reason = (f"step size fell below ds_min={self.config.step.ds_min:g} "
                                    f"after point {point.index}: {message}")
                return None
            ds = retry

    def _tangent(
        self, evaluation: ShootingEvaluation, scaling: UnknownScaling, previous: torch.Tensor | None
    ) -> torch.Tensor:
        """Unit null vector of the augmented Jacobian (seed Eq. 8) in scaled unknowns."""
        _, _, vh = torch.linalg.svd(scaled_jacobian(evaluation, scaling))
        tangent = vh[-1]
        if previous is not None:
            orientation = float(tangent @ previous)
        else:
            size = evaluation.z0.shape[0]
            z0 = evaluation.z0.detach().requires_grad_(True)
            with torch.enable_grad():
                (energy_gradient,) = torch.autograd.grad(self.problem.model.energy(z0), z0)
            orientation = float(energy_gradient @ (tangent[:size] * scaling.state))
        return -tangent if orientation < 0 else tangent

    def _point(
        self,
        result: CorrectionResult,
        index: int,
        tangent: torch.Tensor,
        ds: float,
        arclength: float,
        spent: int,
        rejected: int,
    ) -> BranchPoint:
        evaluation = result.evaluation
        with torch.no_grad():
            energy = float(self.problem.model.energy(evaluation.z0))
        harmonic = self._harmonic(evaluation)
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
            monodromy=evaluation.flow.monodromy,
            n_rhs_evals=spent,
            rejected_steps=rejected,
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
        if point.energy >= stop.energy_max:
            return f"energy_max={stop.energy_max:g} reached (energy {point.energy:.6g})"
        if point.energy < stop.energy_min:
            return f"energy fell below energy_min={stop.energy_min:g}"
        if not stop.freq_min_hz <= point.freq_hz <= stop.freq_max_hz:
            return f"frequency {point.freq_hz:.6g} Hz left [{stop.freq_min_hz:g}, {stop.freq_max_hz:g}] Hz"
        if point.index + 1 >= stop.max_points:
            return f"max_points={stop.max_points} reached"
        return None

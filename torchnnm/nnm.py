"""High-level entry point: compute an NNM branch from a linear mode and store it as it goes."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .branch import BranchWriter, read_branch
from .continuation import (
    BranchPoint,
    Continuation,
    ContinuationConfig,
    StartGuess,
    linear_mode_start,
)
from .flow import Flow
from .integrators import AbstractIntegrator, TorchdiffeqIntegrator
from .model import StructuralModel
from .plotting import FepCurve, plot_fep
from .shooting import AbstractPhaseCondition, OrthogonalPhase, ShootingProblem, VelocityPhase

PhaseName = Literal["velocity", "orthogonal"]


@dataclass(frozen=True)
class BranchResult:
    """A computed branch: its points in order, why it stopped, and the cost."""

    points: list[BranchPoint]
    stop_reason: str
    start: StartGuess
    seconds: float
    n_rhs_evals: int = 0
    out: Path | None = field(default=None)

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
        if not self.points:
            return f"no point converged: {self.stop_reason}"
        first, last = self.points[0], self.points[-1]
        iters = np.mean([p.newton_iters for p in self.points[1:]] or [first.newton_iters])
        return "\n".join([
            f"mode {self.start.mode}: {len(self.points)} points in {self.seconds:.1f} s "
            f"({self.n_rhs_evals} vector-field evaluations, {iters:.2f} Newton iterations/point)",
            f"  energy  {first.energy:.4g} J -> {last.energy:.4g} J (max {self.energy.max():.4g} J)",
            f"  freq    {first.freq_hz:.6g} Hz -> {last.freq_hz:.6g} Hz",
            f"  stopped: {self.stop_reason}",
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
) -> BranchResult:
    """Continue the NNM branch of linear mode ``mode`` (1-based) until a stop criterion.

    With ``out`` the branch is written point by point to ``out/branch.csv`` and ``branch.npz``
    and the frequency-energy plot to ``out/fep.png`` at the end. ``on_point`` is called with each
    accepted point (progress display, logging).
    """
    integrator = integrator if integrator is not None else TorchdiffeqIntegrator()
    start = linear_mode_start(model, mode, energy=energy_start)
    problem = ShootingProblem(Flow(model, integrator), make_phase(phase, start, model))
    continuation = Continuation(problem, start.z0, start.period, config)
    writer = None
    if out is not None:
        scaling_meta = {"model": model.name, "mode": mode, "phase": phase,
                        "n_dofs": model.n_dofs, "dof_labels": list(model.dof_labels),
                        "integrator": repr(integrator), "stop_reason": None}
        from .integrators.base import state_scale
        from .newton import UnknownScaling

        scaling = UnknownScaling(state_scale(model, start.z0, start.period), start.period).vector
        writer = BranchWriter(out, scaling=scaling.numpy(), meta=scaling_meta)
    points: list[BranchPoint] = []
    began = time.perf_counter()
    try:
        for point in continuation:
            points.append(point)
            if writer is not None:
                writer.append(point)
            if on_point is not None:
                on_point(point)
    finally:
        stop_reason = continuation.stop_reason or "interrupted"
        if writer is not None:
            writer.write_meta(stop_reason=stop_reason)
            writer.close()
    seconds = time.perf_counter() - began
    result = BranchResult(points, stop_reason, start, seconds,
                          sum(p.n_rhs_evals for p in points), Path(out) if out else None)
    if out is not None and points:
        stored = read_branch(out)
        plot_fep([FepCurve(f"mode {mode}", stored.energy, 1.0 / stored.period)],
                 Path(out) / "fep.png", title=f"{model.name}: NNM of mode {mode}")
    return result

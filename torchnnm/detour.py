"""The backbone beyond the internal-resonance tongue it locked onto, reached through a detuned model.

Where a k:1 internal resonance with mode ``j`` couples strongly, continuation along a backbone
turns onto the tongue: the frequency locks at ``f_j / k`` while mode ``j`` takes up the energy,
and the backbone beyond the tongue (the NNM dominated by its own mode again, at frequencies past
``f_j / k``) is never reached. The seed's Fig. 11 shows both: the backbone goes on, the tongues
hang off it. The part beyond is reached by a homotopy in mode ``j``'s stiffness:

1. mode ``j`` is detuned by the rank-one update ``K + delta (M phi_j)(M phi_j)'``, which moves its
   frequency only (shapes and other frequencies unchanged), so that ``f_j' / k`` lies on the far
   side of the branch's start and the detuned backbone never meets the resonance;
2. the detuned model's backbone is continued from the given point (before the tongue) until it
   has crossed ``f_j / k`` and is ``margin`` away from it (past it, or back on the near side when
   another interaction bends the branch back after the crossing);
3. at that fixed period the detuning is relaxed to zero in steps, each corrected onto the model
   with the smaller detuning (the step halves when a correction fails).

The result is a periodic orbit of the original model on the backbone beyond the tongue;
:class:`~torchnnm.continuation.Continuation` started there follows that backbone.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import torch

from .continuation import BranchPoint, Continuation, ContinuationConfig, StopConfig
from .events import DetectionConfig
from .flow import Flow
from .model import StructuralModel
from .newton import correct_at_period
from .shooting import ShootingProblem

logger = logging.getLogger(__name__)

MIN_RELAXATION_STEP = 1.0 / 64.0  # smallest detuning decrement, as a fraction of the full detuning


@dataclass(frozen=True)
class DetourResult:
    """Outcome of :func:`past_tongue`.

    z0 : (2n,) orbit of the original model beyond the tongue [m, m/s], or ``None`` on failure
    period : its period [s] (``None`` on failure)
    detour : the detuned model's backbone points, from the given start to past the tongue
    detuned_hz : mode ``j``'s frequency in the detuned model [Hz]
    relaxations : corrections spent relaxing the detuning
    n_rhs_evals : vector-field evaluations of the detour and the relaxation
    reason : ``"converged"``, or why no orbit was found
    """

    z0: torch.Tensor | None
    period: float | None
    detour: list[BranchPoint]
    detuned_hz: float
    relaxations: int
    n_rhs_evals: int
    reason: str

    @property
    def found(self) -> bool:
        return self.z0 is not None


def detuned_model(model: StructuralModel, mode: int, freq_hz: float) -> StructuralModel:
    """``model`` with linear mode ``mode`` (1-based) moved to ``freq_hz`` [Hz], all else unchanged.

    The stiffness gets ``(w'^2 - w^2) (M phi)(M phi)'`` with ``phi`` the mass-normalised shape;
    the elements are shared with ``model``.
    """
    if not 1 <= mode <= model.n_dofs:
        raise ValueError(f"mode must be in 1..{model.n_dofs}, got {mode}")
    if not freq_hz > 0:
        raise ValueError(f"detuned frequency must be positive, got {freq_hz} Hz")
    modes = model.linear_modes()
    mass_shape = model.mass @ torch.as_tensor(modes.shapes[:, mode - 1], dtype=model.mass.dtype)
    omega = float(modes.omega[mode - 1])
    delta = (2.0 * torch.pi * freq_hz) ** 2 - omega ** 2
    stiffness = model.stiffness + delta * torch.outer(mass_shape, mass_shape)
    return StructuralModel(model.mass, 0.5 * (stiffness + stiffness.T), list(model.elements),
                           dof_labels=model.dof_labels, name=f"{model.name}-mode{mode}-at-{freq_hz:.6g}Hz",
                           damping=model.damping)


def default_margin(ratio: int) -> float:
    """Relative distance from ``f_j / k`` at which the detour leaves the detuned backbone: ``0.045 / k^2``.

    Higher-order tongues are narrower (0.5 % for a 3:1, 0.037 % for an 11:1); the margin must stay
    inside the gap to the next resonance along the branch.
    """
    return 0.045 / ratio ** 2


def past_tongue(
    problem: ShootingProblem,
    z0: torch.Tensor,
    period: float,
    *,
    mode: int,
    ratio: int,
    config: ContinuationConfig,
    margin: float | None = None,
    detuning: float = 1.1,
    max_points: int = 40,
) -> DetourResult:
    """An orbit of ``problem``'s model on the backbone beyond its ``ratio``:1 tongue with ``mode``.

    The detuned backbone is followed (towards growing energy) until it has crossed ``f_j / k`` and
    is ``margin`` away from it; a branch that turns in frequency after crossing (another
    interaction bending it back) is followed past the turn until it is ``margin`` away again.

    Parameters
    ----------
    problem : shooting problem of the original model (its flow's integrator and phase are reused)
    z0, period : (2n,) a periodic orbit of the backbone before the tongue [m, m/s], and its period [s]
    mode : 1-based number of the linear mode resonating on the tongue (``j``)
    ratio : ``k`` of the k:1 resonance (the tongue lies near ``f_j / k``)
    config : continuation settings; the detour uses its Newton and step settings, without
        stability analysis
    margin : relative distance from ``f_j / k`` of the orbit returned (default :func:`default_margin`)
    detuning : the detuned ``f_j' / k`` is this factor beyond the start frequency, on the side
        away from the tongue
    max_points : cap on the detuned backbone's points
    """
    if ratio < 1:
        raise ValueError(f"ratio must be >= 1, got {ratio}")
    margin = default_margin(ratio) if margin is None else margin
    if not 0 < margin < 0.5:
        raise ValueError(f"margin must be in (0, 0.5), got {margin}")
    if not detuning > 1:
        raise ValueError(f"detuning must be > 1, got {detuning}")
    model = problem.model
    f_j = float(model.linear_modes().omega[mode - 1]) / (2.0 * torch.pi)
    f_start, f_tongue = 1.0 / period, f_j / ratio
    side = 1.0 if f_start > f_tongue else -1.0  # +1: the branch comes down towards the tongue
    detuned_hz = ratio * f_start * detuning ** side
    detour_config = replace(config, stop=StopConfig(max_points=max_points), detection=DetectionConfig(enabled=False))
    detuned = _problem_of(problem, detuned_model(model, mode, detuned_hz))
    continuation = Continuation(detuned, z0, period, detour_config)
    points: list[BranchPoint] = []
    crossed = False
    for point in continuation:
        points.append(point)
        offset = (point.freq_hz - f_tongue) / f_tongue
        crossed = crossed or offset * side < 0
        if crossed and abs(offset) > margin:
            break
    spent = sum(p.n_rhs_evals for p in points)
    if not (crossed and points and abs(points[-1].freq_hz - f_tongue) > margin * f_tongue):
        reached = f"{points[-1].freq_hz:.6g} Hz" if points else "no point"
        return DetourResult(None, None, points, detuned_hz, 0, spent,
                            f"the detuned backbone did not get {margin:.3g} past {f_tongue:.6g} Hz (reached "
                            f"{reached} in {len(points)} points; {continuation.stop_reason or 'stopped'})")
    relaxed = relax_detuning(problem, points[-1].z0, points[-1].period, mode=mode, detuned_hz=detuned_hz,
                             config=config)
    spent += relaxed.n_rhs_evals
    return DetourResult(relaxed.z0, relaxed.period, points, detuned_hz, relaxed.relaxations, spent, relaxed.reason)


def relax_detuning(
    problem: ShootingProblem,
    z0: torch.Tensor,
    period: float,
    *,
    mode: int,
    detuned_hz: float,
    config: ContinuationConfig,
) -> DetourResult:
    """Carry the orbit ``(z0, period)`` of the model with ``mode`` at ``detuned_hz`` over to
    ``problem``'s model, at fixed period, by relaxing the detuning in steps (halved on failure).

    Returns a :class:`DetourResult` without detour points.
    """
    model = problem.model
    f_j = float(model.linear_modes().omega[mode - 1]) / (2.0 * torch.pi)
    z, remaining, step, relaxations, spent = z0, 1.0, 1.0, 0, 0
    while remaining > 0:
        trial = max(remaining - step, 0.0)
        target_hz = f_j + trial * (detuned_hz - f_j)
        trial_problem = problem if trial == 0 else _problem_of(problem, detuned_model(model, mode, target_hz))
        result = correct_at_period(trial_problem, z, period, config=config.newton)
        relaxations += 1
        spent += result.n_rhs_evals
        if result.converged:
            z, remaining = result.evaluation.z0, trial
            continue
        logger.info("relaxing mode %d to %.6g Hz at %.6g Hz failed: %s", mode, target_hz, 1 / period,
                    result.message)
        step /= 2.0
        if step < MIN_RELAXATION_STEP:
            return DetourResult(None, None, [], detuned_hz, relaxations, spent,
                                f"relaxing mode {mode} from {detuned_hz:.6g} Hz back to {f_j:.6g} Hz failed at "
                                f"{target_hz:.6g} Hz: {result.message}")
    return DetourResult(z, period, [], detuned_hz, relaxations, spent, "converged")


def _problem_of(problem: ShootingProblem, model: StructuralModel) -> ShootingProblem:
    """``problem`` with another model (same integrator, phase condition and sample fractions)."""
    return problem.with_flow(Flow(model, problem.flow.integrator))

"""Moore-Penrose Newton corrector (seed Eq. 9) against the Duffing closed form."""
from __future__ import annotations

import math

import pytest
import torch

from conftest import duffing_period
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.integrators.base import state_scale
from torchnnm.newton import NewtonConfig, UnknownScaling, correct
from torchnnm.shooting import ShootingProblem, VelocityPhase

F64 = torch.float64
TIGHT = TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)


def _problem(model, integrator=TIGHT) -> ShootingProblem:
    return ShootingProblem(Flow(model, integrator), VelocityPhase(0, 1))


def _guess(amplitude: float) -> tuple[torch.Tensor, float]:
    """Harmonic-balance guess: T = 2 pi / sqrt(1 + 3 A^2 / 4), a few % off at large A."""
    return (torch.tensor([amplitude, 0.0], dtype=F64),
            2 * math.pi / math.sqrt(1 + 0.75 * amplitude**2))


def _correct(problem, z0, period, **kwargs):
    scaling = UnknownScaling(state_scale(problem.model, z0, period), period)
    return correct(problem, z0, period, scaling=scaling, **kwargs)


@pytest.mark.parametrize("amplitude", [0.1, 0.7, 1.5, 3.0])
def test_duffing_period_matches_the_elliptic_integral(duffing_model, amplitude):
    """Tight tolerance: the corrected orbit's period is exact to < 1e-8 at its own amplitude."""
    z0, period = _guess(amplitude)
    result = _correct(_problem(duffing_model), z0, period, config=NewtonConfig(tol=1e-11))
    assert result.converged, result.message
    assert result.residual_history[-1] < 1e-11
    z0, period = result.evaluation.z0, result.evaluation.period
    assert z0.dtype == F64
    assert abs(z0[1].item()) < 1e-11 * abs(z0[0].item())  # the velocity phase condition holds
    exact = duffing_period(z0[0].item())
    assert abs(period - exact) / exact < 1e-8
    assert abs(z0[0].item() - amplitude) < 0.05 * amplitude  # the nearest orbit of the family


def test_default_tolerance_is_the_seed_criterion(duffing_model):
    z0, period = _guess(1.0)
    problem = _problem(duffing_model, TorchdiffeqIntegrator())
    result = _correct(problem, z0, period, config=NewtonConfig())
    assert result.converged and 0 < result.iterations <= NewtonConfig().max_iterations
    assert len(result.residual_history) == result.iterations + 1
    assert result.n_rhs_evals > 0
    z0, period = result.evaluation.z0, result.evaluation.period
    recomputed = problem.flow.evaluate(z0, period, with_monodromy=False).z_end - z0
    assert (recomputed.norm() / z0.norm()).item() < 1e-6


def test_correction_with_a_tangent_is_orthogonal_to_it(duffing_model):
    """Pseudo-arclength row: the correction (in scaled unknowns) is orthogonal to the predictor."""
    problem = _problem(duffing_model)
    z0, period = torch.tensor([1.0, 0.0], dtype=F64), duffing_period(1.0)
    scaling = UnknownScaling(state_scale(duffing_model, z0, period), period)
    tangent = torch.tensor([1.0, 0.0, -0.4], dtype=F64)
    tangent = tangent / tangent.norm()
    y_exact = scaling.to_scaled(z0, period)
    guess_z, guess_t = scaling.from_scaled(y_exact + 0.05 * tangent)
    result = correct(problem, guess_z, guess_t, scaling=scaling, config=NewtonConfig(tol=1e-10),
                     tangent=tangent)
    assert result.converged, result.message
    step = scaling.to_scaled(result.evaluation.z0, result.evaluation.period) - (y_exact + 0.05 * tangent)
    assert abs(float(step @ tangent)) < 1e-9
    corrected = result.evaluation
    exact = duffing_period(corrected.z0[0].item())
    assert abs(corrected.period - exact) / exact < 1e-8


def test_non_convergence_is_a_result_not_an_exception(duffing_model):
    z0 = torch.tensor([2.0, 0.0], dtype=F64)
    result = _correct(_problem(duffing_model), z0, 0.45 * duffing_period(2.0),
                      config=NewtonConfig(tol=1e-12, max_iterations=1))
    assert not result.converged
    assert result.message and result.message != "converged"


@pytest.mark.parametrize(("kwargs", "match"), [({"tol": 0.0}, "tol must be positive"),
                                               ({"max_iterations": 0}, "max_iterations must be >= 1")])
def test_newton_config_is_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NewtonConfig(**kwargs)


def test_kept_jacobian_converges_to_the_same_orbit_with_fewer_monodromies(duffing_model):
    """reuse_final_jacobian: same tolerance, the exact Duffing period, one tangent integration less."""
    z0, period = _guess(1.5)
    problem = _problem(duffing_model)
    calls = {"with": 0}
    evaluate = problem.flow.evaluate

    def counting(*args, with_monodromy=True, **kwargs):
        calls["with"] += with_monodromy
        return evaluate(*args, with_monodromy=with_monodromy, **kwargs)

    problem.flow.evaluate = counting
    plain = _correct(problem, z0, period, config=NewtonConfig(tol=1e-10))
    plain_calls, calls["with"] = calls["with"], 0
    kept = _correct(problem, z0, period, config=NewtonConfig(tol=1e-10, reuse_final_jacobian=True))
    assert plain.converged and kept.converged, (plain.message, kept.message)
    assert kept.iterations == plain.iterations and calls["with"] == plain_calls - 1
    exact = duffing_period(kept.evaluation.z0[0].item())
    assert abs(kept.evaluation.period - exact) / exact < 1e-8
    # the kept Jacobian is the previous iterate's: not the converged orbit's monodromy
    assert not torch.equal(kept.evaluation.flow.monodromy, plain.evaluation.flow.monodromy)


@pytest.mark.parametrize("tol", [1e-10, 1e-7])
def test_a_jacobian_is_only_kept_after_a_correction_from_a_small_residual(duffing_model, tol):
    """The kept monodromy stands in for the converged orbit's (Floquet stability, tangents): it is
    kept only when the iterate it belongs to had a residual of at most sqrt(tol). Residuals from
    A = 1.5: 0.10, 1.0e-3, 8.5e-8, 1.1e-12: at tol 1e-7 the last correction starts above
    sqrt(tol) = 3.2e-4, at 1e-10 below 1e-5."""
    z0, period = _guess(1.5)
    problem = _problem(duffing_model)
    plain = _correct(problem, z0, period, config=NewtonConfig(tol=tol))
    kept = _correct(problem, z0, period, config=NewtonConfig(tol=tol, reuse_final_jacobian=True))
    last = kept.residual_history[-2]  # the iterate whose Jacobian made the last correction
    kept_jacobian = not torch.equal(kept.evaluation.flow.monodromy, plain.evaluation.flow.monodromy)
    print(f"tol {tol:g}: residuals {kept.residual_history}, Jacobian kept: {kept_jacobian}")
    assert kept.converged and kept_jacobian == (last <= math.sqrt(tol))
    assert kept_jacobian == (tol == 1e-10)

"""Shooting residual, its Jacobian blocks (seed Eqs. 6-10) and the phase conditions."""
from __future__ import annotations

import pytest
import torch

from conftest import duffing_period
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.shooting import OrthogonalPhase, ShootingProblem, VelocityPhase

F64 = torch.float64
TIGHT = TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)


def test_residual_vanishes_on_the_exact_duffing_orbit(duffing_model):
    amplitude = 0.9
    problem = ShootingProblem(Flow(duffing_model, TIGHT), VelocityPhase(0, 1))
    z0 = torch.tensor([amplitude, 0.0], dtype=F64)
    exact = problem.evaluate(z0, duffing_period(amplitude))
    assert exact.relative_residual < 1e-10
    assert exact.phase.item() == 0.0
    off = problem.evaluate(z0, 1.01 * duffing_period(amplitude))
    assert off.relative_residual > 1e-3


def test_jacobian_blocks_match_finite_differences():
    model = load_model(example_path("twodof"))
    problem = ShootingProblem(Flow(model, TIGHT), VelocityPhase(0, 2))
    z0 = torch.tensor([1.5, 1.1, 0.0, 0.2], dtype=F64)
    period = 5.3
    evaluation = problem.evaluate(z0, period)
    jacobian = evaluation.jacobian
    assert jacobian.shape == (5, 5)

    def residual(z: torch.Tensor, t: float) -> torch.Tensor:
        return problem.flow.evaluate(z, t, with_monodromy=False).z_end - z

    # dH/dz0 = Phi - I, checked by central differences of the residual
    step = 1e-5
    for i in range(4):
        e = torch.zeros(4, dtype=F64)
        e[i] = step
        column = (residual(z0 + e, period) - residual(z0 - e, period)) / (2 * step)
        torch.testing.assert_close(jacobian[:4, i], column, rtol=1e-7, atol=1e-7)
    # dH/dT = g(z(T))
    column = (residual(z0, period + step) - residual(z0, period - step)) / (2 * step)
    torch.testing.assert_close(jacobian[:4, 4], column, rtol=1e-7, atol=1e-7)
    torch.testing.assert_close(evaluation.residual, residual(z0, period), rtol=1e-10, atol=1e-10)
    # phase row: d v_1(0) / dz0
    torch.testing.assert_close(jacobian[4], torch.tensor([0, 0, 1.0, 0, 0], dtype=F64))


def test_velocity_phase():
    phase = VelocityPhase(1, 2)
    z0 = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=F64)
    assert phase.value(z0).item() == 0.4
    torch.testing.assert_close(phase.gradient(z0), torch.tensor([0, 0, 0, 1.0], dtype=F64))
    with pytest.raises(ValueError, match="phase dof must be in 0..1"):
        VelocityPhase(2, 2)


def test_orthogonal_phase_is_the_section_orthogonal_to_the_flow():
    model = load_model(example_path("twodof"))
    anchor = torch.tensor([1.0, 0.5, 0.3, -0.2], dtype=F64)
    phase = OrthogonalPhase.at(anchor, model)
    velocity = model.vector_field(anchor)
    assert phase.value(anchor).item() == 0.0
    torch.testing.assert_close(phase.gradient(anchor), velocity / velocity.norm())
    # moving along the flow leaves the section at first order, moving across it does not
    assert phase.value(anchor + 1e-3 * velocity).item() == pytest.approx(1e-3 * velocity.norm().item())
    across = torch.tensor([velocity[1], -velocity[0], 0.0, 0.0], dtype=F64)
    assert abs(phase.value(anchor + across).item()) < 1e-14
    moved = phase.anchored(anchor + 0.1, model)
    assert moved.value(anchor + 0.1).item() == 0.0
    with pytest.raises(ValueError, match="equilibrium"):
        OrthogonalPhase.at(torch.zeros(4, dtype=F64), model)

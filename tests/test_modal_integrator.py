"""The modal splitting integrator against torchdiffeq, closed forms and finite differences."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.interpolate
import torch

from torchnnm.continuation import ContinuationConfig
from torchnnm.continuation.config import StopConfig
from torchnnm.elements import AbstractElement, CubicSpring
from torchnnm.examples import example_path
from torchnnm.integrators import (
    ModalSplittingIntegrator,
    TorchdiffeqIntegrator,
    make_integrator,
)
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.nnm import compute_branch

F64 = torch.float64


@pytest.fixture(scope="module")
def chain() -> StructuralModel:
    """3 DOFs, non-diagonal K, a relative hardening and a grounded softening cubic spring."""
    mass = torch.diag(torch.tensor([1.0, 2.0, 1.5], dtype=F64))
    stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 40.0]], dtype=F64)
    springs = [CubicSpring(3, [0, 1], 2.0), CubicSpring(3, [2], -0.5)]
    return StructuralModel(mass, stiffness, springs)


@pytest.fixture(scope="module")
def orbit(chain):
    """A strongly nonlinear initial state, one linear period of mode 1, and a tight reference."""
    z0 = torch.tensor([0.6, 0.2, -0.05, 0.1, -0.3, 0.2], dtype=F64)
    period = 2 * math.pi / chain.linear_modes().omega[0]
    reference = TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12).propagate(
        chain, z0, period, tangents=torch.eye(6, dtype=F64), fractions=(0.3, 1.0))
    return z0, period, reference


def test_second_order_convergence_to_torchdiffeq(chain, orbit):
    z0, period, reference = orbit
    errors = []
    for steps in (512, 1024, 2048):
        result = ModalSplittingIntegrator(steps_per_period=steps).propagate(
            chain, z0, period, tangents=torch.eye(6, dtype=F64), fractions=(0.3, 1.0))
        state_error = (result.states - reference.states).abs().max().item()
        tangent_error = (result.tangents - reference.tangents).abs().max().item()
        errors.append((state_error, tangent_error))
        print(f"steps {steps}: state error {state_error:.3e}, monodromy error {tangent_error:.3e}")
    scale_state = reference.states.abs().max().item()
    scale_tangent = reference.tangents.abs().max().item()
    assert errors[-1][0] < 5e-6 * scale_state
    assert errors[-1][1] < 5e-6 * scale_tangent
    for coarse, fine in zip(errors, errors[1:]):
        assert 3.5 < coarse[0] / fine[0] < 4.5  # Strang splitting is second order
        assert 3.5 < coarse[1] / fine[1] < 4.5


def test_the_composition_converges_at_fourth_order_to_torchdiffeq(chain, orbit):
    """Suzuki's composition of the Strang step: the error falls by 16 per halving of the step
    (measured 15.0 and 15.8), outputs between steps included."""
    z0, period, reference = orbit
    order, errors = 4, []
    for count in (32, 64, 128):
        result = ModalSplittingIntegrator(steps_per_period=count, order=order).propagate(
            chain, z0, period, tangents=torch.eye(6, dtype=F64), fractions=(0.3, 1.0))
        errors.append(((result.states - reference.states).abs().max().item(),
                       (result.tangents - reference.tangents).abs().max().item()))
        print(f"order {order}, {count} steps: state error {errors[-1][0]:.3e}, monodromy error {errors[-1][1]:.3e}")
    for coarse, fine in zip(errors, errors[1:]):
        for before, after in zip(coarse, fine):
            assert 0.7 * 2**order < before / after < 1.3 * 2**order


def test_linear_model_is_integrated_exactly():
    mass = torch.diag(torch.tensor([2.0, 1.0], dtype=F64))
    stiffness = torch.tensor([[5.0, -2.0], [-2.0, 3.0]], dtype=F64)
    model = StructuralModel(mass, stiffness)
    modes = model.linear_modes()
    z0 = torch.tensor([0.3, -0.1, 0.5, 0.2], dtype=F64)
    period = 1.7
    result = ModalSplittingIntegrator(steps_per_period=3).propagate(
        model, z0, period, tangents=torch.eye(4, dtype=F64))
    shapes, omega = modes.shapes, modes.omega
    q0 = shapes.T @ mass.numpy() @ z0[:2].numpy()
    p0 = shapes.T @ mass.numpy() @ z0[2:].numpy()
    q = q0 * np.cos(omega * period) + p0 / omega * np.sin(omega * period)
    p = -q0 * omega * np.sin(omega * period) + p0 * np.cos(omega * period)
    exact = np.concatenate([shapes @ q, shapes @ p])
    np.testing.assert_allclose(result.states[-1].numpy(), exact, atol=1e-13)
    again = ModalSplittingIntegrator(steps_per_period=3).propagate(model, result.tangents[0], period)
    assert again.states.shape == (1, 4)


@pytest.mark.parametrize("cutoff_hz, order", [(None, 2), (0.5, 2), (None, 4), (0.5, 4)])
def test_tangents_are_the_derivative_of_the_discrete_map(chain, orbit, cutoff_hz, order):
    z0, period, _ = orbit
    integrator = ModalSplittingIntegrator(steps_per_period=64 // order, cutoff_hz=cutoff_hz, order=order)
    result = integrator.propagate(chain, z0, period, tangents=torch.eye(6, dtype=F64))
    step = 1e-6
    columns = []
    for direction in torch.eye(6, dtype=F64):
        plus = integrator.propagate(chain, z0 + step * direction, period).states[-1]
        minus = integrator.propagate(chain, z0 - step * direction, period).states[-1]
        columns.append((plus - minus) / (2 * step))
    finite_difference = torch.stack(columns)
    error = (finite_difference - result.tangents).abs().max().item()
    print(f"cutoff {cutoff_hz}: |FD - tangents| = {error:.2e}")
    assert error < 1e-8 * result.tangents.abs().max().item()


def test_condensation_converges_to_the_full_model(chain, orbit):
    """Condensing the 0.82 Hz mode of a 0.16 Hz motion costs ~(0.16/0.82)^2 of its share only."""
    z0, period, reference = orbit
    full = ModalSplittingIntegrator(steps_per_period=2048).propagate(chain, z0, period)
    condensed = ModalSplittingIntegrator(steps_per_period=2048, cutoff_hz=0.5).propagate(
        chain, z0, period)
    above = ModalSplittingIntegrator(steps_per_period=2048, cutoff_hz=1.0).propagate(
        chain, z0, period)
    scale = reference.states.abs().max().item()
    assert (above.states - full.states).abs().max().item() < 1e-11 * scale  # nothing condensed
    gap = (condensed.states[-1] - reference.states[-1]).abs().max().item() / scale
    assert 1e-4 < gap < 2e-2


def test_step_count_respects_the_largest_phase(chain):
    integrator = ModalSplittingIntegrator(steps_per_period=8, max_step_phase=0.5)
    period = 10.0
    omega_max = chain.linear_modes().omega.max()
    steps = integrator.step_count(chain, period)
    assert omega_max * period / steps <= 0.5 < omega_max * period / (steps - 1)


def test_registry_and_invalid_options(chain):
    assert isinstance(make_integrator("modal_splitting", steps_per_period=64), ModalSplittingIntegrator)
    with pytest.raises(ValueError, match="max_step_phase"):
        ModalSplittingIntegrator(max_step_phase=4.0)
    with pytest.raises(ValueError, match="cutoff_hz"):
        ModalSplittingIntegrator(cutoff_hz=-1.0)
    with pytest.raises(ValueError, match="order must be 2 or 4"):
        ModalSplittingIntegrator(order=3)

    class Damper(AbstractElement):
        type_name = "test_damper"
        conservative = False

        def force(self, x, v):
            return 0.1 * v

        def potential(self, x):
            return torch.zeros(x.shape[:-1], dtype=x.dtype)

        @classmethod
        def from_spec(cls, spec, resolve_dof, n_dofs):
            raise NotImplementedError

    damped = StructuralModel(chain.mass, chain.stiffness, [Damper(3, [0])])
    with pytest.raises(ValueError, match="conservative connection elements"):
        ModalSplittingIntegrator().propagate(damped, torch.zeros(6, dtype=F64), 1.0)


def test_continuation_with_the_modal_integrator_matches_torchdiffeq():
    model = load_model(example_path("twodof"))
    config = ContinuationConfig(stop=StopConfig(energy_max=1.0, max_points=40))
    modal = compute_branch(model, mode=1, config=config,
                           integrator=ModalSplittingIntegrator(steps_per_period=256))
    dense = compute_branch(model, mode=1, config=config,
                           integrator=TorchdiffeqIntegrator(rtol=1e-9, atol=1e-9))
    assert len(modal.points) >= 5
    log_e = np.log(dense.energy)
    reference = scipy.interpolate.CubicSpline(log_e, dense.freq_hz)
    inside = (modal.energy > dense.energy[0]) & (modal.energy < dense.energy[-1])
    relative = np.abs(modal.freq_hz[inside] / reference(np.log(modal.energy[inside])) - 1)
    print(f"{inside.sum()} points up to E = {modal.energy.max():.3g}: max |df/f| = {relative.max():.2e}")
    assert inside.sum() >= 4
    assert modal.freq_hz[-1] > 1.02 * modal.freq_hz[0]  # the branch really went nonlinear
    assert relative.max() < 2e-5  # second order: ~1e-5 at 256 steps, ~1e-6 at 1024


def test_any_tangent_batch_is_the_monodromy_applied_to_it(chain, orbit):
    """The identity batch takes a shortcut into modal coordinates; other batches must agree."""
    z0, period, _ = orbit
    integrator = ModalSplittingIntegrator(steps_per_period=64, cutoff_hz=0.5)
    rows = integrator.propagate(chain, z0, period, tangents=torch.eye(6, dtype=F64)).tangents
    batch = torch.randn(3, 6, generator=torch.Generator().manual_seed(2), dtype=F64)
    images = integrator.propagate(chain, z0, period, tangents=batch).tangents
    torch.testing.assert_close(images, batch @ rows, rtol=1e-12, atol=1e-12)


def test_mixed_element_classes_are_evaluated_per_class():
    """Cubic springs go through one stacked law, other classes element by element, same result."""
    from torchnnm.elements import PolynomialSpring

    mass = torch.diag(torch.tensor([1.0, 2.0, 1.5], dtype=F64))
    stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 40.0]], dtype=F64)
    mixed = StructuralModel(mass, stiffness, [CubicSpring(3, [0, 1], 2.0), PolynomialSpring(3, [1], [2, 3], [0.3, 0.7]),
                                              CubicSpring(3, [2], -0.5)])
    z0 = torch.tensor([0.3, 0.1, -0.05, 0.0, -0.2, 0.1], dtype=F64)
    period = 2 * math.pi / mixed.linear_modes().omega[0]
    split = ModalSplittingIntegrator(steps_per_period=2048).propagate(mixed, z0, period)
    reference = TorchdiffeqIntegrator(rtol=1e-11, atol=1e-11).propagate(mixed, z0, period)
    error = (split.states[-1] - reference.states[-1]).abs().max().item()
    assert error < 2e-5 * reference.states[-1].abs().max().item()


@pytest.mark.parametrize("cutoff_hz", [None, 0.5])
def test_parameter_tangents_are_the_derivative_of_the_discrete_map(orbit, cutoff_hz):
    """``parameter_tangents`` against central differences of the same map with each cubic
    coefficient changed (steps h and h/2, Richardson; mode 3, 1.0 Hz, is condensed at a 0.5 Hz
    cutoff). Measured: 1e-11 (relative spring), 5e-8 / 2e-7 (the grounded spring on the stiff DOF,
    whose derivative is 1e-5 of the state: the differences' round-off)."""
    z0, period, _ = orbit

    def build(deltas=(0.0, 0.0)) -> StructuralModel:
        mass = torch.diag(torch.tensor([1.0, 2.0, 1.5], dtype=F64))
        stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 40.0]], dtype=F64)
        return StructuralModel(mass, stiffness, [CubicSpring(3, [0, 1], 2.0 + deltas[0]),
                                                 CubicSpring(3, [2], -0.5 + deltas[1])])

    integrator = ModalSplittingIntegrator(steps_per_period=256, cutoff_hz=cutoff_hz)
    got = integrator.parameter_tangents(build(), z0, period, [(0, "k3"), (1, "k3")])
    def central(unit: tuple[float, float], h: float) -> torch.Tensor:
        plus = integrator.propagate(build(tuple(h * u for u in unit)), z0, period).states[-1]
        minus = integrator.propagate(build(tuple(-h * u for u in unit)), z0, period).states[-1]
        return (plus - minus) / (2 * h)

    for row, unit in enumerate(((1.0, 0.0), (0.0, 1.0))):
        expected = (4 * central(unit, 5e-4) - central(unit, 1e-3)) / 3
        assert (got[row] - expected).abs().max() <= 1e-6 * expected.abs().max()


def test_the_trivial_floquet_pair_follows_the_maps_own_flow_direction():
    """Periodic orbits of the 32- and 64-step maps of the 3-DOF chain at 1 J (1.27 % above the
    linear frequency). Deflated along the map's own flow direction (``velocity_end``, a
    fourth-order central difference of the discrete orbit), the trivial multiplier pair's drift
    falls faster than the map's second-order error (measured 1.1e-6 -> 9.5e-8); along the model's
    vector field it falls with that error, by 4 (1.2e-5 -> 3.3e-6). The family direction is a
    central difference of orbits at 1 +- 1e-4 J."""
    from torchnnm.continuation import linear_mode_start
    from torchnnm.floquet import FloquetConfig, floquet_analysis
    from torchnnm.flow import Flow
    from torchnnm.integrators.base import state_scale
    from torchnnm.newton import NewtonConfig, UnknownScaling, correct
    from torchnnm.shooting import ShootingProblem, VelocityPhase

    mass = torch.diag(torch.tensor([1.0, 2.0, 1.5], dtype=F64))
    stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 40.0]], dtype=F64)
    model = StructuralModel(mass, stiffness, [CubicSpring(3, [0, 1], 2.0), CubicSpring(3, [2], -0.5)])
    start = linear_mode_start(model, 1)
    drifts = []
    for steps in (32, 64):
        problem = ShootingProblem(Flow(model, ModalSplittingIntegrator(steps_per_period=steps)),
                                  VelocityPhase(start.phase_dof, model.n_dofs))
        z0, period, orbits = start.z0, start.period, {}
        for energy in (0.1, 0.3, 0.6, 1.0 - 1e-4, 1.0, 1.0 + 1e-4):  # a walk up the branch
            scaling = UnknownScaling(state_scale(model, z0, period), period)
            guess = z0 * math.sqrt(energy / float(model.energy(z0)))
            result = correct(problem, guess, period, scaling=scaling,
                             config=NewtonConfig(tol=1e-13, max_iterations=30), energy=energy)
            assert result.converged
            z0, period, orbits[energy] = result.evaluation.z0, result.evaluation.period, result.evaluation
        orbit = orbits[1.0]
        family = orbits[1.0 + 1e-4].z0 - orbits[1.0 - 1e-4].z0
        own = floquet_analysis(model, orbit.z0, orbit.flow.monodromy, family, flow_direction=orbit.flow.velocity_end)
        field = floquet_analysis(model, orbit.z0, orbit.flow.monodromy, family)
        drifts.append((own.trivial_drift, field.trivial_drift))
        print(f"{steps} steps: f / f_linear = {start.period / period:.5f}, trivial drift {own.trivial_drift:.2e} "
              f"along velocity_end, {field.trivial_drift:.2e} along the vector field")
    assert start.period / period > 1.01
    (own_coarse, field_coarse), (own_fine, field_fine) = drifts
    assert own_coarse / own_fine > 8.0  # faster than second order
    assert 3.0 < field_coarse / field_fine < 5.0  # second order
    assert own_fine < 1e-2 * FloquetConfig().drift_tol

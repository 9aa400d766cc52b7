"""Flow and monodromy: exact linear flows, finite differences, Liouville, energy conservation."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import torch

import reference
from conftest import duffing_period
from torchnnm.continuation import linear_mode_start
from torchnnm.elements import CubicSpring
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import INTEGRATORS, TorchdiffeqIntegrator, make_integrator
from torchnnm.io import load_model
from torchnnm.model import StructuralModel

F64 = torch.float64
TIGHT = TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)


def linear_model() -> StructuralModel:
    mass = torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=F64)
    stiffness = torch.tensor([[3.0, -1.0], [-1.0, 2.5]], dtype=F64)
    return StructuralModel(mass, stiffness)


def test_linear_flow_and_monodromy_equal_the_matrix_exponential():
    model = linear_model()
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-model.minv_stiffness.numpy(), np.zeros((2, 2))]])
    z0 = torch.tensor([0.3, -0.1, 0.2, 0.5], dtype=F64)
    period = 2.7
    result = Flow(model, TIGHT).evaluate(z0, period)
    exact = scipy.linalg.expm(a * period)
    assert result.z_end.dtype == F64 and result.monodromy.dtype == F64
    np.testing.assert_allclose(result.z_end.numpy(), exact @ z0.numpy(), rtol=0, atol=1e-11)
    np.testing.assert_allclose(result.monodromy.numpy(), exact, rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.velocity_end.numpy(), a @ exact @ z0.numpy(), atol=1e-10)


def test_duffing_orbit_closes_after_the_elliptic_period(duffing_model):
    amplitude = 1.3
    z0 = torch.tensor([amplitude, 0.0], dtype=F64)
    period = duffing_period(amplitude)
    result = Flow(duffing_model, TIGHT).evaluate(z0, period, with_monodromy=False,
                                                 fractions=(0.25, 0.5, 1.0))
    assert result.monodromy is None
    np.testing.assert_allclose(result.z_end.numpy(), z0.numpy(), atol=1e-10)
    # a quarter period later the mass passes x = 0; half a period later it is at x = -A
    assert abs(result.samples[0, 0].item()) < 1e-10
    np.testing.assert_allclose(result.samples[1].numpy(), [-amplitude, 0.0], atol=1e-10)


def _twodof_state():
    return load_model(example_path("twodof")), torch.tensor([2.0, 1.2, 0.3, -0.4], dtype=F64)


def test_batched_tangent_monodromy_matches_finite_differences():
    model, z0 = _twodof_state()
    flow = Flow(model, TIGHT)
    period = 4.1
    batched = flow.evaluate(z0, period).monodromy
    difference, n_rhs = flow.monodromy_finite_difference(z0, period, relative_step=1e-5)
    assert n_rhs > 0
    scale = batched.abs().max()
    assert (batched - difference).abs().max() / scale < 5e-9  # central-difference error ~h^2


def test_monodromy_is_volume_preserving_and_has_the_trivial_pair():
    """det(Phi) = 1 (the vector field is divergence-free); on a periodic orbit Phi has
    eigenvalue 1 twice (phase shift along the flow and the family direction)."""
    model = load_model(example_path("twodof"))
    flow = Flow(model, TIGHT)
    _, z0 = _twodof_state()
    assert torch.linalg.det(flow.evaluate(z0, 3.3).monodromy).item() == pytest.approx(1.0, abs=1e-9)

    one = torch.ones(1, 1, dtype=F64)
    duffing = StructuralModel(one, one, [CubicSpring(1, [0], 1.0)])
    amplitude = 0.8
    result = Flow(duffing, TIGHT).evaluate(torch.tensor([amplitude, 0.0], dtype=F64),
                                           duffing_period(amplitude))
    eigenvalues = torch.linalg.eigvals(result.monodromy)
    np.testing.assert_allclose(eigenvalues.numpy(), [1.0, 1.0], atol=1e-5)
    # the flow direction is an exact eigenvector: Phi g(z0) = g(z(T)) = g(z0)
    g0 = duffing.vector_field(torch.tensor([amplitude, 0.0], dtype=F64))
    np.testing.assert_allclose((result.monodromy @ g0).numpy(), g0.numpy(), atol=1e-9)


def test_energy_is_conserved_along_the_samples():
    model, z0 = _twodof_state()
    fractions = [k / 40 for k in range(1, 41)]
    result = Flow(model).evaluate(z0, 9.0, with_monodromy=False, fractions=fractions)
    assert result.samples.shape == (40, 4)
    energy = model.energy(result.samples)
    initial = model.energy(z0)
    assert ((energy - initial).abs().max() / initial).item() < 1e-9


def test_flow_rejects_bad_arguments():
    model, z0 = _twodof_state()
    flow = Flow(model)
    with pytest.raises(ValueError, match=r"z0 must have shape \(4,\)"):
        flow.evaluate(z0[:3], 1.0)
    with pytest.raises(ValueError, match="period must be positive"):
        flow.evaluate(z0, 0.0)
    with pytest.raises(ValueError, match="fractions must end with 1.0"):
        flow.evaluate(z0, 1.0, fractions=(0.5,))


def test_integrator_registry_and_options():
    assert INTEGRATORS["torchdiffeq"] is TorchdiffeqIntegrator
    integrator = make_integrator("torchdiffeq", method="rk4", steps_per_period=400)
    model, z0 = _twodof_state()
    tight = Flow(model, TIGHT).evaluate(z0, 2 * math.pi, with_monodromy=False).z_end
    rk4 = Flow(model, integrator).evaluate(z0, 2 * math.pi, with_monodromy=False).z_end
    assert (rk4 - tight).abs().max().item() < 1e-5  # fourth-order fixed step
    with pytest.raises(ValueError, match="unknown integrator 'nope'.*torchdiffeq"):
        make_integrator("nope")
    with pytest.raises(ValueError, match="method must be one of"):
        TorchdiffeqIntegrator(method="dopri9")


def test_evenly_spaced_samples_are_integrated_not_interpolated():
    """Samples at k/32 of the period equal an independent DOP853 solution (rtol 1e-13).

    This state (the S11- orbit at energy 211) hits a torchdiffeq corner case: a step that ends
    exactly on an output time does not advance the ``step_t`` pointer, so every later output comes
    from the dense-output interpolant instead of a step end (2.4e-5 at rtol 1e-10 before the
    integrator solved each output interval separately).
    """
    model = load_model(example_path("twodof"))
    z0 = np.array([6.084626255894851, -0.436837353492251, 1.2215041085799323e-12,
                   8.034979598562229e-10])
    period = 1.5988673880086162
    fractions = [k / 32 for k in range(1, 33)]
    ref_model = reference.read_model(example_path("twodof"))
    exact = scipy.integrate.solve_ivp(lambda _t, z: ref_model.rhs(z), (0, period), z0, method="DOP853",
                                      rtol=1e-13, atol=1e-13, t_eval=np.array(fractions) * period).y.T
    samples = Flow(model).evaluate(torch.tensor(z0), period, with_monodromy=False,
                                   fractions=fractions).samples.numpy()
    assert np.abs(samples - exact).max() < 1e-7


def test_monodromy_resolves_fast_modes_on_a_slow_orbit():
    """Linear 12-DOF chain on its slowest mode: the tangents carry modes 8x faster than the
    trajectory, and the monodromy must still equal expm(A T) (no spurious multipliers)."""
    n = 12
    stiffness = 2 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    model = StructuralModel(np.eye(n), stiffness)
    start = linear_mode_start(model, 1)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-stiffness, np.zeros((n, n))]])
    exact = scipy.linalg.expm(a * start.period)
    monodromy = Flow(model).evaluate(start.z0, start.period).monodromy.numpy()
    assert np.abs(monodromy - exact).max() < 1e-7
    assert np.abs(np.linalg.eigvals(monodromy)).max() < 1 + 1e-7

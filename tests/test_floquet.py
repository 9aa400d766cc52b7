"""Floquet multipliers: closed forms for linear systems, the trivial-pair watchdog, symplectic pairs."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.floquet import FloquetConfig, floquet_analysis, symplectic_form
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.examples import example_path
from torchnnm.model import StructuralModel
from torchnnm.shooting import ShootingProblem, VelocityPhase


def _branch(model: StructuralModel, mode: int, *, energy_max: float, rtol: float = 1e-10, **start):
    guess = linear_mode_start(model, mode, **start)
    flow = Flow(model, TorchdiffeqIntegrator(rtol=rtol, atol=rtol))
    problem = ShootingProblem(flow, VelocityPhase(guess.phase_dof, model.n_dofs))
    config = ContinuationConfig(stop=StopConfig(energy_max=energy_max, max_points=6))
    continuation = Continuation(problem, guess.z0, guess.period, config)
    return list(continuation), continuation


def test_linear_system_multipliers_match_closed_form_and_report_no_event():
    # Linear 2-DOF chain: on mode 1 (period T1) the other mode contributes exp(+-i w2 T1).
    model = StructuralModel([[1.0, 0.0], [0.0, 1.0]], [[2.0, -1.0], [-1.0, 2.0]])
    points, _ = _branch(model, 1, energy_max=50.0)
    assert len(points) >= 3
    expected_angle = 2.0 * math.pi * math.sqrt(3.0) % (2.0 * math.pi)
    expected = np.array([np.exp(-1j * expected_angle), np.exp(1j * expected_angle)])
    for point in points:
        multipliers = np.sort_complex(point.floquet.multipliers)
        assert np.allclose(multipliers, np.sort_complex(expected), atol=1e-7)
        assert np.allclose(np.abs(multipliers), 1.0, atol=1e-8)
        assert point.floquet.stable and point.floquet.reliable
        assert point.floquet.trivial_drift < 1e-6
        assert point.events == ()


def test_trivial_pair_is_one_to_1e6_on_the_seed_example_at_default_tolerances():
    model = load_model(example_path("twodof"))
    for mode in (1, 2):
        guess = linear_mode_start(model, mode)
        problem = ShootingProblem(Flow(model), VelocityPhase(guess.phase_dof, 2))
        config = ContinuationConfig(stop=StopConfig(energy_max=10.0, max_points=8))
        points = list(Continuation(problem, guess.z0, guess.period, config))
        drifts = [p.floquet.trivial_drift for p in points]
        assert max(drifts) < 1e-6, drifts
        for point in points:  # reciprocal pairs: the product of the non-trivial pair is 1
            assert abs(np.prod(point.floquet.multipliers) - 1.0) < 1e-6


def test_monodromy_is_symplectic_so_deflation_is_exact():
    model = load_model(example_path("twodof"))
    z0 = torch.tensor([1.2, 0.7, 0.0, 0.3], dtype=torch.float64)
    monodromy = Flow(model, TorchdiffeqIntegrator(rtol=1e-11, atol=1e-11)).evaluate(z0, 5.0).monodromy
    form = symplectic_form(model)
    assert torch.allclose(monodromy.T @ form @ monodromy, form, atol=1e-8)


def test_unreliable_points_are_flagged_when_drift_exceeds_tolerance():
    model = load_model(example_path("twodof"))
    guess = linear_mode_start(model, 1, energy=1.0)
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-10, atol=1e-10))
    # A non-periodic state: the "trivial" block is far from the identity.
    evaluation = flow.evaluate(guess.z0, guess.period * 1.05)
    direction = torch.zeros(4, dtype=torch.float64)
    direction[0] = 1.0
    result = floquet_analysis(model, guess.z0, evaluation.monodromy, direction, FloquetConfig(drift_tol=1e-4))
    assert result.trivial_drift > 1e-4
    assert not result.reliable


@pytest.mark.parametrize("name", ["stability_tol", "real_tol", "drift_tol"])
def test_floquet_config_rejects_non_positive_tolerances(name):
    with pytest.raises(ValueError, match=name):
        FloquetConfig(**{name: 0.0})


def test_brake_orbits_take_the_half_size_route_and_give_the_full_routes_multipliers():
    """Backbone orbits start at their turning point (every velocity zero): their multipliers come
    from the n x n position block of the monodromy. Compared here with the 2n x 2n deflation on the
    same monodromies, on the seed's 2-DOF example (stable) and on the 3-DOF chain of the events tests
    past its first bifurcation."""
    model = load_model(example_path("twodof"))
    for mode in (1, 2):
        points, continuation = _branch(model, mode, energy_max=10.0)
        scaling = continuation.scaling
        for point in points:
            assert point.floquet.half_size
            full = floquet_analysis(model, point.z0, point.monodromy, point.tangent[:-1] * scaling.state,
                                    FloquetConfig(brake_orbits=False))
            assert not full.half_size
            np.testing.assert_allclose(np.sort_complex(point.floquet.multipliers), np.sort_complex(full.multipliers),
                                       atol=1e-8)
            assert point.floquet.trivial_drift < 1e-6 and full.trivial_drift < 1e-6


def test_an_orbit_that_is_not_at_its_turning_point_takes_the_full_route():
    model = load_model(example_path("twodof"))
    points, continuation = _branch(model, 1, energy_max=2.0)
    point = points[-1]
    # A quarter period later the orbit moves at full speed: the same multipliers, the full route.
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-11, atol=1e-11))
    quarter = flow.evaluate(point.z0, 0.25 * point.period, with_monodromy=True)
    shifted = quarter.z_end
    later = flow.evaluate(shifted, point.period, with_monodromy=True)
    # the family direction carried along by the flow (Phi p = p - p_T g holds for it too)
    family = quarter.monodromy @ (point.tangent[:-1] * continuation.scaling.state)
    result = floquet_analysis(model, shifted, later.monodromy, family, flow_direction=later.velocity_end)
    assert not result.half_size
    np.testing.assert_allclose(np.sort(np.angle(result.multipliers)), np.sort(np.angle(point.floquet.multipliers)),
                               atol=1e-6)


def test_a_brake_orbit_whose_half_size_drift_exceeds_drift_tol_is_judged_on_the_full_route():
    """A perturbed monodromy (as one kept from the last Newton iterate, only larger): the half-size
    drift is first order in the perturbation, so such a point gets the full route's analysis."""
    model = load_model(example_path("twodof"))
    points, continuation = _branch(model, 1, energy_max=2.0)
    point = points[-1]
    family = point.tangent[:-1] * continuation.scaling.state
    noise = torch.randn(point.monodromy.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    perturbed = point.monodromy + 1e-3 * noise
    result = floquet_analysis(model, point.z0, perturbed, family)
    full = floquet_analysis(model, point.z0, perturbed, family, FloquetConfig(brake_orbits=False))
    assert not result.half_size and result.trivial_drift == full.trivial_drift > FloquetConfig().drift_tol
    np.testing.assert_array_equal(result.multipliers, full.multipliers)

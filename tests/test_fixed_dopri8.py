"""The fixed-step Dormand-Prince 8 integrator against independent references.

- the orbit and the monodromy against scipy's DOP853 at rtol 1e-12 (``tests/reference.py``, which
  reads the model file itself) and against torchdiffeq's adaptive dopri8;
- the tangents against central differences of the integrator's own discrete map at a fixed step
  count (they must be its exact derivative, for Newton's quadratic convergence);
- the states at output fractions against separate integrations to those times;
- the step count chosen from the orbit alone (the same result from a fresh integrator and from one
  that has integrated other orbits: a resumed run must reproduce an uninterrupted one);
- the other field paths: several element classes, a rate-dependent law, an element that is not a
  connection element; and the escape of an orbit raising ``IntegrationError``.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pytest
import torch

import reference
from torchnnm.continuation import linear_mode_start
from torchnnm.elements import ClearanceSpring, CubicSpring, NonlinearDamper
from torchnnm.elements.base import AbstractElement
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import FixedStepDopri8Integrator, IntegrationError, TorchdiffeqIntegrator
from torchnnm.integrators import fixed_dopri8 as fd
from torchnnm.io import load_model
from torchnnm.model import StructuralModel


def twodof_orbit(factor: float) -> tuple[StructuralModel, torch.Tensor, float]:
    """The seed's 2-DOF and its linear mode-1 guess at ``factor`` times the default start energy."""
    model = load_model(example_path("twodof"))
    start = linear_mode_start(model, 1, energy=factor * linear_mode_start(model, 1).energy)
    return model, start.z0, start.period


@pytest.mark.parametrize("factor", [1.0, 1e4, 1e6])
def test_orbit_and_monodromy_match_scipy_dop853(factor):
    """Up to 1e6 x the start energy (nonlinear force about 20 x the linear one)."""
    model, z0, period = twodof_orbit(factor)
    end, monodromy = reference.flow(reference.read_model(example_path("twodof")), z0.numpy(), period,
                                    with_monodromy=True)
    result = Flow(model, FixedStepDopri8Integrator()).evaluate(z0, period)
    size = float(z0.abs().max())
    assert float(np.abs(result.z_end.numpy() - end).max()) / size < 1e-9
    assert float(np.abs(result.monodromy.numpy() - monodromy).max()) / np.abs(monodromy).max() < 1e-8
    adaptive = Flow(model, TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)).evaluate(z0, period)
    assert float((result.z_end - adaptive.z_end).abs().max()) / size < 1e-9


def test_tangents_are_the_exact_derivative_of_the_discrete_map():
    model, z0, period = twodof_orbit(1e4)
    fixed = dict(steps=40)
    result = Flow(model, FixedStepDopri8Integrator(**fixed)).evaluate(z0, period)
    differences, _ = Flow(model, FixedStepDopri8Integrator(**fixed)).monodromy_finite_difference(
        z0, period, relative_step=1e-5)
    # central differences of a smooth map: error ~ (1e-5)^2 relative, far below the 1e-3 per step
    # by which the 40-step map differs from the flow
    assert float((result.monodromy - differences).abs().max() / result.monodromy.abs().max()) < 1e-8


def test_states_at_fractions_equal_integrations_to_those_times():
    model, z0, period = twodof_orbit(1e4)
    fractions = (0.1, 1.0 / 3.0, 0.5, 1.0)
    result = Flow(model, FixedStepDopri8Integrator()).evaluate(z0, period, fractions=fractions)
    exact = reference.read_model(example_path("twodof"))
    for fraction, state in zip(fractions, result.samples):
        end, _ = reference.flow(exact, z0.numpy(), fraction * period)
        assert float(np.abs(state.numpy() - end).max() / z0.abs().max()) < 1e-9


def test_the_step_count_depends_on_the_orbit_not_on_what_was_integrated_before():
    model, z0, period = twodof_orbit(1e5)
    fresh = Flow(model, FixedStepDopri8Integrator()).evaluate(z0, period)
    used = Flow(model, FixedStepDopri8Integrator())
    for factor in (1.0, 1e7, 1e2):  # leave it remembering far fewer and far more steps
        other_model, other_z0, other_period = twodof_orbit(factor)
        used.evaluate(other_z0, other_period)
        again = used.evaluate(z0, period)
        assert torch.equal(again.z_end, fresh.z_end) and torch.equal(again.monodromy, fresh.monodromy)


def test_several_element_classes_and_a_rate_dependent_law_match_torchdiffeq():
    """A cubic spring and a clearance spring (two law groups) and a nonlinear damper (``dlaw/dd'``)."""
    stiffness = torch.tensor([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]], dtype=torch.float64)
    elements = [CubicSpring(3, [0], 0.8), ClearanceSpring(3, [1, 2], 0.05, 0.6, 1e-3),
                NonlinearDamper(3, [2], 0.05, 3.0)]
    model = StructuralModel(torch.eye(3, dtype=torch.float64), stiffness, elements)
    z0 = torch.tensor([0.3, 0.1, -0.2, 0.0, 0.05, 0.1], dtype=torch.float64)
    result = Flow(model, FixedStepDopri8Integrator()).evaluate(z0, 4.0)
    adaptive = Flow(model, TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)).evaluate(z0, 4.0)
    assert float((result.z_end - adaptive.z_end).abs().max()) / 0.3 < 1e-8
    assert float((result.monodromy - adaptive.monodromy).abs().max() / adaptive.monodromy.abs().max()) < 1e-7


class _RadialQuartic(AbstractElement):
    """Potential ``c (x0^2 + x1^2)^2 / 4``: couples two DOFs without a single scalar deformation."""

    type_name = "radial_quartic"

    def __init__(self, n_dofs: int, c: float) -> None:
        super().__init__(n_dofs, [0, 1])
        self.c = c

    def force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        radius2 = x[..., 0:1] ** 2 + x[..., 1:2] ** 2
        local = self.c * radius2 * x[..., 0:2]
        return torch.cat([local, torch.zeros_like(x[..., 2:])], dim=-1)

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        return 0.25 * self.c * (x[..., 0] ** 2 + x[..., 1] ** 2) ** 2

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int):
        raise NotImplementedError("built in the test only")


def test_an_element_that_is_not_a_connection_uses_the_general_field():
    stiffness = torch.tensor([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 2.0]], dtype=torch.float64)
    model = StructuralModel(torch.eye(3, dtype=torch.float64), stiffness, [_RadialQuartic(3, 2.0)])
    z0 = torch.tensor([0.5, 0.4, 0.2, 0.0, 0.0, 0.0], dtype=torch.float64)
    result = Flow(model, FixedStepDopri8Integrator()).evaluate(z0, 5.0)
    adaptive = Flow(model, TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)).evaluate(z0, 5.0)
    assert float((result.z_end - adaptive.z_end).abs().max()) / 0.5 < 1e-8
    assert float((result.monodromy - adaptive.monodromy).abs().max() / adaptive.monodromy.abs().max()) < 1e-7


def test_an_escaping_orbit_raises_integration_error():
    """A softening spring past its potential's crest: the orbit runs away within the period."""
    model = StructuralModel(torch.eye(1, dtype=torch.float64), torch.eye(1, dtype=torch.float64),
                            [CubicSpring(1, [0], -1.0)])
    z0 = torch.tensor([1.2, 0.0], dtype=torch.float64)  # beyond the crest at x = 1
    with pytest.raises(IntegrationError, match="escapes|not finite|steps") as caught:
        Flow(model, FixedStepDopri8Integrator()).evaluate(z0, 2.0 * np.pi)
    assert "stiff" not in str(caught.value)  # the model's only mode takes 512 steps easily


def test_a_model_too_stiff_for_explicit_steps_is_named_with_the_integrator_that_fits():
    """A 1 rad/s mode beside a 1e4 rad/s one: over a 2 pi period the stiff mode needs
    1e4 * 2 pi / 3.7 = 16982 steps of Dormand-Prince 8 (its imaginary-axis stability limit)."""
    model = StructuralModel(torch.eye(2, dtype=torch.float64),
                            torch.tensor([[1.0, 0.0], [0.0, 1e8]], dtype=torch.float64), [CubicSpring(2, [0], 0.1)])
    z0 = torch.tensor([0.5, 1e-6, 0.0, 0.0], dtype=torch.float64)
    with pytest.raises(IntegrationError, match=r"stiff: its highest linear frequency, 1592 Hz, needs at least "
                                               r"16982 explicit steps per period; the modal_splitting"):
        Flow(model, FixedStepDopri8Integrator()).evaluate(z0, 2.0 * np.pi)


def test_bad_options_are_refused_with_their_names():
    with pytest.raises(ValueError, match="rtol"):
        FixedStepDopri8Integrator(rtol=0.0)
    with pytest.raises(ValueError, match="min_steps"):
        FixedStepDopri8Integrator(min_steps=100, max_steps=10)


def test_a_larger_model_uses_the_operator_blocks_and_matches_torchdiffeq():
    """40 DOFs: too many stage Jacobians to form, and the block tangent path."""
    n = 40
    stiffness = torch.tensor(2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1))
    mass = torch.tensor(np.diag(np.random.default_rng(1).uniform(0.5, 1.5, n)))
    model = StructuralModel(mass, stiffness, [CubicSpring(n, [3], 2.0), CubicSpring(n, [17, 18], -0.5)])
    start = linear_mode_start(model, 1, energy=100.0 * linear_mode_start(model, 1).energy)
    integrator = FixedStepDopri8Integrator()
    result = Flow(model, integrator).evaluate(start.z0, start.period)
    steps = fd._grid_value(integrator._memory.with_tangents)
    assert steps * fd._STAGES * (2 * n) ** 2 > fd._JACOBIAN_ELEMENTS and n >= fd._BLOCK_DOFS
    adaptive = Flow(model, TorchdiffeqIntegrator(rtol=1e-12, atol=1e-12)).evaluate(start.z0, start.period)
    assert float((result.z_end - adaptive.z_end).abs().max() / start.z0.abs().max()) < 1e-9
    assert float((result.monodromy - adaptive.monodromy).abs().max() / adaptive.monodromy.abs().max()) < 1e-6

"""NNM points at a fixed first-harmonic amplitude (torchnnm.fixed_amplitude) and their derivatives.

Reference: the Duffing oscillator's exact orbit ``x = X cn(w t | p)``, whose first-harmonic
amplitude is integrated in 25-digit arithmetic (mpmath quadrature of the Jacobi function) and
whose frequency and its parameter derivatives at fixed first-harmonic amplitude follow by
root-finding and mpmath differentiation: nothing of torchnnm is used.
"""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import torch

from duffing_closed_form import (
    assert_matches_closed_form, duffing, first_harmonic, first_harmonic_by_quadrature, frequency_at_amplitude,
)
from torchnnm.examples import example_path
from torchnnm.fixed_amplitude import (
    FirstHarmonicAmplitude, FixedAmplitudeError, correct_at_amplitude, nnm_at_amplitude,
)
from torchnnm.flow import Flow
from torchnnm.integrators import make_integrator
from torchnnm.io.model_file import load_model
from torchnnm.shooting import ShootingProblem, VelocityPhase

F64 = torch.float64


@pytest.mark.parametrize("k3, big_x", [(0.5, 1.0), (-0.05, 1.5), (2.0, 2.0)])
def test_the_reference_first_harmonic_series_equals_its_quadrature(k3, big_x):
    mpmath.mp.dps = 25
    args = [mpmath.mpf(v) for v in (k3, 1.3, 0.9, big_x)]
    assert abs(first_harmonic(*args) / first_harmonic_by_quadrature(*args) - 1) < mpmath.mpf(10) ** -20


@pytest.mark.parametrize("k3, amplitude", [(0.5, 1.0), (-0.05, 1.5)])
def test_duffing_frequency_at_fixed_amplitude_and_its_derivatives_match_the_closed_form(k3, amplitude):
    k, m = 1.3, 0.9
    model = duffing(k, k3, m).requires_grad_()
    guess = (torch.tensor([amplitude, 0.0], dtype=F64), 2 * math.pi * math.sqrt(m / k))
    point = nnm_at_amplitude(model, FirstHarmonicAmplitude([1.0]), amplitude, guess, phase_dof=0,
                             integrator=make_integrator("fixed_dopri8"))
    assert_matches_closed_form(point.freq_hz, model, frequency_at_amplitude, k3, k, m, amplitude,
                               rel_freq=1e-10, rel_derivative=1e-8)


def test_scalar_parameters_take_the_forward_tangents_and_agree_with_autograd_through_the_orbit():
    """The amplitude's derivatives from tangent rows of the sampled map and from a reverse pass
    through the same map as a graph (matrices among the parameters force the latter)."""
    model = load_model(example_path("twodof")).conservative_part().requires_grad_()
    k3 = model.get_parameter("nonlinearity.0.k3")
    functional = FirstHarmonicAmplitude(np.array([1.0, 0.0]), n_samples=32)
    z0, period = torch.tensor([1.2, 1.1, 0.0, 0.0], dtype=F64), 5.6
    value, rate_y, (rate_k3,) = functional.gradients(model, z0, period, [k3])
    _, rate_y_graph, (rate_k3_graph, _) = functional.gradients(model, z0, period, [k3, model.stiffness])
    assert functional.value(model, z0, period) == pytest.approx(value, rel=1e-13)
    assert torch.allclose(rate_y, rate_y_graph, rtol=1e-9, atol=1e-12 * float(rate_y.abs().max()))
    assert float(rate_k3) == pytest.approx(float(rate_k3_graph), rel=1e-9)


def test_the_corrector_reaches_the_amplitude_or_says_how_far_it_got():
    model = load_model(example_path("twodof")).conservative_part()
    problem = ShootingProblem(Flow(model, make_integrator("fixed_dopri8")), VelocityPhase(0, 2))
    functional = FirstHarmonicAmplitude(np.array([1.0, 0.0]))
    linear = (torch.tensor([0.1, 0.1, 0.0, 0.0], dtype=F64), 2 * math.pi)
    point = correct_at_amplitude(problem, functional, 0.8, *linear)
    assert functional.value(model, point.z0, point.period) == pytest.approx(0.8, rel=1e-9)
    assert point.residual <= 1e-9
    with pytest.raises(FixedAmplitudeError, match="amplitude 0.8 m within 1 Newton"):
        correct_at_amplitude(problem, functional, 0.8, *linear, max_iterations=1)
    with pytest.raises(ValueError, match="target amplitude must be positive"):
        correct_at_amplitude(problem, functional, -1.0, *linear)

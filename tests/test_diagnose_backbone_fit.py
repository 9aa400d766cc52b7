"""The Show stage's Gauss-Newton fit of an element's parameters to frequency-amplitude points.

The measured points come from the independent scipy shooting reference (``tests/reference.py``:
DOP853 at rtol 1e-12, Levenberg-Marquardt) with the first harmonic of each reference orbit taken
from a scipy ``solve_ivp`` resampling and numpy's FFT; the fit starts from a wrong ``k3`` and
must recover the reference model's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

import reference
from torchnnm.diagnose.backbone import backbone_curve, predicted_shift
from torchnnm.diagnose.backbone_fit import (
    BackboneFitConfig, BackboneFitOutcome, MeasuredPoint, ValidationVerdict, fit_backbone, fit_variables,
)
from torchnnm.elements import ELEMENT_TYPES
from torchnnm.examples import example_path
from torchnnm.integrators import make_integrator
from torchnnm.io.model_file import load_model
from torchnnm.model import StructuralModel

TRUE_K3 = 0.5  # the twodof example's cubic spring at DOF 1:1


def _reference_points(energies: list[float]) -> list[tuple[float, float]]:
    """``(first-harmonic amplitude of x1 [m], frequency [Hz])`` of the in-phase NNM at each energy."""
    model = reference.read_model(Path(example_path("twodof")))
    guess, period, points = np.array([0.3, 0.3, 0.0, 0.0]), 2 * np.pi, []
    for energy in energies:  # each orbit is the next one's guess (a coarse continuation in energy)
        orbit = reference.orbit_at_energy(model, guess, period, energy)
        times = orbit.period * np.arange(64) / 64
        solution = solve_ivp(lambda _t, z: model.rhs(z), (0.0, orbit.period), orbit.z0, method="DOP853",
                             rtol=1e-12, atol=1e-14, t_eval=times)
        points.append((float(2 * np.abs(np.fft.rfft(solution.y[0]))[1] / 64), orbit.freq_hz))
        guess, period = orbit.z0, orbit.period
    return points


@pytest.fixture(scope="module")
def measured() -> list[MeasuredPoint]:
    uses = ["estimation", "estimation", "validation", "estimation"]
    return [MeasuredPoint(a, f, use, f"{e} J") for (a, f), use, e in
            zip(_reference_points([0.2, 1.0, 3.0, 6.0]), uses, [0.2, 1.0, 3.0, 6.0])]


def _start_model(k3: float):  # noqa: ANN202
    model = load_model(example_path("twodof")).conservative_part()
    with torch.no_grad():
        model.get_parameter("nonlinearity.0.k3").fill_(k3)
    return model


def test_gauss_newton_recovers_the_reference_k3_from_the_frequency_amplitude_points(measured):
    model = _start_model(0.3)
    direction = np.array([1.0, 0.0])
    curve = backbone_curve(model, 1, direction, max(p.amplitude_m for p in measured))
    fit = fit_backbone(model, [0], measured, direction, (curve.amplitude, curve.orbits), phase_dof=curve.phase_dof,
                       integrator=make_integrator("fixed_dopri8"), config=BackboneFitConfig(orbit_tol=1e-10))
    assert fit.outcome is BackboneFitOutcome.CONVERGED, fit.message
    assert fit.validation is ValidationVerdict.BETTER
    assert fit.variables == ("cubic_spring.k3",)
    assert fit.values[0] == pytest.approx(TRUE_K3, rel=1e-6)
    assert fit.iterations <= 6
    # the validation point, not fitted, is predicted to the reference's accuracy
    validation = next(f for p, f in zip(fit.points, fit.freq_fitted_hz) if p.use == "validation")
    assert validation == pytest.approx(measured[2].freq_hz, rel=1e-8)
    assert fit.rms_hz("validation", fitted=False) > 1e3 * fit.rms_hz("validation", fitted=True)
    assert fit.std is not None and fit.std[0] < 1e-6 * TRUE_K3  # exact data: no scatter left
    assert model.get_parameter("nonlinearity.0.k3").item() == 0.3  # the caller's model is not changed


def test_too_few_points_on_the_backbone_is_an_outcome_not_a_fit(measured):
    model = _start_model(0.3)
    direction = np.array([1.0, 0.0])
    curve = backbone_curve(model, 1, direction, measured[0].amplitude_m)  # ends below the other points
    far = [p for p in measured if p.amplitude_m > 1.5 * curve.amplitude.max()]
    fit = fit_backbone(model, [0], far, direction, (curve.amplitude, curve.orbits), phase_dof=curve.phase_dof,
                       integrator=make_integrator("fixed_dopri8"))
    assert fit.outcome is BackboneFitOutcome.TOO_FEW_POINTS
    assert fit.values == fit.start and all(f is None for f in fit.freq_fitted_hz)


def test_members_of_a_group_share_their_parameters_and_the_smoothing_stays_fixed():
    base = load_model(example_path("twodof"))
    cubic, clearance = ELEMENT_TYPES["cubic_spring"], ELEMENT_TYPES["clearance_spring"]
    model = StructuralModel(base.mass, base.stiffness, [*base.elements, cubic(2, [1], 0.2),
                                                        clearance(2, [0, 1], 0.1, -0.5, 1e-3)])
    variables = fit_variables(model, [0, 1, 2])
    assert [v.name for v in variables] == ["cubic_spring.k3", "clearance_spring.gap", "clearance_spring.stiffness"]
    assert variables[0].entries == ((0, "k3", None), (1, "k3", None))



def test_the_predicted_first_order_shift_matches_the_reference_backbone_at_small_amplitude():
    """The Show stage draws the mode whose predicted shift at the measured amplitude is largest;
    the prediction is the first-order (describing-function) shift, checked against the reference
    backbone at an amplitude where the shift is 0.2 %: agreement to the second-order remainder."""
    model = load_model(example_path("twodof"))
    (amplitude, freq), = _reference_points([0.02])
    f0 = 1.0 / (2 * np.pi)  # the in-phase mode's linear frequency
    predicted = predicted_shift(model, list(model.elements), 1, np.array([1.0, 0.0]), amplitude)
    assert 1e-3 < predicted < 1e-2
    # first order: the relative remainder is of the order of the shift itself
    assert abs(predicted / (freq / f0 - 1.0) - 1.0) < 2.0 * predicted


@pytest.mark.parametrize("field, value", [("max_iterations", 0), ("halvings", -1), ("n_samples", 4),
                                          ("orbit_tol", 0.0), ("max_relative_step", -0.5)])
def test_bad_fit_options_name_the_option(field, value):
    with pytest.raises(ValueError, match=field):
        BackboneFitConfig(**{field: value})

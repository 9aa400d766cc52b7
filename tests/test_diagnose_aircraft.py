"""The seed's aircraft scenario (torchnnm.diagnose.aircraft_case): a linear model of the aircraft
against a campaign simulated from the aircraft with its four softening tank connections.

The diagnosis must name softening cubic stiffness at the tank connections, fit ``k3`` close to the
truth's -1e13 N/m^3, close the validation gap, and give a wing-torsion NNM backbone that matches
the truth's. References: the 348-DOF Craig-Bampton model's own eigenvalues (scipy), the hidden
truth, and the first-order harmonic-balance estimate of the backbone shift.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from torchnnm.diagnose import DiagnoseConfig, diagnose
from torchnnm.diagnose.aircraft_case import AircraftCaseConfig, draw_aircraft_case
from torchnnm.diagnose.backbone import backbone_curve
from torchnnm.diagnose.candidates import Location
from torchnnm.io.model_file import load_model

CONFIG = AircraftCaseConfig()


@pytest.fixture(scope="module")
def aircraft(tmp_path_factory):
    folder = tmp_path_factory.mktemp("aircraft")
    case = draw_aircraft_case(folder, CONFIG)
    config = DiagnoseConfig(band=case.band, locations=case.locations, max_iterations=3)
    report = diagnose(case.model_path, case.campaign_path, folder / "out", config, progress=False)
    return case, report, load_model(folder / "out" / "model_updated.toml")


def test_the_modal_models_keep_the_aircraft_modes_and_tank_springs(aircraft):
    case, _, _ = aircraft
    full = load_model(case.aircraft_path)
    assert full.n_dofs == 348 and len(full.elements) == 4
    expected = np.sqrt(scipy.linalg.eigh(full.stiffness.detach().numpy(), full.mass.detach().numpy(), eigvals_only=True,
                                         subset_by_index=[0, CONFIG.n_modes - 1])) / (2 * math.pi)
    nominal = load_model(case.model_path)
    assert nominal.n_dofs == CONFIG.n_modes and len(nominal.elements) == 0
    # the modal model's M = (Phi_s Phi_s')^-1 has cond 5.7e8 here: eigenvalues to ~1e-16 * cond
    np.testing.assert_allclose(nominal.linear_modes().freq_hz, expected, rtol=1e-6)
    np.testing.assert_allclose(case.truth.linear_modes().freq_hz, expected, rtol=1e-6)
    exported = {(full.dof_labels[e.dofs[0]], full.dof_labels[e.dofs[1]]) for e in full.elements}
    assert set(case.connections) == exported
    assert all(float(e.k3) == CONFIG.k3 for e in case.truth.elements)
    # the tank-loading symmetric wing torsion (27.8 Hz on this small mesh)
    assert 20.0 < expected[case.torsion_mode - 1] < 40.0
    assert case.band[0] < expected[case.torsion_mode - 1] < case.band[1]
    # The kept modes carry only part of each connection's static flexibility (the rest is local).
    assert all(0.05 < share < 1.0 for share in case.residual_flexibility)




def test_softening_cubic_stiffness_is_named_at_the_tank_connections(aircraft):
    case, report, updated = aircraft
    effect = report["effect"]
    assert effect["type"] == "cubic_stiffness"
    assert {tuple(pair) for pair in effect["connections"]} == set(case.connections)
    assert effect["parameters"]["k3"] == pytest.approx(CONFIG.k3, rel=0.05)
    assert len(updated.elements) == 4 and all(float(e.k3) == effect["parameters"]["k3"] for e in updated.elements)
    # 1 % measurement noise: the updated model is at the noise floor on runs it was not fitted to
    # (the nominal model's gap at the lowest level, nearly linear, is 0.015).
    assert report["validation"]["gap_before"] > 0.2
    assert report["validation"]["gap_after"] < 0.01


def test_updated_wing_torsion_backbone_matches_the_truth(aircraft):
    """Truth (four hidden springs) against the updated model, as functions of the first connection's
    first-harmonic deformation, up to the linear model's top-level peak deformation."""
    case, _, updated = aircraft
    mode = case.torsion_mode
    direction = Location(case.connections[0]).vector(updated)
    # Both continued past the top level (targets 1.5 x): the continuation steps grow along the
    # branch, and the truth's points inside the updated curve must still reach the top level.
    truth = backbone_curve(case.truth, mode, direction, 1.5 * CONFIG.peak_deformation)
    model = backbone_curve(updated, mode, direction, 1.5 * CONFIG.peak_deformation)
    f0 = float(case.truth.linear_modes().freq_hz[mode - 1])
    # The updated curve at the truth's points, interpolated in A^2 (the shift is ~ A^2 to first order).
    inside = truth.amplitude <= model.amplitude[-1]
    amplitude, truth_shift = truth.amplitude[inside], truth.freq_hz[inside] - f0
    model_shift = np.interp(amplitude**2, model.amplitude**2, model.freq_hz) - f0
    assert amplitude[-1] >= CONFIG.peak_deformation and truth_shift[-1] < -0.01 * f0  # a softening beyond 1 %
    np.testing.assert_allclose(model_shift, truth_shift, rtol=0.05, atol=1e-5 * f0)
    # Independent check of the truth's curve: first-order harmonic balance with the four springs,
    # w^2 = w0^2 + 3/4 k3 sum_e (b_e' phi)^4 a^2, a = A / (b_1' phi). The neglected terms are second
    # order (test_diagnose.py), so the relative error of the shift is c x the relative shift; here
    # c = 4.1-4.2 for shifts of 0.09-0.45 % (constant, as the expansion says; 2.3-2.9 on the chain:
    # modes 20 and 22, within 2 %, couple more strongly), tolerance 6 x, up to a 1 % shift.
    shapes = case.truth.linear_modes().shapes[:, mode - 1]
    couplings = np.array([float(e.localisation.numpy() @ shapes) for e in case.truth.elements])
    w0 = 2 * math.pi * f0
    estimate = np.sqrt(w0**2 + 0.75 * CONFIG.k3 * np.sum(couplings**4) * (amplitude / couplings[0]) ** 2) / (2 * math.pi)
    relative = (estimate - f0) / f0
    moderate = relative > -0.01
    assert moderate.sum() >= 5
    np.testing.assert_allclose(truth_shift[moderate], (estimate - f0)[moderate],
                               rtol=float(6 * np.abs(relative[moderate]).max()))

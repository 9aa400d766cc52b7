"""The seed's aircraft scenario as an independent hidden-effect case (benchmarks/aircraft_hidden_effect.py).

A 30-mode linear modal model of the aircraft is diagnosed against a campaign made by the case's own
DOP853 integration of the 40 lowest modes of the 348-DOF Craig-Bampton model, with a softening
cubic-with-quintic law in each of the four tip-tank attachments. The candidate locations come from
the sensor geometry (44: sensor pairs within 1 m, congruent groups, every sensor to ground), not
from the truth. References: scipy's eigenvalues of the 348-DOF model, the closed-form modal
receptance, the equivalent-cubic bounds of the truth's law, and first-order harmonic balance.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import aircraft_hidden_effect as ah  # noqa: E402

from torchnnm.diagnose import DiagnoseConfig, diagnose  # noqa: E402
from torchnnm.diagnose.backbone import backbone_curve  # noqa: E402
from torchnnm.diagnose.candidates import Location  # noqa: E402
from torchnnm.io.model_file import load_model  # noqa: E402

CONFIG = ah.AircraftCaseConfig()


@pytest.fixture(scope="module")
def aircraft(tmp_path_factory):
    folder = tmp_path_factory.mktemp("aircraft")
    case = ah.build_case(folder / "case", CONFIG)
    config = DiagnoseConfig(band=case.band, locations=case.locations, max_iterations=3)
    report = diagnose(case.model_path, case.campaign_path, folder / "out", config, progress=False)
    return case, report, load_model(folder / "out" / "model_updated.toml")


def _truth_record(case: ah.AircraftCase) -> dict:
    return json.loads((case.folder / "truth.json").read_text())


def test_the_nominal_model_is_a_truncation_of_the_aircraft(aircraft):
    case, _, _ = aircraft
    full = load_model(case.aircraft_path)
    assert full.n_dofs == 348 and len(full.elements) == 4
    expected = np.sqrt(scipy.linalg.eigh(full.stiffness.detach().numpy(), full.mass.detach().numpy(), eigvals_only=True,
                                         subset_by_index=[0, CONFIG.truth_modes - 1])) / (2 * math.pi)
    np.testing.assert_allclose(case.frequencies, expected, rtol=1e-9)
    nominal = load_model(case.model_path)
    assert nominal.n_dofs == CONFIG.n_modes < CONFIG.truth_modes and not nominal.elements
    # M = (P P')^-1 has cond ~5e8 here: eigenvalues to ~1e-16 * cond
    np.testing.assert_allclose(nominal.linear_modes().freq_hz, expected[: CONFIG.n_modes], rtol=1e-6)
    exported = {(full.dof_labels[e.dofs[0]], full.dof_labels[e.dofs[1]]) for e in full.elements}
    assert set(case.connections) == exported
    # the tank-loading symmetric wing torsion (27.3 Hz on this small mesh) inside the sweep
    assert 20.0 < expected[case.torsion_mode - 1] < 40.0
    assert case.band[0] < expected[case.torsion_mode - 1] < case.band[1]
    # the truth's extra modes cover the third harmonic of the sweep (3:1 internal resonances the
    # nominal model cannot show)
    assert expected[CONFIG.n_modes - 1] < 3 * case.band[1] < expected[-1]


def test_the_truth_integrator_matches_the_closed_form_linear_response(aircraft):
    case, _, _ = aircraft
    linear = dataclasses.replace(case.truth, law=None)
    f0, f1 = case.band[0] + 0.5, case.band[1] - 0.5
    sweep = ah.he.SweptSine(case.levels[0], f0, f1, duration=(f1 - f0) / CONFIG.sweep_rate, tail=CONFIG.tail)
    times = np.arange(int(round(sweep.length * CONFIG.sample_rate))) / CONFIG.sample_rate
    closed_form = linear.linear_response(sweep(times), CONFIG.sample_rate)
    q, _ = linear.simulate(sweep, times, np.abs(closed_form).max(axis=1) + 1e-30)
    d_closed, d_simulated = linear.couplings @ closed_form, linear.couplings @ q
    assert np.abs(d_simulated - d_closed).max() < 1e-5 * np.abs(d_closed).max()


def test_the_candidates_come_from_the_sensor_geometry_and_include_wrong_ones(aircraft):
    case, _, _ = aircraft
    pairs = [loc for loc in case.locations if len(loc) == 2 and isinstance(loc[0], str)]
    groups = [loc for loc in case.locations if not isinstance(loc[0], str)]
    grounds = [loc for loc in case.locations if len(loc) == 1]
    assert len(grounds) == CONFIG.n_modes
    assert set(case.connections) <= set(pairs) and len(pairs) > 2 * len(case.connections)
    assert any(set(group) == set(case.connections) for group in groups)


def test_softening_cubic_stiffness_is_named_at_the_four_attachments(aircraft):
    case, report, updated = aircraft
    effect = report["effect"]
    assert effect["type"] == "cubic_stiffness"
    assert {tuple(pair) for pair in effect["connections"]} == set(case.connections)
    # The law k3 d^3 + k5 d^5 has the first harmonic of a cubic k3 + 5/6 k5 a^2 at amplitude a, so a
    # cubic fitted to it lies between k3 (a -> 0) and that value at the largest deformation of the
    # data; 3 % more for the nominal model's truncation (modes 31-40 missing).
    largest = max(run["max_attachment_deformation_m"] for run in _truth_record(case)["runs"])
    bounds = sorted((CONFIG.k3, CONFIG.k3 + 5 / 6 * CONFIG.k5 * largest**2))
    k3 = effect["parameters"]["k3"]
    assert bounds[0] - 0.03 * abs(CONFIG.k3) <= k3 <= bounds[1] + 0.03 * abs(CONFIG.k3)
    assert len(updated.elements) == 4 and all(float(e.k3) == k3 for e in updated.elements)
    # The goal: the validation gap at least halved.
    assert report["validation"]["gap_before"] > 0.2
    assert report["validation"]["gap_after"] <= 0.5 * report["validation"]["gap_before"]


def test_updated_wing_torsion_backbone_matches_the_truth_law_on_the_nominal_modes(aircraft):
    """The backbone of the nominal model with the truth's springs (cubic with quintic) against the
    updated model's, as functions of the first attachment's first-harmonic deformation, continued to
    1.5 x the top level's. Diagnose adds laws, not modes, so that is what it can reach; what the
    40-mode truth adds (its modes 31-40) is in notes/issue-14.md."""
    case, _, updated = aircraft
    mode = case.torsion_mode
    amplitude_max = 1.5 * CONFIG.peak_deformation
    truth = backbone_curve(case.reference, mode, Location(case.connections[0]).vector(case.reference), amplitude_max)
    model = backbone_curve(updated, mode, Location(case.connections[0]).vector(updated), amplitude_max)
    f0 = float(case.frequencies[mode - 1])
    inside = truth.amplitude <= model.amplitude[-1]
    amplitude, truth_shift = truth.amplitude[inside], truth.freq_hz[inside] - f0
    model_shift = np.interp(amplitude**2, model.amplitude**2, model.freq_hz) - f0
    assert amplitude[-1] >= CONFIG.peak_deformation and truth_shift[-1] < -0.01 * f0  # a softening beyond 1 %
    # The fitted k3 is within the k3 test's bounds (the equivalent cubic's spread over the data,
    # plus 3 %), and a cubic cannot follow the quintic part: the shifts differ by up to both spreads
    # (5/6 k5 A^2 / k3 at the amplitude A) plus 3 %.
    largest = max(run["max_attachment_deformation_m"] for run in _truth_record(case)["runs"])
    spread = 5 / 6 * CONFIG.quintic_share * (np.append(amplitude, largest) / CONFIG.peak_deformation) ** 2
    tolerance = 0.03 + spread[-1] + spread[:-1]
    assert np.all(np.abs(model_shift - truth_shift) <= tolerance * np.abs(truth_shift) + 1e-5 * f0)
    # Independent check of the truth's curve: first-order harmonic balance with the four springs,
    # w^2 = w0^2 + 3/4 k3 S4 a^2 + 5/8 k5 S6 a^4, a = A / c_1 the modal amplitude, S_p = sum_e c_e^p.
    # The neglected terms are second order in the shift (c x the relative shift, c ~ 4), tolerance
    # 6 x, up to a 1 % shift.
    couplings = case.truth.couplings[:, mode - 1]
    a = amplitude / abs(couplings[0])
    w0 = 2 * math.pi * f0
    estimate = np.sqrt(w0**2 + 0.75 * CONFIG.k3 * np.sum(couplings**4) * a**2
                       + 0.625 * CONFIG.k5 * np.sum(couplings**6) * a**4) / (2 * math.pi)
    relative = (estimate - f0) / f0
    moderate = relative > -0.01
    assert moderate.sum() >= 5
    np.testing.assert_allclose(truth_shift[moderate], (estimate - f0)[moderate],
                               rtol=float(6 * np.abs(relative[moderate]).max()))

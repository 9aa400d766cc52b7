"""Model-discrepancy workflow on hidden-effect cases (torchnnm.diagnose).

A seeded generator hides one effect in a truth model, simulates a noisy campaign and hands only
the nominal model and the campaign to ``diagnose``; the tests check the named type and location
against the hidden truth, the fitted parameter against the true one, and the gap on validation
runs. The many-seed confusion-matrix study is marked slow (benchmarks/diagnose_study.py prints it).
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import scipy.linalg
import torch

from torchnnm.diagnose import EFFECT_TYPES, DiagnoseConfig, candidate_specs, diagnose
from torchnnm.diagnose.command import add_parser, parse_location, run
from torchnnm.diagnose.fit import _evaluate
from torchnnm.diagnose.measurements import band_limit, prepare_runs, split_uses
from torchnnm.diagnose.simulate import SimulationConfig, simulate_runs, weighted_residuals, with_elements
from torchnnm.diagnose.candidates import Location, build_elements
from torchnnm.diagnose.synthetic import LABELS, MASSES, SPRINGS, draw_case, stiffness_matrix
from torchnnm.elements import ELEMENT_TYPES, CubicSpring, register_element
from torchnnm.io.campaign import read_campaign
from torchnnm.io.model_file import load_model
from torchnnm.model import StructuralModel

REPORT_KEYS = {"discrepancies", "effect", "candidates", "gap_before", "gap_after", "gap_metric", "validation"}


def _check_effect(report: dict, truth) -> None:
    assert report["effect"]["type"] == truth.type
    assert sorted(report["effect"]["dofs"]) == sorted(truth.dofs)


@pytest.fixture(scope="module")
def negative_control(tmp_path_factory):
    """Noise only, run through the command-line hook."""
    folder = tmp_path_factory.mktemp("none")
    case = draw_case(folder, 11, effect="none")
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["diagnose", str(case.model_path), str(case.campaign_path), "--out",
                              str(folder / "out"), "--quiet"])
    assert run(args) == 0
    return case, json.loads((folder / "out" / "report.json").read_text()), folder / "out"


def test_negative_control_answers_none_and_leaves_the_model_alone(negative_control):
    case, report, out = negative_control
    assert REPORT_KEYS <= set(report)
    assert report["effect"]["type"] == "none" and report["effect"]["parameters"] == {}
    nominal, updated = load_model(case.model_path), load_model(out / "model_updated.toml")
    assert len(updated.elements) == 0
    assert torch.allclose(updated.stiffness, nominal.stiffness, rtol=0, atol=0)
    assert torch.allclose(updated.damping, nominal.damping, rtol=1e-12, atol=1e-12)
    assert report["gap_after"] == report["gap_before"]
    # Noise of 1 % of each channel's RMS: the nominal model is already at the noise floor.
    assert 0.005 < report["gap_before"] < 0.02
    assert not any(d["significant"] for d in report["discrepancies"])
    assert (out / "report.md").is_file() and all((out / f).is_file() for f in report["figures"])
    assert report["backbone"]["status"] == "skipped" and "none" in report["backbone"]["note"]
    assert "backbone.png" not in report["figures"]


def _diagnosed(folder, effect, seed, linear_error):
    case = draw_case(folder, seed, effect=effect, linear_error=linear_error)
    return case, diagnose(case.model_path, case.campaign_path, folder / "out", progress=False), folder / "out"


@pytest.fixture(scope="module")
def hidden_cubic(tmp_path_factory):
    """Hidden hardening cubic spring at 2:1-3:1 (seed 1), nominal model with 2 % spring errors."""
    return _diagnosed(tmp_path_factory.mktemp("cubic"), "cubic_stiffness", 1, 0.02)


@pytest.fixture(scope="module")
def hidden_clearance(tmp_path_factory):
    """Hidden softening clearance to ground at 4:1 (seed 2)."""
    return _diagnosed(tmp_path_factory.mktemp("clearance"), "clearance", 2, 0.0)


@pytest.mark.parametrize("diagnosis, key", [
    ("hidden_cubic", "k3"),
    pytest.param("hidden_clearance", "stiffness", marks=pytest.mark.slow),
])
def test_hidden_effect_is_named_fitted_and_closes_the_validation_gap(request, diagnosis, key):
    case, report, out = request.getfixturevalue(diagnosis)
    _check_effect(report, case.truth)
    fitted = report["effect"]["parameters"][key]
    assert fitted == pytest.approx(case.truth.parameters[key], rel=0.05)
    assert report["effect"]["uncertainty"][key] < 0.05 * abs(fitted)
    assert report["validation"]["gap_after"] < 0.3 * report["validation"]["gap_before"]
    assert any(d["kind"] == "amplitude_dependent" and d["significant"] for d in report["discrepancies"])
    updated = load_model(out / "model_updated.toml")
    assert [e.type_name for e in updated.elements] == [report["effect"]["element_type"]]
    assert report["effect"]["type"] in EFFECT_TYPES


def test_backbone_of_the_updated_model_follows_single_mode_harmonic_balance(hidden_cubic):
    """The updated model's backbone against the first-order single-mode harmonic-balance estimate.

    With ``x = a phi cos(w t)`` (``phi`` mass-normalised) the cubic force projected on the mode gives
    ``w^2 = w0^2 + 3/4 k3 phi_c^4 a^2 = w0^2 + 3/4 k3 phi_c^2 A^2`` with ``A = phi_c a`` the
    first-harmonic amplitude of the connection deformation. It is the first term of an expansion in
    ``eps = 3/4 k3 phi_c^2 A^2 / w0^2`` (about twice the relative frequency shift); the other modes
    and the third harmonic, which the cubic force drives, enter at ``O(eps^2)``, so the relative error
    of the estimated shift is ``O(eps)``: the tolerance is 3 x the estimated relative shift (measured
    on this chain: 2.3-2.9 x, the same factor from a 0.1 % to a 10 % shift, so the error does fall
    linearly with the shift). At small amplitude the backbone must be the linear mode (eigvalsh).
    """
    _, report, out = hidden_cubic
    backbone = report["backbone"]
    assert backbone["status"] == "computed" and backbone["dofs"] == ["2:1", "3:1"] and backbone["mode"] == 2
    assert (out / "backbone.png").is_file() and "backbone.png" in report["figures"]
    assert "![backbone.png](backbone.png)" in (out / "report.md").read_text()
    updated = load_model(out / "model_updated.toml")
    k3 = float(updated.elements[0].k3)
    eigenvalues, shapes = scipy.linalg.eigh(updated.stiffness.numpy(), updated.mass.numpy())
    w0 = math.sqrt(eigenvalues[1])
    phi_c = shapes[1, 1] - shapes[2, 1]
    curve = backbone["updated"]
    amplitude, freq = np.array(curve["amplitude_m"]), 2 * math.pi * np.array(curve["freq_hz"])
    estimate = np.sqrt(w0**2 + 0.75 * k3 * phi_c**2 * amplitude**2)
    assert freq[0] == pytest.approx(w0, rel=1e-4)
    assert freq[0] - w0 == pytest.approx(estimate[0] - w0, rel=0.01)
    largest = max(p["amplitude_m"] for p in backbone["measured"])
    assert amplitude[-1] >= largest  # continued past the largest measured level
    at_largest = np.interp(largest, amplitude, freq)
    estimated = math.sqrt(w0**2 + 0.75 * k3 * phi_c**2 * largest**2)
    assert 0.03 < (estimated - w0) / w0  # a real shift, not the linear end
    assert at_largest - w0 == pytest.approx(estimated - w0, rel=3 * (estimated - w0) / w0)
    # The nominal model is linear: its backbone is its linear frequency, flat.
    nominal = load_model(report["model"])
    f_nominal = math.sqrt(scipy.linalg.eigh(nominal.stiffness.numpy(), nominal.mass.numpy())[0][1]) / (2 * math.pi)
    assert backbone["nominal"]["kind"] == "linear"
    assert backbone["nominal"]["freq_hz"] == pytest.approx([f_nominal] * 2, rel=1e-12)
    # The measured points are the Find stage's identified frequencies of mode 2, one per level.
    found = [d["freq_measured_hz"] for d in report["discrepancies"] if d["mode"] == 2]
    assert [p["freq_hz"] for p in backbone["measured"]] == found and len(found) == 5


def test_forward_difference_jacobian_matches_autograd_gradient(tmp_path):
    """J' r from the fit's forward differences against reverse-mode autograd of 0.5 ||r||^2."""
    case = draw_case(tmp_path, 3, effect="none", noise=0.0)
    model = load_model(case.model_path)
    runs, _, _ = prepare_runs(model, read_campaign(case.campaign_path, dof_labels=model.dof_labels), (1.0, 15.0))
    runs = runs[-1:]
    config = SimulationConfig((1.0, 15.0))
    factory = lambda p: [_cubic(model, p[0])]
    residual, jacobian = _evaluate(model, factory, np.array([3.0e5]), runs, config, True)
    k3 = torch.tensor(3.0e5, dtype=torch.float64, requires_grad=True)
    simulated = simulate_runs(with_elements(model, factory([k3])), runs, config)
    cost = 0.5 * weighted_residuals(simulated, runs, config).pow(2).sum()
    (gradient,) = torch.autograd.grad(cost, k3)
    assert float(jacobian[:, 0] @ residual) == pytest.approx(float(gradient), rel=1e-4)


def _cubic(model, k3):
    element = CubicSpring(model.n_dofs, [1, 2], 1.0)
    element.k3 = k3
    return element


def test_band_limited_integration_of_a_sine_is_exact():
    fs, n = 50.0, 500
    t = np.arange(n) / fs
    omega = 2 * math.pi * 3.0  # whole periods in the record
    accel = -omega**2 * np.sin(omega * t)
    assert np.allclose(band_limit(accel, fs, (1.0, 10.0), -2), np.sin(omega * t), atol=1e-12)
    assert np.allclose(band_limit(np.sin(omega * t), fs, (1.0, 10.0), 1), omega * np.cos(omega * t), atol=1e-9)


def test_a_newly_registered_element_type_becomes_a_candidate():
    class QuinticSpring(CubicSpring):
        type_name = "quintic_spring_test"
        diagnose_candidate = {"effect": "quintic_stiffness", "element_type": "quintic_spring_test",
                              "amplitude": "k3", "attributes": {"k3": "k3"}}

        def law(self, d, d_dot):
            return self.k3 * d**5

    register_element(QuinticSpring)
    try:
        assert "quintic_stiffness" in [spec.effect for spec in candidate_specs()]
    finally:
        del ELEMENT_TYPES["quintic_spring_test"]
    assert "quintic_stiffness" not in [spec.effect for spec in candidate_specs()]
    assert {spec.effect for spec in candidate_specs()} == set(EFFECT_TYPES[:5])


def test_split_and_bad_input_give_clear_errors(tmp_path, negative_control):
    case, _, _ = negative_control
    campaign = read_campaign(case.campaign_path)
    uses, why = split_uses(campaign)
    assert uses == ["estimation", "validation", "estimation", "validation", "estimation"] and "use keys" in why
    text = case.campaign_path.read_text().replace('use = "validation"', "", 1)
    broken = case.campaign_path.parent / "broken.toml"
    broken.write_text(text)
    with pytest.raises(ValueError, match="every \\[\\[run\\]\\] or none gives 'use'"):
        diagnose(case.model_path, broken, tmp_path / "out", progress=False)
    with pytest.raises(ValueError, match="min_improvement"):
        DiagnoseConfig(min_improvement=-1.0)
    with pytest.raises(ValueError, match="band"):
        DiagnoseConfig(band=(5.0, 1.0))
    with pytest.raises(ValueError, match="one or two DOF labels"):
        DiagnoseConfig(locations=(("1:1", "2:1", "3:1"),))
    with pytest.raises(ValueError, match="each connection once"):
        DiagnoseConfig(locations=((("1:1", "2:1"), ("1:1", "2:1")),))


def test_a_group_location_shares_one_parameter_over_its_connections():
    """A group of two connections builds one element per connection, all holding the same parameter."""
    group = Location.parse([("1:1", "2:1"), ("3:1", "4:1")])
    assert [m.labels for m in group.members] == [("1:1", "2:1"), ("3:1", "4:1")] and group.name == "1:1-2:1+3:1-4:1"
    assert Location.parse(("2:1",)).members == (Location(("2:1",)),)
    assert Location.parse(parse_location("1:1,2:1; 3:1,4:1")) == group
    assert parse_location("4:1") == ("4:1",)
    model = StructuralModel(np.diag(MASSES), stiffness_matrix(SPRINGS), dof_labels=LABELS)
    spec = next(s for s in candidate_specs() if s.effect == "cubic_stiffness")
    k3 = torch.tensor(2.0e5, dtype=torch.float64)
    elements = build_elements(model, spec, group, {"k3": k3}, {})
    assert [e.dofs for e in elements] == [(0, 1), (2, 3)] and all(e.k3 is k3 for e in elements)


@pytest.mark.slow
def test_confusion_matrix_over_many_seeds(tmp_path):
    """Every hidden type, several seeds each, half of them with 2 % linear errors in the nominal model."""
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "diagnose_study.py"
    spec = importlib.util.spec_from_file_location("diagnose_study", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    study = module.run_study(tmp_path, seeds_per_type=3)
    assert study["type_rate"] >= 0.85
    assert study["location_rate"] >= 0.85
    assert study["validation_shrink_rate"] >= 0.85
    assert study["median_parameter_error"] < 0.05
    # the negative controls: noise only answers none; with the nominal model's linear errors, never
    # a nonlinear effect
    controls = [c for c in study["cases"] if c["type"] == "none"]
    assert all(c["named"] == "none" for c in controls if not c["linear_error"])
    assert all(c["named"] in ("none", "linear_stiffness_error", "linear_damping_error") for c in controls)

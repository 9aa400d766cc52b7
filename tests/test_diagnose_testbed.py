"""The independent hidden-effect test bed (benchmarks/hidden_effects.py) and diagnose on a fast subset.

The generator is checked against truths of its own (closed-form FRF, energy balance, the sign of a
backbone shift, dissipation of the Jenkins element); its files are read back through torchnnm's
reader; then diagnose must meet the issue's goals on short campaigns: a hidden hardening
cubic-with-quintic spring (right type, right connection, validation gap at least halved), a
campaign with nothing hidden (``none``), a stepped-sine softening cubic, and two campaigns whose
nominal model has 2 % random errors on every spring: nothing hidden (``none``: the errors are
spread out) and a Bouc-Wen / Jenkins friction joint (``friction`` at its connection).
"""
from __future__ import annotations

import ast
import dataclasses
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import hidden_effects as he  # noqa: E402

GENERATOR = Path(he.__file__)


SWEEP_SECONDS = 10.0
TAIL_SECONDS = 2.0
# Three levels keep diagnose short: estimation at 0.5 and 10 N, validation at 5 N.
FAST_LEVELS = (0.5, 5.0, 10.0)


def _short(structure: str, effect: str, seed: int, **changes) -> he.CaseSpec:
    return dataclasses.replace(he.draw_spec(structure, effect, seed), **{"sweep_seconds": SWEEP_SECONDS, "fs": 400.0,
                                                                          **changes})


@dataclasses.dataclass(frozen=True)
class Harmonic:
    """``F cos(w t)`` with the generator's force interface (``at`` for one time, call for arrays)."""

    amplitude: float
    omega: float

    def at(self, t: float) -> float:
        return self.amplitude * float(np.cos(self.omega * t))

    def __call__(self, t):  # noqa: ANN001, ANN204
        return self.amplitude * np.cos(self.omega * np.asarray(t, dtype=float))


@pytest.fixture(scope="module")
def testbed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("testbed")
    plain = {"n_unmeasured": 0, "linear_errors": 0.0, "noise": "white", "kind": "swept", "levels": FAST_LEVELS}
    cubic = _short("chain", "cubic_stiffness", 0, **plain)
    assert cubic.variant == "hardening_quintic"
    none = _short("chain", "none", 0, **plain)
    # An asymmetric joint whose law (k2 d^2 + k3 d^3 + k4 d^4) is not the library's polynomial.
    quadratic = _short("chain", "quadratic_stiffness", 0, variant="quartic", **plain)
    stepped = _short("grid", "none", 3)  # stepped sine, 3 DOFs without a sensor
    # Stepped sine at 5 levels, 3 DOFs without a sensor, a pure softening cubic (its k3 is comparable).
    stepped_cubic = he.draw_spec("chain", "cubic_stiffness", 3)
    assert stepped_cubic.kind == "stepped" and stepped_cubic.n_unmeasured > 0
    # Three grid DOFs without a sensor and filtered noise (seed 2's pattern): the equation error,
    # biased by the expansion at the unmeasured DOFs, placed this cubic at a connection touching one.
    unmeasured_cubic = _short("grid", "cubic_stiffness", 2, levels=FAST_LEVELS)
    assert unmeasured_cubic.n_unmeasured == 3
    # 2 % random errors on every spring of the nominal model and filtered noise (seed 1's pattern).
    with_errors = {"levels": FAST_LEVELS}
    none_errors = _short("chain", "none", 1, **with_errors)
    jenkins = _short("chain", "friction", 1, **with_errors)
    assert none_errors.linear_errors == jenkins.linear_errors == 0.02
    # Seed 4's pattern: three sweeps and two stepped-sine FRF levels, 2 % errors; one mode's damping
    # is 41 % higher than the model's (level-independent, named from the calibration).
    mixed_damping = _short("chain", "linear_damping_error", 4)
    assert mixed_damping.kind == "mixed"
    return {"mixed_linear_damping": he.generate(mixed_damping, out), "cubic": he.generate(cubic, out), "none": he.generate(none, out), "quadratic": he.generate(quadratic, out),
            "unmeasured_cubic": he.generate(unmeasured_cubic, out), "stepped": he.generate(stepped, out),
            "stepped_cubic": he.generate(stepped_cubic, out), "none_linear_errors": he.generate(none_errors, out),
            "jenkins_linear_errors": he.generate(jenkins, out)}


def test_generator_shares_no_code_with_torchnnm() -> None:
    tree = ast.parse(GENERATOR.read_text())
    imported = [alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names]
    imported += [node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]
    assert not [name for name in imported if name.split(".")[0] == "torchnnm"]


def test_linear_integration_matches_closed_form_frf() -> None:
    # Started on the closed-form steady state (K - w^2 M + i w C)^-1 F, the integrated motion must stay on it.
    system = he.build_case(he.draw_spec("chain", "none", 0)).system
    for f_hz in (14.0, 25.7, 33.0):
        omega = 2 * np.pi * f_hz
        phasor = system.receptance(omega)[:, system.excitation] * 2.0
        times = np.linspace(0.0, 0.4, 161)
        initial = np.concatenate([phasor.real, (1j * omega * phasor).real])
        sim = he.simulate(system, Harmonic(2.0, omega), times, scale_x=np.abs(phasor),
                          scale_v=omega * np.abs(phasor), initial=initial)
        expected = (phasor[:, None] * np.exp(1j * omega * times)[None]).real
        assert np.max(np.abs(sim.displacement - expected)) < 1e-6 * np.max(np.abs(phasor))
        assert np.max(np.abs(sim.acceleration + omega**2 * expected)) < 1e-6 * omega**2 * np.max(np.abs(phasor))


def test_harmonic_balance_is_linear_at_low_level_and_backbones_bend_the_right_way() -> None:
    for seed, sign in ((0, 1.0), (1, -1.0)):  # hardening, softening (both with a quintic term)
        case = he.build_case(he.draw_spec("chain", "cubic_stiffness", seed))
        f0 = case.truth["sizing"]["target_mode_hz"]
        zeta = case.truth["sizing"]["target_zeta"]
        grid = np.linspace(f0 * (1 - 12 * zeta), f0 * (1 + 12 * zeta), 121)
        b = case.system.b
        low = he.harmonic_balance(case.system, 1e-3, grid)
        closed = np.array([b @ case.system.receptance(2 * np.pi * f)[:, case.system.excitation] * 1e-3 for f in grid])
        assert np.max(np.abs(b @ low.first_harmonic - closed)) < 1e-6 * np.max(np.abs(closed))
        high = he.harmonic_balance(case.system, case.structure.levels[-1], grid)
        assert high.converged.all()
        shift = grid[np.argmax(np.abs(b @ high.first_harmonic))] - grid[np.argmax(np.abs(closed))]
        assert sign * shift > grid[1] - grid[0]


def test_energy_balance_and_jenkins_element_dissipates() -> None:
    for effect in ("cubic_stiffness", "friction"):
        case = he.build_case(_short("chain", effect, 0, sweep_seconds=6.0))
        sweep = case.sweeps[-1]
        times = np.arange(int(sweep.length * 400)) / 400.0
        sim = he.simulate(case.system, sweep, times)
        energy = sim.energy
        assert abs(energy["residual_rel"]) < 1e-5
        law = case.system.law
        if effect == "friction":
            dissipated = energy["W_element"] - energy["U_element_end"]
            assert dissipated > 1e-3 * energy["W_in"]
        else:
            d = float(case.system.b @ sim.displacement[:, -1])
            potential = law.k3 * d**4 / 4 + law.k5 * d**6 / 6
            assert abs(energy["W_element"] - potential) < 1e-5 * energy["W_in"]


def test_campaign_reads_back_through_torchnnm(testbed: dict[str, Path]) -> None:
    from torchnnm.io.campaign import read_campaign
    from torchnnm.io.model_file import load_model

    for name, kind in (("cubic", "swept_sine"), ("stepped", "stepped_sine")):
        folder = testbed[name]
        truth = json.loads((folder / "truth.json").read_text())
        model = load_model(folder / "nominal.toml")
        campaign = read_campaign(folder / "campaign.toml", dof_labels=model.dof_labels)
        measured = [label for label in model.dof_labels if label not in truth["unmeasured_dofs"]]
        assert [run.use for run in campaign.runs] == ["estimation" if k % 2 == 0 else "validation"
                                                      for k in range(len(campaign.runs))]
        assert len(campaign.runs) == len(truth["spec"]["levels"] or he.STRUCTURES["grid"].levels)
        assert {run.kind for run in campaign.runs} == {kind}
        for run in campaign.runs:
            if kind == "swept_sine":
                assert run.data.sample_rate == 400.0
                assert run.data.data.shape == (1 + len(measured), int((SWEEP_SECONDS + TAIL_SECONDS) * 400))
                assert [str(c) for c in run.data.channels] == [f"force@{truth['excitation_dof']}"] + [
                    f"acceleration@{label}" for label in measured]
            else:
                assert run.force_amplitude > 0
                assert [frf.response.label for frf in run.data] == measured
                assert all(frf.reference.label == truth["excitation_dof"] for frf in run.data)
        assert len(measured) == model.n_dofs - len(truth["unmeasured_dofs"])


@pytest.mark.parametrize("name", ["cubic", "none", "quadratic", "stepped_cubic", "none_linear_errors",
                                  "jenkins_linear_errors", "mixed_linear_damping",
                                  pytest.param("unmeasured_cubic", marks=pytest.mark.slow)])
def test_diagnose_meets_the_goals_on_the_testbed(testbed: dict[str, Path], tmp_path: Path, name: str) -> None:
    from torchnnm.diagnose import diagnose

    source = testbed[name]
    truth = json.loads((source / "truth.json").read_text())
    case = tmp_path / "campaign"
    case.mkdir()
    for item in source.iterdir():
        if item.name != "truth.json":
            shutil.copy2(item, case / item.name)
    report = diagnose(case / "nominal.toml", case / "campaign.toml", tmp_path / "out", progress=False)
    assert report["effect"]["type"] == truth["type"]
    if truth["type"] == "linear_damping_error":
        assert report["effect"]["mode"] == truth["mode"]
    if truth["type"] != "none":
        assert set(report["effect"]["dofs"]) == set(truth["dofs"])
        assert report["gap_after"] < 0.5 * report["gap_before"]  # the practice README's rule
        if name != "quadratic":
            # The goal's validation halving; the quadratic case's validation level (5 N) is within 2.5x
            # its noise floor, and its quartic term is not in the library's polynomial (notes/issue-14.md).
            assert report["validation"]["gap_after"] <= 0.5 * report["validation"]["gap_before"]
    for key, value in truth.get("comparable", {}).items():
        if key in report["effect"]["parameters"]:
            estimate, sigma = report["effect"]["parameters"][key], report["effect"]["uncertainty"][key]
            assert abs(estimate - value) <= 2.0 * sigma + 0.05 * abs(value)
    # The second-harmonic test is made, screened out, or the report says why not.
    from torchnnm.diagnose.even_term import EvenTermSkipped

    expected = {"none": EvenTermSkipped.NO_CONNECTION_EFFECT, "none_linear_errors": EvenTermSkipped.NO_CONNECTION_EFFECT,
                "mixed_linear_damping": EvenTermSkipped.NO_CONNECTION_EFFECT,
                "stepped_cubic": EvenTermSkipped.NO_TIME_HISTORY}.get(name)
    if expected is not None:
        assert report["even_term_test"] == expected.as_dict()
    elif name == "quadratic":
        assert report["even_term_test"]["status"] == "made"
        assert report["even_term_test"]["significant"]
    elif name == "cubic":  # a symmetric law: no second harmonic for k2 to fit, the screen spares the fits
        assert report["even_term_test"]["status"] == "screened"
        assert report["even_term_test"]["t_linearised"] < report["even_term_test"]["screen_threshold_t"] or \
            report["even_term_test"]["explained_share_linearised"] < report["even_term_test"]["screen_threshold_explained"]
    # First-harmonic FRFs cannot separate a cubic from an even term: the report says so, and only there.
    twins = [(t["type"], set(t["dofs"])) for t in report["not_separated"]]
    assert twins == ([("quadratic_stiffness", set(truth["dofs"]))] if name == "stepped_cubic" else [])
    if name == "stepped_cubic":
        _check_stepped_sine_find_table(report, truth)


def _check_stepped_sine_find_table(report: dict, truth: dict) -> None:
    """Stepped-sine runs get the Find table: per mode and force level, frequency and damping of the
    measured FRFs against the model's. The generator's first-order prediction of the target mode's
    frequency shift at the top level is the reference (sign, and size within a factor 2); after the
    update, the model's frequency is at least twice as close to the measured one at every level
    where the nominal's shift was significant."""
    sizing = truth["sizing"]
    rows = [d for d in report["frf_discrepancies"] if d["mode"] == sizing["target_mode"]]
    assert len(rows) == len({d["run"] for d in report["runs"]}) and rows[0]["kind"] == "amplitude_dependent"
    assert [d["force_amplitude_n"] for d in rows] == sorted(d["force_amplitude_n"] for d in rows)
    predicted, top = sizing["predicted_frequency_shift_top"], rows[-1]["freq_shift_rel"]
    assert np.sign(top) == np.sign(predicted) and 0.5 <= top / predicted <= 2.0
    band = next(b for b in report["frf_bands"] if b["mode"] == sizing["target_mode"])
    assert np.sign(band["freq_shift_trend_per_log_amplitude"]) == np.sign(predicted)
    after = {d["run"]: d for d in report["frf_discrepancies_after"] if d["mode"] == sizing["target_mode"]}
    for d in rows:
        if abs(d["freq_shift_rel"]) > 3 * d["freq_sigma_rel"]:
            a = after[d["run"]]
            assert abs(a["freq_simulated_hz"] - d["freq_measured_hz"]) <= 0.5 * abs(d["freq_simulated_hz"]
                                                                                     - d["freq_measured_hz"])

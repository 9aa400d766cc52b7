"""Derivatives of NNM points with respect to model parameters (torchnnm.sensitivity).

References: the Duffing oscillator's exact frequency at fixed energy (Jacobi elliptic functions),
differentiated in 40-digit arithmetic by mpmath; and central differences of full re-continuations
of the 2-DOF system of the seed (Richardson-extrapolated), which share no code with the implicit
derivative but the continuation itself.
"""
from __future__ import annotations

import csv
import math
import subprocess
import sys

import mpmath
import pytest
import torch

from duffing_closed_form import assert_matches_closed_form, duffing, frequency_at_energy
from torchnnm import nnm_at_energy
from torchnnm.elements import ELEMENT_TYPES
from torchnnm.examples import example_path
from torchnnm.integrators import ModalSplittingIntegrator
from torchnnm.io.model_file import load_model
from torchnnm.model import StructuralModel
from torchnnm.sensitivity import SensitivityError

F64 = torch.float64


@pytest.mark.parametrize("k3, energy", [(0.5, 0.8), (-0.05, 1.5)])
def test_duffing_frequency_derivatives_match_the_elliptic_closed_form(k3, energy):
    k, m = 1.3, 0.9
    model = duffing(k, k3, m).requires_grad_()
    point = nnm_at_energy(model, mode=1, energy=energy)
    assert_matches_closed_form(point.freq_hz, model, frequency_at_energy, k3, k, m, energy,
                               rel_freq=1e-9, rel_derivative=1e-7, digits=40)


def _twodof_frequency(energy: float, integrator=None, energy_start=None, **changes: float) -> float:  # noqa: ANN001
    """Frequency of the 2-DOF's in-phase NNM at ``energy`` after changing parameters (no graph)."""
    model = load_model(example_path("twodof"))
    with torch.no_grad():
        for name, delta in changes.items():
            if name == "k3":
                model.get_parameter("nonlinearity.0.k3").add_(delta)
            elif name == "coupling":  # K[0,1] = K[1,0] changed together
                model.stiffness[0, 1] += delta
                model.stiffness[1, 0] += delta
            elif name == "mass2":
                model.mass[1, 1] += delta
        return float(nnm_at_energy(model, mode=1, energy=energy, integrator=integrator,
                                   energy_start=energy_start).freq_hz)


def _richardson(energy: float, name: str, h: float, integrator=None, energy_start=None) -> float:  # noqa: ANN001
    """Central difference with step ``h`` and ``2 h`` combined to fourth order."""
    def f(delta: float) -> float:
        return _twodof_frequency(energy, integrator, energy_start, **{name: delta})
    d1 = (f(h) - f(-h)) / (2 * h)
    d2 = (f(2 * h) - f(-2 * h)) / (4 * h)
    return (4 * d1 - d2) / 3


def test_twodof_frequency_derivatives_match_finite_differences_of_re_continuations():
    energy = 0.3
    model = load_model(example_path("twodof")).requires_grad_()
    point = nnm_at_energy(model, mode=1, energy=energy)
    k3, stiffness, mass = (model.get_parameter(n) for n in ("nonlinearity.0.k3", "stiffness", "mass"))
    d_k3, d_stiffness, d_mass = torch.autograd.grad(point.freq_hz, [k3, stiffness, mass])
    assert float(d_k3) == pytest.approx(_richardson(energy, "k3", 0.02), rel=1e-6)
    assert float(d_stiffness[0, 1] + d_stiffness[1, 0]) == pytest.approx(_richardson(energy, "coupling", 0.01),
                                                                         rel=1e-6)
    assert float(d_mass[1, 1]) == pytest.approx(_richardson(energy, "mass2", 0.01), rel=1e-6)


def test_modal_splitting_matrix_derivatives_match_the_elliptic_closed_form():
    """Reverse mode through the splitting's own map as a graph (its modal data from the matrices).
    At 256 fourth-order steps per period the map's frequency is within 1e-9 of the flow's, so its
    derivatives must meet the closed form's to the goal of 1e-6."""
    k, k3, m, energy = 1.3, 0.5, 0.9, 0.8
    model = duffing(k, k3, m).requires_grad_()
    integrator = ModalSplittingIntegrator(steps_per_period=256, order=4)
    point = nnm_at_energy(model, mode=1, energy=energy, integrator=integrator, energy_start=0.75)
    assert_matches_closed_form(point.freq_hz, model, frequency_at_energy, k3, k, m, energy,
                               rel_freq=1e-9, rel_derivative=1e-6, digits=40)


def test_modal_splitting_with_a_condensed_mode_mass_derivative_matches_finite_differences():
    """The 2-DOF with its second mode (0.276 Hz) condensed statically (cutoff 0.2 Hz): the derivative
    of that map's NNM frequency in ``M22``, through the graph's implicit condensation step, against
    central differences of re-continuations with the same integrator (a coarse one: the check is
    of the derivative of one map, not of its accuracy)."""
    energy, start = 0.3, 0.28
    integrator = ModalSplittingIntegrator(steps_per_period=32, order=4, cutoff_hz=0.2)
    model = load_model(example_path("twodof")).requires_grad_()
    point = nnm_at_energy(model, mode=1, energy=energy, integrator=integrator, energy_start=start)
    (d_mass,) = torch.autograd.grad(point.freq_hz, [model.mass])
    assert float(d_mass[1, 1]) == pytest.approx(_richardson(energy, "mass2", 0.01, integrator, start), rel=1e-6)


def test_a_loss_backpropagates_into_the_parameters_grad():
    model = duffing(1.0, 0.5)
    k3 = model.get_parameter("nonlinearity.0.k3").requires_grad_()
    point = nnm_at_energy(model, mode=1, energy=0.8)
    target = 0.19
    loss = (point.freq_hz - target) ** 2
    loss.backward()
    mpmath.mp.dps = 40
    slope = float(mpmath.diff(lambda q: frequency_at_energy(q, 1.0, 1.0, 0.8), 0.5))
    assert float(k3.grad) == pytest.approx(2 * (float(point.freq_hz.detach()) - target) * slope, rel=1e-7)
    assert model.stiffness.grad is None  # frozen parameters take no gradient


def test_no_graph_under_no_grad_or_without_selected_parameters():
    model = duffing(1.0, 0.5).requires_grad_()
    with torch.no_grad():
        assert not nnm_at_energy(model, mode=1, energy=0.5).freq_hz.requires_grad
    assert not nnm_at_energy(duffing(1.0, 0.5), mode=1, energy=0.5).freq_hz.requires_grad


def test_parameters_that_the_nnm_does_not_have_are_refused_by_name():
    model = StructuralModel(torch.eye(2, dtype=F64), torch.tensor([[2.0, -1.0], [-1.0, 2.0]], dtype=F64),
                            [ELEMENT_TYPES["cubic_spring"](2, [0], 0.5),
                             ELEMENT_TYPES["nonlinear_damper"](2, [1], 0.1, 2.0)])
    names = [n for n, _ in model.named_parameters()]
    assert names == ["mass", "stiffness", "nonlinearity.0.k3", "nonlinearity.1.c", "nonlinearity.1.exponent"]
    with pytest.raises(SensitivityError, match="nonlinearity.1.c.*dissipative"):
        nnm_at_energy(model, mode=1, energy=0.1, parameters=["nonlinearity.1.c"])
    with pytest.raises(SensitivityError, match="'k3' is not a parameter.*nonlinearity.0.k3"):
        nnm_at_energy(model, mode=1, energy=0.1, parameters=["k3"])
    with pytest.raises(SensitivityError, match="'nonlinearity.0.k3' is frozen.*requires_grad_"):
        nnm_at_energy(model, mode=1, energy=0.1, parameters=["nonlinearity.0.k3"])
    with pytest.raises(ValueError, match="energy must be > 0"):
        nnm_at_energy(model, mode=1, energy=-1.0)


def test_an_in_place_change_of_a_parameter_reaches_the_solver():
    model = duffing(1.0, 0.5)
    before = float(nnm_at_energy(model, mode=1, energy=0.8).freq_hz)
    with torch.no_grad():
        model.stiffness.mul_(2.0)
        model.get_parameter("nonlinearity.0.k3").mul_(2.0)
    after = float(nnm_at_energy(model, mode=1, energy=0.8).freq_hz)
    mpmath.mp.dps = 30
    assert after == pytest.approx(float(frequency_at_energy(1.0, 2.0, 1.0, 0.8)), rel=1e-9)
    assert not math.isclose(before, after, rel_tol=1e-3)


DUFFING_TOML = """
[model]
name = "duffing"
mass = [[0.9]]
stiffness = [[1.3]]
dofs = ["1:1"]

[[nonlinearity]]
type = "cubic_spring"
dofs = ["1:1"]
k3 = 0.5
"""


def test_branch_columns_hold_the_frequency_derivative_of_every_point(tmp_path):
    """``backbone --sensitivities k3``: every row's ``dfreq_d_nonlinearity.0.k3`` against the closed form
    at that row's energy; a resume that asks for other columns is refused, nothing is lost."""
    model_file = tmp_path / "duffing.toml"
    model_file.write_text(DUFFING_TOML)
    out = tmp_path / "branch"
    command = [sys.executable, "-m", "torchnnm.cli", "backbone", str(model_file), "--mode", "1", "--energy-max",
               "1.0", "--out", str(out), "--quiet", "--no-detection"]
    done = subprocess.run(command + ["--sensitivities", "k3"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with open(out / "branch.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) >= 5 and float(rows[-1]["energy"]) == pytest.approx(1.0, rel=1e-6)
    mpmath.mp.dps = 40
    for row in rows:
        energy = float(row["energy"])
        exact = mpmath.diff(lambda q: frequency_at_energy(q, 1.3, 0.9, energy), 0.5)
        assert float(row["dfreq_d_nonlinearity.0.k3"]) == pytest.approx(float(exact), rel=1e-7)
    before = (out / "branch.csv").read_bytes()
    again = subprocess.run(command[:8] + ["2.0"] + command[9:] + ["--resume"], capture_output=True, text=True,
                           timeout=600)
    assert again.returncode != 0 and "sensitivities=['nonlinearity.0.k3']" in again.stderr
    assert (out / "branch.csv").read_bytes() == before
    for names, message in (("stiffness", "'stiffness' is a matrix"), ("gap", "'gap' is not a parameter")):
        bad = subprocess.run([sys.executable, "-m", "torchnnm.cli", "backbone", "twodof", "--mode", "1",
                              "--energy-max", "0.1", "--out", str(tmp_path / "bad"), "--sensitivities", names],
                             capture_output=True, text=True, timeout=600)
        assert bad.returncode != 0 and message in bad.stderr and "Traceback" not in bad.stderr
        assert not (tmp_path / "bad").exists()


def test_forward_and_reverse_modes_agree_on_a_clearance_and_a_cubic():
    """Scalar element parameters go through forward-mode tangents of ``fixed_dopri8``'s map; with a
    matrix among the parameters the reverse pass (autograd through a separate differentiable orbit)
    runs instead: two independent computations that must give the same derivatives. (Central
    differences of re-continuations for the gap agreed to 1e-5 when this test was written; the
    reverse pass itself is checked against them on the 2-DOF above.)"""
    def build() -> StructuralModel:
        return StructuralModel(torch.eye(2, dtype=F64), torch.tensor([[2.0, -1.0], [-1.0, 2.0]], dtype=F64),
                               [ELEMENT_TYPES["clearance_spring"](2, [0], 0.3, 4.0, 0.05),
                                ELEMENT_TYPES["cubic_spring"](2, [0, 1], 0.2)])

    names = ["nonlinearity.0.gap", "nonlinearity.0.stiffness", "nonlinearity.1.k3"]
    energy = 0.4
    forward_model = build().requires_grad_()
    point = nnm_at_energy(forward_model, mode=1, energy=energy, parameters=names, energy_start=0.02)
    forward = torch.autograd.grad(point.freq_hz, [forward_model.get_parameter(n) for n in names])
    reverse_model = build().requires_grad_()
    point = nnm_at_energy(reverse_model, mode=1, energy=energy, parameters=names + ["mass"], energy_start=0.02)
    reverse = torch.autograd.grad(point.freq_hz, [reverse_model.get_parameter(n) for n in names])
    for f, r in zip(forward, reverse):
        assert float(f) == pytest.approx(float(r), rel=1e-7)
    assert abs(float(forward[0])) > 1e-3  # the contact is reached: the gap matters


def test_splitting_graph_of_a_linear_model_is_the_exact_flow_and_its_stiffness_derivative():
    """Without elements the splitting is the exact modal flow: ``z(T)`` and its derivative in a
    symmetric stiffness direction against the closed-form flow of ``(K, M)`` (scipy's eigh),
    differentiated centrally."""
    import numpy as np
    import scipy.linalg

    mass, stiffness = np.diag([1.0, 2.0]), np.array([[3.0, -1.0], [-1.0, 2.0]])
    x0, period = np.array([0.1, 0.2]), 3.0

    def exact_end_sum(k: np.ndarray) -> float:
        w2, shapes = scipy.linalg.eigh(k, mass)
        omega, q0 = np.sqrt(w2), shapes.T @ mass @ x0
        return float((shapes @ (q0 * np.cos(omega * period))).sum() - (shapes @ (q0 * omega * np.sin(omega * period))).sum())

    model = StructuralModel(mass, stiffness)
    model.stiffness.requires_grad_()
    end = ModalSplittingIntegrator(steps_per_period=16).end_with_graph(model, torch.tensor([*x0, 0.0, 0.0]), period)
    assert float(end.detach().sum()) == pytest.approx(exact_end_sum(stiffness), rel=1e-12)
    (gradient,) = torch.autograd.grad(end.sum(), [model.stiffness])
    direction, h = np.array([[0.0, 1.0], [1.0, 0.0]]), 1e-6
    central = (exact_end_sum(stiffness + h * direction) - exact_end_sum(stiffness - h * direction)) / (2 * h)
    assert float((gradient * torch.as_tensor(direction)).sum()) == pytest.approx(central, rel=1e-7)

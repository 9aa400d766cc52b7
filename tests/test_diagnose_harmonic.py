"""First-harmonic balance and FRF screening against independent references: the exact linear
solution, closed-form describing functions, and scipy time integration of stepped sines."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from torchnnm.diagnose.candidates import LinearSpring, ModalDampingChange, connections
from torchnnm.diagnose.frf_runs import (
    fit_frf,
    frf_gap,
    frf_residuals,
    frf_segments,
    predicted_frfs,
    prepare_frf_runs,
    screen_frf,
)
from torchnnm.diagnose.harmonic import DescribingTables, describing_function, first_harmonic_response, readout
from torchnnm.elements import CubicSpring, DryFriction
from torchnnm.gvt.records import Channel, FrequencyResponse
from torchnnm.io.campaign import Run
from torchnnm.model import StructuralModel

LABELS = ("1:1", "2:1", "3:1")
MASS = np.diag([1.0, 1.5, 0.8])  # kg
SPRINGS = (((0,), 1000.0), ((0, 1), 600.0), ((1, 2), 700.0), ((2,), 500.0))  # N/m


def _vector(dofs: tuple[int, ...], n: int = 3) -> np.ndarray:
    b = np.zeros(n)
    b[dofs[0]] = 1.0
    if len(dofs) == 2:
        b[dofs[1]] = -1.0
    return b


STIFFNESS = sum(k * np.outer(_vector(d), _vector(d)) for d, k in SPRINGS)


def _chain(elements=(), zeta: float = 0.1) -> StructuralModel:
    """3-DOF chain with springs to ground at both ends and ``zeta`` modal damping in every mode."""
    linear = StructuralModel(MASS, STIFFNESS).linear_modes()
    left = MASS @ linear.shapes
    damping = left @ np.diag(2.0 * zeta * linear.omega) @ left.T
    return StructuralModel(MASS, STIFFNESS, elements, damping=damping, dof_labels=LABELS)


def _stepped_sine_ivp(model: StructuralModel, k3: float, dofs: tuple[int, int], force: float,
                      frequency: np.ndarray, settle_seconds: float = 6.0, measure: int = 2) -> np.ndarray:
    """(n, k) displacement first harmonics of a stepped sine up through ``frequency`` [Hz] by scipy
    DOP853, state carried from step to step, the cubic ``k3 (x_i - x_j)^3`` written out by hand.

    Each step dwells ``settle_seconds`` before ``measure`` periods are analysed: with 10 % damping
    the slowest transient (mode 1, zeta w_1 = 1.8 /s) has decayed by exp(-10.9) = 2e-5 by then.
    """
    mass, stiffness, damping = (t.numpy() for t in (model.mass, model.stiffness, model.damping))
    inverse = np.linalg.inv(mass)
    b = _vector(dofs)
    n = mass.shape[0]
    state = np.zeros(2 * n)
    out = []
    for f in frequency:
        omega = 2.0 * math.pi * f

        def rhs(t: float, z: np.ndarray) -> np.ndarray:
            x, v = z[:n], z[n:]
            load = -stiffness @ x - damping @ v - k3 * (b @ x) ** 3 * b
            load[0] += force * math.cos(omega * t)
            return np.concatenate([v, inverse @ load])

        period = 1.0 / f
        settle = math.ceil(settle_seconds * f)
        samples = np.arange(measure * 64) * period / 64 + settle * period
        end = (settle + measure) * period
        solution = solve_ivp(rhs, (0.0, end), state, method="DOP853", rtol=1e-9, atol=1e-13,
                             t_eval=np.append(samples, end))
        state = solution.y[:, -1]  # the force's phase restarts at each step (t = 0)
        kernel = np.exp(-1j * omega * samples) * (2.0 / samples.size)
        out.append(solution.y[:n, :-1] @ kernel)
    return np.array(out).T


def test_linear_model_equals_the_dynamic_stiffness_solution():
    model = _chain()
    frequency = np.linspace(1.0, 12.0, 60)
    response = first_harmonic_response(model, [], frequency, 2.0, "1:1", [0, 1, 2])
    mass, stiffness, damping = (t.numpy() for t in (model.mass, model.stiffness, model.damping))
    exact = np.array([np.linalg.solve(stiffness - w * w * mass + 1j * w * damping, [2.0, 0.0, 0.0])
                      for w in 2 * math.pi * frequency]).T
    assert response.status == "converged"
    assert np.abs(response.displacement - exact).max() <= 1e-10 * np.abs(exact).max()
    # A linear stiffness change and a modal damping change equal the matrices they stand for.
    spring = LinearSpring(3, [1, 2], 150.0)
    modal = ModalDampingChange(model, [1], [torch.tensor(0.03, dtype=torch.float64)])
    left = mass @ model.linear_modes().shapes[:, 1]
    omega_1 = model.linear_modes().omega[1]
    stiffness_2 = stiffness + 150.0 * np.outer(_vector((1, 2)), _vector((1, 2)))
    damping_2 = damping + 2 * 0.03 * omega_1 * np.outer(left, left)
    exact = np.array([np.linalg.solve(stiffness_2 - w * w * mass + 1j * w * damping_2, [2.0, 0.0, 0.0])
                      for w in 2 * math.pi * frequency]).T
    response = first_harmonic_response(model, [spring, modal], frequency[::-1], 2.0, 0, LABELS)
    assert np.abs(response.displacement[:, ::-1] - exact).max() <= 1e-10 * np.abs(exact).max()
    velocity = readout(response.displacement, frequency[::-1], "velocity")
    assert np.allclose(velocity, 2j * math.pi * frequency[::-1] * response.displacement, rtol=1e-15)


def test_describing_functions_match_closed_forms():
    cubic = CubicSpring(3, [0, 1], 3.0e4)
    amplitude = np.array([0.0, 1e-3, 0.05, 2.0])
    assert np.allclose(describing_function(cubic, amplitude, 7.0), 0.75 * 3.0e4 * amplitude**2, rtol=1e-10, atol=0)
    # tanh-regularised Coulomb friction: equivalent viscous damping 4 F / (pi a w); the relative
    # error of the regularisation is O((v_s / (a w))^2) (1 - tanh near the velocity reversals).
    friction = DryFriction(3, [0], 2.0, 1e-4)
    omega = 10.0
    for velocity in (1e-2, 3e-2, 1e-1):
        a = velocity / omega
        equivalent = describing_function(friction, a, omega, n_samples=8192) / (1j * omega)
        exact = 4.0 * 2.0 / (math.pi * a * omega)
        assert abs(equivalent.imag) < 1e-12 * exact
        assert abs(equivalent.real - exact) <= 1.0 * (1e-4 / velocity) ** 2 * exact
    # The tables the solver interpolates reproduce the exact describing function.
    tables = DescribingTables(2 * math.pi * np.linspace(2.0, 10.0, 5))
    table = tables.add(cubic.law, 0.01)
    a = 0.01 * np.exp(np.linspace(-8.0, 4.0, 40))
    value, _ = tables.evaluate(np.full(a.shape, table), 2, a)
    assert np.abs(value / (0.75 * 3.0e4 * a**2) - 1.0).max() < 2e-7


K3 = 6.0e6  # N/m^3 across 2:1-3:1: up and down sweeps agree (no coexisting branches) at these levels


def _harmonic_tolerance(model: StructuralModel, frequency: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Relative first-harmonic error from neglecting the third harmonic (second order in k3).

    The cubic's third harmonic k3 a^3 / 4 moves the connection by X3 = G(3w) k3 a^3 / 4 (G the
    connection receptance b'Hb); back through the cubic, X3 adds a first harmonic 3/4 k3 a^2 X3
    (the cos(wt)^2 cos(3wt) term), i.e. a relative change of |3/4 k3 a^2 G(w)| |G(3w) k3 a^2 / 4|.
    """
    mass, stiffness, damping = (t.numpy() for t in (model.mass, model.stiffness, model.damping))
    b = _vector((1, 2))

    def receptance(w: float) -> complex:
        return b @ np.linalg.solve(stiffness - w * w * mass + 1j * w * damping, b)

    out = []
    for f, a in zip(frequency, amplitude):
        w = 2 * math.pi * f
        out.append(abs(0.75 * K3 * a * a * receptance(w)) * abs(receptance(3 * w) * K3 * a * a / 4))
    return np.array(out)


@pytest.fixture(scope="module")
def cubic_campaign():
    """Noise-free stepped sines (scipy integration) of the chain with a hidden cubic at 2:1-3:1."""
    truth = _chain([CubicSpring(3, [1, 2], K3)])
    frequency = np.linspace(2.5, 9.5, 15)
    runs, harmonics = [], []
    for level in (1.0, 3.0):
        x = _stepped_sine_ivp(truth, K3, (1, 2), level, frequency)
        harmonics.append(x)
        frfs = tuple(FrequencyResponse(frequency.copy(), readout(x[i], frequency, "acceleration") / level,
                                       Channel(LABELS[i], "acceleration"), Channel("1:1", "force")) for i in range(3))
        runs.append(Run(f"level{level}.uff", "stepped_sine", f"{level} N", frfs, level, "estimation"))
    return truth, frequency, runs, harmonics


def test_cubic_response_matches_time_integration(cubic_campaign):
    truth, frequency, _, harmonics = cubic_campaign
    level = 3.0
    response = first_harmonic_response(truth, [], frequency, level, "1:1", [0, 1, 2])
    assert response.status == "converged" and not response.jumped.any()
    reference = harmonics[-1]
    amplitude = np.abs(reference[1] - reference[2])
    tolerance = _harmonic_tolerance(truth, frequency, amplitude)
    error = np.abs(response.displacement - reference).max(axis=0) / np.abs(reference).max(axis=0)
    linear = first_harmonic_response(_chain(), [], frequency, level, 0, [0, 1, 2]).displacement
    effect = np.abs(linear - reference).max(axis=0) / np.abs(reference).max(axis=0)
    assert effect.max() > 0.1  # the cubic matters at the top level
    assert np.all(error <= 3.0 * tolerance + 2e-5), (error / (tolerance + 1e-12)).max()


def test_frf_residual_and_screening_name_the_hidden_cubic(cubic_campaign):
    truth, _, runs, _ = cubic_campaign
    nominal = _chain()
    frf_runs = prepare_frf_runs(nominal, runs, ["estimation"] * 2)
    assert frf_runs[0].values.shape == (3, 15)
    residual = frf_residuals(nominal, [CubicSpring(3, [1, 2], K3)], frf_runs)
    assert residual.size == 2 * 3 * 15 * 2 == frf_segments(frf_runs).size
    gap_true = frf_gap(nominal, [CubicSpring(3, [1, 2], K3)], frf_runs)
    gap_nominal = frf_gap(nominal, [], frf_runs)
    assert gap_nominal > 0.05 and gap_true < 1e-3  # only the neglected higher harmonics (<= 5e-4 a line) remain
    assert np.allclose(predicted_frfs(truth, [], frf_runs[0]), predicted_frfs(nominal, [CubicSpring(3, [1, 2], K3)],
                                                                             frf_runs[0]))
    hypotheses = screen_frf(nominal, frf_runs, connections(nominal))
    best = hypotheses[0]
    assert best.type == "cubic_stiffness" and best.dofs == ["2:1", "3:1"]
    assert best.parameters["k3"] == pytest.approx(K3, rel=0.01)
    assert best.score > 0.99 and best.rss_reduction > 0.999
    fit = fit_frf(nominal, lambda v: [CubicSpring(3, [1, 2], float(v[0]))], [0.5 * K3], frf_runs)
    assert fit.status == "converged"
    # The first-harmonic model is biased by the neglected harmonics (0.3 % here); its optimum fits
    # the data at least as well as the true k3 does.
    assert fit.values[0] == pytest.approx(K3, rel=0.01)
    assert fit.gaps[-1] <= gap_true * (1 + 1e-9) and np.isfinite(fit.sigma).all()


def test_prepare_frf_runs_names_the_file_and_the_frf():
    model = _chain()
    f = np.linspace(1.0, 5.0, 5)

    def frf(label: str, grid=f, reference="1:1") -> FrequencyResponse:
        return FrequencyResponse(grid.copy(), np.ones(grid.size, complex), Channel(label, "acceleration"),
                                 Channel(reference, "force"))

    with pytest.raises(ValueError, match=r"a\.uff: FRF 1 .*label the model lacks"):
        prepare_frf_runs(model, [Run("a.uff", "stepped_sine", "1 N", (frf("1:1"), frf("9:1")), 1.0)], ["estimation"])
    with pytest.raises(ValueError, match=r"b\.uff: FRF 1 .*frequency grid"):
        prepare_frf_runs(model, [Run("b.uff", "frf", "1 N", (frf("1:1"), frf("2:1", f[:4])), 1.0)], ["validation"])
    with pytest.raises(ValueError, match=r"c\.uff: FRF 0 .*reference"):
        prepare_frf_runs(model, [Run("c.uff", "frf", "1 N", (frf("1:1", reference="7:1"),), 1.0)], ["estimation"])

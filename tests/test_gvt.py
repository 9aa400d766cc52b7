"""Virtual GVT: forced response against analytic receptances and independent integrations."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import torch

from torchnnm.elements import CubicSpring
from torchnnm.gvt import Channel, Multisine, Noise, SweptSine, GvtConfig, free_decay, multisine, stepped_sine, swept_sine
from torchnnm.gvt.frf import fit_mode, h1_frf, homogeneity_deviation
from torchnnm.gvt.hilbert import hilbert_backbone
from torchnnm.model import StructuralModel

MASS = np.diag([1.0, 2.0, 1.5])
STIFFNESS = np.array([[300.0, -100.0, 0.0], [-100.0, 250.0, -120.0], [0.0, -120.0, 200.0]])
DAMPING = 0.3 * MASS + 0.01 * STIFFNESS
LABELS = ["1:3", "2:3", "3:3"]


def _linear_model() -> StructuralModel:
    return StructuralModel(MASS, STIFFNESS, dof_labels=LABELS, damping=DAMPING)


def _receptance(frequency_hz: float) -> np.ndarray:
    omega = 2.0 * math.pi * frequency_hz
    return np.linalg.inv(STIFFNESS - omega**2 * MASS + 1j * omega * DAMPING)


def test_stepped_sine_of_linear_model_matches_analytic_receptance():
    # Resonances at 1.11, 2.15, 2.88 Hz; the test frequencies stay away from them.
    frequencies = [0.5, 1.0, 1.6, 2.5, 3.5]
    result = stepped_sine(
        _linear_model(),
        excitation_dof="1:3",
        sensors=[Channel("1:3", "displacement"), Channel("2:3", "velocity"), Channel("3:3", "acceleration")],
        frequencies=frequencies,
        levels=[1.0, 3.0],
        settle_periods=150,
        steps_per_period=160,
        carry_state=False,
    )
    for j, f in enumerate(frequencies):
        omega = 2.0 * math.pi * f
        column = _receptance(f)[:, 0]
        expected = np.array([column[0], 1j * omega * column[1], -(omega**2) * column[2]])
        for level_index, level in enumerate((1.0, 3.0)):
            simulated = result.harmonics[level_index, j].numpy() / level
            np.testing.assert_allclose(simulated, expected, rtol=1e-6, atol=0)
    assert homogeneity_deviation([result.frfs(0)[2], result.frfs(1)[2]])[1] < 1e-6  # linear: homogeneous
    frf = result.frfs(1)[2]
    assert frf.reference == Channel("1:3", "force") and frf.response == Channel("3:3", "acceleration")
    assert result.distortion.max() < 1e-5


def _duffing() -> StructuralModel:
    omega = 2.0 * math.pi
    element = CubicSpring(1, [0], k3=130.0)
    return StructuralModel([[1.0]], [[omega**2]], [element], dof_labels=["1:3"], damping=[[2 * 0.05 * omega]])


def _duffing_reference(frequencies, level, settle, measure, per_period):
    """Same stepped-sine protocol, integrated by scipy's DOP853 (an independent integrator)."""
    omega0, c, k3 = 2.0 * math.pi, 2 * 0.05 * 2.0 * math.pi, 130.0
    z = np.zeros(2)
    out = []
    for f in frequencies:
        period = 1.0 / f

        def rhs(t, y, f=f):
            return [y[1], level * math.cos(2 * math.pi * f * t) - c * y[1] - omega0**2 * y[0] - k3 * y[0] ** 3]

        total = (settle + measure) * period
        solution = scipy.integrate.solve_ivp(rhs, (0.0, total), z, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
        t = settle * period + np.arange(measure * per_period) * period / per_period
        x = solution.sol(t)[0]
        out.append(2.0 / t.size * np.sum(x * np.exp(-2j * math.pi * f * t)))
        z = solution.y[:, -1]
    return np.array(out)


def test_stepped_sine_duffing_matches_independent_long_time_integration():
    frequencies = [0.9, 1.0, 1.08, 1.2]
    levels = [0.5, 1.5]
    result = stepped_sine(
        _duffing(),
        excitation_dof="1:3",
        sensors=[Channel("1:3", "displacement")],
        frequencies=frequencies,
        levels=levels,
        settle_periods=20,
        measure_periods=2,
        steps_per_period=64,
    )
    for level_index, level in enumerate(levels):
        reference = _duffing_reference(frequencies, level, 20, 2, 64)
        simulated = result.harmonics[level_index, :, 0].numpy()
        np.testing.assert_allclose(np.abs(simulated), np.abs(reference), rtol=2e-5)
        np.testing.assert_allclose(np.angle(simulated), np.angle(reference), atol=2e-5)
    # The hardening spring shows: the normalised response is not homogeneous across levels and
    # the third harmonic appears.
    normalised = result.amplitude[:, :, 0] / torch.tensor(levels).unsqueeze(-1)
    assert not torch.allclose(normalised[0], normalised[1], rtol=1e-2)
    deviation = homogeneity_deviation([result.frfs(0)[0], result.frfs(1)[0]])
    assert deviation[0] == 0 and deviation[1] > 0.1
    assert np.all(result.distortion[1] > 3.0 * result.distortion[0]) and result.distortion[1].max() > 5e-3


def test_levels_run_as_one_batch_identical_to_separate_runs():
    model = _duffing()
    setup = GvtConfig(("1:3",), (Channel("1:3", "acceleration"),), sample_rate=100.0)
    sweep = SweptSine(2.0, 0.5, rate=0.5)
    batched = swept_sine(model, setup, sweep, [0.5, 2.0])
    single = swept_sine(model, setup, sweep, [2.0])
    assert batched.data.shape == (2, 2, single.data.shape[-1])
    torch.testing.assert_close(batched.data[1], single.data[0], rtol=1e-13, atol=1e-13)


def test_swept_sine_matches_scipy_integration_and_sensors_are_consistent():
    model = _linear_model()
    setup = GvtConfig(
        ("2:3",),
        (Channel("3:3", "displacement"), Channel("3:3", "velocity"), Channel("3:3", "acceleration")),
        sample_rate=200.0,
        substeps=2,
    )
    sweep = SweptSine(0.5, 3.0, rate=0.5)
    recording = swept_sine(model, setup, sweep, [2.0])
    history = recording.time_histories()[0]
    minv = np.linalg.inv(MASS)

    def rhs(t, y):
        f = np.array([0.0, 2.0 * sweep(torch.tensor(t)).item(), 0.0])
        return np.concatenate([y[3:], minv @ (f - DAMPING @ y[3:] - STIFFNESS @ y[:3])])

    solution = scipy.integrate.solve_ivp(rhs, (0, history.time[-1]), np.zeros(6), t_eval=history.time, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(history.channel("3:3", "displacement"), solution.y[2], atol=2e-7 * np.abs(solution.y[2]).max())
    np.testing.assert_allclose(history.channel("3:3", "velocity"), solution.y[5], atol=2e-7 * np.abs(solution.y[5]).max())
    # Acceleration is the model's own x'' and the force channel is the applied signal.
    acceleration = np.gradient(history.channel("3:3", "velocity"), 1 / 200.0)
    np.testing.assert_allclose(history.channel("3:3", "acceleration")[5:-5], acceleration[5:-5], atol=1e-3 * np.abs(acceleration).max())
    np.testing.assert_allclose(history.channel("2:3", "force"), 2.0 * np.sin(2 * np.pi * (0.5 * history.time + 0.25 * history.time**2)), atol=1e-12)


def test_multisine_h1_matches_receptance_and_fit_recovers_mode():
    model = _linear_model()
    setup = GvtConfig(("1:3",), (Channel("1:3", "displacement"),), sample_rate=64.0, substeps=2)
    signal = Multisine.random_phase(0.25, 4.0, period=16.0, seed=3)
    recording = multisine(model, setup, signal, [1.0], n_periods=4)
    history = recording.time_histories()[0]
    steady = history.data[:, 2 * 1024 :]  # the last two periods are steady (transient gone)
    from torchnnm.gvt.records import TimeHistory

    frf = h1_frf(TimeHistory(64.0, history.channels, steady), segment_length=1024, window="boxcar")[0]
    lines = np.isin(np.round(frf.frequency * 16), np.round(np.array(signal.frequencies) * 16))
    expected = np.array([_receptance(f)[0, 0] for f in frf.frequency[lines]])
    np.testing.assert_allclose(frf.values[lines], expected, rtol=5e-4)
    # Single-mode fit of the analytic receptance near the first mode recovers its pole.
    from torchnnm.gvt.records import FrequencyResponse

    grid = np.linspace(0.9, 1.3, 81)
    analytic = FrequencyResponse(grid, np.array([_receptance(f)[0, 0] for f in grid]), frf.response, frf.reference)
    eigenvalues = scipy.linalg.eig(np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(MASS, STIFFNESS), -np.linalg.solve(MASS, DAMPING)]]))[0]
    pole = eigenvalues[np.argmin(np.abs(np.abs(eigenvalues) - 2 * np.pi * 1.1))]
    estimate = fit_mode(analytic, (0.95, 1.25))
    # The other two modes are not a constant residual over the band: a few % bias in damping.
    assert estimate.frequency == pytest.approx(abs(pole) / (2 * np.pi), rel=2e-3)
    assert estimate.damping_ratio == pytest.approx(-pole.real / abs(pole), rel=0.1)


def test_fit_mode_is_exact_for_one_mode_plus_constant_residual():
    from torchnnm.gvt.records import FrequencyResponse

    grid = np.linspace(6.8, 7.8, 41)
    omega, zeta, s = 2 * np.pi * 7.3, 0.02, 2j * np.pi * grid
    inertance = s**2 * (0.3 / (s**2 + 2 * zeta * omega * s + omega**2) + 1e-4)
    frf = FrequencyResponse(grid, inertance, Channel("2:3", "acceleration"), Channel("1:3", "force"))
    estimate = fit_mode(frf, (6.8, 7.8))
    assert estimate.frequency == pytest.approx(7.3, rel=1e-10)
    assert estimate.damping_ratio == pytest.approx(zeta, rel=1e-8)
    assert estimate.residual < 1e-10


def test_free_decay_hilbert_backbone_linear_and_duffing():
    setup = GvtConfig(("1:3",), (Channel("1:3", "displacement"),), sample_rate=100.0)
    omega, zeta = 2.0 * math.pi, 0.01
    linear = StructuralModel([[1.0]], [[omega**2]], dof_labels=["1:3"], damping=[[2 * zeta * omega]])
    decay = free_decay(linear, setup, mode=0, amplitudes=[0.1], duration=30.0).time_histories()[0]
    assert np.all(decay.channel("1:3", "force") == 0)
    backbone = hilbert_backbone(decay.channel("1:3", "displacement"), 100.0)
    np.testing.assert_allclose(backbone.frequency, 1.0, rtol=1e-3)
    np.testing.assert_allclose(backbone.damping_ratio, zeta, rtol=2e-2)
    # Duffing x'' + w^2 x + k3 x^3: first-order backbone w(A) = w0 (1 + 3 k3 A^2 / (8 w0^2)).
    k3 = 20.0
    duffing = StructuralModel([[1.0]], [[omega**2]], [CubicSpring(1, [0], k3)], dof_labels=["1:3"], damping=[[2 * zeta * omega]])
    decay = free_decay(duffing, setup, mode=0, amplitudes=[0.3], duration=30.0).time_histories()[0]
    backbone = hilbert_backbone(decay.channel("1:3", "displacement"), 100.0)
    predicted = 1.0 + 3.0 * k3 * backbone.amplitude**2 / (8.0 * omega**2)
    np.testing.assert_allclose(backbone.frequency, predicted, rtol=3e-3)
    assert backbone.frequency[0] > backbone.frequency[-1] + 0.004  # hardening: frequency falls with amplitude


def test_noise_is_seeded_and_simulation_is_differentiable():
    element = CubicSpring(1, [0], k3=50.0)
    model = StructuralModel([[1.0]], [[40.0]], [element], dof_labels=["1:3"], damping=[[0.5]])
    setup = GvtConfig(("1:3",), (Channel("1:3", "displacement"),), sample_rate=50.0, noise=Noise(0.01, seed=7))
    sweep = SweptSine(0.5, 2.0, rate=0.5)
    first = swept_sine(model, setup, sweep, [1.0]).data
    second = swept_sine(model, setup, sweep, [1.0]).data
    assert torch.equal(first, second) and first.dtype == torch.float64
    # d(sum x^2)/d(k3) by autograd through the RK4 simulation against a central difference.
    quiet = GvtConfig(("1:3",), (Channel("1:3", "displacement"),), sample_rate=50.0)

    def objective(k3):
        element.k3 = k3
        return swept_sine(model, quiet, sweep, [20.0]).data[0, 1].pow(2).sum()

    k3 = torch.tensor(50.0, dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(objective(k3), k3)
    with torch.no_grad():
        difference = (objective(torch.tensor(50.5, dtype=torch.float64)) - objective(torch.tensor(49.5, dtype=torch.float64))) / 1.0
    assert gradient.item() == pytest.approx(difference.item(), rel=1e-4)
    assert abs(gradient.item()) > 1e-3


def test_invalid_setup_is_rejected_with_a_clear_message():
    with pytest.raises(ValueError, match="excitation_dofs"):
        GvtConfig((), (Channel("1:3", "displacement"),), sample_rate=10.0)
    with pytest.raises(KeyError, match="unknown DOF label '9:3'"):
        swept_sine(_linear_model(), GvtConfig(("9:3",), (Channel("1:3", "displacement"),), 10.0), SweptSine(1, 2, 1), [1.0])
    with pytest.raises(ValueError, match="levels"):
        swept_sine(_linear_model(), GvtConfig(("1:3",), (Channel("1:3", "displacement"),), 10.0), SweptSine(1, 2, 1), [float("nan")])

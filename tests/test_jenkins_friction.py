"""The elastic-slip (Jenkins) friction joint against independent references.

- the play operator's scan against the sample-by-sample recursion, its tangent against finite
  differences;
- the describing function (closed form in the element) and the play operator's sampled steady loop
  against Caughey's closed form of the elastoplastic element (1960): with
  ``cos(beta) = 1 - 2 r / a``, ``Re N = k_t (beta - sin(2 beta) / 2) / pi`` and, from the area
  ``4 F_s (a - r)`` of the hysteresis loop, ``Im N = 4 F_s (a - r) / (pi a^2)``;
- the frequency-domain forced response against an event-driven scipy DOP853 integration that
  switches between the stuck and the slipping equations of motion;
- the solvers that evaluate laws at single states refuse it with a message.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import torch

from torchnnm.diagnose.harmonic import describing_function
from torchnnm.diagnose.localised import LocalisedSimulator
from torchnnm.diagnose.measurements import band_limit
from torchnnm.elements import ELEMENT_TYPES, ElementSpecError, JenkinsFriction, MemoryLawError
from torchnnm.elements.jenkins_friction import play, play_tangent
from torchnnm.model import StructuralModel

from test_diagnose import DAMPING, LABELS, MASSES, STIFFNESS, _run, _sweep


def test_play_operator_scan_matches_the_recursion_and_its_tangent_matches_finite_differences():
    rng = np.random.default_rng(3)
    d = np.cumsum(rng.normal(size=3000)) * 0.1
    half_width = 0.7
    p, slipping = play(d, half_width)
    recursion, previous = np.zeros_like(d), 0.0
    for k, value in enumerate(d):
        previous = min(max(previous, value - half_width), value + half_width)
        recursion[k] = previous
    assert np.array_equal(p, recursion)
    assert 0.02 < slipping.mean() < 0.98  # the walk both sticks and slips
    w, h = rng.normal(size=d.size), 1e-8
    difference = (play(d + h * w, half_width)[0] - play(d - h * w, half_width)[0]) / (2 * h)
    assert np.max(np.abs(difference - play_tangent(slipping, w))) < 1e-5 * np.max(np.abs(w))


def test_describing_function_matches_the_closed_form_of_the_elastoplastic_element():
    kt, r = 2.0e4, 1e-3
    element = JenkinsFriction(2, [0, 1], kt, r)
    a = r * np.array([0.5, 1.0, 1.01, 1.5, 3.0, 10.0, 100.0])

    def closed_at(a: np.ndarray) -> np.ndarray:
        beta = np.arccos(np.clip(1 - 2 * r / a, -1.0, 1.0))
        return kt * (beta - np.sin(2 * beta) / 2) / np.pi + 1j * np.where(a > r, 4 * kt * r * (a - r) / (np.pi * a**2), 0)

    closed = closed_at(a)
    # The element adds the slip to the stuck spring k_t of the linear model: N_joint = k_t + N_slip.
    joint = kt + describing_function(element, a, 2 * np.pi * 10.0, n_samples=128)
    assert np.max(np.abs(joint - closed) / np.abs(closed)) < 1e-12
    # The play operator's steady loop, sampled (the AFT's path for laws without a closed form),
    # gives the same first harmonic.
    phase = 2 * np.pi * np.arange(128) / 128
    loop = element.periodic_law(torch.as_tensor(a[:, None] * np.cos(phase)), torch.zeros(a.size, 128)).numpy()
    sampled = kt + (loop @ (np.exp(-1j * phase) * 2 / 128)) / a
    assert np.max(np.abs(sampled - closed) / np.abs(closed)) < 1e-4
    # dT/da, T = N_slip a, against central differences of the closed form
    first, slope = element.cosine_first_harmonic(a)
    h = 1e-7 * a
    difference = ((a + h) * (closed_at(a + h) - kt) - (a - h) * (closed_at(a - h) - kt)) / (2 * h)
    off_kink = np.abs(a - r) > 2 * h
    assert np.max(np.abs(slope - difference)[off_kink] / np.abs(difference[off_kink] + kt)) < 1e-6
    np.testing.assert_allclose(first, a * (closed - kt), rtol=1e-12, atol=1e-12 * kt * r)


def _event_driven_reference(kt: float, r: float, amplitude: float, fs: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Accelerations (3, n) and states (6, n) of the test_diagnose chain whose spring 1-2 holds a Jenkins
    joint of stuck stiffness ``kt`` (part of ``STIFFNESS``) and slip displacement ``r``, by DOP853 with
    events: stuck (slider fixed) until ``|d - p| = r``, slipping (``p = d -+ r``) until ``d'`` reverses."""
    b = np.array([1.0, -1.0, 0.0])
    t_samples = np.arange(n) / fs

    def rhs_with(slider):
        def rhs(t, z):
            x, v = z[:3], z[3:]
            force = np.zeros(3)
            force[0] = _sweep(np.array([t]), amplitude)[0]
            return np.concatenate([v, (force - STIFFNESS @ x - DAMPING @ v + kt * slider(x[0] - x[1]) * b) / MASSES])
        return rhs

    z, t, slider_at, sign = np.zeros(6), 0.0, 0.0, 0
    accelerations, states = np.zeros((3, n)), np.zeros((6, n))
    while t < t_samples[-1]:
        if sign == 0:
            rhs = rhs_with(lambda d, p=slider_at: p)
            def event(t, z, p=slider_at):
                return abs(z[0] - z[1] - p) - r
            event.direction = 1
        else:
            rhs = rhs_with(lambda d, s=sign: d - s * r)
            def event(t, z, s=sign):
                return s * (z[3] - z[4])
            event.direction = -1
        event.terminal = True
        solution = scipy.integrate.solve_ivp(rhs, (t, t_samples[-1]), z, method="DOP853", rtol=1e-11, atol=1e-14,
                                             max_step=1.0 / fs, events=event, dense_output=True)
        end = solution.t[-1]
        for i in np.flatnonzero((t_samples >= t) & (t_samples <= end) & ((t_samples > t) | (t == 0.0))):
            states[:, i] = solution.sol(t_samples[i])
            accelerations[:, i] = rhs(t_samples[i], states[:, i])[3:]
        z, t = solution.y[:, -1].copy(), end
        if solution.status == 1:
            d = z[0] - z[1]
            if sign == 0:
                sign = 1 if d > slider_at else -1
            else:
                slider_at, sign = d - sign * r, 0
    return accelerations, states


def test_localised_forced_response_with_a_jenkins_joint_matches_event_driven_dop853():
    """A joint that slips over most of the resonance passages (effect ~ 90 % of the response).

    The solver runs the play operator on the motion's FFT interpolation; what remains is the force's
    harmonics above Nyquist, which fall as ``1 / fs^2`` (measured 2.1e-3 at 200 Hz, 4.5e-4 at 400 Hz,
    ~13 samples per period at the sweep's top): the bound is ten times below a campaign's 1 % noise.
    """
    fs, n, band = 400.0, 6000, (3.0, 30.0)
    kt = 0.5e4  # half the stiffness of the spring 1-2
    linear, states = _event_driven_reference(0.0, 1.0, 20.0, fs, n)
    r = 0.3 * float(np.abs(states[0] - states[1]).max())
    reference, _ = _event_driven_reference(kt, r, 20.0, fs, n)
    model = StructuralModel(np.diag(MASSES), STIFFNESS, dof_labels=LABELS, damping=DAMPING)
    run = _run(reference, _sweep(np.arange(n) / fs, 20.0), fs, band)
    simulated = LocalisedSimulator(model, [run], band).simulate([JenkinsFriction(3, [0, 1], kt, r)])[0]
    measured = band_limit(reference, fs, band)
    effect = np.linalg.norm(band_limit(reference - linear, fs, band)) / np.linalg.norm(measured)
    error = np.linalg.norm(simulated - measured) / np.linalg.norm(measured)
    assert effect > 0.5
    assert error < 1e-3


def test_time_stepping_refuses_the_hysteretic_law_and_backbones_keep_the_stuck_joint():
    model = StructuralModel(np.diag(MASSES), STIFFNESS, [JenkinsFriction(3, [0, 1], 5e3, 1e-3)], dof_labels=LABELS)
    x = torch.zeros(3, dtype=torch.float64)
    with pytest.raises(MemoryLawError, match="jenkins_friction at DOFs \\(0, 1\\) is hysteretic"):
        model.nonlinear_force(x, x)
    conservative = model.conservative_part()
    assert len(conservative.elements) == 0
    assert torch.equal(conservative.stiffness, model.stiffness)  # the stuck stiffness stays in K


@pytest.mark.parametrize("spec, message", [
    ({"dofs": ["a", "b"], "stiffness": 1e4}, "exactly one of 'slip_force'"),
    ({"dofs": ["a", "b"], "stiffness": 1e4, "slip_force": 1.0, "slip_displacement": 1e-4}, "exactly one"),
    ({"dofs": ["a", "b"], "stiffness": -1e4, "slip_force": 1.0}, "'stiffness' must be > 0"),
    ({"dofs": ["a", "b"], "stiffness": 1e4, "slip_displacement": 0.0}, "'slip_displacement' must be > 0"),
    ({"dofs": ["a", "b"], "stiffness": 1e4, "slip_force": 1.0, "mu": 0.3}, "unknown key"),
])
def test_model_file_tables_of_the_joint_give_clear_errors(spec, message):
    with pytest.raises(ElementSpecError, match=message):
        ELEMENT_TYPES["jenkins_friction"].from_spec(spec, lambda label, key: {"a": 0, "b": 1}[label], 2)


def test_a_model_file_table_sets_the_slip_force():
    element = ELEMENT_TYPES["jenkins_friction"].from_spec(
        {"dofs": ["a", "b"], "stiffness": 2e4, "slip_force": 3.0}, lambda label, key: {"a": 0, "b": 1}[label], 2)
    assert element.slip_displacement == pytest.approx(1.5e-4) and element.slip_force == pytest.approx(3.0)

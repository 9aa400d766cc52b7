"""The backbone beyond a 3:1 tongue that captures the continuation, reached by a detour.

The model (``LOCKING``) is a softening oscillator strongly coupled to a second one tuned just
below three times its frequency: ``x1'' + 2 x1 - x2 - x1^3 = 0``, ``x2'' + 16 x2 - x1 = 0``
(f1 = 0.22104 Hz, f2 / 3 = 0.21268 Hz). As mode 1's NNM softens, three times its frequency
meets mode 2, and the continuation turns onto the tongue: the frequency locks at f2 / 3 while
mode 2 takes up the energy. The detour (:func:`torchnnm.detour.past_tongue`) must land on the
backbone beyond the tongue, the orbit that scipy's own shooting finds at that period from a
single-mode (Duffing) guess, knowing nothing of torchnnm's result.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import reference
from conftest import model_toml
from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.detour import detuned_model, past_tongue
from torchnnm.events import DetectionConfig
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.shooting import ShootingProblem, VelocityPhase

STIFFNESS = np.array([[2.0, -1.0], [-1.0, 16.0]])
K3 = -1.0
LOCKING = model_toml(np.eye(2), STIFFNESS, [(["1:1"], K3)], dofs=["1:1", "2:1"], name="locking_tongue")
# the orbit is checked to 1e-6 on scipy's flow; dopri5 at 1e-9 leaves ~1e-8
INTEGRATOR_TOL = 1e-9
CONFIG = ContinuationConfig(stop=StopConfig(energy_max=0.3, max_points=60),
                            detection=DetectionConfig(enabled=False))


@pytest.fixture(scope="module")
def locking(tmp_path_factory):
    path = tmp_path_factory.mktemp("locking") / "locking.toml"
    path.write_text(LOCKING)
    model = load_model(path)
    start = linear_mode_start(model, 1, energy=0.01)  # 0.25 % softened: the linear regime is not needed
    problem = ShootingProblem(Flow(model, TorchdiffeqIntegrator(rtol=INTEGRATOR_TOL, atol=INTEGRATOR_TOL)),
                              VelocityPhase(start.phase_dof, 2))
    points = list(Continuation(problem, start.z0, start.period, CONFIG))
    f1 = np.sqrt(scipy.linalg.eigvalsh(STIFFNESS)[0]) / (2 * np.pi)
    before = next(p for p in points if p.freq_hz < 0.99 * f1)  # softened, still far from the tongue
    detour = past_tongue(problem, before.z0, before.period, mode=2, ratio=3, config=CONFIG)
    return path, model, problem, points, before, detour


def _modal(model, z0) -> np.ndarray:
    return model.linear_modes().shapes.T @ model.mass.detach().numpy() @ z0[:2].numpy()


def test_the_continuation_locks_onto_the_tongue(locking):
    """The premise: along the plain continuation mode 1 never gets past f2 / 3."""
    _, model, _, points, _, _ = locking
    f2_over_3 = np.sqrt(scipy.linalg.eigvalsh(STIFFNESS)[1]) / (2 * np.pi) / 3
    assert min(p.freq_hz for p in points) > f2_over_3
    last = _modal(model, points[-1].z0)
    assert points[-1].freq_hz - f2_over_3 < 5e-4 * f2_over_3 and abs(last[1]) > 0.2 * abs(last[0])


def test_the_detour_lands_on_the_backbone_beyond_the_tongue(locking):
    path, model, _, _, before, result = locking
    f1, f2 = np.sqrt(scipy.linalg.eigvalsh(STIFFNESS)) / (2 * np.pi)
    assert result.found, result.reason
    assert 1.0 / result.period < f2 / 3 * (1 - 5e-3)
    q = _modal(model, result.z0)
    assert abs(q[1]) < 0.05 * abs(q[0])  # mode 1 dominates again
    assert result.detuned_hz > 3 * before.freq_hz  # the detuned resonance was never met
    ref_model = reference.read_model(path)
    z0 = result.z0.numpy()
    end = reference.flow(ref_model, z0, result.period)[0]
    assert np.linalg.norm(end - z0) < 1e-6 * np.linalg.norm(z0)
    # scipy's own orbit at this period from a single-mode guess: harmonic balance of the modal
    # Duffing oscillator q'' + w1^2 q + g q^3 = 0, g = k3 phi_1[0]^4, gives w^2 = w1^2 + 3/4 g A^2
    shapes = scipy.linalg.eigh(STIFFNESS)[1]
    phi = shapes[:, 0]
    omega, omega1 = 2 * np.pi / result.period, 2 * np.pi * f1
    amplitude = np.sqrt((omega ** 2 - omega1 ** 2) / (0.75 * K3 * phi[0] ** 4))
    guess = np.concatenate([amplitude * phi * np.sign(phi @ z0[:2]), np.zeros(2)])
    orbit = reference.orbit_at_period(ref_model, guess, result.period)
    assert orbit.residual < 1e-8
    assert abs(orbit.energy - model.energy(result.z0).item()) < 1e-5 * orbit.energy  # Newton tol 1e-6
    np.testing.assert_allclose(orbit.z0[:2], z0[:2], atol=1e-6 * np.abs(z0[:2]).max())


def test_continuing_from_the_detour_follows_the_softening_backbone(locking):
    _, _, problem, _, _, result = locking
    config = ContinuationConfig(stop=StopConfig(max_points=5), detection=DetectionConfig(enabled=False))
    beyond = list(Continuation(problem, result.z0, result.period, config))
    assert len(beyond) == 5
    assert np.all(np.diff([p.energy for p in beyond]) > 0) and np.all(np.diff([p.freq_hz for p in beyond]) < 0)


def test_the_detuned_model_moves_one_frequency_and_keeps_every_shape(locking):
    model = locking[1]
    detuned = detuned_model(model, 2, 0.9)
    original, moved = model.linear_modes(), detuned.linear_modes()
    np.testing.assert_allclose(moved.freq_hz, [original.freq_hz[0], 0.9], rtol=1e-12)
    np.testing.assert_allclose(np.abs(moved.shapes.T @ model.mass.detach().numpy() @ original.shapes), np.eye(2), atol=1e-12)
    assert list(detuned.elements) == list(model.elements)


@pytest.mark.parametrize("keyword, value, match", [("ratio", 0, "ratio"), ("margin", 0.0, "margin"),
                                                    ("detuning", 1.0, "detuning")])
def test_bad_arguments_are_named(locking, keyword, value, match):
    problem, points = locking[2], locking[3]
    arguments = {"mode": 2, "ratio": 3, "config": CONFIG, keyword: value}
    with pytest.raises(ValueError, match=match):
        past_tongue(problem, points[0].z0, points[0].period, **arguments)


def test_a_branch_started_from_the_detour_is_stored_like_any_other(locking, tmp_path):
    from torchnnm.continuation import StartGuess
    from torchnnm.nnm import compute_branch
    _, model, problem, _, _, result = locking
    energy = model.energy(result.z0).item()
    start = StartGuess(mode=1, z0=result.z0, period=result.period, energy=energy, phase_dof=problem.phase.dof)
    config = ContinuationConfig(stop=StopConfig(max_points=3), detection=DetectionConfig(enabled=False))
    stored = compute_branch(model, mode=1, config=config, integrator=problem.flow.integrator, start=start,
                            out=tmp_path / "beyond")
    assert len(stored.points) == 3 and abs(stored.points[0].energy - energy) < 1e-9 * energy
    assert (tmp_path / "beyond" / "branch.csv").is_file()
    with pytest.raises(ValueError, match="energy_start"):
        compute_branch(model, mode=1, config=config, start=start, energy_start=0.1)

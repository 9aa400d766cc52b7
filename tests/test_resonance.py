"""The internal-resonance watch: a narrow 3:1 tongue that multiplier counting steps over.

The model (``NARROW``) is a hardening oscillator weakly coupled to a second one tuned just above
three times its frequency: ``x1'' + 1.05 x1 - 0.05 x2 + x1^3 = 0``, ``x2'' + 9.65 x2 - 0.05 x1 = 0``.
As the NNM of mode 1 hardens, three times its frequency meets mode 2 (``f_2 / 3``) inside a
single default-size continuation step. The multiplier pair of mode 2 comes within 2e-3 of +1
and stays on the unit circle at both ends of the step, so no multiplier count changes there.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import torch

import reference
from conftest import model_toml
from torchnnm.continuation import Continuation, ContinuationConfig, ContinuationState, StopConfig, linear_mode_start
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.events import DetectionConfig, Probe
from torchnnm.resonance import ResonanceWatch, bracketed_resonance
from torchnnm.shooting import ShootingProblem, VelocityPhase
from torchnnm.tongues import follow_branch_points, resonance_ratio

NARROW = model_toml(np.eye(2), [[1.05, -0.05], [-0.05, 9.65]], [(["1:1"], 1.0)], dofs=["1:1", "2:1"],
                    name="narrow_tongue")


def test_rotation_of_a_linear_mode_is_the_exact_one():
    """On a linear model the monodromy is expm(A T); mode k rotates by exactly omega_k T."""
    mass = np.diag([2.0, 1.0, 1.5])
    stiffness = np.array([[30.0, -10.0, 0.0], [-10.0, 25.0, -5.0], [0.0, -5.0, 40.0]])
    eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass)
    omega = np.sqrt(eigenvalues)
    n, period = 3, 0.83
    system = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(mass, stiffness), np.zeros((n, n))]])
    monodromy = torch.tensor(scipy.linalg.expm(system * period))
    shapes_t = torch.tensor(shapes)
    watch = ResonanceWatch(numbers=np.arange(1, 4), freq_hz=omega / (2 * np.pi), shapes=shapes_t,
                           mass_shapes=torch.tensor(mass) @ shapes_t)
    sine, cosine = watch.rotation(monodromy)
    np.testing.assert_allclose(sine, np.sin(omega * period), atol=1e-12)
    np.testing.assert_allclose(cosine, np.cos(omega * period), atol=1e-12)


@pytest.fixture(scope="module")
def narrow_branch(tmp_path_factory):
    path = tmp_path_factory.mktemp("narrow") / "narrow.toml"
    path.write_text(NARROW)
    model = load_model(path)
    start = linear_mode_start(model, 1)
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-10, atol=1e-10))
    problem = ShootingProblem(flow, VelocityPhase(start.phase_dof, 2))
    config = ContinuationConfig(stop=StopConfig(energy_max=0.03, max_points=60))
    continuation = Continuation(problem, start.z0, start.period, config)
    return path, list(continuation), continuation


@pytest.fixture(scope="module")
def scipy_across_the_step(narrow_branch):
    """Independent reference across the step that holds the resonance: scipy's orbits (DOP853, via
    tests/reference.py) followed in energy from the point before it, at 12 energies to the point
    after it, as ``(energy, orbit, trace of the monodromy)``."""
    path, points, _ = narrow_branch
    after_point = next(e for p in points for e in p.events).after_point
    before, after = points[after_point], points[after_point + 1]
    model = reference.read_model(path)
    orbit = reference.orbit_at_energy(model, before.z0.numpy(), before.period, before.energy)
    walk = []
    for energy in np.geomspace(before.energy, after.energy, 12):
        orbit = reference.orbit_at_energy(model, orbit.z0, orbit.period, energy)
        walk.append((energy, orbit, np.trace(reference.flow(model, orbit.z0, orbit.period, with_monodromy=True)[1])))
    return walk


def test_the_watch_reports_the_tongue_between_the_points_that_bracket_it(narrow_branch, scipy_across_the_step):
    path, points, _ = narrow_branch
    f2_over_3 = np.sqrt(np.linalg.eigvalsh([[1.05, -0.05], [-0.05, 9.65]])[1]) / (2 * np.pi) / 3
    events = [e for p in points for e in p.events]
    assert len(events) == 1, [(e.type, e.detail) for e in events]  # the counts saw nothing
    event = events[0]
    assert event.type == "bp" and "mode 2 " in event.detail
    before, after = points[event.after_point], points[event.after_point + 1]
    assert before.freq_hz < f2_over_3 < after.freq_hz
    # following the family from the point before the event in energy, scipy's orbit locks onto
    # f_2 / 3 (the tongue) with the pair of mode 2 at +1 (trace 4)
    (_, _, first_trace), (_, last, last_trace) = scipy_across_the_step[0], scipy_across_the_step[-1]
    assert first_trace < 4.0 - 1e-3
    assert abs(last.freq_hz - f2_over_3) / f2_over_3 < 2e-4
    assert abs(last_trace - 4.0) < 1e-4


def _probe(point, watch):
    """What the resonance test needs of a converged point (the controller's probe)."""
    return Probe(energy=point.energy, freq_hz=point.freq_hz, period=point.period, arclength=point.arclength,
                 energy_slope=0.0, period_slope=0.0, floquet=point.floquet, z0=point.z0, tangent=point.tangent,
                 y=point.z0, resonance=watch.rotation(point.monodromy))


def test_a_bracketed_resonance_is_estimated_between_its_points_and_seeds_the_tongue(narrow_branch,
                                                                                  scipy_across_the_step):
    """With ``locate_resonances`` off the passage is reported from the two points alone. Reference:
    scipy's orbit across the step where the pair of mode 2 comes nearest +1 (trace of the monodromy
    nearest 4; the 12 energies lie about a tenth of the step apart). The secant estimate must place
    it to a tenth of the step, from
    the two points and from the controller's own step with ``locate_resonances`` off, and the
    tongue's seed from the nearer point must converge onto f_2 / 3 (the tongue)."""
    path, points, parent = narrow_branch
    f2_over_3 = np.sqrt(np.linalg.eigvalsh([[1.05, -0.05], [-0.05, 9.65]])[1]) / (2 * np.pi) / 3
    after_point = next(e for p in points for e in p.events).after_point
    before, after = points[after_point], points[after_point + 1]
    model = load_model(path)
    watch = ResonanceWatch.for_branch(model, points[0].z0, points[0].freq_hz, max_ratio=11.5, coupling_tol=1e-3)
    (position,) = watch.crossings(*watch.rotation(before.monodromy), *watch.rotation(after.monodromy))
    event = bracketed_resonance(position, watch, _probe(before, watch), _probe(after, watch), after_point=after_point)
    assert event.status == "bracketed" and event.mode == 2 and event.after_point == after_point
    passage = min(scipy_across_the_step, key=lambda sample: abs(sample[2] - 4.0))[0]
    assert abs(event.energy - passage) < 0.1 * (after.energy - before.energy)
    # the controller with locate_resonances off, one step from the point before (same step size)
    config = ContinuationConfig(stop=StopConfig(energy_max=0.03, max_points=60),
                                detection=DetectionConfig(locate_resonances=False))
    resumed = Continuation(parent.problem, before.z0, before.period, config,
                           resume=ContinuationState(before, after.step_size, parent.scaling),
                           watch_origin=(points[0].z0, points[0].freq_hz))
    step = next(iter(resumed))
    assert [(e.type, e.status, e.mode, e.after_point) for e in step.events] == [("bp", "bracketed", 2, after_point)]
    assert abs(step.events[0].energy - passage) < 0.1 * (step.energy - before.energy)
    nearer = before if abs(event.energy - before.energy) < abs(event.energy - after.energy) else after
    assert torch.equal(event.z0, nearer.z0) and event.period == nearer.period
    state = parent.tongue_state(event, energy_share=0.05, sign=1)
    assert state is not None
    assert abs(state.point.freq_hz - f2_over_3) < 5e-5 * f2_over_3
    end = reference.flow(reference.read_model(path), state.point.z0.numpy(), state.point.period)[0]
    assert np.linalg.norm(end - state.point.z0.numpy()) < 1e-6 * np.linalg.norm(state.point.z0.numpy())


def test_the_tongue_is_followed_from_the_resonance_by_a_seeded_jump(narrow_branch):
    """Both sides of the 3:1 tongue, started at the located resonance, against scipy's orbits.

    The tongue lies at f_2 / 3 while mode 2 takes up energy; the reference (scipy DOP853, via
    tests/reference.py) checks the periodicity of every tongue point with its own integrator, and
    re-converges the first, the middle and the last point of each side at their energies from a
    perturbed start.
    """
    path, points, parent = narrow_branch
    f2_over_3 = np.sqrt(np.linalg.eigvalsh([[1.05, -0.05], [-0.05, 9.65]])[1]) / (2 * np.pi) / 3
    model = load_model(path)
    events = [e for p in points for e in p.events]
    config = ContinuationConfig(stop=StopConfig(energy_max=0.08, max_points=8))
    branches = list(follow_branch_points(parent, events, config, max_points=8))
    assert [b.side for b in branches] == [1, -1] and all(b.event.mode == 2 for b in branches)
    assert resonance_ratio(model, branches[0].event) == 3
    ref_model = reference.read_model(path)
    shapes = model.linear_modes().shapes
    for branch in branches:
        assert len(branch.points) >= 4 and branch.points[-1].energy > 3 * branch.event.energy
        sampled = {0, len(branch.points) // 2, len(branch.points) - 1}
        for index, point in enumerate(branch.points):
            z0 = point.z0.numpy()
            assert abs(point.freq_hz - f2_over_3) < 5e-5 * f2_over_3  # the event is 1.2e-3 off
            end = reference.flow(ref_model, z0, point.period)[0]
            assert np.linalg.norm(end - z0) < 1e-6 * np.linalg.norm(z0)
            if index in sampled:
                orbit = reference.orbit_at_energy(ref_model, z0 * (1 + 1e-3), point.period, point.energy)
                assert abs(orbit.freq_hz - point.freq_hz) < 1e-7 * point.freq_hz
        # mode 2 takes up the energy: modal amplitude grows, with the side's sign
        q2 = np.array([shapes[:, 1] @ model.mass.detach().numpy() @ p.z0[:2].numpy() for p in branch.points])
        q1 = shapes[:, 0] @ model.mass.detach().numpy() @ branch.points[-1].z0[:2].numpy()
        assert np.all(np.diff(np.abs(q2)) > 0) and abs(q2[-1]) > 0.5 * abs(q1)
        assert np.sign(q2[-1] * q1) == -branch.side


def test_a_resumed_branch_watches_the_modes_its_first_point_chose():
    """The watch keeps mode 2 only while f2 / f <= max_ratio; on S11+ the frequency rises, so a
    bound between f2 / f at the first point and at a later one separates the two choices."""
    from dataclasses import replace

    from torchnnm.continuation import ContinuationState
    from torchnnm.events import DetectionConfig
    from torchnnm.examples import example_path

    model = load_model(example_path("twodof"))
    start = linear_mode_start(model, 1)
    problem = ShootingProblem(Flow(model, TorchdiffeqIntegrator(rtol=1e-8, atol=1e-8)),
                              VelocityPhase(start.phase_dof, 2))
    probe = ContinuationConfig(stop=StopConfig(energy_max=1.0, max_points=6), detection=DetectionConfig(enabled=False))
    points = list(Continuation(problem, start.z0, start.period, probe))
    f2 = model.linear_modes().freq_hz[1]
    first, later = f2 / points[0].freq_hz, f2 / points[-2].freq_hz  # the first point, the resume point
    assert later < first  # hardening
    config = replace(probe, detection=DetectionConfig(resonance_max_ratio=0.5 * (first + later)))
    uninterrupted = Continuation(problem, start.z0, start.period, config)
    reference = list(uninterrupted)
    state = ContinuationState(reference[-2], config.step.ds, uninterrupted.scaling)
    origin = (reference[0].z0, reference[0].freq_hz)
    resumed = Continuation(problem, start.z0, start.period, config, resume=state, watch_origin=origin)
    naive = Continuation(problem, start.z0, start.period, config, resume=state)
    list(resumed), list(naive)
    assert list(uninterrupted.watched_modes) == list(resumed.watched_modes) == []
    assert list(naive.watched_modes) == [2]  # what the resume used to watch

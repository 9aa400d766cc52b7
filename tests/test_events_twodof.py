"""Stability changes of the seed's 2-DOF system (Eq. 2) against the independent scipy reference.

For a 2-DOF conservative system the monodromy has eigenvalues {1, 1, mu, 1/mu}, so a non-trivial
pair collides at +1 exactly where ``trace(Phi) = 4`` and at -1 where ``trace(Phi) = 0``; the
reference (tests/reference.py: scipy DOP853 + least squares, no torchnnm numerics) finds the
orbit at a given energy, and ``brentq`` on the energy finds where the trace crosses.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

import reference
from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.motion import harmonic_content, sample_orbit
from torchnnm.shooting import ShootingProblem, VelocityPhase


# The events are checked to 1e-4; at 1e-9 (or 1e-8) dopri5 moves the bp by ~1e-6 of its energy.
INTEGRATOR_TOL = 1e-9


def _s11p(energy_max: float):
    model = load_model(example_path("twodof"))
    start = linear_mode_start(model, 1)
    flow = Flow(model, TorchdiffeqIntegrator(rtol=INTEGRATOR_TOL, atol=INTEGRATOR_TOL))
    problem = ShootingProblem(flow, VelocityPhase(start.phase_dof, 2))
    config = ContinuationConfig(stop=StopConfig(energy_max=energy_max, max_points=400))
    continuation = Continuation(problem, start.z0, start.period, config)
    return flow, list(continuation), continuation


def _reference_crossing(event, target_trace: float, before=None, after=None) -> tuple[float, float]:
    """Energy and frequency where the reference's trace(Phi) equals ``target_trace``.

    The reference orbit is found from the event's own state; or, when the branch points
    ``before`` and ``after`` the event are given, followed from ``before`` towards ``after`` in 40
    energy steps (each solve starting from the last), and the crossing is bracketed on that path.
    At a branch point two families meet, and a guess from a point alone can land on the
    bifurcating one (measured at S11+'s bp at 2730.8 J: from the neighbouring point's state the
    solver reached the other family 0.05 % below the bp, with trace 3.989 instead of 4.006).
    """
    model = reference.read_model(example_path("twodof"))

    def trace_minus_target(orbit) -> float:
        _, monodromy = reference.flow(model, orbit.z0, orbit.period, with_monodromy=True)
        return float(np.trace(monodromy)) - target_trace

    guess = (event.z0.numpy(), event.period)
    low, high = event.energy * 0.995, event.energy * 1.005
    if before is not None:
        previous = reference.orbit_at_energy(model, before.z0.numpy(), before.period, before.energy)
        for energy in np.linspace(before.energy, after.energy, 41)[1:]:
            orbit = reference.orbit_at_energy(model, previous.z0, previous.period, energy)
            if np.sign(trace_minus_target(orbit)) != np.sign(trace_minus_target(previous)):
                guess, low, high = (previous.z0, previous.period), *sorted((previous.energy, energy))
                break
            previous = orbit
        else:
            raise AssertionError(f"the reference trace does not reach {target_trace} between the points "
                                 f"around the {event.type} at {event.energy:.6g} J")

    def at(energy: float):
        return reference.orbit_at_energy(model, *guess, energy)

    energy = brentq(lambda e: trace_minus_target(at(e)), low, high, xtol=1e-9 * event.energy)
    return energy, at(energy).freq_hz


def _reference_energy_fold(event, before, after) -> tuple[float, float]:
    """Energy and frequency of the extremum of the reference's energy over the period between the
    branch points ``before`` and ``after`` (orbits at a given period stay isolated at a fold); a
    maximum if the branch's turning point lies above both points."""
    model = reference.read_model(example_path("twodof"))

    def orbit(period: float):
        weight = (period - before.period) / (after.period - before.period)
        guess = (1 - weight) * before.z0.numpy() + weight * after.z0.numpy()
        return reference.orbit_at_period(model, guess, period)

    sign = -1.0 if event.energy > max(before.energy, after.energy) else 1.0
    found = minimize_scalar(lambda period: sign * orbit(period).energy,
                            bounds=sorted((before.period, after.period)), method="bounded",
                            options={"xatol": 1e-12})
    extremum = orbit(found.x)
    return extremum.energy, 1.0 / extremum.period


@pytest.fixture(scope="module")
def s11p_to_60():
    return _s11p(60.0)


def test_first_stability_change_of_s11p_is_a_located_branch_point(s11p_to_60):
    _, points, _ = s11p_to_60
    events = [e for p in points for e in p.events]
    assert [(e.type, e.status) for e in events] == [("bp", "located")]
    event = events[0]
    energy, freq = _reference_crossing(event, 4.0)
    assert abs(event.energy - energy) / energy < 1e-4
    assert abs(event.freq_hz - freq) / freq < 1e-4
    assert all(p.stable for p in points if p.energy < event.energy)
    assert not any(p.stable for p in points if p.energy > event.energy * 1.01)


@pytest.mark.slow
def test_s11p_to_1e4_events_turning_point_and_3to1_tongue():
    flow, points, continuation = _s11p(1e4)
    energies = np.array([p.energy for p in points])
    assert energies.max() >= 1e4 or "max_points" in continuation.stop_reason
    events = [e for p in points for e in p.events]
    assert any(e.type == "fold" and e.detail.startswith("energy fold") for e in events), events
    by_index = {p.index: p for p in points}
    for event in (e for e in events if e.type in ("bp", "pd")):
        assert event.status == "located"
        energy, freq = _reference_crossing(event, 4.0 if event.type == "bp" else 0.0,
                                           by_index[event.after_point], by_index[event.after_point + 1])
        assert abs(event.energy - energy) / energy < 1e-4, (event, energy)
        assert abs(event.freq_hz - freq) / freq < 1e-4, (event, freq)
    energy_folds = [e for e in events if e.type == "fold" and e.detail.startswith("energy fold")]
    for event in energy_folds:
        energy, freq = _reference_energy_fold(event, by_index[event.after_point], by_index[event.after_point + 1])
        assert abs(event.energy - energy) / energy < 1e-4, (event, energy)
        assert abs(event.freq_hz - freq) / freq < 1e-4, (event, freq)
    # Along the tongue the third harmonic of x1 grows from nothing to dominant.
    ratios = []
    for point in points:
        content = harmonic_content(sample_orbit(flow, point.z0, point.period, n_samples=64), n_harmonics=5)
        ratios.append(content.amplitudes[0, 3] / content.amplitudes[0, 1])
    assert ratios[0] < 1e-3
    assert max(ratios) > 1.0

"""Events located along branches, checked against independent scipy computations."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pytest
import torch
from scipy.optimize import brentq

from floquet_references import duffing_period, duffing_quintic_period, hill_trace
from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.elements import AbstractElement, ConnectionElement, CubicSpring
from torchnnm.events import write_events_csv
from torchnnm.flow import Flow
from torchnnm.integrators import FixedStepDopri8Integrator, TorchdiffeqIntegrator
from torchnnm.model import StructuralModel
from torchnnm.newton import NewtonConfig
from torchnnm.shooting import ShootingProblem, VelocityPhase


# Events are checked to 1e-4 and frequencies to 1e-6; dopri5 at 1e-9 moves them by ~1e-6 and ~1e-9.
INTEGRATOR_TOL = 1e-9


class QuadraticCoupling(AbstractElement):
    """Potential ``c x_a x_b^2`` (a test element that is not a connection: generic autograd path)."""

    type_name = "test_quadratic_coupling"

    def __init__(self, n_dofs: int, a: int, b: int, c: float) -> None:
        super().__init__(n_dofs, [a, b])
        self.c = c

    def force(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        a, b = self.dofs
        force = torch.zeros_like(x)
        force = force + torch.nn.functional.one_hot(torch.tensor(a), self.n_dofs).to(x) * (self.c * x[..., b] ** 2).unsqueeze(-1)
        force = force + torch.nn.functional.one_hot(torch.tensor(b), self.n_dofs).to(x) * (2 * self.c * x[..., a] * x[..., b]).unsqueeze(-1)
        return force

    def potential(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.dofs
        return self.c * x[..., a] * x[..., b] ** 2

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int):
        raise NotImplementedError


class QuinticSpring(ConnectionElement):
    """``k3 d^3 + k5 d^5``: hardening then softening, so the frequency has a maximum (a fold)."""

    type_name = "test_quintic_spring"

    def __init__(self, n_dofs: int, dofs: Sequence[int], k3: float, k5: float) -> None:
        super().__init__(n_dofs, dofs)
        self.k3, self.k5 = k3, k5

    def law(self, d, d_dot):
        return self.k3 * d**3 + self.k5 * d**5

    def law_potential(self, d):
        return 0.25 * self.k3 * d**4 + self.k5 * d**6 / 6.0

    @classmethod
    def from_spec(cls, spec, resolve_dof, n_dofs):
        raise NotImplementedError


def _run(model: StructuralModel, mode: int, energy_max: float, *, max_points: int = 60,
         freq_min: float = 0.0, energy_start: float | None = None, reuse_final_jacobian: bool = False):
    guess = linear_mode_start(model, mode, energy=energy_start)
    problem = ShootingProblem(Flow(model, TorchdiffeqIntegrator(rtol=INTEGRATOR_TOL, atol=INTEGRATOR_TOL)),
                              VelocityPhase(guess.phase_dof, model.n_dofs))
    config = ContinuationConfig(stop=StopConfig(energy_max=energy_max, max_points=max_points,
                                                freq_min_hz=freq_min),
                                newton=NewtonConfig(reuse_final_jacobian=reuse_final_jacobian))
    continuation = Continuation(problem, guess.z0, guess.period, config)
    points = list(continuation)
    return points, [event for point in points for event in point.events]


@pytest.fixture(scope="module")
def period_doubling_branch():
    # x1'' + x1 + x1^3 + c x2^2 = 0,  x2'' + w0^2 x2 + 2 c x1 x2 = 0 with w0 = 0.7, c = 0.2.
    w0, c = 0.7, 0.2
    model = StructuralModel(torch.eye(2, dtype=torch.float64),
                            torch.diag(torch.tensor([1.0, w0**2], dtype=torch.float64)),
                            [CubicSpring(2, [0], 1.0), QuadraticCoupling(2, 0, 1, c)])
    return (w0, c), _run(model, 2, energy_max=6.0, energy_start=0.1)


def test_period_doubling_enter_and_exit_located_against_hill_equation(period_doubling_branch):
    (w0, c), (points, events) = period_doubling_branch
    doublings = [e for e in events if e.type == "pd"]
    assert [e.status for e in doublings] == ["located", "located"]
    for event, bracket in zip(doublings, [(0.4, 1.0), (1.2, 2.2)]):
        amplitude = brentq(lambda a: hill_trace(a, w0, c) + 2.0, *bracket, xtol=1e-13)
        energy = 0.5 * amplitude**2 + 0.25 * amplitude**4
        assert abs(event.energy - energy) / energy < 1e-4
        assert abs(event.freq_hz - 1.0 / duffing_period(amplitude)) * duffing_period(amplitude) < 1e-4
    assert not [e for e in events if e.type in ("bp", "ns")]
    # Stability flags switch at the events: unstable strictly between them.
    unstable = [p.index for p in points if not p.stable]
    assert unstable and all(doublings[0].after_point < i <= doublings[1].after_point for i in unstable)


@pytest.mark.parametrize("reuse_final_jacobian", [False, True])
def test_branch_point_of_linearly_coupled_duffing_pair_against_hill_equation(reuse_final_jacobian):
    # Two identical Duffing oscillators, coupling -0.2: the in-phase NNM (mode 2) loses stability
    # where the antisymmetric Hill equation w'' + (0.6 + 3 u^2) w = 0 has trace +2. With the last
    # iterate's Jacobian kept, stability comes from a monodromy one small correction away.
    stiffness = torch.tensor([[0.8, 0.2], [0.2, 0.8]], dtype=torch.float64)
    model = StructuralModel(torch.eye(2, dtype=torch.float64), stiffness,
                            [CubicSpring(2, [0], 1.0), CubicSpring(2, [1], 1.0)])
    points, events = _run(model, 2, energy_max=3.0, energy_start=0.05, reuse_final_jacobian=reuse_final_jacobian)
    branch_points = [e for e in events if e.type == "bp"]
    assert len(branch_points) == 1 and branch_points[0].status == "located"
    amplitude = brentq(lambda a: hill_trace(a, np.sqrt(0.6), 1.0, parametric_power=2) - 2.0, 0.2, 1.2, xtol=1e-13)
    energy = 2.0 * (0.5 * amplitude**2 + 0.25 * amplitude**4)
    assert abs(branch_points[0].energy - energy) / energy < 1e-4


def test_frequency_fold_located_against_energy_integral(tmp_path):
    k3, k5 = 1.0, -0.1
    model = StructuralModel([[1.0]], [[1.0]], [QuinticSpring(1, [0], k3, k5)])
    # the fold is at 8.52 J (below: the closed form); the branch used to reach it only by overshooting 8 J
    points, events = _run(model, 1, energy_max=12.0, max_points=80, freq_min=0.05, energy_start=0.5)
    folds = [e for e in events if e.type == "fold"]
    assert len(folds) == 1 and folds[0].detail == "frequency fold" and folds[0].status == "located"

    def slope(a: float, h: float = 1e-5) -> float:
        return (duffing_quintic_period(a + h, k3, k5) - duffing_quintic_period(a - h, k3, k5)) / (2 * h)

    amplitude = brentq(slope, 0.5, 3.0, xtol=1e-12)
    energy = 0.5 * amplitude**2 + 0.25 * k3 * amplitude**4 + k5 * amplitude**6 / 6.0
    assert abs(folds[0].energy - energy) / energy < 1e-4
    assert abs(folds[0].freq_hz * duffing_quintic_period(amplitude, k3, k5) - 1.0) < 1e-6
    write_events_csv(events, tmp_path / "events.csv")
    header = (tmp_path / "events.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["type", "energy", "freq_hz", "arclength", "status"]


def test_stability_change_at_an_energy_fold_is_reported_as_the_fold_only():
    from torchnnm.continuation.controller import _merge_fold_crossings
    from torchnnm.events import Event

    def event(kind: str, detail: str, energy: float) -> Event:
        return Event(kind, "located", detail, 3, energy, 0.2, 5.0, 1.0, np.array([1 + 0j]),
                     np.array([1 + 0j]), torch.zeros(2), torch.zeros(3))

    merged = _merge_fold_crossings([event("fold", "energy fold", 4680.546279),
                                    event("bp", "1 pair at +1", 4680.546293)], 1e-5)
    assert [(e.type, e.detail) for e in merged] == [("fold", "energy fold (stability changes here)")]
    separate = _merge_fold_crossings([event("fold", "energy fold", 100.0), event("bp", "x", 40.97)], 1e-5)
    assert [e.type for e in separate] == ["fold", "bp"]


def test_no_event_on_an_exactly_linear_branch():
    """Mode 1 of a uniform chain with the cubic spring across its symmetry plane never stretches the
    spring: the NNM is the linear mode at every energy, the frequency constant to round-off, and
    detection must not turn that round-off into folds (16 'frequency folds' were reported)."""
    n = 10
    stiffness = 2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    model = StructuralModel(np.eye(n), stiffness, [CubicSpring(n, [4, 5], -0.05)])
    guess = linear_mode_start(model, 1, energy=1e-4)
    problem = ShootingProblem(Flow(model, FixedStepDopri8Integrator()), VelocityPhase(guess.phase_dof, n))
    continuation = Continuation(problem, guess.z0, guess.period, ContinuationConfig(stop=StopConfig(energy_max=100.0)))
    points = list(continuation)
    assert continuation.stop_reason == "energy_max=100 reached"
    linear_hz = float(np.sqrt(np.linalg.eigvalsh(stiffness)[0])) / (2 * np.pi)
    assert max(abs(p.freq_hz / linear_hz - 1.0) for p in points) < 1e-12
    assert [e for p in points for e in p.events] == []


def test_a_krein_collision_is_located_on_its_discriminant_against_the_closed_form():
    """Two oscillators of opposite Krein signature, ``H = w1 (q1^2 + p1^2) / 2 - w2 (q2^2 + p2^2) / 2
    + s q1 q2``: the eigenvalues ``l`` of the flow satisfy ``(l^2 + w1^2)(l^2 + w2^2) + w1 w2 s^2 = 0``,
    so the multipliers ``exp(l T)`` collide on the unit circle and leave it as a quadruplet at
    ``s* = |w1^2 - w2^2| / (2 sqrt(w1 w2))``. The Krein discriminant passes zero there linearly,
    so the collision is located to ``locate_tol`` in fewer probes than halving the bracket on the
    multiplier count would take."""
    from scipy.linalg import expm

    from torchnnm.events import DetectionConfig, Probe, krein_discriminant, shrink_bracket
    from torchnnm.floquet import FloquetResult

    w1, w2, period = 1.0, 1.2, 1.0
    collision = abs(w1**2 - w2**2) / (2 * np.sqrt(w1 * w2))
    low, high = 0.5 * collision, 1.5 * collision

    def probe(sigma: float) -> Probe:
        s = low + sigma * (high - low)
        rate = np.array([[0, w1, 0, 0], [-w1, 0, -s, 0], [0, 0, 0, -w2], [-s, 0, w2, 0]], dtype=float)
        multipliers = np.linalg.eigvals(expm(rate * period))
        multipliers = multipliers[np.lexsort((np.abs(multipliers), np.angle(multipliers)))]
        outside = (np.abs(multipliers) > 1 + 1e-9) & (np.abs(multipliers.imag) > 1e-12)
        floquet = FloquetResult(multipliers, np.ones(2, dtype=complex), 0.0, 0, 0, int(outside.sum()), True)
        return Probe(energy=s, freq_hz=1.0, period=period, arclength=sigma, energy_slope=1.0, period_slope=1.0,
                     floquet=floquet, z0=torch.zeros(2), tangent=torch.ones(1, dtype=torch.float64),
                     y=torch.tensor([sigma], dtype=torch.float64))

    a, b = probe(0.0), probe(1.0)
    assert (a.floquet.n_complex, b.floquet.n_complex) == (0, 2)
    assert krein_discriminant(a, 0.0) < 0 < krein_discriminant(b, float(np.angle(b.floquet.multipliers).max()))
    probes = []

    def probe_at(sigma: float, guess: torch.Tensor, with_floquet: bool) -> Probe:
        probes.append(sigma)
        return probe(sigma)

    config = DetectionConfig()
    bracket = shrink_bracket("ns", a, b, 0.0, 1.0, probe_at, scale=1.0, config=config)
    located = low + 0.5 * (bracket.low + bracket.high) * (high - low)
    print(f"collision at s = {located:.9f} (closed form {collision:.9f}) after {len(probes)} probes")
    assert bracket.status == "located"
    assert bracket.high - bracket.low <= config.locate_tol
    assert bracket.low_probe.floquet.n_complex == 0 and bracket.high_probe.floquet.n_complex == 2
    assert abs(located - collision) <= config.locate_tol * (high - low)
    assert len(probes) < np.log2(1.0 / config.locate_tol)

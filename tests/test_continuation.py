"""Pseudo-arclength continuation against closed forms, the seed's 2-DOF backbones, an independent
scipy shooting reference (tests/reference.py), and invariance to DOF order and units."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

import reference
from conftest import chain_matrices, duffing_period, model_toml, write_model
from torchnnm.continuation import (
    Continuation,
    ContinuationConfig,
    StepSizeConfig,
    StopConfig,
    linear_mode_start,
)
from torchnnm.elements import ELEMENT_TYPES
from torchnnm.events import DetectionConfig
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import FixedStepDopri8Integrator, TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.newton import NewtonConfig
from torchnnm.nnm import compute_branch
from torchnnm.shooting import ShootingProblem, VelocityPhase

F64 = torch.float64
LINEAR_HZ = {1: 1 / (2 * math.pi), 2: math.sqrt(3) / (2 * math.pi)}
#: Bifurcation detection is another module's subject; off here it saves localisation steps.
NO_EVENTS = DetectionConfig(enabled=False)


def continue_branch(model, mode, config, integrator=None, *, z0=None, period=None):
    """Run the continuation from linear mode ``mode`` (or from ``(z0, period)``); points and reason."""
    start = linear_mode_start(model, mode)
    integrator = integrator if integrator is not None else TorchdiffeqIntegrator()
    problem = ShootingProblem(Flow(model, integrator), VelocityPhase(start.phase_dof, model.n_dofs))
    continuation = Continuation(problem, start.z0 if z0 is None else z0,
                                start.period if period is None else period, config)
    points = list(continuation)
    return points, continuation.stop_reason


# ---------------------------------------------------------------------------------------------
# 1-DOF Duffing: every continued point against the elliptic-integral period


def test_duffing_branch_periods_are_exact(duffing_model):
    config = ContinuationConfig(newton=NewtonConfig(tol=1e-10),
                                step=StepSizeConfig(ds=0.25, ds_max=0.25),
                                stop=StopConfig(max_points=4), detection=NO_EVENTS)
    z0 = torch.tensor([1.0, 0.0], dtype=F64)
    points, reason = continue_branch(duffing_model, 1, config,
                                     TorchdiffeqIntegrator(rtol=1e-11, atol=1e-11),
                                     z0=z0, period=duffing_period(1.0))
    assert len(points) == 4, reason
    assert points[-1].z0[0].item() > 1.5  # period 30 % below the linear one
    for point in points:
        amplitude = point.z0[0].item()
        assert abs(point.z0[1].item()) < 1e-10 * amplitude
        assert point.energy == pytest.approx(amplitude**2 / 2 + amplitude**4 / 4, rel=1e-13)
        exact = duffing_period(amplitude)
        assert abs(point.period - exact) / exact < 1e-8, point
        assert point.freq_hz == pytest.approx(1 / point.period, rel=1e-15)


def _duffing_controls(duffing_model, **config):
    z0 = torch.tensor([0.3, 0.0], dtype=F64)
    return continue_branch(duffing_model, 1, ContinuationConfig(detection=NO_EVENTS, **config),
                           TorchdiffeqIntegrator(rtol=1e-8, atol=1e-8), z0=z0,
                           period=duffing_period(0.3))


def test_max_points_and_frequency_stops(duffing_model):
    points, reason = _duffing_controls(duffing_model, stop=StopConfig(max_points=3))
    assert len(points) == 3 and "max_points=3" in reason
    f0 = 1 / duffing_period(0.3)
    points, reason = _duffing_controls(duffing_model, step=StepSizeConfig(ds=0.2, ds_max=0.2),
                                       stop=StopConfig(freq_max_hz=1.01 * f0))
    assert "frequency" in reason
    assert points[-1].freq_hz > 1.01 * f0 > points[-2].freq_hz  # stops after the first point beyond


def test_branch_jumping_guard_and_clean_stop_below_ds_min(duffing_model):
    """A guard that rejects every turn makes the step shrink to ds_min, then stop with a reason."""
    points, reason = _duffing_controls(duffing_model, max_turn_deg=1e-4,
                                       step=StepSizeConfig(ds=0.2, ds_min=0.04, ds_max=0.2))
    assert len(points) == 1
    assert "ds_min=0.04" in reason and "tangent turned" in reason


def test_first_point_failure_is_reported(duffing_model):
    points, reason = _duffing_controls(duffing_model, newton=NewtonConfig(tol=1e-14, max_iterations=2))
    assert points == [] and "first point did not converge" in reason


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"ds": 0.5, "ds_max": 0.25}, "ds_min <= ds <= ds_max"),
    ({"shrink": 1.5}, "0 < shrink < 1"),
])
def test_step_config_is_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StepSizeConfig(**kwargs)


def test_stop_and_continuation_configs_are_validated():
    with pytest.raises(ValueError, match="energy_min < energy_max"):
        StopConfig(energy_min=2.0, energy_max=1.0)
    with pytest.raises(ValueError, match="max_turn_deg"):
        ContinuationConfig(max_turn_deg=0.0)


# ---------------------------------------------------------------------------------------------
# The seed's 2-DOF example (Eq. 2): S11+ (mode 1) and S11- (mode 2) up to energy 100


@pytest.fixture(scope="module")
def twodof_backbones():
    model = load_model(example_path("twodof"))
    config = ContinuationConfig(step=StepSizeConfig(ds_max=0.5), stop=StopConfig(energy_max=100.0),
                                detection=NO_EVENTS)
    integrator = TorchdiffeqIntegrator(rtol=1e-8, atol=1e-8)
    return model, {mode: continue_branch(model, mode, config, integrator) for mode in (1, 2)}


@pytest.mark.parametrize("mode", [1, 2])
def test_twodof_backbones_start_at_linear_frequencies_and_harden(twodof_backbones, mode):
    _, branches = twodof_backbones
    points, reason = branches[mode]
    assert "energy_max" in reason
    freq = np.array([p.freq_hz for p in points])
    energy = np.array([p.energy for p in points])
    assert energy[0] < 1e-2 and energy[-1] >= 100.0
    assert freq[0] == pytest.approx(LINEAR_HZ[mode], rel=1e-4)
    assert (np.diff(energy) > 0).all() and (np.diff(freq) > 0).all()  # monotonic hardening
    assert freq[-1] > (1.25 if mode == 1 else 1.8) * LINEAR_HZ[mode]
    assert all(p.harmonic == 1 and p.residual < 1e-6 for p in points)
    assert (np.array([p.step_size for p in points[1:]]) > 0.05).any()  # the step grew


@pytest.mark.parametrize("mode", [1, 2])
def test_twodof_orbits_conserve_energy(twodof_backbones, mode):
    """Energy along 32 samples of the middle and the last orbit (the S11- one at energy ~200 once
    exposed interpolated samples, see test_flow.py)."""
    model, branches = twodof_backbones
    points, _ = branches[mode]
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-10, atol=1e-10))
    for point in (points[len(points) // 2], points[-1]):
        samples = flow.evaluate(point.z0, point.period, with_monodromy=False,
                                fractions=[k / 32 for k in range(1, 33)]).samples
        energy = model.energy(samples)
        assert ((energy - point.energy).abs().max() / point.energy).item() < 1e-8
        assert ((samples[-1] - point.z0).norm() / point.z0.norm()).item() < 1e-6


@pytest.mark.parametrize("mode", [1, 2])
def test_twodof_sensitivities_at_the_top_of_the_backbone(twodof_backbones, mode):
    model, branches = twodof_backbones
    points, _ = branches[mode]
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-10, atol=1e-10))
    top = points[-1]
    batched = flow.evaluate(top.z0, top.period).monodromy
    difference, _ = flow.monodromy_finite_difference(top.z0, top.period, relative_step=1e-5)
    assert ((batched - difference).abs().max() / batched.abs().max()).item() < 1e-7
    # conservative periodic orbit: a pair of Floquet multipliers at +1
    multipliers = torch.linalg.eigvals(top.monodromy)
    assert int(((multipliers - 1).abs() < 1e-3).sum()) == 2


# ---------------------------------------------------------------------------------------------
# Accuracy against the independent scipy shooting reference, DEFAULT settings


def _assert_matches_reference(path: Path, points, every: int = 1, rel: float = 1e-6) -> float:
    """Each (every-th) point's frequency equals the reference's at the same energy; max error."""
    ref_model = reference.read_model(path)
    worst = 0.0
    for index in sorted(set(range(0, len(points), every)) | {len(points) - 1}):
        point = points[index]
        assert ref_model.energy(point.z0.numpy()) == pytest.approx(point.energy, rel=1e-12)
        orbit = reference.orbit_at_energy(ref_model, point.z0.numpy(), point.period)
        assert orbit.residual < 1e-9 and orbit.energy == pytest.approx(point.energy, rel=1e-10)
        error = abs(point.freq_hz - orbit.freq_hz) / orbit.freq_hz
        worst = max(worst, error)
        assert error < rel, (point.index, point.energy, point.freq_hz, orbit.freq_hz)
    return worst


def test_reference_reproduces_the_duffing_closed_form(tmp_path):
    """The reference itself is checked on x'' + x + x^3 = 0: period at a given energy."""
    path = write_model(tmp_path, model_toml([[1.0]], [[1.0]], [(["0"], 1.0)]))
    model = reference.read_model(path)
    amplitude = 1.7
    energy = amplitude**2 / 2 + amplitude**4 / 4
    guess = np.array([1.6, 0.05])  # off the orbit, off the phase condition, wrong energy
    orbit = reference.orbit_at_energy(model, guess, 5.0, energy)
    assert orbit.energy == pytest.approx(energy, rel=1e-13)
    assert orbit.z0[0] == pytest.approx(amplitude, rel=1e-10) and abs(orbit.z0[1]) < 1e-10
    assert orbit.period == pytest.approx(duffing_period(amplitude), rel=1e-10)


@pytest.fixture(scope="module")
def chain_file(tmp_path_factory) -> Path:
    """3-DOF fixed-fixed chain, unequal masses, a hardening relative cubic spring between DOFs
    1 and 2 and a softer one to ground at DOF 3."""
    _, stiffness = chain_matrices(3)
    text = model_toml(np.diag([1.0, 1.5, 2.0]), stiffness, [(["1:1", "2:1"], 2.0), (["3:1"], 0.5)],
                      dofs=["1:1", "2:1", "3:1"], name="chain3")
    return write_model(tmp_path_factory.mktemp("chain"), text)


def _nonlinear_segment(path: Path, mode: int, energy_start: float, points: int):
    """A few default-settings steps from the linear-mode guess at ``energy_start`` (nonlinear
    regime), so the default test run checks accuracy where it matters at a small cost."""
    model = load_model(path)
    start = linear_mode_start(model, mode, energy=energy_start)
    config = ContinuationConfig(stop=StopConfig(max_points=points), detection=NO_EVENTS)
    return continue_branch(model, mode, config, z0=start.z0, period=start.period)


@pytest.mark.parametrize("mode", [1, 2])
def test_twodof_default_settings_match_reference(mode):
    path = example_path("twodof")
    points, reason = _nonlinear_segment(path, mode, 1.0, 4)
    assert len(points) == 4, reason
    assert points[-1].energy > 1.5 * points[0].energy
    _assert_matches_reference(path, points, every=2)


def test_chain_default_settings_match_reference(chain_file):
    points, reason = _nonlinear_segment(chain_file, 1, 0.3, 3)
    assert len(points) == 3, reason
    linear_hz = load_model(chain_file).linear_modes().freq_hz[0]
    assert points[0].freq_hz > 1.01 * linear_hz  # well inside the nonlinear regime
    _assert_matches_reference(chain_file, points, every=2)


@pytest.mark.slow
@pytest.mark.parametrize("mode", [1, 2])
def test_twodof_default_settings_match_reference_up_to_energy_100(mode):
    """Every point of both backbones, all settings default (run with -s to see the figures)."""
    path = example_path("twodof")
    points, reason = continue_branch(load_model(path), mode,
                                     ContinuationConfig(stop=StopConfig(energy_max=100.0)))
    assert "energy_max" in reason
    worst = _assert_matches_reference(path, points)
    print(f"\ntwodof mode {mode}: {len(points)} points, energy {points[0].energy:.3g}.."
          f"{points[-1].energy:.3g}, max relative frequency error vs reference {worst:.2e}")


@pytest.mark.slow
@pytest.mark.parametrize("mode", [1, 2, 3])
def test_chain_default_settings_match_reference_up_to_energy_10(chain_file, mode):
    points, reason = continue_branch(load_model(chain_file), mode,
                                     ContinuationConfig(stop=StopConfig(energy_max=10.0)))
    assert "energy_max" in reason
    worst = _assert_matches_reference(chain_file, points, every=2)
    print(f"\nchain3 mode {mode}: {len(points)} points, energy {points[0].energy:.3g}.."
          f"{points[-1].energy:.3g}, max relative frequency error vs reference {worst:.2e}")


def _softening_chain(tmp_path):
    """Issue 15's 10-DOF fixed-fixed chain (the peers' ``chain``): unit masses and springs, a
    softening cubic spring k3 = -0.05 between DOFs 5 and 6."""
    mass, stiffness = chain_matrices(10)
    return write_model(tmp_path, model_toml(mass, stiffness, [(["4", "5"], -0.05)], name="softening_chain"))


def test_softening_chain_continues_past_the_old_crash_energies_and_matches_reference(tmp_path):
    """Mode 2 to 13 J with the default integrator: torchdiffeq used to fail with 'underflow in dt'
    at 9.68 J (11.98 J with a smaller ds_max) and take the run down."""
    path = _softening_chain(tmp_path)
    points, reason = continue_branch(load_model(path), 2, ContinuationConfig(stop=StopConfig(energy_max=13.0)),
                                     FixedStepDopri8Integrator())
    assert reason == "energy_max=13 reached", reason
    worst = _assert_matches_reference(path, points, every=3)
    print(f"\nsoftening chain mode 2: {len(points)} points to {points[-1].energy:.4g} J, "
          f"max relative frequency error vs reference {worst:.2e}")


@pytest.mark.slow
def test_softening_chain_with_torchdiffeq_continues_past_the_old_crash_energies(tmp_path):
    """The same with torchdiffeq's adaptive dopri8, whose step underflow is now a rejected step."""
    path = _softening_chain(tmp_path)
    points, reason = continue_branch(load_model(path), 2, ContinuationConfig(stop=StopConfig(energy_max=13.0)))
    assert reason == "energy_max=13 reached", reason
    _assert_matches_reference(path, points, every=5)


@pytest.mark.slow
def test_uniform_chain_hardening_mode_1_reaches_its_target_through_named_resonances(tmp_path):
    """Issue 15's uniform chain (nearly commensurate modes, w_k / w_1 = 1.994, 2.978, ...): 20 unit
    masses and springs, a hardening cubic spring to ground at DOF 5. Mode 1 reaches 10 J; the
    resonances it passes are named as internal resonances with their mode; the branch is the
    reference's NNM."""
    mass, stiffness = chain_matrices(20)
    path = write_model(tmp_path, model_toml(mass, stiffness, [(["4"], 1.0)], name="uniform20"))
    model = load_model(path)
    start = linear_mode_start(model, 1)
    problem = ShootingProblem(Flow(model, FixedStepDopri8Integrator()), VelocityPhase(start.phase_dof, model.n_dofs))
    continuation = Continuation(problem, start.z0, start.period,
                                ContinuationConfig(stop=StopConfig(energy_max=10.0, max_points=200)))
    points = list(continuation)
    assert continuation.stop_reason == "energy_max=10 reached", continuation.stop_reason
    named = [e for p in points for e in p.events if "internal resonance" in e.detail]
    assert named and all(e.mode is not None and e.mode > 1 for e in named)
    _assert_matches_reference(path, points, every=8)


# ---------------------------------------------------------------------------------------------
# Invariance to DOF ordering and to a uniform change of units (same settings as the fixture above)

LENGTH_FACTOR, MASS_FACTOR = 10.0, 3.0  # x -> c x, M, K -> a M, a K; k3 -> a k3 / c^2; E -> a c^2 E
EYE = [[1.0, 0.0], [0.0, 1.0]]
STIFFNESS = [[2.0, -1.0], [-1.0, 2.0]]
#: variant model file, energy scale, and the map of a variant state (2n,) to the base model's state
VARIANTS = {
    # the nonlinear DOF becomes the second one (K is unchanged by the swap)
    "permuted": (model_toml(EYE, STIFFNESS, [(["1:1"], 0.5)], dofs=["2:1", "1:1"]), 1.0,
                 lambda z: z[[1, 0, 3, 2]]),
    "scaled": (model_toml(np.multiply(MASS_FACTOR, EYE), np.multiply(MASS_FACTOR, STIFFNESS),
                          [(["1:1"], 0.5 * MASS_FACTOR / LENGTH_FACTOR**2)], dofs=["1:1", "2:1"]),
               MASS_FACTOR * LENGTH_FACTOR**2, lambda z: z / LENGTH_FACTOR),
}


def _check_invariance(twodof_backbones, tmp_path, variant: str, mode: int, energy_max: float):
    """The variant's branch, mapped back to the base model's DOFs and units, is the base model's NNM.

    Two checks: where both runs took the same steps (equal energies to 1e-9), the frequencies are
    equal to 1e-7 (the integrator's absolute tolerance is not unit-free, so the two runs are not
    bitwise the same); and every other point's frequency equals the independent reference's of the base
    model at the same energy to 1e-6. (Interpolating the base branch instead is not accurate enough
    between its points, which are a factor 3-4 apart in energy near 100 J with ``ds_max = 0.5``.)
    """
    _, branches = twodof_backbones
    base, _ = branches[mode]
    text, energy_scale, to_base = VARIANTS[variant]
    model = load_model(write_model(tmp_path, text))
    config = ContinuationConfig(step=StepSizeConfig(ds_max=0.5),
                                stop=StopConfig(energy_max=energy_max * energy_scale), detection=NO_EVENTS)
    other, reason = continue_branch(model, mode, config, TorchdiffeqIntegrator(rtol=1e-8, atol=1e-8))
    assert "energy_max" in reason
    energy = np.array([p.energy for p in other]) / energy_scale
    # the default start is unit-free (up to its bisection tolerance of ~2e-6 in amplitude)
    assert energy[0] == pytest.approx(base[0].energy, rel=1e-5)
    base_energy = np.array([p.energy for p in base])
    same_steps = 0
    for point, point_energy in zip(other, energy):
        nearest = int(np.argmin(np.abs(base_energy - point_energy)))
        if abs(base_energy[nearest] - point_energy) < 1e-9 * point_energy:
            same_steps += 1
            assert point.freq_hz == pytest.approx(base[nearest].freq_hz, rel=1e-7)
    assert same_steps >= 3
    ref_model = reference.read_model(example_path("twodof"))
    for index in range(1, len(other), 2):
        z0 = to_base(other[index].z0.numpy())
        assert ref_model.energy(z0) == pytest.approx(energy[index], rel=1e-12)
        orbit = reference.orbit_at_energy(ref_model, z0, other[index].period)
        assert orbit.residual < 1e-9
        assert other[index].freq_hz == pytest.approx(orbit.freq_hz, rel=1e-6), (index, energy[index])


@pytest.mark.parametrize("variant", ["permuted", "scaled"])
def test_backbone_is_invariant_mode1(twodof_backbones, tmp_path, variant):
    _check_invariance(twodof_backbones, tmp_path, variant, 1, 0.5)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["permuted", "scaled"])
def test_backbone_is_invariant_up_to_energy_100(twodof_backbones, tmp_path, variant):
    for mode in (1, 2):
        _check_invariance(twodof_backbones, tmp_path, variant, mode, 100.0)


def test_branch_ends_on_energy_max_with_the_duffing_orbit_there(duffing_model):
    """The last point is the orbit at exactly ``energy_max`` (corrected with the energy condition),
    not the first step beyond it: its period is the elliptic-integral period at that energy."""
    config = ContinuationConfig(step=StepSizeConfig(ds=0.25, ds_max=0.25), stop=StopConfig(energy_max=1.0),
                                detection=NO_EVENTS)
    z0 = torch.tensor([0.3, 0.0], dtype=F64)
    points, reason = continue_branch(duffing_model, 1, config, FixedStepDopri8Integrator(), z0=z0,
                                     period=duffing_period(0.3))
    assert reason == "energy_max=1 reached"
    last = points[-1]
    assert last.energy == pytest.approx(1.0, rel=1e-8) and points[-2].energy < 1.0
    amplitude = math.sqrt(math.sqrt(1.0 + 4.0) - 1.0)  # a^2 / 2 + a^4 / 4 = 1
    assert abs(last.period - duffing_period(amplitude)) / duffing_period(amplitude) < 1e-9


def test_default_start_on_a_regularised_clearance_is_set_by_its_nonlinearity_not_by_round_off():
    """A smooth clearance ``k (r(d - g) - r(-d - g))``, ``r(u) = (u + sqrt(u^2 + eps^2)) / 2``, carries the
    linear stiffness ``k (1 - g / sqrt(g^2 + eps^2))`` at rest (here 0.054 N/m): the start must be
    where the force beyond that linear part is 1e-4 of the linear one (numpy closed form below), not
    at round-off amplitudes (it was 4e-16 with a negative energy)."""
    from torchnnm.continuation.start import NONLINEARITY_RATIO

    gap, k, eps = 0.3, 4.0, 0.05
    model = StructuralModel(torch.eye(2, dtype=torch.float64), torch.tensor([[2.0, -1.0], [-1.0, 2.0]],
                                                                            dtype=torch.float64),
                            [ELEMENT_TYPES["clearance_spring"](2, [0], gap, k, eps)])
    start = linear_mode_start(model, 1)
    amplitude = float(start.z0[0])  # DOF 0 of the unit-mass in-phase mode (1, 1) / sqrt(2)

    def ramp(u):
        return 0.5 * (u + np.sqrt(u * u + eps * eps))

    leak = k * (0.5 - 0.5 * gap / np.sqrt(gap * gap + eps * eps)) * 2.0  # d/dd of the force at rest
    beyond = k * (ramp(amplitude - gap) - ramp(-amplitude - gap)) - leak * amplitude
    linear = np.linalg.norm(np.array([[2.0, -1.0], [-1.0, 2.0]]) @ [amplitude, amplitude])
    assert start.energy > 0 and amplitude > 1e-3
    assert abs(beyond) / linear == pytest.approx(NONLINEARITY_RATIO, rel=1e-6)


def test_a_branch_that_nears_a_homoclinic_orbit_stops_with_that_reason():
    """``x'' + x - x^3 = 0``: the NNM family ends at the separatrix through the saddles ``x = +-1``
    (``E = 1/4``), where the period is unbounded. The branch must stop there with the reason (it used
    to crawl for 72 points and 123 s until its step fell below ds_min), and its last point must be
    right: the exact frequency at that energy from Jacobi's ``cn`` with a negative parameter."""
    import mpmath

    model = StructuralModel(torch.eye(1, dtype=F64), torch.eye(1, dtype=F64), [ELEMENT_TYPES["cubic_spring"](1, [0], -1.0)])
    start = linear_mode_start(model, 1)
    problem = ShootingProblem(Flow(model, FixedStepDopri8Integrator()), VelocityPhase(start.phase_dof, 1))
    continuation = Continuation(problem, start.z0, start.period, ContinuationConfig())
    points = list(continuation)
    assert "homoclinic" in continuation.stop_reason and len(points) < 100
    last = points[-1]
    assert 0.25 - 1e-5 < last.energy < 0.25 and last.saddle_proximity < 1e-3
    mpmath.mp.dps = 30
    a2 = 1 - mpmath.sqrt(1 - 4 * mpmath.mpf(last.energy))  # E = A^2 / 2 - A^4 / 4
    omega = mpmath.sqrt(1 - a2)
    exact = omega / (4 * mpmath.ellipk(-a2 / (2 * (1 - a2))))
    assert last.freq_hz == pytest.approx(float(exact), rel=1e-8)


@pytest.mark.slow
def test_uniform_chain_softening_mode_1_stops_on_the_7_to_1_tongue_naming_it(tmp_path):
    """The softening uniform chain (k3 = -0.1): mode 1 passes the 3:1 tongue of mode 3 (0.0236 Hz,
    two energy turns) and is then held on the 7:1 tongue of mode 7 (f_7 / 7 = 0.02274 Hz), where it
    went back and forth between 0.11 and 1.9 J until max_points. It must stop there naming the pair."""
    mass, stiffness = chain_matrices(20)
    path = write_model(tmp_path, model_toml(mass, stiffness, [(["4"], -0.1)], name="uniform20_softening"))
    result = compute_branch(load_model(path), mode=1, config=ContinuationConfig(stop=StopConfig(
        energy_max=10.0, max_points=150)))
    assert result.stop_reason.startswith("the branch is held on the 7:1 internal-resonance tongue of mode 7"), \
        result.stop_reason
    assert 0.0226 < result.points[-1].freq_hz < 0.0228

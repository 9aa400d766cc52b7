"""Half-period shooting of brake orbits against the scipy reference and the whole-period problem."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.interpolate
import torch

import reference
from torchnnm.brake_shooting import BrakeShootingProblem
from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.elements import CubicSpring
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import ModalSplittingIntegrator, TorchdiffeqIntegrator
from torchnnm.integrators.base import state_scale
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.newton import NewtonConfig, UnknownScaling, correct
from torchnnm.shooting import ResidualRows, ShootingProblem, VelocityPhase

F64 = torch.float64


def _corrected(problem, start, tol=None):
    scaling = UnknownScaling(state_scale(problem.model, start.z0, start.period), start.period)
    result = correct(problem, start.z0, start.period, scaling=scaling, config=NewtonConfig(tol=tol))
    assert result.converged, result.message
    return result.evaluation


def test_a_brake_orbit_is_periodic_with_the_references_monodromy():
    """The 2-DOF example at 1 J on its first NNM (7 % above the linear frequency): the orbit found
    on half the period is periodic over the whole one under scipy DOP853, at the reference's
    period for that energy, and ``R N^-1 R N`` is the reference's monodromy."""
    model = load_model(example_path("twodof"))
    start = linear_mode_start(model, 1, energy=1.0)
    flow = Flow(model, TorchdiffeqIntegrator(rtol=1e-11, atol=1e-11))
    evaluation = _corrected(BrakeShootingProblem(flow, VelocityPhase(start.phase_dof, 2)), start)
    assert evaluation.rows is ResidualRows.VELOCITIES and evaluation.flow.monodromy is None
    z0, period = evaluation.z0.numpy(), evaluation.period
    ref_model = reference.read_model(example_path("twodof"))
    end, monodromy = reference.flow(ref_model, z0, period, with_monodromy=True)
    assert np.linalg.norm(end - z0) / np.linalg.norm(z0) < 1e-8
    orbit = reference.orbit_at_energy(ref_model, z0, period)
    assert abs(period / orbit.period - 1) < 1e-9
    assert 1 / period > 1.05 * model.linear_modes().freq_hz[0]  # well into the nonlinear range
    np.testing.assert_allclose(evaluation.monodromy.numpy(), monodromy, atol=1e-7 * np.abs(monodromy).max())


@pytest.fixture(scope="module")
def condensed_chain() -> StructuralModel:
    """3 DOFs with a stiff DOF (condensed above 0.5 Hz) and cubic springs, relative and grounded."""
    mass = torch.diag(torch.tensor([1.0, 2.0, 1.5], dtype=F64))
    stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 40.0]], dtype=F64)
    return StructuralModel(mass, stiffness, [CubicSpring(3, [0, 1], 2.0), CubicSpring(3, [2], -0.5)])


@pytest.mark.parametrize("order", [2, 4])
def test_the_splittings_map_is_reversible_so_half_a_period_gives_the_whole_periods_orbit(condensed_chain, order):
    """The same discrete map over the whole period (twice the half period's steps): the brake
    orbit is its periodic orbit, ``R N^-1 R N`` its monodromy, and the flow direction at ``z0``
    its own central difference, each to round-off."""
    integrator = ModalSplittingIntegrator(steps_per_period=48, cutoff_hz=0.5, order=order)
    start = linear_mode_start(condensed_chain, 1, energy=0.5)
    phase = VelocityPhase(start.phase_dof, 3)
    brake = _corrected(BrakeShootingProblem(Flow(condensed_chain, integrator), phase), start, tol=1e-13)
    whole = ShootingProblem(Flow(condensed_chain, integrator), phase).evaluate(brake.z0, brake.period)
    assert integrator.step_count(condensed_chain, brake.period) == 2 * integrator.half_period_steps(
        condensed_chain, brake.period)
    print(f"whole-period residual {whole.relative_residual:.1e}")
    assert whole.relative_residual < 1e-11
    scale = float(whole.monodromy.abs().max())
    assert float((brake.monodromy - whole.monodromy).abs().max()) < 1e-10 * scale
    velocity = whole.flow.velocity_end
    assert float((brake.flow.velocity_end - velocity).norm()) < 1e-9 * float(velocity.norm())


def test_continuation_on_half_periods_traces_the_whole_period_branch():
    """The 2-DOF backbone to 1 J with the modal splitting: the half-period branch lies on the
    whole-period one (spline in log energy) to 1e-9 of the frequency, with the same stability."""
    model = load_model(example_path("twodof"))
    integrator = ModalSplittingIntegrator(steps_per_period=256)
    start = linear_mode_start(model, 1)
    config = ContinuationConfig(stop=StopConfig(energy_max=1.0, max_points=40))
    branches = {}
    for name, kind in (("whole", ShootingProblem), ("brake", BrakeShootingProblem)):
        problem = kind(Flow(model, integrator), VelocityPhase(start.phase_dof, 2))
        branches[name] = list(Continuation(problem, start.z0, start.period, config))
    whole, brake = branches["whole"], branches["brake"]
    assert len(brake) >= 5 and brake[-1].freq_hz > 1.05 * brake[0].freq_hz
    curve = scipy.interpolate.CubicSpline(np.log([p.energy for p in whole]), [p.freq_hz for p in whole])
    inside = [p for p in brake if whole[0].energy <= p.energy <= whole[-1].energy]
    errors = [abs(p.freq_hz / curve(math.log(p.energy)) - 1) for p in inside]
    assert len(inside) >= 4 and max(errors) < 1e-9, errors
    for point in brake:
        assert point.floquet is not None and point.floquet.half_size and point.floquet.reliable
        assert (point.floquet.n_positive, point.floquet.n_negative, point.floquet.n_complex) == (0, 0, 0)


def test_the_same_steps_locate_the_same_events(tmp_path):
    """The weakly coupled pair of ``test_resonance`` (its 3:1 resonance is passed inside one step)
    at fixed steps, so both problems see the same brackets: the half-period route locates the
    watched resonance at the whole-period route's energy."""
    from dataclasses import replace

    from conftest import model_toml
    from torchnnm.continuation.config import StepSizeConfig

    path = tmp_path / "narrow.toml"
    path.write_text(model_toml(np.eye(2), [[1.05, -0.05], [-0.05, 9.65]], [(["1:1"], 1.0)], dofs=["1:1", "2:1"],
                               name="narrow_tongue"))
    model = load_model(path)
    start = linear_mode_start(model, 1)
    config = ContinuationConfig(stop=StopConfig(energy_max=0.03, max_points=60))
    config = replace(config, step=replace(config.step, growth=1.0, hard_shrink=1.0, ds=0.2, ds_max=0.2))
    integrator = ModalSplittingIntegrator(steps_per_period=512)
    events = {}
    for name, kind in (("whole", ShootingProblem), ("brake", BrakeShootingProblem)):
        problem = kind(Flow(model, integrator), VelocityPhase(start.phase_dof, 2))
        events[name] = [e for p in Continuation(problem, start.z0, start.period, config) for e in p.events]
    assert [(e.type, e.mode) for e in events["brake"]] == [(e.type, e.mode) for e in events["whole"]] == [("bp", 2)]
    assert abs(events["brake"][0].energy / events["whole"][0].energy - 1) < 1e-6


def test_cli_brake_backbone_and_its_tongues_match_whole_period_shooting(tmp_path, capsys):
    """``torchnnm backbone --shooting brake`` on the narrow 3:1 model with its two switched
    tongues (shot over the whole period): the same points as ``--shooting whole`` to the
    integrator's accuracy, the same event, and a stored brake branch is not resumed as a
    whole-period one."""
    from test_resonance import NARROW
    from torchnnm.branch import read_branch
    from torchnnm.cli import main
    from torchnnm.events import read_event_store

    (tmp_path / "narrow.toml").write_text(NARROW)
    command = ["backbone", str(tmp_path / "narrow.toml"), "--mode", "1", "--energy-max", "0.06",
               "--follow-tongues", "--tongue-points", "6", "--rtol", "1e-10", "--quiet"]
    for shooting in ("whole", "brake"):
        assert main([*command, "--shooting", shooting, "--out", str(tmp_path / shooting)]) == 0
    assert read_branch(tmp_path / "brake").meta["shooting"] == "brake"
    for folder in ("", "tongue_1", "tongue_2"):
        whole, brake = read_branch(tmp_path / "whole" / folder), read_branch(tmp_path / "brake" / folder)
        assert len(brake) == len(whole) >= 6
        np.testing.assert_allclose(brake.freq_hz, whole.freq_hz, rtol=1e-9, err_msg=folder)
        np.testing.assert_allclose(brake.energy, whole.energy, rtol=1e-7, err_msg=folder)
    events = [read_event_store(tmp_path / shooting) for shooting in ("whole", "brake")]
    assert [e.type for e in events[0]] == [e.type for e in events[1]] == ["bp"]
    np.testing.assert_allclose(events[1][0].energy, events[0][0].energy, rtol=1e-6)
    capsys.readouterr()
    assert main([*command, "--shooting", "whole", "--out", str(tmp_path / "brake"), "--resume"]) != 0
    assert "holds a branch with shooting='brake', this run asks for shooting='whole'" in capsys.readouterr().err

"""Cost of NNM computations on the reduced full-scale aircraft (issue 5, "Speed").

    python benchmarks/aircraft.py [--model runs/aircraft/aircraft.toml] [--repeats 3]

Needs the model files written by ``experiments/aircraft_build.py``. Prints

1. the accuracy of the modal splitting map against a fine reference on an NNM-like orbit;
2. the cost breakdown of one shooting iteration (trajectory, monodromy with the 2n tangents,
   linear algebra of the Newton step) as medians;
3. how one shooting iteration scales with the number of retained modes (Craig-Bampton models
   truncated to 100..500 modes, which are exactly the reductions with fewer modes, and at 1000
   modes the real 1048-DOF reduction given by ``--model-1000`` (``experiments/aircraft_build.py
   --modes 1000``) or else a synthetic model of 1048 DOFs with the template's frequency range);
4. the backbone of the symmetric-wing-torsion NNM from low energy until it enters the 3:1
   tongue (its frequency locks within 0.05 % of a third of the coupled mode just below three
   times the NNM frequency: the continuation follows the family into the tongue, as in the
   seed's Fig. 11), and ``--tongue-points`` further points along the tongue, with Floquet
   stability, event detection, the internal-resonance watch and event localisation at the
   default tolerances (``--without-stability`` adds the same run without them: the computation
   the seed timed); each converged point keeps the Jacobian of its last Newton iterate when that
   iterate was within ``sqrt(tol)`` (``NewtonConfig.reuse_final_jacobian``). Changes of stability
   and folds are located; internal resonances that change no multiplier count at the points are
   reported bracketed at their secant estimate (``--resonances located`` locates them too, as
   ``DetectionConfig``'s default does; on this model that more than doubles the backbone's time);
5. the accuracy of the frequencies: the second, middle and last point of the backbone and of the
   tongue corrected again at their energies with the splitting at 4x the steps,

and as its last line ``backbone_s=<median> tongue_s=<median> dofs=<n> accuracy=<largest relative
frequency error of the checked points> stability=on`` (``nan`` when the branch did not reach the
tongue).

Integrator: the fourth-order composition of the modal splitting (``--order 4``) at 200 steps per
period (``--steps``; 166 would satisfy ``--max-step-phase 1`` but leave 1.4e-6 of frequency error at
the tongue), modes above ``--cutoff-hz`` condensed.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from torchnnm.brake_shooting import BrakeShootingProblem
from torchnnm.continuation import Continuation, ContinuationConfig, linear_mode_start
from torchnnm.continuation.config import StopConfig
from torchnnm.elements import CubicSpring
from torchnnm.events import DetectionConfig
from torchnnm.fem.export import symmetric_wing_torsion_mode
from torchnnm.floquet import floquet_analysis
from torchnnm.flow import Flow
from torchnnm.integrators import ModalSplittingIntegrator
from torchnnm.integrators.base import state_scale
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.newton import NewtonConfig, UnknownScaling, correct, scaled_jacobian
from torchnnm.shooting import ShootingProblem, VelocityPhase
from torchnnm.resonance import ResonanceWatch


def median_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        function()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def orbit_guess(model: StructuralModel, mode: int, amplitude: float) -> tuple[torch.Tensor, float]:
    """Linear mode ``mode`` scaled so the largest connection deformation is ``amplitude`` [m]."""
    modes = model.linear_modes()
    shape = torch.as_tensor(modes.shapes[:, mode - 1])
    deformation = max(abs(float(e.localisation @ shape)) for e in model.elements)
    z0 = torch.cat([shape * amplitude / deformation, torch.zeros_like(shape)])
    return z0, 2 * math.pi / float(modes.omega[mode - 1])


def truncated(model: StructuralModel, n_modes: int, n_boundary: int = 48) -> StructuralModel:
    """The Craig-Bampton model with only its lowest ``n_modes`` fixed-interface modes."""
    keep = list(range(n_boundary + n_modes))
    labels = [model.dof_labels[i] for i in keep]
    elements = [CubicSpring(len(keep), list(e.dofs), e.k3) for e in model.elements]
    return StructuralModel(model.mass[keep][:, keep], model.stiffness[keep][:, keep], elements,
                           dof_labels=labels, name=f"{model.name}-{n_modes}")


def synthetic(n: int, template: StructuralModel) -> StructuralModel:
    """A random SPD model of ``n`` DOFs with the template's frequency range and 4 cubic springs."""
    generator = torch.Generator().manual_seed(0)
    basis, _ = torch.linalg.qr(torch.randn(n, n, generator=generator, dtype=torch.float64))
    omega = template.linear_modes().omega
    spectrum = torch.as_tensor(np.geomspace(omega.min(), omega.max(), n))
    stiffness = basis @ torch.diag(spectrum**2) @ basis.T
    elements = [CubicSpring(n, [2 * k, 2 * k + 1], -1e13) for k in range(4)]
    return StructuralModel(torch.eye(n, dtype=torch.float64), 0.5 * (stiffness + stiffness.T), elements)


def shooting_iteration(model: StructuralModel, integrator, z0: torch.Tensor, period: float) -> None:
    size = 2 * model.n_dofs
    flow = integrator.propagate(model, z0, period, tangents=torch.eye(size, dtype=torch.float64))
    jacobian = flow.tangents.T - torch.eye(size, dtype=torch.float64)
    torch.linalg.solve(jacobian, flow.states[-1] - z0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/aircraft/aircraft.toml"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--model-1000", type=Path, default=None,
                        help="aircraft.toml of a 1000-mode reduction for the scaling row (default: synthetic)")
    parser.add_argument("--backbone-repeats", type=int, default=1)
    parser.add_argument("--order", type=int, default=4, choices=(2, 4), help="modal splitting order")
    parser.add_argument("--steps", type=int, default=200, help="smallest number of steps per period")
    parser.add_argument("--max-step-phase", type=float, default=1.0,
                        help="largest omega h of a dynamic mode in one substep [rad]")
    parser.add_argument("--cutoff-hz", type=float, default=1500.0)
    parser.add_argument("--amplitude", type=float, default=1e-4, help="connection deformation [m]")
    parser.add_argument("--tongue-points", type=int, default=10, help="points followed along the tongue")
    parser.add_argument("--without-stability", action="store_true",
                        help="also time the backbone and tongue without stability analysis")
    parser.add_argument("--shooting", choices=("brake", "whole"), default="brake",
                        help="half-period shooting of brake orbits (torchnnm.brake_shooting) or whole-period")
    parser.add_argument("--resonances", choices=("located", "bracketed"), default="bracketed",
                        help="internal resonances that change no multiplier count at the points: located, or "
                             "bracketed between two points at the secant estimate "
                             "(DetectionConfig.locate_resonances); changes of stability are located either way")
    parser.add_argument("--skip-breakdown", action="store_true",
                        help="only the continuation runs and the accuracy check (items 4 and 5)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not args.model.is_file():
        raise SystemExit(f"{args.model} not found: run experiments/aircraft_build.py --out {args.model.parent}")
    model = load_model(args.model)
    mode, freq = symmetric_wing_torsion_mode(args.model)
    integrator = ModalSplittingIntegrator(steps_per_period=args.steps, cutoff_hz=args.cutoff_hz, order=args.order,
                                          max_step_phase=args.max_step_phase)
    z0, period = orbit_guess(model, mode, args.amplitude)
    print(f"model {args.model}: {model.n_dofs} DOFs, symmetric wing torsion = mode {mode} ({freq:.4f} Hz), "
          f"highest mode {model.linear_modes().freq_hz.max():.0f} Hz")
    print(f"integrator {integrator!r}: {integrator.step_count(model, period)} steps per period")

    if not args.skip_breakdown:
        breakdown(args, model, integrator, z0, period)

    tongue_mode, tongue_hz = expected_tongue(model, mode, freq)
    print(f"3:1 tongue expected where 3 f meets mode {tongue_mode} ({3 * tongue_hz:.3f} Hz), "
          f"i.e. near {tongue_hz:.4f} Hz")
    start = linear_mode_start(model, mode)
    shooting = BrakeShootingProblem if args.shooting == "brake" else ShootingProblem
    problem = shooting(Flow(model, integrator), VelocityPhase(start.phase_dof, model.n_dofs))
    print(f"shooting: {args.shooting}; internal resonances {args.resonances}")
    results = {}
    for detection in (False, True) if args.without_stability else (True,):
        # a converged point keeps the Jacobian of its last iterate when that was within sqrt(tol)
        config = ContinuationConfig(newton=NewtonConfig(reuse_final_jacobian=True),
                                    detection=DetectionConfig(enabled=detection,
                                                              locate_resonances=args.resonances == "located"),
                                    stop=StopConfig(max_points=400))
        runs = [backbone_and_tongue(problem, start, config, tongue_hz, args.tongue_points)
                for _ in range(args.backbone_repeats)]
        results[detection] = (statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs), runs[-1][2])
    if args.without_stability:
        print(f"without stability analysis: backbone_s={results[False][0]:.1f} tongue_s={results[False][1]:.1f}")
    backbone, tongue_s, branches = results[True]
    reference = replace(integrator, steps_per_period=4 * integrator.step_count(model, period))
    errors = [frequency_error(model, start, reference, points) for points in branches if points]
    accuracy = math.nan if not errors or any(math.isnan(e) for e in errors) else max(errors)
    print(f"backbone_s={backbone:.1f} tongue_s={tongue_s:.1f} dofs={model.n_dofs} accuracy={accuracy:.1e} stability=on")


def frequency_error(model: StructuralModel, start, reference: ModalSplittingIntegrator, points: list) -> float:
    """Largest relative frequency difference of the second, middle and last of ``points`` to the
    orbit at the same energy corrected with ``reference`` (the tongue's first point is the
    backbone's last)."""
    problem = ShootingProblem(Flow(model, reference), VelocityPhase(start.phase_dof, model.n_dofs))
    worst = 0.0
    for point in (points[1] if len(points) > 1 else points[0], points[len(points) // 2], points[-1]):
        scaling = UnknownScaling(state_scale(model, point.z0, point.period), point.period)
        result = correct(problem, point.z0, point.period, scaling=scaling, config=NewtonConfig(tol=1e-11),
                         energy=point.energy)
        if not result.converged:
            print(f"accuracy check at {point.energy:.4g} J: the reference did not converge ({result.message})")
            return math.nan
        error = abs(point.period / result.evaluation.period - 1.0)
        print(f"accuracy check at {point.energy:.4g} J: {point.freq_hz:.9f} Hz vs {1 / result.evaluation.period:.9f} Hz "
              f"({reference.step_count(model, point.period)} steps), relative {error:.1e}")
        worst = max(worst, error)
    return worst


def breakdown(args: argparse.Namespace, model: StructuralModel, integrator: ModalSplittingIntegrator,
              z0: torch.Tensor, period: float) -> None:
    """Items 1 to 3 of the module docstring."""
    reference = ModalSplittingIntegrator(steps_per_period=8192).propagate(model, z0, period).states[-1]
    scale = state_scale(model, z0, period)
    for label, candidate in (("benchmark integrator", integrator),
                             ("no condensation", ModalSplittingIntegrator(steps_per_period=args.steps))):
        end = candidate.propagate(model, z0, period).states[-1]
        error = ((end - reference) / scale).abs().max().item()
        print(f"accuracy ({label}, {candidate.step_count(model, period)} steps): "
              f"max |z(T) - z_ref(T)| / orbit scale = {error:.2e}")

    size = 2 * model.n_dofs
    eye = torch.eye(size, dtype=torch.float64)
    trajectory = median_time(lambda: integrator.propagate(model, z0, period), args.repeats)
    monodromy = median_time(lambda: integrator.propagate(model, z0, period, tangents=eye), args.repeats)
    shooting = ShootingProblem(Flow(model, integrator), VelocityPhase(0, model.n_dofs))
    evaluation = shooting.evaluate(z0, period)
    scaling = UnknownScaling(state_scale(model, z0, period), period)
    matrix = scaled_jacobian(evaluation, scaling)
    bordered = torch.cat([matrix, torch.ones(1, size + 1, dtype=torch.float64) / math.sqrt(size + 1)])
    rhs = torch.ones(size + 2, 1, dtype=torch.float64)
    algebra = median_time(lambda: torch.linalg.lstsq(bordered, rhs, driver="gels"), args.repeats)
    family = torch.ones(size, dtype=torch.float64)
    floquet = median_time(lambda: floquet_analysis(model, z0, evaluation.flow.monodromy, family), args.repeats)
    print(f"cost breakdown (medians of {args.repeats}): trajectory {trajectory:.3f} s, "
          f"monodromy ({size} tangents) {monodromy:.3f} s, Newton linear algebra (QR least squares, "
          f"{size + 2} x {size + 1}) {algebra:.3f} s, Floquet multipliers {floquet:.3f} s")

    for n_modes in (100, 250, 500):
        if 48 + n_modes > model.n_dofs:
            continue
        small = truncated(model, n_modes)
        z_small = z0[torch.cat([torch.arange(small.n_dofs), model.n_dofs + torch.arange(small.n_dofs)])]
        seconds = median_time(lambda: shooting_iteration(small, integrator, z_small, period), args.repeats)
        print(f"scaling: {n_modes:4d} modes ({small.n_dofs} DOFs): one shooting iteration {seconds:.3f} s")
    if args.model_1000 is not None:
        big, kind = load_model(args.model_1000), f"reduction {args.model_1000}"
    else:
        big, kind = synthetic(1048, model), "synthetic"
    z_big = torch.zeros(2 * big.n_dofs, dtype=torch.float64)
    z_big[: big.n_dofs] = 1e-4 * torch.randn(big.n_dofs, generator=torch.Generator().manual_seed(1),
                                             dtype=torch.float64)
    seconds = median_time(lambda: shooting_iteration(big, integrator, z_big, period), 1)
    print(f"scaling: {big.n_dofs - 48:4d} modes ({big.n_dofs} DOFs, {kind}): one shooting iteration {seconds:.3f} s")


def expected_tongue(model: StructuralModel, mode: int, freq: float) -> tuple[int, float]:
    """The coupled mode just below three times the NNM's linear frequency, and a third of its
    frequency [Hz]: where the softening backbone meets its 3:1 tongue."""
    z0, _ = orbit_guess(model, mode, 1e-4)
    watch = ResonanceWatch.for_branch(model, z0, freq, max_ratio=3.0, coupling_tol=1e-3)
    if watch is None or not (watch.freq_hz > 2.5 * freq).any():
        raise SystemExit(f"no mode coupled to the connections between 2.5 and 3 x {freq:.4f} Hz")
    position = int(np.argmax(watch.freq_hz))
    return int(watch.numbers[position]), float(watch.freq_hz[position]) / 3


def backbone_and_tongue(problem: ShootingProblem, start, config: ContinuationConfig, tongue_hz: float,
                        tongue_points: int) -> tuple[float, float, tuple[list, list]]:
    """Seconds to continue from the linear mode until the branch enters the tongue (frequency within
    0.05 % of ``tongue_hz``, where it locks), seconds for ``tongue_points`` points on it, and the
    points of both."""
    began = time.perf_counter()
    points, entered, backbone_s = [], None, math.nan
    continuation = Continuation(problem, start.z0, start.period, config)
    for point in continuation:
        points.append(point)
        print(f"  point {point.index}: {time.perf_counter() - began:.1f} s, {point.energy:.4g} J, "
              f"{point.freq_hz:.6f} Hz, {point.newton_iters} Newton iterations", flush=True)
        if entered is None and point.freq_hz <= tongue_hz * (1 + 5e-4):
            entered, backbone_s = len(points) - 1, time.perf_counter() - began
        if entered is not None and len(points) > entered + tongue_points:
            break
    elapsed = time.perf_counter() - began
    label = "with detection" if config.detection.enabled else "no detection"
    if entered is None:
        print(f"{label}: the branch did not reach the tongue ({continuation.stop_reason}); "
              f"{len(points)} points in {elapsed:.1f} s")
        return math.nan, math.nan, (points, [])
    on_tongue = points[entered:]
    print(f"{label}: backbone {entered + 1} points in {backbone_s:.1f} s, {points[0].freq_hz:.4f} -> "
          f"{points[entered].freq_hz:.4f} Hz, {points[0].energy:.3g} -> {points[entered].energy:.3g} J; "
          f"tongue {len(on_tongue) - 1} more points in {elapsed - backbone_s:.1f} s, "
          f"{on_tongue[0].energy:.3g} -> {on_tongue[-1].energy:.3g} J, "
          f"{on_tongue[0].freq_hz:.5f} -> {on_tongue[-1].freq_hz:.5f} Hz")
    for event in (e for p in points for e in p.events):
        print(f"  event {event.type} ({event.status}) at {event.energy:.7g} J, {event.freq_hz:.7f} Hz: "
              f"{event.detail}")
    return backbone_s, elapsed - backbone_s, (points[: entered + 1], on_tongue)


if __name__ == "__main__":
    main()

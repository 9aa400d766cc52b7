"""Cost of NNM computations on the reduced full-scale aircraft (issue 5, "Speed").

    python benchmarks/aircraft.py [--model runs/aircraft/aircraft.toml] [--repeats 3]

Needs the model files written by ``experiments/aircraft_build.py``. Prints

1. the accuracy of the modal splitting map against a fine reference on an NNM-like orbit;
2. the cost breakdown of one shooting iteration (trajectory, monodromy with the 2n tangents,
   linear algebra of the Newton step) as medians;
3. how one shooting iteration scales with the number of retained modes (Craig-Bampton models
   truncated to 100..500 modes, which are exactly the reductions with fewer modes, and a
   synthetic model of 1048 DOFs with the same structure, since the cost does not depend on the
   matrix values once the step count is fixed);
4. the backbone of the symmetric-wing-torsion NNM from low energy to the first 3:1 tongue,
   estimated where three times the NNM frequency meets the nearest higher linear mode,

5. the tongue: the branch switched at the located branch point nearest that frequency, followed
   for ``--tongue-points`` points,

and as its last line ``backbone_s=<median> tongue_s=<median> dofs=<n>`` (``tongue_s`` is ``nan``
when no branch point was located).

Trivial-multiplier drift. The splitting map is not time-shift invariant at 256 steps: the
Craig-Bampton modes of 1-1.5 kHz are integrated with ``omega h`` up to 1.2, and the flow
direction ``g(z0)`` is dominated by them, so the trivial pair drifts by 1e-3..2e-2 along the
backbone (4x less at 512 steps) while the non-trivial multipliers agree between 256 and 512
steps to 2e-6 (measured at 0.35 J). Detection therefore runs with ``--drift-tol 5e-2`` here instead
of the default 1e-4.
"""
from __future__ import annotations

import argparse
import csv
import math
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from torchnnm.continuation import Continuation, ContinuationConfig, linear_mode_start
from torchnnm.continuation.config import StopConfig
from torchnnm.elements import CubicSpring
from torchnnm.floquet import FloquetConfig, floquet_analysis
from torchnnm.flow import Flow
from torchnnm.integrators import ModalSplittingIntegrator
from torchnnm.integrators.base import state_scale
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.newton import UnknownScaling, scaled_jacobian
from torchnnm.shooting import ShootingProblem, VelocityPhase
from torchnnm.tongues import follow_branch_points


def median_time(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        function()
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def torsion_mode(model_file: Path) -> tuple[int, float]:
    """1-based number and frequency [Hz] of the first symmetric wing torsion mode in modes.csv."""
    with (model_file.parent / "modes.csv").open() as handle:
        for row in csv.DictReader(handle):
            text = row["description"]
            if text.startswith("symmetric wing") and "torsion" in text:
                return int(row["mode"]), float(row["freq_hz"])
    raise SystemExit(f"no symmetric wing torsion mode in {model_file.parent / 'modes.csv'}")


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
    parser.add_argument("--backbone-repeats", type=int, default=1)
    parser.add_argument("--steps", type=int, default=256)
    parser.add_argument("--cutoff-hz", type=float, default=1500.0)
    parser.add_argument("--amplitude", type=float, default=1e-4, help="connection deformation [m]")
    parser.add_argument("--drift-tol", type=float, default=5e-2,
                        help="trivial-multiplier drift up to which events are detected (see docstring)")
    parser.add_argument("--tongue-points", type=int, default=20, help="points followed along the tongue")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not args.model.is_file():
        raise SystemExit(f"{args.model} not found: run experiments/aircraft_build.py --out {args.model.parent}")
    model = load_model(args.model)
    mode, freq = torsion_mode(args.model)
    integrator = ModalSplittingIntegrator(steps_per_period=args.steps, cutoff_hz=args.cutoff_hz)
    z0, period = orbit_guess(model, mode, args.amplitude)
    print(f"model {args.model}: {model.n_dofs} DOFs, symmetric wing torsion = mode {mode} ({freq:.4f} Hz), "
          f"highest mode {model.linear_modes().freq_hz.max():.0f} Hz")
    print(f"integrator {integrator!r}: {integrator.step_count(model, period)} steps per period")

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
    big = synthetic(1048, model)
    z_big = torch.zeros(2 * big.n_dofs, dtype=torch.float64)
    z_big[: big.n_dofs] = 1e-4 * torch.randn(big.n_dofs, generator=torch.Generator().manual_seed(1),
                                             dtype=torch.float64)
    seconds = median_time(lambda: shooting_iteration(big, integrator, z_big, period), 1)
    print(f"scaling: 1000 modes (1048 DOFs, synthetic): one shooting iteration {seconds:.3f} s")

    modes_hz = model.linear_modes().freq_hz
    higher = modes_hz[(modes_hz > 2.5 * freq) & (modes_hz < 3 * freq)]
    tongue_hz = float(higher.max()) / 3 if len(higher) else 0.9 * freq
    print(f"first 3:1 tongue expected near {tongue_hz:.4f} Hz (mode at {3 * tongue_hz:.3f} Hz)")
    config = ContinuationConfig(floquet=FloquetConfig(drift_tol=args.drift_tol),
                                stop=StopConfig(freq_min_hz=tongue_hz, max_points=400))
    start = linear_mode_start(model, mode)
    problem = ShootingProblem(Flow(model, integrator), VelocityPhase(start.phase_dof, model.n_dofs))
    backbone_times, tongue_times = [], []
    for _ in range(args.backbone_repeats):
        began = time.perf_counter()
        continuation = Continuation(problem, start.z0, start.period, config)
        points = list(continuation)
        backbone_times.append(time.perf_counter() - began)
        print(f"backbone: {len(points)} points in {backbone_times[-1]:.1f} s, "
              f"{points[0].freq_hz:.4f} -> {points[-1].freq_hz:.4f} Hz, "
              f"{points[0].energy:.3g} -> {points[-1].energy:.3g} J; {continuation.stop_reason}")
        events = [e for p in points for e in p.events]
        for event in events:
            print(f"  event {event.type} ({event.status}) at {event.energy:.5g} J, {event.freq_hz:.5f} Hz: "
                  f"{event.detail}")
        located = [e for e in events if e.type == "bp" and e.status == "located"]
        if not located:
            print("  no located branch point: no tongue to follow")
            continue
        event = min(located, key=lambda e: abs(e.freq_hz - tongue_hz))
        began = time.perf_counter()
        (switched,) = follow_branch_points(continuation, [event], config, max_points=args.tongue_points)
        tongue_times.append(time.perf_counter() - began)
        tongue = switched.points
        print(f"tongue from the bp at {event.freq_hz:.5f} Hz: {len(tongue)} points in {tongue_times[-1]:.1f} s"
              + (f", {tongue[0].energy:.3g} -> {tongue[-1].energy:.3g} J, "
                 f"{tongue[0].freq_hz:.5f} -> {tongue[-1].freq_hz:.5f} Hz" if tongue else "")
              + f"; {switched.stop_reason}")
    backbone = statistics.median(backbone_times)
    tongue_s = statistics.median(tongue_times) if tongue_times else math.nan
    print(f"backbone_s={backbone:.1f} tongue_s={tongue_s:.1f} dofs={model.n_dofs}")


if __name__ == "__main__":
    main()

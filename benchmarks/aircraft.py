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

and as its last line ``backbone_s=<median> tongue_s=<median> dofs=<n>``. ``tongue_s`` is ``nan``:
following the tongue needs the branch-switching machinery of issue 3, which this benchmark does
not drive yet.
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

from torchnnm.continuation import ContinuationConfig
from torchnnm.continuation.config import StopConfig
from torchnnm.elements import CubicSpring
from torchnnm.integrators import ModalSplittingIntegrator
from torchnnm.integrators.base import state_scale
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.nnm import compute_branch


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
    flow = integrator.propagate(model, z0, period, tangents=eye)
    jacobian = flow.tangents.T - eye
    algebra = median_time(lambda: torch.linalg.solve(jacobian, flow.states[-1] - z0), args.repeats)
    floquet = median_time(lambda: torch.linalg.eigvals(jacobian + eye), args.repeats)
    print(f"cost breakdown (medians of {args.repeats}): trajectory {trajectory:.3f} s, "
          f"monodromy ({size} tangents) {monodromy:.3f} s, Newton linear algebra {algebra:.3f} s, "
          f"Floquet multipliers {floquet:.3f} s")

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
    config = ContinuationConfig(stop=StopConfig(freq_min_hz=tongue_hz, max_points=400))
    backbone_times = []
    for _ in range(args.backbone_repeats):
        result = compute_branch(model, mode=mode, config=config, integrator=integrator)
        backbone_times.append(result.seconds)
        print(result.summary())
    backbone = statistics.median(backbone_times)
    print(f"backbone_s={backbone:.1f} tongue_s=nan dofs={model.n_dofs}")


if __name__ == "__main__":
    main()

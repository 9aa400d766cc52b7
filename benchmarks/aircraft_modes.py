"""Are 500 fixed-interface modes enough? The symmetric-torsion backbone against 1000 modes.

    python benchmarks/aircraft_modes.py --branch runs/aircraft-section4-s5/sym_torsion \
        [--model runs/aircraft/aircraft.toml] [--model-1000 runs/aircraft-1000/aircraft.toml] \
        [--points 9 13 16 17 18 19 20 21] [--steps 256 1024]

Needs the two reductions of the same airframe (``experiments/aircraft_build.py --out DIR`` and
``--modes 1000``) and a stored backbone of the 500-mode model. For each chosen point, the orbit is
carried to the 1000-mode reduction as the same physical motion (boundary DOFs unchanged,
fixed-interface coordinates ``q1000 = Phi1000' M_ii Phi500 q500``) and corrected there at the same
period, held fixed, so the steep part of the backbone needs no interpolation. The energy
difference becomes a frequency difference at equal energy through the 500-mode model's local
``dE/df`` (two of its orbits, at ``T`` and ``T (1 + 1e-5)``). Prints one line per point and
integrator step count, and last ``max_abs_df_rel=<...> steps=<n>`` per step count (issue 5 asks
for < 1e-5).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from torchnnm.branch import read_branch
from torchnnm.continuation import linear_mode_start
from torchnnm.fem.shapes import airframe_of_model_files
from torchnnm.flow import Flow
from torchnnm.integrators import ModalSplittingIntegrator
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.newton import NewtonConfig, correct_at_period
from torchnnm.nnm import make_phase
from torchnnm.reduction import CraigBamptonResult
from torchnnm.shooting import ShootingProblem

RELATIVE_PERIOD_STEP = 1e-5


def carry_over(small: CraigBamptonResult, large: CraigBamptonResult, interior_mass) -> np.ndarray:
    """Matrix ``(n_large, n_small)`` mapping reduced displacements of ``small`` onto ``large``."""
    if not np.array_equal(small.boundary_dofs, large.boundary_dofs):
        raise SystemExit("the two reductions do not keep the same boundary DOFs")
    n_b, n_modes = len(small.boundary_dofs), small.fixed_interface_modes.shape[1]
    if not np.allclose(large.fixed_interface_hz[:n_modes], small.fixed_interface_hz, rtol=1e-6):
        raise SystemExit("the two reductions' common fixed-interface modes differ: not the same airframe")
    projection = large.fixed_interface_modes.T @ (interior_mass @ small.fixed_interface_modes)
    mapping = np.zeros((large.n_reduced_dofs, small.n_reduced_dofs))
    mapping[:n_b, :n_b] = np.eye(n_b)
    mapping[n_b:, n_b:] = projection
    return mapping


def problem_of(model: StructuralModel, mode: int, steps: int) -> ShootingProblem:
    start = linear_mode_start(model, mode)
    integrator = ModalSplittingIntegrator(steps_per_period=steps, cutoff_hz=1500.0)
    return ShootingProblem(Flow(model, integrator), make_phase("velocity", start, model))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--branch", type=Path, required=True, help="stored backbone of the 500-mode model")
    parser.add_argument("--model", type=Path, default=Path("runs/aircraft/aircraft.toml"))
    parser.add_argument("--model-1000", type=Path, default=Path("runs/aircraft-1000/aircraft.toml"))
    parser.add_argument("--points", type=int, nargs="+", default=[9, 13, 16, 17, 18, 19, 20, 21])
    parser.add_argument("--steps", type=int, nargs="+", default=[256, 1024], help="integrator steps per period")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "torchnnm" / "reduction")
    args = parser.parse_args()
    for path in (args.model, args.model_1000, args.branch / "branch.csv"):
        if not path.is_file():
            raise SystemExit(f"{path}: not found (see the usage at the top of {Path(__file__).name})")
    torch.set_num_threads(1)
    fe_model, small = airframe_of_model_files(args.model.parent, cache_dir=args.cache)
    _, large = airframe_of_model_files(args.model_1000.parent, cache_dir=args.cache)
    interior = small.interior_dofs
    mapping = carry_over(small, large, fe_model.mass.tocsc()[interior][:, interior])
    model, model_1000 = load_model(args.model), load_model(args.model_1000)
    branch = read_branch(args.branch)
    mode = int(branch.meta["mode"])
    n = model.n_dofs
    newton = NewtonConfig()
    for steps in args.steps:
        problem, problem_1000 = problem_of(model, mode, steps), problem_of(model_1000, mode, steps)
        worst = 0.0
        for index in args.points:
            period = float(branch.period[index])
            here = correct_at_period(problem, torch.as_tensor(branch.z0[index]), period, config=newton)
            step = correct_at_period(problem, here.evaluation.z0, period * (1 + RELATIVE_PERIOD_STEP), config=newton)
            energy, energy_step = float(model.energy(here.evaluation.z0)), float(model.energy(step.evaluation.z0))
            de_df = (energy_step - energy) / (1.0 / (period * (1 + RELATIVE_PERIOD_STEP)) - 1.0 / period)
            z = here.evaluation.z0.numpy()
            carried = torch.as_tensor(np.concatenate([mapping @ z[:n], mapping @ z[n:]]))
            there = correct_at_period(problem_1000, carried, period, config=newton)
            energy_1000 = float(model_1000.energy(there.evaluation.z0))
            df_rel = -(energy_1000 - energy) / de_df * period
            converged = here.converged and step.converged and there.converged
            worst = max(worst, abs(df_rel)) if converged else float("nan")
            print(f"steps={steps} point={index} energy={energy:.5g} J freq={1 / period:.6f} Hz "
                  f"energy_1000={energy_1000:.5g} J df_rel={df_rel:+.3e} converged={converged}", flush=True)
        print(f"max_abs_df_rel={worst:.3e} steps={steps}")


if __name__ == "__main__":
    main()

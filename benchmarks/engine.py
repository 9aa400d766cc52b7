"""Cost of the NNM engine: backbone points, Newton iterations, batched vs finite-difference monodromy.

    python benchmarks/engine.py [--models twodof chain100] [--repeats 3] [--chain-repeats 1]
                                [--twodof-points 12] [--chain-points 2]

Runtime on the shared 2-core machine (load 5-8): about 3 minutes for twodof, about 10 minutes for
chain100, whose batched monodromy alone takes ~150 s since the tangents are error-controlled
(13,080 RHS evaluations vs 2,121 before; hence one repeat and two points by default there).

Two models: the seed's 2-DOF example (``twodof``) and a 100-DOF fixed-fixed spring-mass chain
(unit masses and springs) with three cubic springs (to ground at DOF 10, k3 = 1; between DOFs 50
and 51, k3 = 2; to ground at DOF 90, k3 = 0.5). Each backbone is mode 1 with the default settings
(dopri8, rtol = atol = 1e-10, Newton tol 1e-6, default steps), bifurcation detection off (its
localisation is measured elsewhere), started from the linear mode at a multiple of the default
start energy: ``--twodof-start-factor`` (default 1000: nonlinear forces ~10 % of the linear ones)
and ``--chain-start-factor`` (default 1, the default start: with 10 or 1000 the first 100-DOF
point took over 10 minutes or did not converge). At the default start (1e-4) a step needs no
Newton iteration at all, so the 100-DOF Newton count is 0 and its time is one flow evaluation.
Reported, as medians:

- time per backbone point [s] and Newton iterations per point (over the points after the first);
- one monodromy evaluation [s] at the last backbone point: ``Flow.evaluate`` (trajectory + 2n
  batched tangents) vs ``Flow.monodromy_finite_difference`` (4n perturbed trajectories), over
  ``--repeats`` runs, with their RHS evaluation counts and the max relative difference of the two.

One thread (``torch.set_num_threads(1)``); wall-clock ``time.perf_counter``.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.elements import CubicSpring
from torchnnm.events import DetectionConfig
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.shooting import ShootingProblem, VelocityPhase


def chain_model(n: int = 100) -> StructuralModel:
    """Fixed-fixed chain of ``n`` unit masses and ``n + 1`` unit springs, three cubic springs."""
    stiffness = 2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    elements = [CubicSpring(n, [9], 1.0), CubicSpring(n, [49, 50], 2.0), CubicSpring(n, [89], 0.5)]
    return StructuralModel(np.eye(n), stiffness, elements, name=f"chain{n}")


def backbone(model: StructuralModel, points: int, start_factor: float) -> tuple[list, list[float], str]:
    """Mode-1 backbone with default settings; the points, the wall time of each, the stop reason."""
    default_energy = linear_mode_start(model, 1).energy
    start = linear_mode_start(model, 1, energy=start_factor * default_energy)
    flow = Flow(model, TorchdiffeqIntegrator())
    problem = ShootingProblem(flow, VelocityPhase(start.phase_dof, model.n_dofs))
    config = ContinuationConfig(stop=StopConfig(max_points=points),
                                detection=DetectionConfig(enabled=False))
    found, seconds = [], []
    began = time.perf_counter()
    continuation = Continuation(problem, start.z0, start.period, config)
    for point in continuation:
        now = time.perf_counter()
        found.append(point)
        seconds.append(now - began)
        began = now
    return found, seconds, continuation.stop_reason


def monodromy_timings(model: StructuralModel, z0: torch.Tensor, period: float, repeats: int) -> dict:
    flow = Flow(model, TorchdiffeqIntegrator())
    batched_s, difference_s = [], []
    for _ in range(repeats):
        began = time.perf_counter()
        batched = flow.evaluate(z0, period)
        batched_s.append(time.perf_counter() - began)
        began = time.perf_counter()
        difference, difference_rhs = flow.monodromy_finite_difference(z0, period)
        difference_s.append(time.perf_counter() - began)
    phi = batched.monodromy
    return {
        "batched_s": statistics.median(batched_s),
        "difference_s": statistics.median(difference_s),
        "batched_rhs": batched.n_rhs_evals,
        "difference_rhs": difference_rhs,
        "max_rel_diff": float((phi - difference).abs().max() / phi.abs().max()),
    }


def measure(name: str, model: StructuralModel, points: int, repeats: int, start_factor: float) -> dict:
    print(f"[{name}] backbone of mode 1, {points} points ...", flush=True)
    found, seconds, reason = backbone(model, points, start_factor)
    if not found:
        raise SystemExit(f"[{name}] no point converged ({reason}); try a smaller start factor")
    steps = found[1:] or found
    print(f"[{name}] monodromy, {repeats} repeats ...", flush=True)
    last = found[-1]
    row = {
        "model": name,
        "dofs": model.n_dofs,
        "points": len(found),
        "energy": f"{found[0].energy:.3g}..{last.energy:.3g}",
        "s_per_point": statistics.median(seconds[1:] or seconds),
        "first_point_s": seconds[0],
        "newton_per_point": statistics.median([p.newton_iters for p in steps]),
        "newton_mean": float(np.mean([p.newton_iters for p in steps])),
    }
    row.update(monodromy_timings(model, last.z0, last.period, repeats))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", choices=("twodof", "chain100"),
                        default=["twodof", "chain100"], help="which models to run")
    parser.add_argument("--repeats", type=int, default=3, help="monodromy evaluations per method, 2-DOF")
    parser.add_argument("--chain-repeats", type=int, default=1,
                        help="monodromy evaluations per method, 100-DOF")
    parser.add_argument("--twodof-points", type=int, default=12, help="backbone points, 2-DOF")
    parser.add_argument("--chain-points", type=int, default=2, help="backbone points, 100-DOF chain")
    parser.add_argument("--twodof-start-factor", type=float, default=1000.0,
                        help="2-DOF start energy as a multiple of the default start energy")
    parser.add_argument("--chain-start-factor", type=float, default=1.0,
                        help="100-DOF start energy as a multiple of the default start energy")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    if "twodof" in args.models:
        rows.append(measure("twodof", load_model(example_path("twodof")), args.twodof_points,
                            args.repeats, args.twodof_start_factor))
    if "chain100" in args.models:
        rows.append(measure("chain100", chain_model(100), args.chain_points, args.chain_repeats,
                            args.chain_start_factor))
    header = (f"{'model':<9} {'DOFs':>4} {'pts':>3} {'energy [J]':>19} {'s/point':>8} {'1st pt s':>8} "
              f"{'Newton/pt':>9} {'(mean)':>6} {'Phi batched s':>13} {'Phi FD s':>9} "
              f"{'RHS b/FD':>11} {'|b-FD|/|b|':>10}")
    print()
    print("medians; one thread; default settings (dopri8 rtol 1e-10, Newton tol 1e-6)")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['model']:<9} {r['dofs']:>4} {r['points']:>3} {r['energy']:>19} {r['s_per_point']:>8.2f} "
              f"{r['first_point_s']:>8.2f} {r['newton_per_point']:>9.1f} {r['newton_mean']:>6.2f} "
              f"{r['batched_s']:>13.3f} {r['difference_s']:>9.3f} "
              f"{r['batched_rhs']:>5}/{r['difference_rhs']:<5} {r['max_rel_diff']:>10.2e}")


if __name__ == "__main__":
    main()

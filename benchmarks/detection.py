"""Cost of Floquet analysis, event detection and localisation relative to plain continuation.

Runs the same S11+ branch of the seed's 2-DOF example (up to --energy-max, default 60 J, which
contains one branch point) with detection enabled and disabled, and prints wall time and
vector-field evaluations of both as medians over --repeats runs, and their ratios.

    python benchmarks/detection.py [--repeats 3] [--energy-max 60]
"""
from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import torch

from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.events import DetectionConfig
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.shooting import ShootingProblem, VelocityPhase


def run_once(config: ContinuationConfig) -> tuple[float, int, int, int]:
    model = load_model(example_path("twodof"))
    start = linear_mode_start(model, 1)
    problem = ShootingProblem(Flow(model, TorchdiffeqIntegrator()), VelocityPhase(start.phase_dof, 2))
    began = time.perf_counter()
    points = list(Continuation(problem, start.z0, start.period, config))
    seconds = time.perf_counter() - began
    return seconds, sum(p.n_rhs_evals for p in points), len(points), sum(len(p.events) for p in points)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--energy-max", type=float, default=60.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with_detection = ContinuationConfig(stop=StopConfig(energy_max=args.energy_max))
    plain = replace(with_detection, detection=DetectionConfig(enabled=False))
    results = {}
    for name, config in (("plain", plain), ("detection", with_detection)):
        runs = [run_once(config) for _ in range(args.repeats)]
        results[name] = runs
        print(f"{name:10s} points={runs[0][2]:3d} events={runs[0][3]} "
              f"median wall={statistics.median(r[0] for r in runs):8.2f} s "
              f"rhs_evals={runs[0][1]}", flush=True)
    wall = statistics.median(r[0] for r in results["detection"]) / statistics.median(r[0] for r in results["plain"])
    evals = results["detection"][0][1] / results["plain"][0][1]
    print(f"detection_cost_ratio wall={wall:.3f} rhs_evals={evals:.3f}")


if __name__ == "__main__":
    main()

"""Speed-up of a batch of branches on 2 cores: Dask with 2 worker processes vs one by one.

    python benchmarks/batch.py [--repeats 3] [--max-points 12]

The batch is the two backbones of the 2-DOF example (modes 1 and 2) for two values of the cubic
spring coefficient k3 (4 branches of --max-points points each, dopri8 at rtol 1e-10, TensorBoard
logging on as in a normal run). Each repeat runs the whole batch into a fresh folder three ways:
serially in this process (``batch.workers = 0``); on a LocalCluster that ``run_experiment`` starts
and stops itself (the default of ``torchnnm run``, start-up included); and on a LocalCluster
started once beforehand and passed by address (as ``--scheduler`` does). Times are wall-clock
seconds; prints their medians and speed-ups, and checks that every way gives the same points.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from distributed import LocalCluster

from torchnnm.batch import branch_dir, run_experiment
from torchnnm.branch import read_branch
from torchnnm.experiment import load_experiment

CONFIG = """\
[experiment]
name = "batch_benchmark"
model = "twodof"
modes = [1, 2]
[stop]
max_points = {max_points}
[integrator]
rtol = 1e-10
atol = 1e-10
[sweep]
parameter = "nonlinearity[0].k3"
values = [0.5, 1.0]
[output]
dir = "{out}"
[batch]
workers = 2
threads = 1
"""


def timed_run(config_path: Path, out: Path, workers: int, scheduler: str | None = None) -> float:
    experiment = load_experiment(config_path, [f"batch.workers={workers}", f'output.dir="{out}"'])
    began = time.perf_counter()
    result = run_experiment(experiment, scheduler=scheduler)
    seconds = time.perf_counter() - began
    if result.failed:
        raise RuntimeError(result.failed[0].error)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-points", type=int, default=12)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ways = ("serial", "own cluster", "running cluster")
    times: dict[str, list[float]] = {way: [] for way in ways}
    with tempfile.TemporaryDirectory() as folder, LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None) as cluster:
        root = Path(folder)
        config_path = root / "batch.toml"
        config_path.write_text(CONFIG.format(max_points=args.max_points, out=root / "unused"))
        for repeat in range(args.repeats):
            for way in ways:
                workers, scheduler = {"serial": (0, None), "own cluster": (2, None),
                                      "running cluster": (2, cluster.scheduler_address)}[way]
                out = root / f"{way.replace(' ', '_')}_{repeat}"
                times[way].append(timed_run(config_path, out, workers, scheduler))
                print(f"repeat {repeat}: {way}: {times[way][-1]:.2f} s", flush=True)
        names = [spec.name for spec in load_experiment(config_path).branches()]
        same = all(
            np.array_equal(read_branch(branch_dir(root / "serial_0", name)).z0,
                           read_branch(branch_dir(root / f"{way.replace(' ', '_')}_0", name)).z0)
            for name in names for way in ways[1:])
    medians = {way: statistics.median(values) for way, values in times.items()}
    print(f"batch of {len(names)} branches x {args.max_points} points, {os.cpu_count()} CPUs visible, "
          f"load average at the end {os.getloadavg()[0]:.2f}; identical points: {same}")
    for way in ways:
        print(f"  median {way:16s} {medians[way]:7.2f} s   speed-up {medians['serial'] / medians[way]:.2f}x")


if __name__ == "__main__":
    main()

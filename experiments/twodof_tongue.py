"""S11+ of the seed's 2-DOF system (Eq. 2) up to high energy: stability, events, the 3:1 tongue.

Follows S11+ with Floquet stability and event detection, through its turning point and along
the 3:1 internal-resonance tongue, records the harmonic content of both DOFs at every point
(the third harmonic of x1 grows from zero to dominant along the tongue), continues the branch
that bifurcates at each located branch point for a few points, and draws the FEP with a
close-up of the tongue (seed Fig. 13a style).

    python experiments/twodof_tongue.py --out runs/twodof-tongue [--energy-max 1e4]
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np
import torch

from torchnnm.continuation import (Continuation, ContinuationConfig, StopConfig, branch_from_event,
                                   linear_mode_start)
from torchnnm.events import write_events_csv
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.motion import harmonic_content, sample_orbit
from torchnnm.plotting import CloseUp, FepCurve, FepMarker, plot_fep
from torchnnm.shooting import ShootingProblem, VelocityPhase


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--energy-max", type=float, default=1e4)
    parser.add_argument("--rtol", type=float, default=1e-10)
    parser.add_argument("--switch-points", type=int, default=8, help="points on each switched branch")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    model = load_model(example_path("twodof"))
    flow = Flow(model, TorchdiffeqIntegrator(rtol=args.rtol, atol=args.rtol))
    start = linear_mode_start(model, 1)
    problem = ShootingProblem(flow, VelocityPhase(start.phase_dof, model.n_dofs))
    config = ContinuationConfig(stop=StopConfig(energy_max=args.energy_max, max_points=400))
    began = time.perf_counter()
    parent = Continuation(problem, start.z0, start.period, config)
    rows, events = [], []
    with (args.out / "s11p.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["point", "energy", "freq_hz", "period", "harmonic", "stable", "event",
                         "x1_h1", "x1_h3", "x2_h1", "x2_h3", "seconds"])
        for point in parent:
            content = harmonic_content(sample_orbit(flow, point.z0, point.period, n_samples=64), n_harmonics=9)
            row = [point.index, point.energy, 1.0 / point.period, point.period, point.harmonic,
                   int(point.stable), " ".join(e.type for e in point.events),
                   content.amplitudes[0, 1], content.amplitudes[0, 3], content.amplitudes[1, 1],
                   content.amplitudes[1, 3], time.perf_counter() - began]
            writer.writerow(row)
            handle.flush()
            rows.append(row)
            events += point.events
            print(f"point {point.index:3d} E={point.energy:10.5g} f={1 / point.period:.6f} "
                  f"stable={point.stable} x1 H3/H1={content.amplitudes[0, 3] / content.amplitudes[0, 1]:.3f} "
                  f"{[(e.type, round(e.energy, 6)) for e in point.events]}", flush=True)
    write_events_csv(events, args.out / "events.csv")
    data = np.array([r[:6] for r in rows], dtype=float)
    curves = [FepCurve("S11+", data[:, 1], data[:, 2], data[:, 5].astype(bool))]
    switched = []
    for number, event in enumerate(e for e in events if e.type == "bp" and e.status == "located"):
        branch = branch_from_event(parent, event, ContinuationConfig(stop=StopConfig(
            energy_max=args.energy_max, max_points=args.switch_points)))
        if branch is None:
            continue
        first, continuation = branch
        points = [first, *continuation]
        switched.append({"event_energy": event.energy, "points": len(points),
                         "stop_reason": continuation.stop_reason})
        curves.append(FepCurve(f"branch at bp {number + 1}", np.array([p.energy for p in points]),
                               np.array([1 / p.period for p in points]),
                               np.array([bool(p.stable) for p in points]), tongue=True))
    tongue = data[data[:, 1] > 100]
    close_up = None
    if len(tongue):
        close_up = CloseUp((tongue[:, 1].min() / 2, tongue[:, 1].max() * 2),
                           (tongue[:, 2].min() - 0.002, tongue[:, 2].max() + 0.002), "3:1 tongue")
    plot_fep(curves, args.out / "fep.png", title="2-DOF system: S11+ with events",
             markers=[FepMarker(e.type, e.energy, e.freq_hz) for e in events], close_up=close_up)
    summary = {"seconds": time.perf_counter() - began, "points": len(rows),
               "stop_reason": parent.stop_reason,
               "events": [{"type": e.type, "detail": e.detail, "energy": e.energy, "freq_hz": e.freq_hz,
                           "status": e.status} for e in events],
               "switched_branches": switched}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()

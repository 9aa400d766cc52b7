"""Which tank connection the aircraft's wing-torsion NNM is most sensitive to: d f / d k3 by autograd.

    python experiments/aircraft_sensitivity.py --model runs/aircraft/aircraft.toml --out DIR
        [--energies 1,3,6] [--check]

For the symmetric wing torsion NNM of the reduced aircraft (``experiments/aircraft_build.py``), at
each energy: ``torchnnm.nnm_at_energy`` with the four tank connections' ``k3`` selected, then
``torch.autograd.grad`` of its frequency, the derivatives at fixed energy (forward-mode parameter
tangents of the modal splitting map), timed against one shooting iteration (one period with the
monodromy) at the same point.
Writes ``DIR/sensitivity.csv`` (``energy_j, freq_hz, connection, parameter, dfreq_dk3,
relative_sensitivity, fd_dfreq_dk3``; relative = ``k3 / f * df/dk3``) and ``DIR/sensitivity.png``
(relative sensitivities per connection and energy), and ranks the connections.

``--check`` adds central finite differences (steps 5 % and 10 % of ``k3``, Richardson) of orbits
re-converged at the same energy on the changed model (Newton to 1e-12 with the energy row, from
the unchanged orbit): an independent route to the same derivative. The frequency moves by only
~1e-5 of itself for such a change, so the re-convergence must be tight (at the default 1e-9 the
differences were 1e-4 off).
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from torchnnm import nnm_at_energy  # noqa: E402
from torchnnm.continuation import ContinuationConfig  # noqa: E402
from torchnnm.events import DetectionConfig  # noqa: E402
from torchnnm.fem.export import symmetric_wing_torsion_mode  # noqa: E402
from torchnnm.flow import Flow  # noqa: E402
from torchnnm.integrators import ModalSplittingIntegrator  # noqa: E402
from torchnnm.integrators.base import state_scale  # noqa: E402
from torchnnm.io import load_model  # noqa: E402
from torchnnm.newton import NewtonConfig, UnknownScaling, correct  # noqa: E402
from torchnnm.shooting import ShootingProblem, VelocityPhase  # noqa: E402


def reconverged_frequency(model_file: Path, name: str, delta: float, point, integrator) -> float:  # noqa: ANN001
    """Frequency [Hz] at the point's energy of the model with parameter ``name`` changed by ``delta``,
    Newton-corrected from the point's orbit with the energy row."""
    model = load_model(model_file)
    with torch.no_grad():
        model.get_parameter(name).add_(delta)
    problem = ShootingProblem(Flow(model, integrator), VelocityPhase(point.phase_dof, model.n_dofs))
    z0, period = point.z0.detach(), float(point.period.detach())
    scaling = UnknownScaling(state_scale(model, z0, period), period)
    result = correct(problem, z0, period, scaling=scaling, config=NewtonConfig(tol=1e-12, max_iterations=12),
                     energy=point.energy)
    if not result.converged:
        raise RuntimeError(f"{name} changed by {delta:g}: {result.message}")
    return 1.0 / result.evaluation.period


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/aircraft/aircraft.toml"))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--energies", default="1,3,6", help="comma-separated energies [J]")
    parser.add_argument("--steps-per-period", type=int, default=256)
    parser.add_argument("--cutoff-hz", type=float, default=1500.0)
    parser.add_argument("--check", action="store_true", help="also finite differences of re-converged orbits")
    args = parser.parse_args()
    torch.set_num_threads(1)
    energies = [float(e) for e in args.energies.split(",")]
    mode, linear_hz = symmetric_wing_torsion_mode(args.model)
    model = load_model(args.model)
    names = [name for name, _ in model.named_parameters() if name.endswith(".k3")]
    for name in names:
        model.get_parameter(name).requires_grad_()
    integrator = ModalSplittingIntegrator(steps_per_period=args.steps_per_period, cutoff_hz=args.cutoff_hz)
    config = ContinuationConfig(detection=DetectionConfig(enabled=False))
    print(f"{args.model}: {model.n_dofs} DOFs; symmetric wing torsion = mode {mode} ({linear_hz:.4f} Hz); "
          f"parameters {names}")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for energy in energies:
        began = time.perf_counter()
        point = nnm_at_energy(model, mode=mode, energy=energy, integrator=integrator, config=config)
        solved = time.perf_counter() - began
        began = time.perf_counter()
        gradients = torch.autograd.grad(point.freq_hz, [model.get_parameter(n) for n in names])
        backward = time.perf_counter() - began
        freq = float(point.freq_hz.detach())
        frozen = load_model(args.model)
        problem = ShootingProblem(Flow(frozen, integrator), VelocityPhase(point.phase_dof, frozen.n_dofs))
        began = time.perf_counter()
        problem.evaluate(point.z0.detach(), float(point.period.detach()))
        shooting = time.perf_counter() - began
        print(f"{energy:g} J: {freq:.6f} Hz (continuation {solved:.1f} s; derivatives {backward:.2f} s = "
              f"{backward / shooting:.2f} shooting iterations of {shooting:.2f} s)")
        for name, gradient in zip(names, gradients):
            k3 = float(model.get_parameter(name).detach())
            element = model.elements[int(name.split(".")[1])]
            connection = "-".join(model.dof_labels[d] for d in element.dofs)
            row = {"energy_j": energy, "freq_hz": freq, "connection": connection, "parameter": name,
                   "dfreq_dk3": float(gradient), "relative_sensitivity": k3 / freq * float(gradient),
                   "fd_dfreq_dk3": float("nan")}
            if args.check:
                h = 0.05 * abs(k3)
                d1 = (reconverged_frequency(args.model, name, h, point, integrator)
                      - reconverged_frequency(args.model, name, -h, point, integrator)) / (2 * h)
                d2 = (reconverged_frequency(args.model, name, 2 * h, point, integrator)
                      - reconverged_frequency(args.model, name, -2 * h, point, integrator)) / (4 * h)
                row["fd_dfreq_dk3"] = (4 * d1 - d2) / 3
            rows.append(row)
            check = (f"; finite differences {row['fd_dfreq_dk3']:.6e} (relative difference "
                     f"{abs(row['dfreq_dk3'] / row['fd_dfreq_dk3'] - 1):.1e})") if args.check else ""
            print(f"  {connection:>14} {name}: df/dk3 = {row['dfreq_dk3']:.6e} Hz m^3/N, k3/f df/dk3 = "
                  f"{row['relative_sensitivity']:.4e}{check}")
    with (args.out / "sensitivity.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    ranking = sorted({r["connection"] for r in rows},
                     key=lambda c: -max(abs(r["relative_sensitivity"]) for r in rows if r["connection"] == c))
    print("connections by largest |k3/f df/dk3|: " + ", ".join(ranking))
    figure, axis = plt.subplots(figsize=(7, 4))
    width = 0.8 / len(energies)
    connections = list(dict.fromkeys(r["connection"] for r in rows))
    for index, energy in enumerate(energies):
        values = [next(abs(r["relative_sensitivity"]) for r in rows if r["energy_j"] == energy and r["connection"] == c)
                  for c in connections]
        axis.bar([k + index * width for k in range(len(connections))], values, width, label=f"{energy:g} J")
    axis.set_xticks([k + 0.4 - width / 2 for k in range(len(connections))], connections, rotation=15)
    axis.set_ylabel("|k3 / f  df / dk3|")
    axis.set_yscale("log")
    axis.set_title(f"Symmetric wing torsion NNM (mode {mode}): sensitivity to each tank connection's k3")
    axis.legend()
    figure.tight_layout()
    figure.savefig(args.out / "sensitivity.png", dpi=120)
    print(f"wrote {args.out / 'sensitivity.csv'}, {args.out / 'sensitivity.png'}")


if __name__ == "__main__":
    main()

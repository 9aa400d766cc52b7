"""Which tank connection and which tank the aircraft's wing-torsion NNM is most sensitive to, by autograd.

    python experiments/aircraft_sensitivity.py --model runs/aircraft/aircraft.toml --out DIR
        [--energies 1,3,6] [--check] [--no-fuel-mass]

For the symmetric wing torsion NNM of the reduced aircraft (``experiments/aircraft_build.py``), at
each energy: ``torchnnm.nnm_at_energy`` with the four tank connections' ``k3`` and the reduced mass
matrix selected, then ``torch.autograd.grad`` of its frequency, the derivatives at fixed energy.
The fuel mass of each tip tank enters the reduced mass as ``M + m_fuel D`` (``fuel_mass.npz``
beside the model, written by the build), so ``df/dm_fuel = sum(df/dM * D)``. With the mass
selected the derivatives come from one reverse pass through the modal splitting's own map as a
graph (``--no-fuel-mass``: the connections alone, by forward-mode parameter tangents); they are
timed against one shooting iteration (one period with the monodromy) at the same point.
Writes ``DIR/sensitivity.csv`` (``energy_j, freq_hz, location, parameter, value, dfreq_dp,
relative_sensitivity, fd_dfreq_dp``; relative = ``p / f * df/dp``) and ``DIR/sensitivity.png``
(relative sensitivities per location and energy), and ranks them.

``--check`` adds central finite differences (Richardson over steps h and 2 h) of orbits
re-converged at the same energy on the changed model (Newton to 1e-12 with the energy row, from
the unchanged orbit): an independent route to the same derivative. For ``k3``, h = 5 % of it: the
frequency moves by only ~1e-5 of itself for such a change, so the re-convergence must be tight
(at the default 1e-9 the differences were 1e-4 off). For the fuel, h = 1 % of it: the frequency
is far from linear in the mass (on the linear mode, Richardson over 5 % and 10 % steps is 7.7e-5
off the eigenvalue derivative, over 1 % and 2 % 1.3e-7).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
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

K3_STEP = 0.05
"""Finite-difference step of a connection's ``k3``, relative to it."""
FUEL_STEP = 0.01
"""Finite-difference step of a tank's fuel mass, relative to it."""


def reconverged_frequency(model_file: Path, name: str, delta, point, integrator) -> float:  # noqa: ANN001
    """Frequency [Hz] at the point's energy of the model with parameter ``name`` changed by ``delta``
    (a number, or a tensor of the parameter's shape), Newton-corrected from the point's orbit with
    the energy row."""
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


def richardson(derivative_step, h: float) -> float:  # noqa: ANN001 - a function of the step
    """Central differences at ``h`` and ``2 h`` combined to fourth order."""
    d1 = (derivative_step(h) - derivative_step(-h)) / (2 * h)
    d2 = (derivative_step(2 * h) - derivative_step(-2 * h)) / (4 * h)
    return (4 * d1 - d2) / 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/aircraft/aircraft.toml"))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--energies", default="1,3,6", help="comma-separated energies [J]")
    parser.add_argument("--steps-per-period", type=int, default=256)
    parser.add_argument("--cutoff-hz", type=float, default=1500.0)
    parser.add_argument("--check", action="store_true", help="also finite differences of re-converged orbits")
    parser.add_argument("--no-fuel-mass", action="store_true", help="the tank connections' k3 only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    energies = [float(e) for e in args.energies.split(",")]
    mode, linear_hz = symmetric_wing_torsion_mode(args.model)
    model = load_model(args.model)
    names = [name for name, _ in model.named_parameters() if name.endswith(".k3")]
    for name in names:
        model.get_parameter(name).requires_grad_()
    tanks: dict[str, torch.Tensor] = {}
    fuel_mass = float("nan")
    if not args.no_fuel_mass:
        patterns_file = args.model.parent / "fuel_mass.npz"
        if not patterns_file.is_file():
            raise SystemExit(f"{patterns_file}: not found; rebuild the model with experiments/aircraft_build.py "
                             "or give --no-fuel-mass")
        with np.load(patterns_file) as stored:
            fuel_mass = float(stored["fuel_mass"])
            tanks = {side: torch.as_tensor(stored[side]) for side in ("right", "left")}
        model.mass.requires_grad_()
    integrator = ModalSplittingIntegrator(steps_per_period=args.steps_per_period, cutoff_hz=args.cutoff_hz)
    config = ContinuationConfig(detection=DetectionConfig(enabled=False))
    print(f"{args.model}: {model.n_dofs} DOFs; symmetric wing torsion = mode {mode} ({linear_hz:.4f} Hz); "
          f"parameters {names}" + (f" and the fuel mass of each tank ({fuel_mass:g} kg)" if tanks else ""))
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for energy in energies:
        began = time.perf_counter()
        point = nnm_at_energy(model, mode=mode, energy=energy, integrator=integrator, config=config)
        solved = time.perf_counter() - began
        began = time.perf_counter()
        leaves = [model.get_parameter(n) for n in names] + ([model.mass] if tanks else [])
        gradients = torch.autograd.grad(point.freq_hz, leaves)
        backward = time.perf_counter() - began
        freq = float(point.freq_hz.detach())
        frozen = load_model(args.model)
        problem = ShootingProblem(Flow(frozen, integrator), VelocityPhase(point.phase_dof, frozen.n_dofs))
        began = time.perf_counter()
        problem.evaluate(point.z0.detach(), float(point.period.detach()))
        shooting = time.perf_counter() - began
        print(f"{energy:g} J: {freq:.6f} Hz (continuation {solved:.1f} s; derivatives {backward:.2f} s = "
              f"{backward / shooting:.2f} shooting iterations of {shooting:.2f} s)")
        studied = []  # (location, parameter, value, df/dp, change of the model per unit of p)
        for name, gradient in zip(names, gradients):
            element = model.elements[int(name.split(".")[1])]
            connection = "-".join(model.dof_labels[d] for d in element.dofs)
            studied.append((connection, name, float(model.get_parameter(name).detach()), float(gradient), name, 1.0,
                            K3_STEP))
        for side, pattern in tanks.items():
            studied.append((f"{side} tank", f"fuel_mass.{side}", fuel_mass, float((gradients[-1] * pattern).sum()),
                            "mass", pattern, FUEL_STEP))
        for location, parameter, value, derivative, target, direction, relative_step in studied:
            row = {"energy_j": energy, "freq_hz": freq, "location": location, "parameter": parameter, "value": value,
                   "dfreq_dp": derivative, "relative_sensitivity": value / freq * derivative,
                   "fd_dfreq_dp": float("nan")}
            if args.check:
                row["fd_dfreq_dp"] = richardson(
                    lambda h: reconverged_frequency(args.model, target, h * direction, point, integrator),  # noqa: B023
                    relative_step * abs(value))
            rows.append(row)
            check = (f"; finite differences {row['fd_dfreq_dp']:.6e} (relative difference "
                     f"{abs(row['dfreq_dp'] / row['fd_dfreq_dp'] - 1):.1e})") if args.check else ""
            print(f"  {location:>14} {parameter}: df/dp = {row['dfreq_dp']:.6e}, p/f df/dp = "
                  f"{row['relative_sensitivity']:.4e}{check}")
    with (args.out / "sensitivity.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    def label(row: dict) -> str:
        return f"{row['location']} {'fuel' if row['parameter'].startswith('fuel_mass') else 'k3'}"

    labels = list(dict.fromkeys(label(r) for r in rows))

    ranking = sorted(labels, key=lambda c: -max(abs(r["relative_sensitivity"]) for r in rows if label(r) == c))
    print("by largest |p/f df/dp|: " + ", ".join(ranking))
    figure, axis = plt.subplots(figsize=(8, 4))
    width = 0.8 / len(energies)
    for index, energy in enumerate(energies):
        values = [next(abs(r["relative_sensitivity"]) for r in rows if r["energy_j"] == energy and label(r) == c)
                  for c in labels]
        axis.bar([k + index * width for k in range(len(labels))], values, width, label=f"{energy:g} J")
    axis.set_xticks([k + 0.4 - width / 2 for k in range(len(labels))], labels, rotation=20, fontsize=8)
    axis.set_ylabel("|p / f  df / dp|")
    axis.set_yscale("log")
    axis.set_title(f"Symmetric wing torsion NNM (mode {mode}): sensitivity to the connections' k3 and the fuel")
    axis.legend()
    figure.tight_layout()
    figure.savefig(args.out / "sensitivity.png", dpi=120)
    print(f"wrote {args.out / 'sensitivity.csv'}, {args.out / 'sensitivity.png'}")


if __name__ == "__main__":
    main()

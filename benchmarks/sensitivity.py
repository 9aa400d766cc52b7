"""Cost and accuracy of NNM frequency derivatives (``torchnnm.sensitivity``) on everyday models.

    python benchmarks/sensitivity.py [--repeats 3]

For each problem: the NNM at one energy with ``nnm_at_energy``, then the derivative of its
frequency with respect to every cubic coefficient by ``torch.autograd.grad``, once with the
cubic coefficients alone (forward-mode parameter tangents of ``fixed_dopri8``) and once with the
stiffness matrix as well (the reverse pass through a differentiable orbit). Printed: the
derivative, a Richardson-extrapolated central difference of two full re-continuations per step
(steps ``h`` and ``2 h``), their relative difference, and the backward pass's cost against one
shooting iteration (one period with the monodromy, ``ShootingProblem.evaluate``) at the same
point, both medians of ``--repeats`` runs in this process.

Problems: the seed's 2-DOF (S11+ at 0.3 J) and the peers' 10-DOF chain (mode 2 at 2 J, softening
cubic between DOFs 5 and 6; ``benchmarks/peer_runs.py``).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from peer_runs import chain_model_file  # noqa: E402

from torchnnm import nnm_at_energy  # noqa: E402
from torchnnm.examples import example_path  # noqa: E402
from torchnnm.flow import Flow  # noqa: E402
from torchnnm.integrators import DEFAULT_INTEGRATOR, make_integrator  # noqa: E402
from torchnnm.io.model_file import load_model  # noqa: E402
from torchnnm.shooting import ShootingProblem, VelocityPhase  # noqa: E402


def _frequency(path: Path, mode: int, energy: float, name: str, delta: float) -> float:
    model = load_model(path)
    with torch.no_grad():
        model.get_parameter(name).add_(delta)
        return float(nnm_at_energy(model, mode=mode, energy=energy).freq_hz)


def _richardson(path: Path, mode: int, energy: float, name: str, h: float) -> float:
    d1 = (_frequency(path, mode, energy, name, h) - _frequency(path, mode, energy, name, -h)) / (2 * h)
    d2 = (_frequency(path, mode, energy, name, 2 * h) - _frequency(path, mode, energy, name, -2 * h)) / (4 * h)
    return (4 * d1 - d2) / 3


def measure(label: str, path: Path, mode: int, energy: float, repeats: int, *, with_stiffness: bool = False) -> None:
    """With ``with_stiffness`` the stiffness matrix is differentiated too, which takes the reverse pass."""
    model = load_model(path)
    names = [n for n, _ in model.named_parameters() if n.endswith(".k3")]
    for name in names + (["stiffness"] if with_stiffness else []):
        model.get_parameter(name).requires_grad_()
    integrator = make_integrator(DEFAULT_INTEGRATOR)
    backward, shooting, gradients = [], [], None
    for _ in range(repeats):
        point = nnm_at_energy(model, mode=mode, energy=energy, integrator=integrator)
        began = time.perf_counter()
        gradients = torch.autograd.grad(point.freq_hz, [model.get_parameter(n) for n in names])  # graph freed here
        backward.append(time.perf_counter() - began)
        frozen = load_model(path)
        problem = ShootingProblem(Flow(frozen, integrator), VelocityPhase(point.phase_dof, frozen.n_dofs))
        began = time.perf_counter()
        problem.evaluate(point.z0.detach(), float(point.period.detach()))
        shooting.append(time.perf_counter() - began)
    t_backward, t_shooting = statistics.median(backward), statistics.median(shooting)
    mode_name = "reverse pass (k3 and the stiffness matrix)" if with_stiffness else "forward-mode tangents (k3)"
    print(f"{label}, {mode_name}: f = {float(point.freq_hz.detach()):.9f} Hz at {energy:g} J; backward {t_backward:.3f} s, "
          f"one shooting iteration {t_shooting:.3f} s: {t_backward / t_shooting:.1f} shooting iterations")
    for name, gradient in zip(names, gradients):
        value = float(model.get_parameter(name).detach())
        reference = _richardson(path, mode, energy, name, 0.02 * abs(value))
        print(f"  d f / d {name} = {float(gradient):.10e} Hz per unit; finite differences {reference:.10e}; "
              f"relative difference {abs(float(gradient) / reference - 1):.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        for with_stiffness in (False, True):
            measure("twodof S11+", example_path("twodof"), 1, 0.3, args.repeats, with_stiffness=with_stiffness)
            measure("chain mode 2", chain_model_file(Path(folder)), 2, 2.0, args.repeats,
                    with_stiffness=with_stiffness)


if __name__ == "__main__":
    main()

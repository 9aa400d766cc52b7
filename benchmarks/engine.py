"""Cost of the NNM engine: against the peer solvers, per evaluation, per backbone point, per monodromy.

    python benchmarks/engine.py [--models peers per-evaluation uniform20 twodof twodof-fixed chain100
                                 chain100-fixed chain100-splitting] [--repeats 3]
                                [--peer-python PYTHON] [--peer-repeats 3] [--peer-problems twodof chain1 chain2]
                                [--twodof-points 12] [--chain-points 4] [--splitting-points 12]

- ``peers``: torchnnm's default command line (with and without detection) against scipy, bice
  and AUTO-07p (``../shared/peers``; ``--peer-python`` is a Python with bice, bifpy and scipy) on
  the peers' three problems, whole processes, medians of alternating runs, frequency errors
  against ``tests/reference.py``; prints the ratio to the fastest peer (:mod:`peer_runs`);
- ``per-evaluation``: one batched vector-field plus tangent evaluation of ``fixed_dopri8`` (all in,
  a whole period divided by its evaluations) against a plain NumPy function of the same system;
- ``uniform20``: mode 1 of a uniform 20-DOF chain (nearly commensurate modes), hardening and
  softening, with the default command line: where it ends and which internal resonances it names.

The other rows are each the mode-1 backbone with bifurcation detection off (its localisation is
measured by ``benchmarks/detection.py``), the default Newton tolerance and steps (``-fixed``: the
same with the default ``fixed_dopri8`` instead of torchdiffeq's adaptive dopri8):

- ``twodof``: the seed's 2-DOF example, dopri8 at rtol = atol = 1e-10 (the defaults), started at
  ``--twodof-start-factor`` (default 1000) times the default start energy, where the nonlinear
  forces are about 10 % of the linear ones;
- ``chain100``: a 100-DOF fixed-fixed chain (:func:`chain_model`: seeded random masses, unit
  springs, three cubic springs), same integrator, started at ``--chain-start-factor`` (default
  100) times the default start energy, where every step needs Newton iterations;
- ``chain100-splitting``: the same chain and start with the integrator for stiff models with
  a diagonal modal operator and low-rank nonlinearity (``modal_splitting``, ``--splitting-steps``
  per period, default 1024).

Reported, as medians:

- time per backbone point [s] and Newton iterations per point (over the points after the first);
- one monodromy evaluation [s] at the last backbone point: ``Flow.evaluate`` (trajectory + 2n
  batched tangents) vs ``Flow.monodromy_finite_difference`` (4n perturbed trajectories, central
  differences), ``--repeats`` runs each, their right-hand-side evaluation counts (nonlinear
  kick evaluations for the splitting) and ``max |Phi_batched - Phi_FD| / max |Phi_batched|``;
- for the splitting row, ``max |Phi - Phi_ref| / max |Phi_ref|`` against the dopri8 batched
  monodromy (rtol 1e-10) at the same point.

Runtime on the 2-core machine, one thread: about 25 s for twodof, 12 minutes for chain100 (one
error-controlled batched monodromy of the chain costs about a minute: 13,000-16,000 evaluations
of a (201, 200) augmented state), 2 minutes for chain100-splitting.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchnnm.continuation import Continuation, ContinuationConfig, StopConfig, linear_mode_start
from torchnnm.elements import CubicSpring
from torchnnm.events import DetectionConfig
from torchnnm.examples import example_path
from torchnnm.flow import Flow
from torchnnm.integrators import (
    AbstractIntegrator,
    FixedStepDopri8Integrator,
    ModalSplittingIntegrator,
    TorchdiffeqIntegrator,
)
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.shooting import ShootingProblem, VelocityPhase


ROOT = Path(__file__).resolve().parents[1]
ROWS = ("peers", "per-evaluation", "uniform20", "twodof", "twodof-fixed", "chain100", "chain100-fixed", "chain100-splitting")


def chain_model(n: int = 100, *, seed: int = 0) -> StructuralModel:
    """Fixed-fixed chain of ``n`` masses and ``n + 1`` unit springs, three cubic springs.

    The masses [kg] are drawn uniformly in [0.5, 1.5] (``seed``); the cubic springs are to ground
    at DOF 10 (k3 = 1), between DOFs 50 and 51 (k3 = 2) and to ground at DOF 90 (k3 = 0.5). On a
    uniform chain the low modes are commensurate (``omega_k / omega_1 = 2.000, 2.999, 3.998, ...``),
    so the mode-1 backbone meets a 3:1 internal resonance within 0.02 % of its linear frequency and
    Newton stalls from a linear guess at 100 times the default start energy. With seed 0 the ratios
    are 1.944, 2.958, 3.949, 4.812, 5.826, ..., all below the integers, and hardening moves them
    further away.
    """
    masses = np.random.default_rng(seed).uniform(0.5, 1.5, n)
    stiffness = 2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    elements = [CubicSpring(n, [9], 1.0), CubicSpring(n, [49, 50], 2.0), CubicSpring(n, [89], 0.5)]
    return StructuralModel(np.diag(masses), stiffness, elements, name=f"chain{n}")


def peer_chain() -> StructuralModel:
    """The peers' 10-DOF chain (:func:`peer_runs.chain_model_file`), loaded from its model file."""
    import tempfile

    from peer_runs import chain_model_file

    with tempfile.TemporaryDirectory() as folder:
        return load_model(chain_model_file(Path(folder)))


def backbone(model: StructuralModel, points: int, start_factor: float,
             integrator: AbstractIntegrator) -> tuple[list, list[float], str]:
    """Mode-1 backbone; the points, the wall time [s] of each, the stop reason."""
    default_energy = linear_mode_start(model, 1).energy
    start = linear_mode_start(model, 1, energy=start_factor * default_energy)
    problem = ShootingProblem(Flow(model, integrator), VelocityPhase(start.phase_dof, model.n_dofs))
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


def monodromy_timings(model: StructuralModel, z0: torch.Tensor, period: float, repeats: int,
                      integrator: AbstractIntegrator) -> dict:
    """Median times [s] of the batched and the finite-difference monodromy, and their difference."""
    flow = Flow(model, integrator)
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
        "monodromy": phi,
        "batched_s": statistics.median(batched_s),
        "difference_s": statistics.median(difference_s),
        "batched_rhs": batched.n_rhs_evals,
        "difference_rhs": difference_rhs,
        "max_rel_diff": float((phi - difference).abs().max() / phi.abs().max()),
    }


def measure(name: str, model: StructuralModel, points: int, repeats: int, start_factor: float,
            integrator: AbstractIntegrator, *, check_against_dopri8: bool = False) -> dict:
    print(f"[{name}] backbone of mode 1, {points} points ...", flush=True)
    found, seconds, reason = backbone(model, points, start_factor, integrator)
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
        "shift": last.freq_hz * linear_mode_start(model, 1).period - 1.0,
        "s_per_point": statistics.median(seconds[1:] or seconds),
        "first_point_s": seconds[0],
        "newton_per_point": statistics.median([p.newton_iters for p in steps]),
        "newton_mean": float(np.mean([p.newton_iters for p in steps])),
        "vs_dopri8": None,
    }
    row.update(monodromy_timings(model, last.z0, last.period, repeats, integrator))
    if check_against_dopri8:
        print(f"[{name}] dopri8 reference monodromy ...", flush=True)
        reference = Flow(model, TorchdiffeqIntegrator()).evaluate(last.z0, last.period).monodromy
        row["vs_dopri8"] = float((row["monodromy"] - reference).abs().max() / reference.abs().max())
    return row


def numpy_field_and_tangent(model: StructuralModel):
    """A plain NumPy ``(z, Phi) -> (g(z), dg/dz Phi)`` of a cubic-spring model: what a user writes."""
    n = model.n_dofs
    minv_k = model.minv_stiffness.numpy()
    minv = model.mass_inverse.numpy()
    basis = np.stack([e.localisation.numpy() for e in model.elements], axis=1)  # (n, m)
    k3 = np.array([e.k3 for e in model.elements])
    spread = minv @ basis

    def evaluate(z: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, v = z[:n], z[n:]
        d = basis.T @ x
        accel = -minv_k @ x - spread @ (k3 * d**3)
        stiffness = minv_k + (spread * (3.0 * k3 * d**2)) @ basis.T
        return np.concatenate([v, accel]), np.concatenate([phi[n:], -stiffness @ phi[:n]])

    return evaluate


def uniform_chain_file(folder: Path, k3: float, n: int = 20) -> Path:
    """A uniform fixed-fixed chain (unit masses and springs) with a cubic spring ``k3`` to ground at
    DOF 5: its low modes are nearly commensurate (``w_k / w_1 = 1.994, 2.978, 3.944, ...``)."""
    stiffness = 2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    from peer_runs import matrix_toml

    kind = "hardening" if k3 > 0 else "softening"
    path = folder / f"uniform{n}_{kind}.toml"
    path.write_text(f'[model]\nname = "uniform{n}_{kind}"\nmass = {matrix_toml(np.eye(n))}\n'
                    f'stiffness = {matrix_toml(stiffness)}\n\n[[nonlinearity]]\ntype = "cubic_spring"\n'
                    f'dofs = ["4"]\nk3 = {k3}\n')
    return path


def uniform_chains(work: Path, energy_max: float, max_points: int) -> None:
    """Mode 1 of the uniform 20-DOF chain, hardening (k3 = 1) and softening (k3 = -0.1), with the
    default command line: where the branch ends, why, and the internal resonances it names."""
    import json
    import subprocess

    work.mkdir(parents=True, exist_ok=True)
    for k3 in (1.0, -0.1):
        path = uniform_chain_file(work, k3)
        out = work / path.stem
        command = [str(Path(sys.executable).with_name("torchnnm")), "backbone", str(path), "--mode", "1",
                   "--energy-max", f"{energy_max:g}", "--max-points", str(max_points), "--out", str(out),
                   "--overwrite", "--quiet"]
        began = time.perf_counter()
        finished = subprocess.run(command, capture_output=True, text=True)
        seconds = time.perf_counter() - began
        meta = json.loads((out / "run.json").read_text())
        energy = np.loadtxt(out / "branch.csv", delimiter=",", skiprows=1, usecols=1, ndmin=1)
        resonances = [line.strip() for line in finished.stdout.splitlines() if "internal resonance" in line]
        print(f"[uniform20] {path.stem}: {len(energy)} points in {seconds:.1f} s, energy up to {energy.max():.4g} J, "
              f"stopped: {meta['stop_reason']}; {len(resonances)} internal resonances named", flush=True)
        for line in resonances:
            print(f"    {line}")


def per_evaluation(name: str, model: StructuralModel, energy_factor: float, repeats: int, *, mode: int = 1) -> dict:
    """Cost [us] of one batched vector-field plus tangent evaluation: torchnnm's, all in (a whole
    period with the monodromy at its chosen step count, divided by its evaluations, so the
    Runge-Kutta bookkeeping is included), against the plain NumPy function alone."""
    start = linear_mode_start(model, mode, energy=energy_factor * linear_mode_start(model, mode).energy)
    flow = Flow(model, FixedStepDopri8Integrator())
    flow.evaluate(start.z0, start.period)  # settles the step count: the timed calls integrate once each
    costs = []
    for _ in range(repeats):
        began = time.perf_counter()
        result = flow.evaluate(start.z0, start.period)
        costs.append((time.perf_counter() - began) / result.n_rhs_evals)
    evaluate = numpy_field_and_tangent(model)
    z, phi = start.z0.numpy(), np.eye(2 * model.n_dofs)
    calls = 2000
    plain = []
    for _ in range(repeats):
        began = time.perf_counter()
        for _ in range(calls):
            evaluate(z, phi)
        plain.append((time.perf_counter() - began) / calls)
    mine, numpy_s = statistics.median(costs), statistics.median(plain)
    print(f"[per-evaluation] {name:9s} {model.n_dofs:4d} DOFs: torchnnm fixed_dopri8 {mine * 1e6:7.1f} us "
          f"(whole RK stage, trajectory + {2 * model.n_dofs} tangents), plain NumPy field + tangent "
          f"{numpy_s * 1e6:7.1f} us: ratio {mine / numpy_s:.2f}", flush=True)
    return {"model": name, "torchnnm_us": mine * 1e6, "numpy_us": numpy_s * 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", choices=ROWS, default=list(ROWS), help="which rows to run")
    parser.add_argument("--peer-problems", nargs="+", choices=("twodof", "chain1", "chain2"),
                        default=["twodof", "chain1", "chain2"], help="problems of the peers row")
    parser.add_argument("--peer-repeats", type=int, default=3, help="whole-process runs per tool (median)")
    parser.add_argument("--peers-dir", type=Path, default=ROOT.parent / "shared" / "peers",
                        help="the peer scripts (../shared/peers)")
    parser.add_argument("--peer-python", default=sys.executable,
                        help="Python with the peers' packages (bice, bifpy, scipy)")
    parser.add_argument("--work", type=Path, default=Path("runs") / "engine-peers", help="peer runs' folders")
    parser.add_argument("--repeats", type=int, default=3, help="monodromy evaluations per method")
    parser.add_argument("--twodof-points", type=int, default=12, help="backbone points, 2-DOF")
    parser.add_argument("--chain-points", type=int, default=4, help="backbone points, chain, dopri8")
    parser.add_argument("--splitting-points", type=int, default=12, help="backbone points, chain, splitting")
    parser.add_argument("--splitting-steps", type=int, default=1024, help="splitting steps per period")
    parser.add_argument("--twodof-start-factor", type=float, default=1000.0,
                        help="2-DOF start energy as a multiple of the default start energy")
    parser.add_argument("--chain-start-factor", type=float, default=100.0,
                        help="chain start energy as a multiple of the default start energy")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if "peers" in args.models:
        import peer_runs

        print("[peers] whole-process wall time, medians of alternating runs; error against tests/reference.py",
              flush=True)
        peer_runs.compare(args.peer_problems, args.peer_repeats, args.peers_dir, args.peer_python, args.work)
    if "uniform20" in args.models:
        uniform_chains(args.work.parent / "engine-uniform", 10.0, 80)
    if "per-evaluation" in args.models:
        per_evaluation("twodof", load_model(example_path("twodof")), 1e3, args.repeats)
        per_evaluation("chain10", peer_chain(), 1.0, args.repeats, mode=2)
        per_evaluation("chain100", chain_model(100), args.chain_start_factor, args.repeats)
    rows = []
    for name, model_name, integrator in (("twodof", "twodof", TorchdiffeqIntegrator()),
                                         ("twodof-fixed", "twodof", FixedStepDopri8Integrator()),
                                         ("chain100", "chain100", TorchdiffeqIntegrator()),
                                         ("chain100-fixed", "chain100", FixedStepDopri8Integrator())):
        if name not in args.models:
            continue
        if model_name == "twodof":
            rows.append(measure(name, load_model(example_path("twodof")), args.twodof_points,
                                args.repeats, args.twodof_start_factor, integrator))
        else:
            rows.append(measure(name, chain_model(100), args.chain_points, args.repeats,
                                args.chain_start_factor, integrator))
    if "chain100-splitting" in args.models:
        splitting = ModalSplittingIntegrator(steps_per_period=args.splitting_steps)
        rows.append(measure("chain100-splitting", chain_model(100), args.splitting_points, args.repeats,
                            args.chain_start_factor, splitting, check_against_dopri8=True))
    header = (f"{'model':<18} {'DOFs':>4} {'pts':>3} {'energy [J]':>19} {'df/f0':>8} {'s/point':>8} "
              f"{'1st pt s':>8} {'Newton/pt':>9} {'(mean)':>6} {'Phi batched s':>13} {'Phi FD s':>9} "
              f"{'RHS b/FD':>11} {'|b-FD|/|b|':>10} {'vs dopri8':>9}")
    print()
    if not rows:
        return
    print("medians; one thread; Newton tol: the default for each integrator; torchdiffeq dopri8 rtol 1e-10, "
          "fixed: fixed_dopri8 at its defaults, splitting: modal_splitting")
    print(header)
    print("-" * len(header))
    for r in rows:
        versus = "-" if r["vs_dopri8"] is None else f"{r['vs_dopri8']:.2e}"
        counts = f"{r['batched_rhs']}/{r['difference_rhs']}"
        print(f"{r['model']:<18} {r['dofs']:>4} {r['points']:>3} {r['energy']:>19} {r['shift']:>8.2e} "
              f"{r['s_per_point']:>8.2f} {r['first_point_s']:>8.2f} {r['newton_per_point']:>9.1f} "
              f"{r['newton_mean']:>6.2f} {r['batched_s']:>13.3f} {r['difference_s']:>9.3f} "
              f"{counts:>11} {r['max_rel_diff']:>10.2e} {versus:>9}")


if __name__ == "__main__":
    main()

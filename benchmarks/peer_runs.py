"""torchnnm against the peer NNM solvers of ``../shared/peers`` on the same backbones, in one sitting.

Used by ``benchmarks/engine.py --models peers``. Three problems (the peers' README):

- ``twodof``: the seed's 2-DOF, S11+ (mode 1) from the default start energy to 100 J (31 peer points);
- ``chain1``: the peers' 10-DOF fixed-fixed chain (unit masses and springs, softening cubic
  k3 = -0.05 between DOFs 5 and 6), mode 1 from 1e-4 J to 100 J (35 peer points). Mode 1 is
  symmetric, so the spring is never stretched: the branch is exactly linear;
- ``chain2``: the same chain, mode 2 from 1e-4 J to 9 J (20 peer points).

Every tool is run as a whole process (imports included), the runs alternate between tools, and
the wall time reported is the median over the repeats. The frequency error of a branch is the
largest relative difference, over up to ``CHECKED_POINTS`` of its points, from the independent
reference (``tests/reference.py``: scipy DOP853 at rtol 1e-12 + Levenberg-Marquardt, which reads
the same model file) at that point's energy. The reference needs a starting orbit near each
energy; it takes torchnnm's stored orbit nearest in energy, scaled to the energy, and converges
from there on its own.

AUTO-07p is told where to stop by a geometric quantity (the peers' README): the period at the
last energy (``chain2``, from the reference at 9 J) or, on the linear ``chain1`` branch whose
period never changes, the L2 norm of the linear orbit at 100 J (``sqrt(E (1 + w^2)) / w`` for a
unit-mass mode shape).
"""
from __future__ import annotations

import csv
import math
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
import reference  # noqa: E402  (the independent scipy shooting of the test suite)

CHECKED_POINTS = 8
TWODOF_START = 2.8285271046388965e-4
TWODOF_STOP_PERIOD = 4.772873  # the S11+ period at 100 J (peers' README)

CHAIN_TOML = """[model]
name = "chain"
mass = {mass}
stiffness = {stiffness}

[[nonlinearity]]
type = "cubic_spring"
dofs = ["4", "5"]
k3 = -0.05
"""


@dataclass(frozen=True)
class Problem:
    """One backbone: the model file, mode, energies and the peers' point count."""

    name: str
    model_file: Path
    case: str  # the peers' name of the model
    mode: int
    energy_start: float
    energy_max: float
    points: int


@dataclass(frozen=True)
class Tool:
    """One solver's command line for a problem, writing ``branch.csv`` into an output folder."""

    name: str
    command: list[str]


def matrix_toml(matrix: np.ndarray) -> str:
    """A dense matrix as an inline TOML array of rows (exact for the small integers used here)."""
    return "[" + ", ".join("[" + ", ".join(f"{v:g}" for v in row) + "]" for row in matrix) + "]"


def chain_model_file(folder: Path) -> Path:
    """Write the peers' 10-DOF chain (``models.chain``) as a torchnnm model file."""
    n = 10
    stiffness = 2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)
    path = folder / "chain.toml"
    path.write_text(CHAIN_TOML.format(mass=matrix_toml(np.eye(n)), stiffness=matrix_toml(stiffness)))
    return path


def problems(folder: Path) -> dict[str, Problem]:
    twodof = ROOT / "torchnnm" / "examples" / "twodof.toml"
    chain = chain_model_file(folder)
    return {
        "twodof": Problem("twodof", twodof, "twodof", 1, TWODOF_START, 100.0, 31),
        "chain1": Problem("chain1", chain, "chain", 1, 1e-4, 100.0, 35),
        "chain2": Problem("chain2", chain, "chain", 2, 1e-4, 9.0, 20),
    }


def tools(problem: Problem, peers: Path, peer_python: str, stop_period: float | None) -> list[Tool]:
    """The command lines of torchnnm (default and ``--no-detection``) and of each peer."""
    torchnnm = [str(Path(sys.executable).with_name("torchnnm")), "backbone", str(problem.model_file), "--mode", str(problem.mode),
                "--energy-max", f"{problem.energy_max:g}", "--quiet"]
    if problem.name != "twodof":
        torchnnm += ["--energy-start", f"{problem.energy_start:g}"]
    peer = [problem.case, "{out}", "--e0", repr(problem.energy_start)]
    if problem.case == "chain":
        peer += ["--mode", str(problem.mode)]
    listed = [
        Tool("torchnnm", torchnnm + ["--out", "{out}"]),
        Tool("torchnnm --no-detection", torchnnm + ["--no-detection", "--out", "{out}"]),
        Tool("scipy", [peer_python, str(peers / "scipy_shoot.py"), *peer, "--npts", str(problem.points),
                       "--emax", f"{problem.energy_max:g}"]),
        Tool("bice", [peer_python, str(peers / "bice_nnm.py"), *peer, "--npts", str(problem.points),
                      "--emax", f"{problem.energy_max:g}", "--nt", "64"]),
    ]
    stop = ["--stop-period", repr(stop_period)] if stop_period is not None else \
        ["--stop-norm", repr(_linear_orbit_norm(problem))]
    listed.append(Tool("AUTO-07p", [peer_python, str(peers / "bifpy_nnm.py"), *peer, *stop, "--isp", "0",
                                    "--transpile"]))
    return listed


def _linear_orbit_norm(problem: Problem) -> float:
    """AUTO's L2 norm of the linear orbit of unit-mass mode ``problem.mode`` at ``energy_max``."""
    model = reference.read_model(problem.model_file)
    omega = math.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(model.mass, model.stiffness)).real)[problem.mode - 1])
    return math.sqrt(problem.energy_max * (1.0 + omega**2)) / omega


def read_points(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """``energy`` [J] and ``freq_hz`` [Hz] columns of ``folder/branch.csv``."""
    with open(folder / "branch.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return (np.array([float(r["energy"]) for r in rows]), np.array([float(r["freq_hz"]) for r in rows]))


def frequency_error(problem: Problem, folder: Path, guide: Path) -> float:
    """Largest relative frequency error of up to ``CHECKED_POINTS`` points of ``folder``'s branch."""
    from torchnnm.branch import read_branch

    model = reference.read_model(problem.model_file)
    energy, freq = read_points(folder)
    stored = read_branch(guide)
    inside = np.flatnonzero((energy >= stored.energy.min() * 0.999) & (energy <= stored.energy.max() * 1.001))
    chosen = inside[np.unique(np.linspace(0, len(inside) - 1, min(CHECKED_POINTS, len(inside))).round().astype(int))]
    worst = 0.0
    for i in chosen:
        near = int(np.argmin(abs(np.log(stored.energy / energy[i]))))
        guess = stored.z0[near] * math.sqrt(energy[i] / stored.energy[near])
        orbit = reference.orbit_at_energy(model, guess, float(stored.period[near]), float(energy[i]))
        worst = max(worst, abs(freq[i] * orbit.period - 1.0))
    return worst


def reference_period(problem: Problem, guide: Path) -> float:
    """The reference period at ``energy_max`` (AUTO's stop), from torchnnm's last orbit as guess."""
    from torchnnm.branch import read_branch

    stored = read_branch(guide)
    near = int(np.argmin(abs(np.log(stored.energy / problem.energy_max))))
    guess = stored.z0[near] * math.sqrt(problem.energy_max / stored.energy[near])
    model = reference.read_model(problem.model_file)
    return reference.orbit_at_energy(model, guess, float(stored.period[near]), problem.energy_max).period


def run_tool(tool: Tool, out: Path) -> float:
    """Run ``tool`` into a fresh ``out``; the whole process's wall time [s]."""
    shutil.rmtree(out, ignore_errors=True)
    command = [part.replace("{out}", str(out)) for part in tool.command]
    began = time.perf_counter()
    finished = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    seconds = time.perf_counter() - began
    if finished.returncode != 0:
        raise RuntimeError(f"{tool.name} failed ({finished.returncode}): {' '.join(command)}\n"
                           f"{finished.stderr[-2000:]}")
    return seconds


def compare(names: list[str], repeats: int, peers: Path, peer_python: str, work: Path) -> list[dict]:
    """Median wall times and errors of every tool on each problem; prints a table row per tool."""
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in names:
        problem = problems(work)[name]
        guide = work / f"{name}-guide"
        run_tool(tools(problem, peers, peer_python, None)[0], guide)  # torchnnm's orbits guide the reference
        stop_period = None if name == "chain1" else (
            TWODOF_STOP_PERIOD if name == "twodof" else reference_period(problem, guide))
        listed = tools(problem, peers, peer_python, stop_period)
        seconds: dict[str, list[float]] = {tool.name: [] for tool in listed}
        for repeat in range(repeats):
            order = listed if repeat % 2 == 0 else listed[::-1]  # alternate, so drifts in load cancel
            for tool in order:
                seconds[tool.name].append(run_tool(tool, work / f"{name}-{tool.name.replace(' ', '')}"))
        for tool in listed:
            folder = work / f"{name}-{tool.name.replace(' ', '')}"
            energy, _ = read_points(folder)
            row = {"problem": name, "tool": tool.name, "wall_s": statistics.median(seconds[tool.name]),
                   "runs": seconds[tool.name], "points": len(energy), "energy_last": float(energy[-1]),
                   "freq_error": frequency_error(problem, folder, guide)}
            rows.append(row)
        fastest = min((r for r in rows if r["problem"] == name and not r["tool"].startswith("torchnnm")),
                      key=lambda r: r["wall_s"])
        mine = {r["tool"]: r for r in rows if r["problem"] == name and r["tool"].startswith("torchnnm")}
        for row in (r for r in rows if r["problem"] == name):
            print(f"{name:7s} {row['tool']:24s} wall {row['wall_s']:7.2f} s  (runs "
                  f"{', '.join(f'{s:.2f}' for s in row['runs'])})  points {row['points']:3d}  "
                  f"to {row['energy_last']:9.4g} J  max rel freq error {row['freq_error']:.1e}", flush=True)
        print(f"{name:7s} torchnnm / fastest peer ({fastest['tool']}): "
              f"{mine['torchnnm']['wall_s'] / fastest['wall_s']:.2f}x;  detection cost "
              f"{mine['torchnnm']['wall_s'] / mine['torchnnm --no-detection']['wall_s']:.2f}x", flush=True)
    return rows

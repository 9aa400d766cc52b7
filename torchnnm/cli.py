"""Command line: ``torchnnm backbone MODEL.toml --mode K --energy-max E --out DIR``."""
from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from .continuation import BranchPoint, ContinuationConfig, StepSizeConfig, StopConfig
from .examples import example_path, list_examples
from .integrators import make_integrator
from .io import ModelFileError, load_model
from .newton import NewtonConfig
from .nnm import compute_branch


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0 or math.isnan(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchnnm", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    backbone = commands.add_parser(
        "backbone", help="continue the NNM branch of a linear mode and write branch.csv/npz, fep.png"
    )
    backbone.add_argument("model", help="model TOML file, or the name of a built-in example "
                                        f"({', '.join(list_examples())})")
    backbone.add_argument("--mode", type=int, required=True, help="linear mode number, 1-based, ascending frequency")
    backbone.add_argument("--energy-max", type=_positive, required=True, help="stop after this energy [J]")
    backbone.add_argument("--out", type=Path, required=True, help="output folder")
    backbone.add_argument("--energy-start", type=_positive, default=None,
                          help="energy of the first point [J] (default: where nonlinear forces are 1e-4 of linear ones)")
    backbone.add_argument("--energy-min", type=float, default=0.0, help="stop below this energy [J]")
    backbone.add_argument("--freq-min", type=float, default=0.0, help="stop below this frequency [Hz]")
    backbone.add_argument("--freq-max", type=float, default=math.inf, help="stop above this frequency [Hz]")
    backbone.add_argument("--max-points", type=int, default=500, help="stop after this many points")
    backbone.add_argument("--tol", type=_positive, default=1e-6, help="Newton tolerance on ||H||/||z0||")
    backbone.add_argument("--max-iterations", type=int, default=8, help="Newton iterations per step")
    backbone.add_argument("--ds", type=_positive, default=0.05, help="first relative step")
    backbone.add_argument("--ds-min", type=_positive, default=1e-5, help="smallest relative step")
    backbone.add_argument("--ds-max", type=_positive, default=0.25, help="largest relative step")
    backbone.add_argument("--max-turn", type=_positive, default=30.0,
                          help="branch-jumping guard: largest tangent turn per step [deg]")
    backbone.add_argument("--phase", choices=("velocity", "orthogonal"), default="velocity",
                          help="phase condition: velocity (v_j(0)=0) or orthogonal (general, any periodic orbit)")
    backbone.add_argument("--integrator", default="torchdiffeq", help="integrator name from the registry")
    backbone.add_argument("--method", default="dopri8", help="torchdiffeq method (dopri8, dopri5, rk4, ...)")
    backbone.add_argument("--rtol", type=_positive, default=1e-10,
                          help="integrator tolerance relative to the orbit size")
    backbone.add_argument("--threads", type=int, default=1, help="torch threads (1 is steadiest here)")
    backbone.add_argument("--quiet", action="store_true", help="no per-point progress lines")

    commands.add_parser("examples", help="list the built-in example models")
    return parser


def _resolve_model(text: str) -> Path:
    path = Path(text)
    if path.exists() or text.endswith(".toml"):
        return path
    try:
        return example_path(text)
    except KeyError as err:
        raise ModelFileError(text, "(file)", f"no such file, and {err.args[0]}") from None


def _progress(point: BranchPoint) -> None:
    print(f"  point {point.index:4d}  energy {point.energy:11.5g} J  freq {point.freq_hz:11.7g} Hz  "
          f"newton {point.newton_iters}  ds {point.step_size:.3g}  residual {point.residual:.2e}",
          flush=True)


def _run_backbone(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    model = load_model(_resolve_model(args.model))
    config = ContinuationConfig(
        newton=NewtonConfig(tol=args.tol, max_iterations=args.max_iterations),
        step=StepSizeConfig(ds=args.ds, ds_min=min(args.ds_min, args.ds), ds_max=max(args.ds_max, args.ds)),
        stop=StopConfig(energy_max=args.energy_max, energy_min=args.energy_min,
                        freq_min_hz=args.freq_min, freq_max_hz=args.freq_max, max_points=args.max_points),
        max_turn_deg=args.max_turn,
    )
    options = {"method": args.method, "rtol": args.rtol, "atol": args.rtol} if args.integrator == "torchdiffeq" else {}
    integrator = make_integrator(args.integrator, **options)
    print(f"torchnnm backbone: model '{model.name}' ({model.n_dofs} DOFs), mode {args.mode}, "
          f"energy up to {args.energy_max:g} J -> {args.out}", flush=True)
    result = compute_branch(model, mode=args.mode, config=config, integrator=integrator,
                            phase=args.phase, energy_start=args.energy_start, out=args.out,
                            on_point=None if args.quiet else _progress)
    print(result.summary())
    print(f"wrote {args.out / 'branch.csv'}, {args.out / 'branch.npz'}, {args.out / 'fep.png'}")
    return 0 if result.points else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchnnm`` command."""
    args = _build_parser().parse_args(argv)
    try:
        if args.command == "examples":
            for name in list_examples():
                print(f"{name}\t{example_path(name)}")
            return 0
        return _run_backbone(args)
    except (ModelFileError, ValueError) as err:
        print(f"torchnnm: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

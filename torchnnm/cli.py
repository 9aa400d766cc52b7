"""Command line.

``torchnnm backbone MODEL.toml --mode K --energy-max E --out DIR [--resume] [--logdir LOGDIR]``
    one NNM branch, stored point by point in DIR (``--resume`` continues DIR).
``torchnnm run EXPERIMENT.toml [--resume] [--set TABLE.KEY=VALUE ...] [--scheduler ADDRESS]``
    every branch of an experiment config, in parallel (see :mod:`torchnnm.batch`).
``torchnnm compare RUN_A RUN_B [--plot FILE.png]``
    overlay the FEPs of two runs and print the frequency differences at matching energies.
``torchnnm diagnose MODEL.toml CAMPAIGN.toml --out DIR``
    find where measurement and model disagree, name the missing effect, add it, show the gap.
``torchnnm examples``
    list the built-in example models.
"""
from __future__ import annotations

import argparse
import enum
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

# Only light modules here: each command imports what it runs (torch, Dask, matplotlib, TensorBoard),
# so that --help, argument errors and `examples` start in well under a second.
from .cli_types import name_list, non_negative, positive, positive_finite, positive_int
from .diagnose import command as diagnose_command
from .examples import example_path, list_examples

if TYPE_CHECKING:
    from .continuation import BranchPoint


class ExitCode(enum.IntEnum):
    """What the ``torchnnm`` command returns."""

    OK = 0
    FAILED = 1  # the computation ran and did not produce what was asked (no point, a failed branch)
    BAD_INPUT = 2  # an argument or input file is wrong: the message names it
    CONNECTION = 69  # a service (the Dask scheduler) is not available (sysexits EX_UNAVAILABLE)
    IO_ERROR = 74  # a file could not be read or written (sysexits EX_IOERR)
    INTERRUPTED = 130  # Ctrl-C: what was computed is kept


def _written(*paths: Path) -> str:
    """``"wrote a, b"`` for the paths that exist, and what was not written."""
    done = [str(p) for p in paths if p.is_file()]
    missing = [p.name for p in paths if not p.is_file()]
    return ("wrote " + ", ".join(done) if done else "wrote nothing") + \
        (f" (not written: {', '.join(missing)})" if missing and done else "")


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchnnm", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    backbone = commands.add_parser(
        "backbone", help="continue the NNM branch of a linear mode and write branch.csv/npz, fep.png"
    )
    backbone.add_argument("model", help="model TOML file, or the name of a built-in example "
                                        f"({', '.join(list_examples())})")
    backbone.add_argument("--mode", type=positive_int, required=True, help="linear mode number, 1-based, ascending frequency")
    backbone.add_argument("--energy-max", type=positive_finite, required=True, help="stop after this energy [J]")
    backbone.add_argument("--out", type=Path, required=True, help="output folder")
    backbone.add_argument("--energy-start", type=positive_finite, default=None,
                          help="energy of the first point [J] (default: where nonlinear forces are 1e-4 of linear ones)")
    backbone.add_argument("--energy-min", type=non_negative, default=0.0, help="stop below this energy [J]")
    backbone.add_argument("--freq-min", type=non_negative, default=0.0, help="stop below this frequency [Hz]")
    backbone.add_argument("--freq-max", type=positive, default=math.inf, help="stop above this frequency [Hz]")
    backbone.add_argument("--max-points", type=positive_int, default=500, help="stop after this many points")
    backbone.add_argument("--tol", type=positive, default=None,
                          help="Newton tolerance on ||H||/||z0|| (default 1e-9, or 100 x the integrator's "
                               "rtol where that is larger)")
    backbone.add_argument("--max-iterations", type=positive_int, default=8, help="Newton iterations per step")
    backbone.add_argument("--ds", type=positive, default=None,
                          help="first relative step (default 0.05, within --ds-min and --ds-max)")
    backbone.add_argument("--ds-min", type=positive, default=1e-5, help="smallest relative step")
    backbone.add_argument("--ds-max", type=positive, default=0.25, help="largest relative step")
    backbone.add_argument("--max-turn", type=positive, default=30.0,
                          help="branch-jumping guard: largest tangent turn per step [deg]")
    backbone.add_argument("--phase", choices=("velocity", "orthogonal"), default="velocity",
                          help="phase condition: velocity (v_j(0)=0) or orthogonal (general, any periodic orbit)")
    backbone.add_argument("--shooting", choices=("whole", "brake"), default="whole",
                          help="whole: residual z(T) - z0, any periodic orbit; brake: [v(0); v(T/2)] on half the "
                               "period, for orbits that start at rest (backbones), cheaper")
    backbone.add_argument("--integrator", default=None,
                          help="integrator name from the registry: fixed_dopri8 (default), torchdiffeq, modal_splitting")
    backbone.add_argument("--method", default="dopri8", help="torchdiffeq method (dopri8, dopri5, rk4, ...)")
    backbone.add_argument("--rtol", type=positive, default=None,
                          help="integrator tolerance relative to the orbit size (default: fixed_dopri8 1e-11, "
                               "torchdiffeq 1e-10)")
    backbone.add_argument("--steps-per-period", type=positive_int, default=256,
                          help="modal_splitting: smallest number of steps per period")
    backbone.add_argument("--cutoff-hz", type=positive, default=None,
                          help="modal_splitting: condense the modes above this frequency statically [Hz]")
    backbone.add_argument("--splitting-order", type=int, choices=(2, 4), default=2,
                          help="modal_splitting: 2 (Strang) or 4 (its composition: 5 kicks a step, "
                               "error falling by 16 when the steps double)")
    backbone.add_argument("--drift-tol", type=positive, default=1e-4,
                          help="largest trivial-multiplier drift at which events are detected")
    backbone.add_argument("--threads", type=positive_int, default=1, help="torch threads (1 is steadiest here)")
    backbone.add_argument("--quiet", action="store_true", help="no per-point progress lines")
    backbone.add_argument("--follow-tongues", action="store_true",
                          help="follow the branch bifurcating at every located branch point (k:1 tongues) "
                               "and store it in OUT/tongue_N/ (N = 1, 2, ... in the order found; its run.json "
                               "records the k:1 ratio)")
    backbone.add_argument("--tongue-points", type=positive_int, default=60,
                          help="points per followed tongue (with --follow-tongues)")
    backbone.add_argument("--no-detection", action="store_true",
                          help="skip Floquet stability and bifurcation detection")
    backbone.add_argument("--reuse-final-jacobian", action="store_true",
                          help="with --no-detection: a converged point keeps its last Newton iterate's "
                               "Jacobian (one monodromy integration less per point)")
    backbone.add_argument("--resonance-max-ratio", type=non_negative, default=None,
                          help="follow the multiplier pairs of the coupled linear modes up to this frequency "
                               "ratio to the NNM, to find k:1 internal resonances narrower than a step (0: off)")
    backbone.add_argument("--sensitivities", type=name_list, default=(),
                          help="comma-separated scalar parameters, e.g. k3 or nonlinearity.0.k3,nonlinearity.1.gap: "
                               "branch.csv gets a column dfreq_d_<name> per parameter, the derivative of each "
                               "point's frequency at fixed energy [Hz per unit]")
    backbone.add_argument("--resume", action="store_true",
                          help="continue the branch stored in --out from its last point")
    backbone.add_argument("--overwrite", action="store_true",
                          help="replace the branch stored in --out (its branch files and tongue folders)")
    backbone.add_argument("--logdir", type=Path, default=None,
                          help="write TensorBoard events to LOGDIR/<model>_mode<K>/")

    run = commands.add_parser("run", help="run an experiment config: every mode x sweep value, in parallel")
    run.add_argument("experiment", type=Path, help="experiment TOML file (see torchnnm.experiment)")
    run.add_argument("--resume", action="store_true",
                     help="continue the run in output.dir: finished branches are kept, the others resume")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                     help="override a config key, e.g. --set continuation.ds_max=0.1 (repeatable)")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="address of a running Dask scheduler (default: a local cluster of batch.workers)")

    compare = commands.add_parser("compare", help="overlay the FEPs of two runs, print frequency differences")
    compare.add_argument("run_a", type=Path, help="run folder (index.csv) or branch folder (branch.csv)")
    compare.add_argument("run_b", type=Path, help="run folder or branch folder")
    compare.add_argument("--plot", type=Path, default=None,
                         help="overlay plot with the points and a difference panel (PNG; default: none)")
    compare.add_argument("--energies", type=int, default=8, help="matching energies per branch")

    repair = commands.add_parser("repair", help="rebuild a damaged branch store (branch.csv / branch.npz) from the "
                                               "file that is intact; the damaged files are kept")
    repair.add_argument("folder", type=Path, help="branch folder (branch.csv, branch.npz, run.json)")
    diagnose_command.add_parser(commands)
    commands.add_parser("examples", help="list the built-in example models")
    return parser


def _resolve_model(text: str) -> Path:
    """An existing file first, then a built-in example of that name (said so), else a clear error."""
    from .io import ModelFileError

    path = Path(text)
    if path.is_file():
        return path
    if text in list_examples():
        resolved = example_path(text)
        print(f"torchnnm: model '{text}' is the built-in example {resolved}"
              + (f" (the folder ./{text} is not a model file)" if path.is_dir() else ""), flush=True)
        return resolved
    if path.is_dir():
        raise ModelFileError(text, "(file)", "is a folder, not a model file (give the .toml file inside it)")
    raise ModelFileError(text, "(file)", f"file not found, and no built-in example of that name "
                                         f"(examples: {', '.join(list_examples())})")


def _progress(point: BranchPoint) -> None:
    print(f"  point {point.index:4d}  energy {point.energy:11.5g} J  freq {point.freq_hz:11.7g} Hz  "
          f"newton {point.newton_iters}  ds {point.step_size:.3g}  residual {point.residual:.2e}",
          flush=True)


def _run_backbone(args: argparse.Namespace) -> int:
    import torch

    from .branch import read_branch, store_problems
    from .continuation import ContinuationConfig, StepSizeConfig, StopConfig
    from .events import DetectionConfig
    from .floquet import FloquetConfig
    from .integrators import DEFAULT_INTEGRATOR, TorchdiffeqIntegrator, make_integrator
    from .io import load_model
    from .newton import NewtonConfig
    from .nnm import compute_branch
    from .progress import ProgressBoard

    torch.set_num_threads(args.threads)
    model = load_model(_resolve_model(args.model))
    config = ContinuationConfig(
        newton=NewtonConfig(tol=args.tol, max_iterations=args.max_iterations,
                            reuse_final_jacobian=args.reuse_final_jacobian),
        # One rule with `run`: 0 < ds_min <= ds <= ds_max, else StepSizeConfig says which is wrong.
        step=StepSizeConfig(ds=args.ds if args.ds is not None else min(max(StepSizeConfig.ds, args.ds_min), args.ds_max),
                            ds_min=args.ds_min, ds_max=args.ds_max),
        stop=StopConfig(energy_max=args.energy_max, energy_min=args.energy_min,
                        freq_min_hz=args.freq_min, freq_max_hz=args.freq_max, max_points=args.max_points),
        max_turn_deg=args.max_turn,
        floquet=FloquetConfig(drift_tol=args.drift_tol),
        # The option's default is DetectionConfig's, read here so that building the parser needs no torch.
        detection=DetectionConfig(enabled=not args.no_detection,
                                  resonance_max_ratio=args.resonance_max_ratio if args.resonance_max_ratio is not None
                                  else DetectionConfig.resonance_max_ratio),
    )
    if args.energy_start is not None and not args.energy_start < args.energy_max:
        raise ValueError(f"--energy-start ({args.energy_start:g} J) must be below --energy-max ({args.energy_max:g} J)")
    if args.resume and not any((args.out / name).exists() for name in ("branch.csv", "branch.npz", "run.json")):
        raise ValueError(f"--resume: {args.out} holds no branch to resume (no branch.csv, branch.npz or run.json); "
                         "run without --resume to start one")
    options: dict = {}
    integrator_name = args.integrator if args.integrator is not None else DEFAULT_INTEGRATOR
    if integrator_name == "torchdiffeq":
        rtol = args.rtol if args.rtol is not None else TorchdiffeqIntegrator.rtol
        options = {"method": args.method, "rtol": rtol, "atol": rtol}
    elif integrator_name == "fixed_dopri8" and args.rtol is not None:
        options = {"rtol": args.rtol}
    elif integrator_name == "modal_splitting":
        options = {"steps_per_period": args.steps_per_period, "cutoff_hz": args.cutoff_hz,
                   "order": args.splitting_order}
    integrator = make_integrator(integrator_name, **options)
    print(f"torchnnm backbone: model '{model.name}' ({model.n_dofs} DOFs), mode {args.mode}, "
          f"energy up to {args.energy_max:g} J -> {args.out}", flush=True)
    name = f"{model.name}_mode{args.mode}"
    hooks: list[Callable[[BranchPoint], None]] = []
    board = ProgressBoard([name], config.stop)
    if not args.quiet:
        hooks.append(board.point_callback(name) if board.enabled else _progress)
    logger = None
    if args.logdir is not None:
        from .tensorboard_log import BranchLogger

        stored = (read_branch(args.out) if args.resume and (args.out / "branch.csv").is_file()
                  and not store_problems(args.out) else None)
        if stored is not None and len(stored):
            logger = BranchLogger.resume(args.logdir / name, stored, label=name)
        else:
            logger = BranchLogger(args.logdir / name, label=name)
        hooks.append(logger)

    def each_point(point: BranchPoint) -> None:
        for hook in hooks:
            hook(point)

    stop_reason = "interrupted"
    try:
        result = compute_branch(model, mode=args.mode, config=config, integrator=integrator,
                                phase=args.phase, energy_start=args.energy_start, out=args.out,
                                on_point=each_point if hooks else None, resume=args.resume,
                                follow_tongues=args.tongue_points if args.follow_tongues else 0,
                                overwrite=args.overwrite, sensitivities=args.sensitivities,
                                shooting=args.shooting)
        stop_reason = result.stop_reason
    finally:
        board.close()
        if logger is not None:
            logger.close(stop_reason)
    print(result.summary())
    print(_written(args.out / "branch.csv", args.out / "branch.npz", args.out / "fep.png"))
    return ExitCode.OK if result.points or result.n_resumed else ExitCode.FAILED


def _run_experiment(args: argparse.Namespace) -> int:
    import torch

    from .batch import BranchOutcome, run_experiment
    from .experiment import load_experiment
    from .progress import ProgressBoard

    experiment = load_experiment(args.experiment, args.overrides)
    torch.set_num_threads(experiment.batch.threads)
    specs = experiment.branches()
    where = args.scheduler or experiment.batch.scheduler or (
        f"{experiment.batch.workers} local Dask workers" if experiment.batch.workers else "this process")
    print(f"torchnnm run: {experiment.name}: {len(specs)} branches on {where} -> {experiment.output.dir}",
          flush=True)
    board = ProgressBoard([spec.name for spec in specs], experiment.continuation.stop)

    def report(outcome: BranchOutcome) -> None:
        if not board.enabled:
            state = "FAILED" if outcome.error else f"{outcome.n_new_points} new points"
            print(f"  {outcome.name}: {state}; {outcome.stop_reason} ({outcome.seconds:.1f} s)", flush=True)

    result = run_experiment(experiment, resume=args.resume, scheduler=args.scheduler, report=report,
                            progress=board)
    for outcome in result.failed:
        print(f"torchnnm: branch {outcome.name} failed:\n{outcome.error}", file=sys.stderr)
    print(_written(result.run_dir / "index.csv", result.run_dir / "fep.png", result.run_dir / "experiment.json"))
    return ExitCode.FAILED if result.failed else ExitCode.OK


def _run_compare(args: argparse.Namespace) -> int:
    from .compare import compare_runs

    if args.energies < 1:
        raise ValueError(f"--energies must be >= 1, got {args.energies}")
    result = compare_runs(args.run_a, args.run_b, n_energies=args.energies, plot=args.plot)
    print(f"A = {args.run_a}\nB = {args.run_b}")
    print(result.table())
    print(_written(args.plot) if args.plot is not None else "no plot written (give --plot FILE.png)")
    return ExitCode.OK if result.differences else ExitCode.FAILED


def _run_repair(args: argparse.Namespace) -> int:
    from .branch import CSV_COLUMNS
    from .nnm import STABILITY_COLUMNS
    from .repair import RepairOutcome, repair_store

    result = repair_store(args.folder, header_columns=CSV_COLUMNS + STABILITY_COLUMNS)
    print(f"torchnnm repair: {result.message}")
    return ExitCode.FAILED if result.outcome == RepairOutcome.UNREPAIRABLE else ExitCode.OK


def _interrupted(args: argparse.Namespace) -> str:
    """One line on what Ctrl-C left and how to go on."""
    if args.command == "backbone":
        from .branch import read_branch

        stored = args.out / "branch.csv"
        n = len(read_branch(args.out)) if stored.is_file() else 0
        return (f"interrupted: {n} points kept in {stored}; continue with the same command and --resume"
                if n else f"interrupted before the first point; nothing was stored in {args.out}")
    if args.command == "run":
        return (f"interrupted: every computed point is kept and index.csv lists the finished branches; continue "
                f"with: torchnnm run {args.experiment} --resume")
    return "interrupted"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchnnm`` command; returns an :class:`ExitCode`."""
    args = _build_parser().parse_args(argv)
    try:
        if args.command == "examples":
            for name in list_examples():
                print(f"{name}\t{example_path(name)}")
            return ExitCode.OK
        if args.command == "run":
            return _run_experiment(args)
        if args.command == "compare":
            return _run_compare(args)
        if args.command == "repair":
            return _run_repair(args)
        if args.command == "diagnose":
            return diagnose_command.run(args)
        return _run_backbone(args)
    except KeyboardInterrupt:
        print(f"torchnnm: {_interrupted(args)}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except ConnectionError as err:
        print(f"torchnnm: error: {err}", file=sys.stderr)
        return ExitCode.CONNECTION
    except (ValueError, FileNotFoundError) as err:  # a ModelFileError is a ValueError
        print(f"torchnnm: error: {err}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except OSError as err:  # a folder where a file is wanted, no permission, disk full, ...
        where = f"{err.filename}: " if err.filename else ""
        print(f"torchnnm: error: {where}{err.strerror or err}", file=sys.stderr)
        return ExitCode.IO_ERROR


if __name__ == "__main__":
    sys.exit(main())

"""Batch runs: every branch of an experiment (modes x sweep values), in parallel on Dask.

Why Dask distributed (and not Ray): it is pure Python and already a dependency of the scientific
stack here; ``LocalCluster`` gives real worker processes on this machine with no service to
install, and the very same code talks to a running cluster by its address (``--scheduler
tcp://host:8786``, started with ``dask scheduler`` / ``dask worker`` or by dask-jobqueue on a
batch system). Branches are independent, coarse tasks of seconds to hours that return a small
record, which is exactly what ``Client.map`` + ``as_completed`` serve; Ray's object store, actor
model and larger binary install bring nothing for that.

Layout of a run folder::

    RUN/experiment.json           resolved config, overrides, package versions, branch names
    RUN/index.csv                 one row per branch (see INDEX_COLUMNS)
    RUN/fep.png                   all branches on one frequency-energy plot
    RUN/branches/NAME/            branch.csv, branch.npz, run.json, fep.png of each branch
    RUN/tensorboard/NAME/         TensorBoard events of each branch (``tensorboard --logdir RUN/tensorboard``)

Workers write their branch folders themselves, so with a remote cluster ``RUN`` must be on a
filesystem the workers share (as usual for Dask on a batch system), and torchnnm must be installed
on the workers. Each branch is checkpointed point by point; ``resume=True`` skips finished
branches and continues the others from their last stored point.
"""
from __future__ import annotations

import csv
import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from .branch import read_branch
from .experiment import BranchSpec, ExperimentConfig, seed_everything, versions
from .nnm import compute_branch
from .plotting import FepCurve, plot_fep
from .progress import CsvWatcher, ProgressBoard
from .tensorboard_log import BranchLogger

INDEX_COLUMNS = ("branch", "mode", "parameter", "value", "points", "energy_first", "energy_last",
                 "freq_first_hz", "freq_last_hz", "complete", "stop_reason", "seconds", "directory")


@dataclass(frozen=True)
class BranchTask:
    """Everything a worker needs to compute one branch into ``run_dir``."""

    experiment: ExperimentConfig
    spec: BranchSpec
    run_dir: Path
    resume: bool = False


INTERRUPTED = "interrupted (Ctrl-C) before this branch finished; resume with --resume"


@dataclass(frozen=True)
class BranchOutcome:
    """What a worker reports back. ``seconds``: compute time in this session; ``error``: traceback."""

    name: str
    stop_reason: str
    complete: bool
    seconds: float
    n_new_points: int
    error: str = ""


@dataclass(frozen=True)
class RunResult:
    """A finished batch: its folder and one outcome per branch, in experiment order."""

    run_dir: Path
    outcomes: tuple[BranchOutcome, ...]

    @property
    def failed(self) -> tuple[BranchOutcome, ...]:
        return tuple(o for o in self.outcomes if o.error)


def branch_dir(run_dir: Path, name: str) -> Path:
    return run_dir / "branches" / name


def run_branch(task: BranchTask) -> BranchOutcome:
    """Compute (or continue) one branch of a batch; this is the task a worker runs."""
    experiment, spec = task.experiment, task.spec
    torch.set_num_threads(experiment.batch.threads)
    seed_everything(experiment.seed)
    directory = branch_dir(task.run_dir, spec.name)
    # prepare_run_dir refused a fresh run in a folder that holds one, so a store found here in a fresh
    # run is this task's own: Dask re-ran it after its worker died. It continues from its points.
    resume = task.resume or (directory / "branch.csv").is_file()
    stored = read_branch(directory) if resume and (directory / "branch.csv").is_file() else None
    if stored is not None and stored.meta.get("complete"):
        return BranchOutcome(spec.name, stored.meta["stop_reason"], True, 0.0, 0)
    logger = None
    if experiment.output.tensorboard:
        logdir = task.run_dir / "tensorboard" / spec.name
        if stored is not None and len(stored):
            logger = BranchLogger.resume(logdir, stored, label=spec.name, fep_every=experiment.output.fep_every)
        else:
            logger = BranchLogger(logdir, label=spec.name, fep_every=experiment.output.fep_every)
    stop_reason = "interrupted"
    try:
        result = compute_branch(
            experiment.build_model(spec.value), mode=spec.mode, config=experiment.continuation,
            integrator=experiment.make_integrator(), phase=experiment.phase, shooting=experiment.shooting,
            energy_start=experiment.energy_start, out=directory, on_point=logger, resume=resume,
        )
        stop_reason = result.stop_reason
    finally:
        if logger is not None:
            logger.close(stop_reason)
    return BranchOutcome(spec.name, result.stop_reason, True, result.seconds, len(result.points))


def run_experiment(
    experiment: ExperimentConfig,
    *,
    resume: bool = False,
    scheduler: str | None = None,
    report: Callable[[BranchOutcome], None] | None = None,
    progress: ProgressBoard | None = None,
) -> RunResult:
    """Run every branch of ``experiment`` into ``experiment.output.dir``.

    ``scheduler`` (or ``batch.scheduler``): address of a running Dask scheduler; otherwise
    ``batch.workers`` local worker processes on loopback, or, with 0 workers, one branch after
    the other in this process. ``report`` is called with each outcome as it arrives; ``progress``
    shows a live line per branch (read from the branch files).
    """
    run_dir = experiment.output.dir.resolve()
    specs = experiment.branches()
    address = scheduler or experiment.batch.scheduler or None
    # Connect before anything is written: a scheduler that is not there leaves no folder behind.
    client, cluster = (None, None) if address is None and experiment.batch.workers == 0 else \
        _connect(address, experiment.batch.workers)
    try:
        prepare_run_dir(experiment, run_dir, resume=resume)
        tasks = [BranchTask(experiment, spec, run_dir, resume) for spec in specs]
        directories = {spec.name: branch_dir(run_dir, spec.name) for spec in specs}
        board = progress if progress is not None else ProgressBoard(list(directories), experiment.continuation.stop,
                                                                    enabled=False)
        arrived: dict[str, BranchOutcome] = {}

        def collect(outcome: BranchOutcome) -> None:
            arrived[outcome.name] = outcome
            if report is not None:
                report(outcome)

        try:
            with CsvWatcher(board, directories):
                if client is None:
                    outcomes = [_guarded(task, collect) for task in tasks]
                else:
                    outcomes = _run_on_dask(client, tasks, collect)
        except KeyboardInterrupt:
            # Every point is already in its branch folder; the index says which branches finished.
            write_index(run_dir, experiment, [arrived.get(spec.name) or
                                              BranchOutcome(spec.name, INTERRUPTED, False, 0.0, 0) for spec in specs])
            raise
        write_index(run_dir, experiment, outcomes)
        return RunResult(run_dir, tuple(outcomes))
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def prepare_run_dir(experiment: ExperimentConfig, run_dir: Path, *, resume: bool) -> None:
    """Create ``run_dir`` and save the resolved config; refuse to mix two different runs.

    A fresh run refuses a folder that already holds one; a resumed run requires the stored config
    to match the current one (``[batch]`` settings aside, they do not change results).
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"output.dir {run_dir}: is a file, not a folder")
    record_path = run_dir / "experiment.json"
    config = json.loads(json.dumps(experiment.resolved()))
    if record_path.is_file():
        if not resume:
            raise ValueError(f"{run_dir} already holds a run; pass --resume to continue it, or choose "
                             f"another output folder (--set output.dir=...)")
        record = json.loads(record_path.read_text())
        differences = _differences(record.get("config", {}), config, ignore=("batch",))
        if differences:
            raise ValueError(f"{record_path}: cannot resume: the run was made with other settings "
                             f"({'; '.join(differences)}); choose another output folder")
        record.setdefault("resumed", []).append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                 "versions": versions()})
    elif resume:
        raise ValueError(f"--resume: output.dir {run_dir} holds no run to resume (no experiment.json); run without "
                         "--resume to start it")
    else:
        record = {"config_file": str(experiment.source), "overrides": list(experiment.overrides),
                  "versions": versions(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                  "branches": [spec.name for spec in experiment.branches()], "config": config}
    run_dir.mkdir(parents=True, exist_ok=True)
    temporary = record_path.with_name(record_path.name + ".tmp")
    temporary.write_text(json.dumps(record, indent=2))
    os.replace(temporary, record_path)


def write_index(run_dir: Path, experiment: ExperimentConfig, outcomes: Sequence[BranchOutcome]) -> None:
    """Write ``index.csv`` and the combined ``fep.png`` from the branch folders (the store)."""
    by_name = {outcome.name: outcome for outcome in outcomes}
    curves = []
    with (run_dir / "index.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(INDEX_COLUMNS)
        for spec in experiment.branches():
            directory = branch_dir(run_dir, spec.name)
            outcome = by_name[spec.name]
            has_store = (directory / "branch.csv").is_file()
            branch = read_branch(directory) if has_store else None
            n = len(branch) if branch is not None else 0
            ends = ([repr(float(branch.energy[0])), repr(float(branch.energy[-1])),
                     repr(float(branch.freq_hz[0])), repr(float(branch.freq_hz[-1]))] if n else ["", "", "", ""])
            reason = outcome.stop_reason if not outcome.error else "failed: " + outcome.error.strip().splitlines()[-1]
            writer.writerow([spec.name, spec.mode, experiment.sweep.parameter if experiment.sweep else "",
                             "" if spec.value is None else repr(spec.value), n, *ends,
                             int(outcome.complete), reason, f"{outcome.seconds:.3f}",
                             str(directory.relative_to(run_dir))])
            if n:
                curves.append(FepCurve(spec.name, branch.energy, branch.freq_hz))
    if curves:
        plot_fep(curves, run_dir / "fep.png", title=f"{experiment.name}: frequency-energy plot")


def read_index(run_dir: str | Path) -> list[dict[str, str]]:
    """Rows of ``RUN/index.csv`` as dicts (column name -> text)."""
    path = Path(run_dir) / "index.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not a run folder (no index.csv)")
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _guarded(task: BranchTask, report: Callable[[BranchOutcome], None] | None) -> BranchOutcome:
    """Run one branch here, turning its failure into an outcome so the other branches go on."""
    try:
        outcome = run_branch(task)
    except Exception:  # noqa: BLE001 - one failing branch must not lose the others
        outcome = BranchOutcome(task.spec.name, "failed", False, 0.0, 0, traceback.format_exc())
    if report is not None:
        report(outcome)
    return outcome


CONNECT_TIMEOUT_S = 10


def _connect(address: str | None, workers: int):  # noqa: ANN202 - distributed's types stay optional
    """A Dask client on ``address``, or on a local cluster of ``workers`` processes; ``(client, cluster)``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ImportError("parallel batch runs need Dask: pip install distributed "
                          "(or run the branches one by one: batch.workers = 0)") from None
    if address is None:
        cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
        return Client(cluster), cluster
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S), None
    except (OSError, TimeoutError, ValueError) as err:
        raise ConnectionError(f"no Dask scheduler answers at {address!r} within {CONNECT_TIMEOUT_S} s ({err}); "
                              "start one (dask scheduler) or leave --scheduler / batch.scheduler out to run "
                              "on local workers") from None


def _run_on_dask(client, tasks: Sequence[BranchTask],  # noqa: ANN001
                 report: Callable[[BranchOutcome], None] | None) -> list[BranchOutcome]:
    from distributed import as_completed

    futures = client.map(run_branch, list(tasks), pure=False)
    names = {future.key: task.spec.name for future, task in zip(futures, tasks)}
    outcomes: dict[str, BranchOutcome] = {}
    for future in as_completed(futures):
        name = names[future.key]
        try:
            outcome = future.result()
        except Exception:  # noqa: BLE001 - a failed branch is reported, the others go on
            outcome = BranchOutcome(name, "failed", False, 0.0, 0, traceback.format_exc())
        outcomes[name] = outcome
        if report is not None:
            report(outcome)
    return [outcomes[task.spec.name] for task in tasks]


def _differences(stored: dict, current: dict, *, ignore: Sequence[str]) -> list[str]:
    keys = (set(stored) | set(current)) - set(ignore)
    found = []
    for table in sorted(keys):
        a, b = stored.get(table, {}), current.get(table, {})
        for key in sorted(set(a) | set(b)):
            if a.get(key) != b.get(key):
                found.append(f"{table}.{key}: stored {a.get(key)!r}, now {b.get(key)!r}")
    return found


"""Checkpoint and resume: a run killed with SIGKILL mid-branch, resumed, equals an uninterrupted run."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from torchnnm.batch import BranchTask, read_index, run_branch
from torchnnm.branch import CSV_COLUMNS, read_branch, truncate_csv
from torchnnm.cli import main
from torchnnm.experiment import load_experiment
from torchnnm.nnm import STABILITY_COLUMNS

BACKBONE = ["backbone", "twodof", "--mode", "1", "--energy-max", "100", "--max-points", "25",
            "--ds", "0.2", "--ds-max", "0.5", "--quiet"]
EXPERIMENT = """\
[experiment]
model = "twodof"
modes = [1, 2]
[continuation]
ds = 0.2
ds_max = 0.5
[stop]
max_points = 4
[integrator]
rtol = 1e-8
atol = 1e-8
[output]
dir = "{out}"
fep_every = 2
[batch]
workers = 0
"""


def _environment() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "CI": "true"}


def _rows(path: Path) -> int:
    return max(0, len(path.read_text().splitlines()) - 1) if path.is_file() else 0


def _kill_after(command: list[str], csv_path: Path, rows: int, cwd: Path, patience: float = 120.0) -> None:
    """Start ``torchnnm COMMAND``, SIGKILL it once ``csv_path`` holds ``rows`` points (within ``patience`` s)."""
    process = subprocess.Popen([sys.executable, "-m", "torchnnm.cli", *command], cwd=cwd, env=_environment(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + patience
        while _rows(csv_path) < rows:
            assert process.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, f"no {rows} points within {patience:g} s"
            time.sleep(0.05)
        time.sleep(0.15)  # land inside the next step, or inside a write
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == -signal.SIGKILL


def _assert_same_branch(resumed: Path, reference: Path) -> None:
    a, b = read_branch(resumed), read_branch(reference)
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.table["point"], np.arange(len(b)))  # none lost, none repeated
    for name in ("z0", "period", "energy", "freq_hz", "arclength", "tangent"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=0, err_msg=name)
    for name in CSV_COLUMNS + STABILITY_COLUMNS:
        if a.table[name].dtype == object:  # a text column (the event names)
            np.testing.assert_array_equal(a.table[name], b.table[name], err_msg=name)
        else:
            np.testing.assert_allclose(a.table[name], b.table[name], rtol=1e-12, atol=0, err_msg=name)
    assert a.meta["stop_reason"] == b.meta["stop_reason"] and a.meta["complete"]


def test_killed_backbone_resumes_to_the_uninterrupted_branch(tmp_path):
    _kill_after([*BACKBONE, "--out", str(tmp_path / "killed")], tmp_path / "killed" / "branch.csv", 3, tmp_path)
    survived = len(read_branch(tmp_path / "killed"))
    assert 3 <= survived < 25
    assert main([*BACKBONE, "--out", str(tmp_path / "killed"), "--resume"]) == 0
    assert main([*BACKBONE, "--out", str(tmp_path / "reference")]) == 0
    _assert_same_branch(tmp_path / "killed", tmp_path / "reference")


def test_killed_experiment_resumes_every_branch(tmp_path):
    killed, reference = tmp_path / "killed.toml", tmp_path / "reference.toml"
    killed.write_text(EXPERIMENT.format(out=tmp_path / "run_killed"))
    reference.write_text(EXPERIMENT.format(out=tmp_path / "run_reference"))
    first = tmp_path / "run_killed" / "branches" / "mode1" / "branch.csv"
    _kill_after(["run", str(killed)], first, 2, tmp_path)
    assert not (tmp_path / "run_killed" / "index.csv").exists()
    # Dask re-runs the task of a worker that died: the same fresh-run task finds its own points and goes on.
    experiment = load_experiment(killed)
    kept = _rows(first)
    retried = run_branch(BranchTask(experiment, experiment.branches()[0], tmp_path / "run_killed", resume=False))
    assert retried.complete and not retried.error and retried.n_new_points == 4 - kept
    assert main(["run", str(killed)]) == 2  # refuses to overwrite without --resume
    assert main(["run", str(killed), "--resume"]) == 0
    assert main(["run", str(reference)]) == 0
    for name in ("mode1", "mode2"):
        _assert_same_branch(tmp_path / "run_killed" / "branches" / name,
                            tmp_path / "run_reference" / "branches" / name)
    index = read_index(tmp_path / "run_killed")
    assert [(row["branch"], row["points"], row["complete"]) for row in index] == [
        ("mode1", "4", "1"), ("mode2", "4", "1")]


@pytest.mark.parametrize("damage", ["half_line", "row_without_npz"])
def test_truncate_csv_repairs_what_a_kill_leaves(tmp_path, damage):
    out = tmp_path / "branch"
    assert main([*BACKBONE, "--max-points", "3", "--out", str(out)]) == 0
    csv_path = out / "branch.csv"
    text = csv_path.read_text()
    last_row = text.splitlines()[-1]
    if damage == "half_line":
        csv_path.write_text(text + last_row[: len(last_row) // 2])
    else:
        csv_path.write_text(text + last_row.replace("2,", "3,", 1) + "\r\n")  # a row the npz lacks
    assert truncate_csv(out).table["point"].tolist() == [0, 1, 2]
    assert csv_path.read_text() == text


NARROW_TONGUE = ["--mode", "1", "--energy-max", "0.06", "--follow-tongues", "--tongue-points", "6", "--rtol", "1e-10",
                 "--quiet"]


@pytest.fixture(scope="module")
def narrow_reference(tmp_path_factory) -> tuple[Path, Path]:
    """The narrow 3:1 model of test_resonance, its backbone and both tongue sides, uninterrupted."""
    from test_resonance import NARROW

    folder = tmp_path_factory.mktemp("narrow")
    (folder / "narrow.toml").write_text(NARROW)
    assert main(["backbone", str(folder / "narrow.toml"), *NARROW_TONGUE, "--out", str(folder / "reference")]) == 0
    return folder / "narrow.toml", folder / "reference"


@pytest.mark.slow
@pytest.mark.parametrize("where, rows", [("branch.csv", 12), ("tongue_1/branch.csv", 3)])
def test_killed_tongue_run_resumes_to_the_uninterrupted_tongues(tmp_path, narrow_reference, where, rows):
    """SIGKILL mid-backbone (before the resonance's tongues: they start from the stored event) or
    mid-tongue; `--resume` completes the backbone and both tongues as the uninterrupted run did."""
    model, reference = narrow_reference
    killed = tmp_path / "killed"
    command = ["backbone", str(model), *NARROW_TONGUE, "--out", str(killed)]
    _kill_after(command, killed / where, rows, tmp_path, patience=600.0)
    assert main([*command, "--resume"]) == 0
    _assert_same_branch(killed, reference)
    tongues = sorted(p.name for p in reference.glob("tongue_*"))
    assert tongues == ["tongue_1", "tongue_2"]
    assert sorted(p.name for p in killed.glob("tongue_*")) == tongues
    for name in tongues:
        _assert_same_branch(killed / name, reference / name)


def _descendants(pid: int) -> list[tuple[int, str]]:
    """``(pid, command line)`` of every process below ``pid`` (``ps``)."""
    found, frontier = [], [pid]
    while frontier:
        out = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "--ppid", ",".join(map(str, frontier))],
                             capture_output=True, text=True).stdout
        rows = [line.split(None, 1) for line in out.strip().splitlines() if line.strip()]
        found += [(int(row[0]), row[1] if len(row) > 1 else "") for row in rows]
        frontier = [int(row[0]) for row in rows]
    return found


@pytest.mark.slow
def test_a_dask_worker_killed_mid_batch_loses_nothing(tmp_path):
    """SIGKILL of one local Dask worker while both branches run: Dask restarts the worker and re-runs
    its task, which continues its own stored points; the batch ends with exit 0 and both branches
    equal an uninterrupted run's."""
    experiment = EXPERIMENT.replace("max_points = 4", "max_points = 14").replace("workers = 0", "workers = 2")
    killed, reference = tmp_path / "killed.toml", tmp_path / "reference.toml"
    killed.write_text(experiment.format(out=tmp_path / "run_killed"))
    reference.write_text(experiment.format(out=tmp_path / "run_reference"))
    csv_path = tmp_path / "run_killed" / "branches" / "mode1" / "branch.csv"
    process = subprocess.Popen([sys.executable, "-m", "torchnnm.cli", "run", str(killed)], cwd=tmp_path,
                               env=_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while _rows(csv_path) < 3:
            assert process.poll() is None and time.monotonic() < deadline, "the batch ended or stalled"
            time.sleep(0.05)
        tree = _descendants(process.pid)
        workers = [pid for pid, args in tree if "spawn_main" in args]
        assert len(workers) >= 2, tree
        os.kill(workers[0], signal.SIGKILL)
        assert process.wait(timeout=600) == 0
    finally:
        if process.poll() is None:
            process.kill()
    assert main(["run", str(reference)]) == 0
    for name in ("mode1", "mode2"):
        _assert_same_branch(tmp_path / "run_killed" / "branches" / name, tmp_path / "run_reference" / "branches" / name)

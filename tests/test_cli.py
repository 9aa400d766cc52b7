"""The experiment commands: ``torchnnm run``, ``torchnnm compare`` and ``backbone --logdir/--resume``."""
from __future__ import annotations

import json

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from test_compare import _log_linear, _write_branch
from torchnnm.batch import read_index
from torchnnm.branch import read_branch
from torchnnm.cli import main

CONFIG = """\
[experiment]
model = "twodof"
modes = [2]
[continuation]
ds = 0.2
ds_max = 0.5
[stop]
max_points = 5
[integrator]
rtol = 1e-8
atol = 1e-8
[output]
dir = "{out}"
fep_every = 1
[batch]
workers = 0
"""
BACKBONE = ["backbone", "twodof", "--mode", "2", "--energy-max", "1", "--max-points", "2",
            "--rtol", "1e-8", "--quiet"]


def test_run_applies_overrides_and_writes_the_run_folder(tmp_path, capsys):
    path = tmp_path / "small.toml"
    path.write_text(CONFIG.format(out=tmp_path / "ignored"))
    out = tmp_path / "run"
    assert main(["run", str(path), "--set", "stop.max_points=2", "--set", f"output.dir={out}"]) == 0
    printed = capsys.readouterr().out
    assert "small: 1 branches on this process" in printed and "mode2: 2 new points; max_points=2 reached" in printed
    record = json.loads((out / "experiment.json").read_text())
    assert record["overrides"] == ["stop.max_points=2", f"output.dir={out}"] and record["config"]["stop"]["max_points"] == 2
    assert [(row["branch"], row["points"]) for row in read_index(out)] == [("mode2", "2")]
    events = EventAccumulator(str(out / "tensorboard" / "mode2"))
    events.Reload()
    assert [e.step for e in events.Scalars("branch/energy")] == [0, 1]
    assert len(read_branch(out / "branches" / "mode2")) == 2 and (out / "fep.png").is_file()


def test_bad_config_fails_before_any_computation(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(CONFIG.format(out=tmp_path / "run").replace("ds = 0.2", "ds = 0.2\nstep = 1"))
    assert main(["run", str(path)]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"torchnnm: error: {path}: continuation.step: unknown key")
    assert not (tmp_path / "run").exists()
    assert main(["run", str(path).replace("bad", "absent")]) == 2
    assert "experiment config not found" in capsys.readouterr().err


def test_compare_prints_differences_at_matching_energies(tmp_path, capsys):
    energy = np.geomspace(0.01, 1.0, 5)
    _write_branch(tmp_path / "a", energy, _log_linear(energy))
    _write_branch(tmp_path / "b", energy, _log_linear(energy, -0.003))
    plot = tmp_path / "overlay.png"
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--plot", str(plot), "--energies", "3"]) == 0
    printed = capsys.readouterr().out
    rows = [line.split() for line in printed.splitlines() if line.startswith("  ") and "e-03" in line]
    assert len(rows) == 3 and all(float(row[3]) == -3e-3 for row in rows)
    assert plot.stat().st_size > 10_000
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nothing")]) == 2


def test_backbone_logdir_and_resume(tmp_path, capsys):
    out, logdir = tmp_path / "branch", tmp_path / "logs"
    assert main([*BACKBONE, "--out", str(out), "--logdir", str(logdir)]) == 0
    assert main([*BACKBONE, "--max-points", "3", "--out", str(out), "--logdir", str(logdir), "--resume"]) == 0
    assert "1 new points after 2 stored points" in capsys.readouterr().out
    events = EventAccumulator(str(logdir / "twodof_mode2"))
    events.Reload()
    assert [e.step for e in events.Scalars("branch/freq_hz")] == [0, 1, 2]
    assert main(["backbone", "twodof", "--mode", "1", "--energy-max", "1", "--out", str(out), "--resume"]) == 2
    assert "cannot resume: the folder holds a branch with mode=2" in capsys.readouterr().err

"""``torchnnm backbone``: the files it writes, its errors, and a run killed mid-branch."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import reference
from conftest import TWODOF_MASS, model_toml, write_model
from torchnnm.cli import main
from torchnnm.examples import example_path

COMMAND = [sys.executable, "-m", "torchnnm.cli", "backbone"]
REQUIRED_COLUMNS = ("energy", "freq_hz", "period", "residual", "newton_iters", "step_size")


def _environment() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def _check_points_converged(folder: Path, tol: float) -> int:
    """Every CSV row parses, the npz holds the same points, and each point is a periodic orbit
    to ``tol`` according to the independent scipy flow. Returns the number of points."""
    header, rows = _rows(folder / "branch.csv")
    assert set(REQUIRED_COLUMNS) <= set(header)
    assert all(len(row) == len(header) for row in rows)  # no half-written row
    numeric = [i for i, name in enumerate(header) if name in REQUIRED_COLUMNS]
    values = np.full((len(rows), len(header)), np.nan)
    values[:, numeric] = [[float(row[i]) for i in numeric] for row in rows]  # every value parses
    column = {name: i for i, name in enumerate(header)}
    with np.load(folder / "branch.npz") as archive:
        z0, period, energy = archive["z0"], archive["period"], archive["energy"]
    # a kill between the CSV row and the npz replacement leaves the npz one point behind
    assert len(rows) - 1 <= len(period) <= len(rows)
    assert z0.shape == (len(period), 4) and energy.shape == period.shape
    np.testing.assert_array_equal(values[: len(period), column["period"]], period)
    np.testing.assert_array_equal(values[: len(period), column["energy"]], energy)
    assert (values[:, column["residual"]] < tol).all()
    model = reference.read_model(example_path("twodof"))
    for state, t, e in zip(z0, period, energy):
        assert model.energy(state) == pytest.approx(e, rel=1e-12)
        end, _ = reference.flow(model, state, t, rtol=1e-11)
        assert np.linalg.norm(end - state) / np.linalg.norm(state) < tol
    return len(rows)


def test_backbone_writes_csv_npz_and_plot(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run(COMMAND + ["twodof", "--mode", "2", "--energy-max", "0.01", "--out", str(out),
                                     "--rtol", "1e-9"], capture_output=True, text=True, timeout=300,
                          env=_environment())
    assert done.returncode == 0, done.stderr
    count = _check_points_converged(out, 1e-6)
    assert count >= 3
    header, rows = _rows(out / "branch.csv")
    values = {name: np.array([float(r[i]) for r in rows]) for i, name in enumerate(header)
              if name in REQUIRED_COLUMNS}
    np.testing.assert_allclose(values["freq_hz"], 1.0 / values["period"], rtol=1e-14)
    assert values["freq_hz"][0] == pytest.approx(math.sqrt(3) / (2 * math.pi), rel=1e-4)
    assert values["energy"][-1] >= 0.01 > values["energy"][-2]
    assert values["step_size"][0] == 0.0 and (values["step_size"][1:] > 0).all()
    assert (out / "fep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "energy_max" in done.stdout


def test_backbone_accepts_a_model_file(tmp_path, capsys):
    """In-process run of the same entry point on a model file with its own DOF labels."""
    path = write_model(tmp_path, model_toml(TWODOF_MASS, [[2.0, -1.0], [-1.0, 2.0]],
                                            [(["a"], 0.5)], dofs=["a", "b"]))
    out = tmp_path / "run"
    code = main(["backbone", str(path), "--mode", "1", "--energy-max", "0.001", "--out", str(out),
                 "--rtol", "1e-9", "--quiet"])
    assert code == 0, capsys.readouterr().err
    assert _check_points_converged(out, 1e-6) >= 2
    assert (out / "fep.png").is_file()


@pytest.mark.parametrize(("order", "steps", "accuracy"), [("2", "2048", 1e-5), ("4", "256", 1e-6)])
def test_backbone_with_the_modal_splitting_integrator_and_its_options(tmp_path, capsys, order, steps, accuracy):
    """The integrator's options reach it, with the default Floquet drift tolerance, and its orbits
    are periodic for the independent flow to the splitting's accuracy (measured 2e-10 at second
    order and 2048 steps, 1e-11 at fourth order and 256 steps; the bounds are the second order's
    error scale and the 1e-6 that issue 17 asks of the aircraft's frequencies)."""
    out = tmp_path / "split"
    code = main(["backbone", "twodof", "--mode", "1", "--energy-max", "0.5", "--max-points", "4",
                 "--integrator", "modal_splitting", "--steps-per-period", steps, "--splitting-order", order,
                 "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    meta = json.loads((out / "run.json").read_text())
    assert f"steps_per_period={steps}" in meta["integrator"] and "cutoff_hz=None" in meta["integrator"]
    assert f"order={order}" in meta["integrator"]
    with np.load(out / "branch.npz") as archive:
        z0, period = archive["z0"], archive["period"]
    model = reference.read_model(example_path("twodof"))
    errors = []
    for state, t in zip(z0, period):
        end, _ = reference.flow(model, state, t, rtol=1e-11)
        errors.append(np.linalg.norm(end - state) / np.linalg.norm(state))
    print(f"order {order}, {steps} steps: largest relative periodicity error {max(errors):.1e}")
    assert max(errors) < accuracy


@pytest.mark.parametrize(
    ("text", "words"),
    [(None, "file not found"), ("[model]\nmass = [[1.0, 2.0], [2.0, 1.0]]\nstiffness = [[1.0, 0.0], [0.0, 1.0]]\n",
                                "[model].mass")],
    ids=["missing-file", "bad-mass"],
)
def test_backbone_reports_bad_models(tmp_path, capsys, text, words):
    path = tmp_path / "model.toml"
    if text is not None:
        path.write_text(text)
    code = main(["backbone", str(path), "--mode", "1", "--energy-max", "1", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    assert str(path) in err and words in err
    assert not (tmp_path / "run" / "branch.csv").exists()


def test_a_killed_run_leaves_every_converged_point(tmp_path):
    out = tmp_path / "run"
    process = subprocess.Popen(COMMAND + ["twodof", "--mode", "1", "--energy-max", "1000", "--out", str(out)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_environment())
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:
            if (out / "branch.csv").is_file() and len(_rows(out / "branch.csv")[1]) >= 4:
                break
            assert process.poll() is None, "the run ended before it could be interrupted"
            time.sleep(0.2)
        else:
            pytest.fail("no 4 points within 150 s")
        time.sleep(0.7)  # land somewhere inside a later step (or a write)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == -signal.SIGKILL
    assert _check_points_converged(out, 1e-6) >= 4

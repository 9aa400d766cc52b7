"""Startup of the ``torchnnm`` command: ``--help``, argument errors and ``examples`` load none of the
heavy libraries (torch, Dask, matplotlib, TensorBoard), and each command loads only what it uses."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from test_compare import _log_linear, _write_branch

HEAVY = ("torch", "dask", "distributed", "matplotlib", "tensorboard")

# Runs the console script's entry function (pyproject: torchnnm = "torchnnm.cli:main") with sys.argv
# as given, and prints its exit status and the heavy top-level packages it loaded.
PROBE = """\
import json, sys
sys.argv = ["torchnnm", *json.loads(sys.argv[1])]
from torchnnm.cli import main
try:
    status = main()
except SystemExit as exit:
    status = exit.code
heavy = {heavy!r}
print(json.dumps([status, sorted({{name.split(".")[0] for name in sys.modules}} & set(heavy))]))
"""


def _loaded(arguments: list[str]) -> tuple[int, list[str]]:
    """Exit status of ``torchnnm ARGUMENTS`` in a fresh interpreter, and the heavy packages it imported."""
    process = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), json.dumps(arguments)],
                             capture_output=True, text=True, timeout=120)
    assert process.returncode == 0, process.stderr
    status, heavy = json.loads(process.stdout.splitlines()[-1])
    return status, heavy


@pytest.mark.parametrize("arguments, status", [
    (["--help"], 0),
    (["examples"], 0),
    (["backbone", "--help"], 0),
    (["run", "--help"], 0),
    (["diagnose", "--help"], 0),
    ([], 2),
    (["backbone", "twodof", "--mode", "one"], 2),
])
def test_help_examples_and_argument_errors_load_no_heavy_library(arguments, status):
    assert _loaded(arguments) == (status, [])


def test_compare_without_plot_loads_no_matplotlib(tmp_path):
    energy = np.geomspace(1e-3, 1e2, 6)
    _write_branch(tmp_path / "a", energy, _log_linear(energy))
    _write_branch(tmp_path / "b", energy, _log_linear(energy, 0.01))
    status, heavy = _loaded(["compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert status == 0
    assert heavy == ["torch"]  # for the branch store; not matplotlib, Dask or TensorBoard

"""Batch runs on a real Dask cluster (scheduler and worker processes on loopback) equal the serial run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchnnm.batch import branch_dir, read_index, run_experiment
from torchnnm.branch import read_branch
from torchnnm.examples import example_path
from torchnnm.experiment import load_experiment

CONFIG = """\
[experiment]
name = "batch"
model = "twodof"
modes = [1, 2]
[continuation]
ds = 0.2
ds_max = 0.5
[stop]
max_points = 2
[integrator]
rtol = 1e-8
atol = 1e-8
[sweep]
parameter = "nonlinearity[0].k3"
values = [0.0, 0.5]
[output]
dir = "unused"
tensorboard = false
"""
LINEAR_HZ = {1: 1.0 / (2.0 * math.pi), 2: math.sqrt(3.0) / (2.0 * math.pi)}


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as local:
        yield local


def test_dask_batch_equals_serial_run(tmp_path, cluster):
    path = tmp_path / "batch.toml"
    path.write_text(CONFIG)
    serial = load_experiment(path, ["batch.workers=0", f'output.dir="{tmp_path / "serial"}"'])
    parallel = load_experiment(path, [f'output.dir="{tmp_path / "dask"}"'])
    seen = []
    run_experiment(serial)
    result = run_experiment(parallel, scheduler=cluster.scheduler_address, report=seen.append)
    assert not result.failed and len(seen) == 4
    workers = cluster.scheduler_info["workers"]
    assert len(workers) == 2 and all(address.startswith("tcp://127.0.0.1:") for address in workers)
    for spec in serial.branches():
        a = read_branch(branch_dir(tmp_path / "serial", spec.name))
        b = read_branch(branch_dir(tmp_path / "dask", spec.name))
        assert len(a) == len(b) == 2
        for name in ("z0", "period", "energy", "tangent"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{spec.name} {name}")
        if spec.value == 0.0:  # k3 = 0: a linear system, the frequency is the linear one at any energy
            np.testing.assert_allclose(b.freq_hz, LINEAR_HZ[spec.mode], rtol=1e-8)
        else:  # hardening spring: the frequency grows with energy, from the linear value
            assert b.freq_hz[0] == pytest.approx(LINEAR_HZ[spec.mode], rel=1e-4)
            assert (np.diff(b.freq_hz) > 0).all() and (np.diff(b.energy) > 0).all()
    index = read_index(tmp_path / "dask")
    assert [row["branch"] for row in index] == ["mode1_k3=0", "mode1_k3=0.5", "mode2_k3=0", "mode2_k3=0.5"]
    assert all(row["points"] == "2" and row["complete"] == "1" for row in index)
    assert float(index[3]["energy_last"]) == read_branch(branch_dir(tmp_path / "dask", "mode2_k3=0.5")).energy[-1]
    assert (tmp_path / "dask" / "fep.png").stat().st_size > 10_000


def test_branch_failures_on_workers_are_reported_not_raised(tmp_path, cluster):
    model_file = tmp_path / "model.toml"
    model_file.write_text(example_path("twodof").read_text())
    path = tmp_path / "batch.toml"
    path.write_text(CONFIG.replace('model = "twodof"', 'model = "model.toml"'))
    config = load_experiment(path, [f'output.dir="{tmp_path / "run"}"', "stop.max_points=1"])
    model_file.unlink()  # the workers cannot build the model any more: every branch fails there
    result = run_experiment(config, scheduler=cluster.scheduler_address)
    assert len(result.failed) == 4 and "file not found" in result.failed[0].error
    index = read_index(tmp_path / "run")
    assert all(row["stop_reason"].startswith("failed: ") and row["points"] == "0" for row in index)


"""Branch store: every appended point is on disk at once, and partial writes read back cleanly."""
from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from torchnnm.branch import CSV_COLUMNS, BranchWriter, read_branch
from torchnnm.continuation import BranchPoint

F64 = torch.float64


def _point(index: int) -> BranchPoint:
    z0 = torch.tensor([1.0 + index, 0.5 * index, 0.0, 0.0], dtype=F64)
    tangent = torch.tensor([0.6, 0.0, 0.0, 0.0, 0.8], dtype=F64)
    return BranchPoint(index=index, z0=z0, period=6.0 - 0.1 * index, energy=0.1 * 2.0**index,
                       freq_hz=1.0 / (6.0 - 0.1 * index), harmonic=1, residual=1e-9 * (index + 1),
                       newton_iters=index % 3, step_size=0.05 * index, arclength=0.3 * index,
                       tangent=tangent, monodromy=torch.eye(4, dtype=F64), n_rhs_evals=100 + index,
                       rejected_steps=0)


def _writer(folder, **kwargs) -> BranchWriter:
    return BranchWriter(folder, scaling=np.ones(5), meta={"model": "test"}, **kwargs)


def test_required_columns():
    assert {"energy", "freq_hz", "period", "residual", "newton_iters", "step_size"} <= set(CSV_COLUMNS)


def test_each_point_is_readable_immediately(tmp_path):
    writer = _writer(tmp_path)
    for index in range(4):
        point = _point(index)
        writer.append(point)
        stored = read_branch(tmp_path)  # before close: the point must already be on disk
        assert len(stored) == index + 1
        np.testing.assert_array_equal(stored.z0[-1], point.z0.numpy())
        assert stored.period[-1] == point.period and stored.energy[-1] == point.energy
        assert stored.table["energy"][-1] == point.energy  # repr() keeps all 17 digits
        assert stored.table["newton_iters"][-1] == point.newton_iters
    writer.write_meta(stop_reason="done")
    writer.close()
    stored = read_branch(tmp_path)
    assert stored.z0.shape == (4, 4) and stored.tangent.shape == (4, 5)
    assert stored.meta == {"model": "test", "stop_reason": "done"}
    np.testing.assert_allclose(stored.table["freq_hz"], 1.0 / stored.period, rtol=1e-15)


def test_a_row_cut_in_half_is_ignored(tmp_path):
    """A kill in the middle of a CSV write leaves a partial last line: the reader drops it."""
    with _writer(tmp_path) as writer:
        for index in range(3):
            writer.append(_point(index))
    with (tmp_path / "branch.csv").open("a") as handle:
        handle.write("3,0.8,0.16")
    stored = read_branch(tmp_path)
    assert len(stored) == 3 and len(stored.table["energy"]) == 3


def test_csv_ahead_of_npz_is_cut_to_the_common_points(tmp_path):
    with _writer(tmp_path) as writer:
        for index in range(3):
            writer.append(_point(index))
    rows = list(csv.reader((tmp_path / "branch.csv").open()))
    with (tmp_path / "branch.csv").open("a", newline="") as handle:
        csv.writer(handle).writerow(rows[-1])  # one more CSV row than npz entries
    stored = read_branch(tmp_path)
    assert len(stored) == 3 and len(stored.table["period"]) == 3


def test_append_continues_a_stored_branch(tmp_path):
    with _writer(tmp_path) as writer:
        writer.append(_point(0))
        writer.append(_point(1))
    with _writer(tmp_path, append=True) as writer:
        writer.append(_point(2))
    stored = read_branch(tmp_path)
    np.testing.assert_array_equal(stored.table["point"], [0, 1, 2])
    np.testing.assert_array_equal(stored.z0[:, 0], [1.0, 2.0, 3.0])


def test_missing_branch_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="branch.csv"):
        read_branch(tmp_path / "nothing")

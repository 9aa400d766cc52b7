"""Comparing runs: frequency differences at matching energies against curves known in closed form."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchnnm.branch import BranchWriter
from torchnnm.compare import compare_runs, frequency_at, load_run
from torchnnm.continuation import BranchPoint

F64 = torch.float64


def _write_branch(folder, energy, freq_hz, meta=None) -> None:
    """A stored branch with the given energies [J] and frequencies [Hz] (other fields filler)."""
    with BranchWriter(folder, scaling=np.ones(5), meta=meta or {"model": "synthetic"}) as writer:
        for index, (e, f) in enumerate(zip(energy, freq_hz)):
            writer.append(BranchPoint(
                index=index, z0=torch.tensor([math.sqrt(e), 0.0, 0.0, 0.0], dtype=F64), period=1.0 / f,
                energy=float(e), freq_hz=float(f), harmonic=1, residual=1e-9, newton_iters=1,
                step_size=0.1, arclength=0.1 * index, tangent=torch.tensor([1.0, 0, 0, 0, 0], dtype=F64),
                monodromy=torch.eye(4, dtype=F64), n_rhs_evals=10, rejected_steps=0))


def _log_linear(energy, shift=0.0):
    return 1.0 + 0.1 * np.log10(energy) + shift  # exactly linear in log(E): interpolation is exact


def test_constant_shift_is_found_at_every_energy(tmp_path):
    _write_branch(tmp_path / "a", np.geomspace(1e-3, 1e2, 12), _log_linear(np.geomspace(1e-3, 1e2, 12)))
    energies_b = np.geomspace(1e-2, 1e3, 7)  # other points, overlapping range [1e-2, 1e2]
    _write_branch(tmp_path / "b", energies_b, _log_linear(energies_b, 0.01))
    result = compare_runs(tmp_path / "a", tmp_path / "b", n_energies=5, plot=tmp_path / "overlay.png")
    (diff,) = result.differences
    np.testing.assert_allclose(diff.energy, np.geomspace(1e-2, 1e2, 5), rtol=1e-12)
    np.testing.assert_allclose(diff.difference_hz, 0.01, rtol=1e-9)
    np.testing.assert_allclose(diff.freq_a_hz, _log_linear(diff.energy), rtol=1e-12)
    inside_a = np.geomspace(1e-3, 1e2, 12)
    inside_a = inside_a[inside_a >= 1e-2 * (1 - 1e-12)]
    inside_b = energies_b[energies_b <= 1e2 * (1 + 1e-12)]
    expected = max(np.max(0.01 / _log_linear(inside_a)), np.max(0.01 / _log_linear(inside_b, 0.01)))
    assert diff.max_relative == pytest.approx(expected, rel=1e-9)
    assert diff.interpolation_bound < 1e-12 and diff.resolved  # both cubics are exact on a line
    assert (tmp_path / "overlay.png").stat().st_size > 10_000
    assert "max |f_B - f_A| / f_A" in result.table()


def test_interpolation_error_of_a_curved_branch_is_second_order(tmp_path):
    """f = sqrt(E): linear interpolation in log E errs by at most h^2/8 max|f''| (h: log spacing)."""
    energy = np.geomspace(1.0, 100.0, 41)
    _write_branch(tmp_path / "a", energy, np.sqrt(energy))
    stored = load_run(tmp_path / "a")["a"]
    probe = np.geomspace(1.0, 100.0, 97)[1:-1]
    h = math.log(energy[1] / energy[0])
    bound = h**2 / 8 * 0.25 * 100.0**0.5  # d2/du2 exp(u/2) = exp(u/2)/4 <= sqrt(100)/4
    assert np.abs(frequency_at(stored, probe, method="linear") - np.sqrt(probe)).max() <= bound
    assert np.abs(frequency_at(stored, probe) - np.sqrt(probe)).max() <= bound / 10  # PCHIP: third order
    assert np.isnan(frequency_at(stored, np.array([0.5, 200.0]))).all()


def test_run_folders_match_branches_by_name(tmp_path):
    for run, names in (("A", ("mode1", "mode2")), ("B", ("mode2", "mode3"))):
        rows = ["branch,mode,parameter,value,points,energy_first,energy_last,freq_first_hz,freq_last_hz,"
                "complete,stop_reason,seconds,directory"]
        for name in names:
            energy = np.geomspace(0.1, 10.0, 6)
            _write_branch(tmp_path / run / "branches" / name, energy,
                          _log_linear(energy, 0.002 if run == "B" else 0.0))
            rows.append(f"{name},1,,,6,,,,,1,done,0,branches/{name}")
        (tmp_path / run / "index.csv").write_text("\n".join(rows) + "\n")
    result = compare_runs(tmp_path / "A", tmp_path / "B")
    assert [d.name for d in result.differences] == ["mode2"]
    assert result.only_a == ("mode1",) and result.only_b == ("mode3",)
    np.testing.assert_allclose(result.differences[0].difference_hz, 0.002, rtol=1e-9)


def test_the_same_curved_branch_on_other_points_is_not_a_difference_and_swapping_changes_nothing(tmp_path):
    """f = sqrt(E) stored on two grids: what is left is interpolation, below the stated bound; a real
    1e-3 shift stands above it; A/B and B/A give the same figure."""
    grid_a, grid_b = np.geomspace(1.0, 100.0, 25), np.geomspace(1.1, 90.0, 19)
    _write_branch(tmp_path / "a", grid_a, np.sqrt(grid_a))
    _write_branch(tmp_path / "b", grid_b, np.sqrt(grid_b))
    _write_branch(tmp_path / "c", grid_b, np.sqrt(grid_b) * (1 + 1e-3))
    (same,) = compare_runs(tmp_path / "a", tmp_path / "b").differences
    (swapped,) = compare_runs(tmp_path / "b", tmp_path / "a").differences
    assert not same.resolved and same.max_relative <= same.interpolation_bound
    assert swapped.max_relative == pytest.approx(same.max_relative, rel=1e-3)
    (shifted,) = compare_runs(tmp_path / "a", tmp_path / "c").differences
    assert shifted.resolved and abs(shifted.max_relative - 1e-3) <= shifted.interpolation_bound


def test_branches_with_other_folder_names_match_by_model_and_mode_and_model_changes_are_said(tmp_path):
    energy = np.geomspace(0.1, 10.0, 6)
    for run, name, stiffness in (("A", "exp_mode2", "k1"), ("B", "s11p", "k2")):
        _write_branch(tmp_path / run / "branches" / name, energy, _log_linear(energy),
                      meta={"model": "twodof", "mode": 2, "fingerprint": {"stiffness": stiffness}})
        rows = ["branch,mode,parameter,value,points,energy_first,energy_last,freq_first_hz,freq_last_hz,"
                "complete,stop_reason,seconds,directory", f"{name},2,,,6,,,,,1,done,0,branches/{name}",
                "other,1,,,0,,,,,0,failed,0,branches/none"]
        (tmp_path / run / "index.csv").write_text("\n".join(rows) + "\n")
    result = compare_runs(tmp_path / "A", tmp_path / "B")
    assert [d.name for d in result.differences] == ["exp_mode2 ~ s11p"]
    assert result.differences[0].model_changes == ("stiffness matrix",)
    assert "different models (stiffness matrix)" in result.table()


def test_disjoint_energy_ranges_give_no_matching_energy(tmp_path):
    _write_branch(tmp_path / "a", np.geomspace(1e-3, 1e-2, 4), np.ones(4))
    _write_branch(tmp_path / "b", np.geomspace(1.0, 10.0, 4), np.ones(4))
    (diff,) = compare_runs(tmp_path / "a", tmp_path / "b").differences
    assert diff.energy.size == 0 and math.isnan(diff.max_relative)


def test_not_a_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="neither a run folder"):
        load_run(tmp_path)

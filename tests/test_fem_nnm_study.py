"""The airframe NNM study helpers: mode lookup, the frequency-locked stretch, harmonics of DOFs."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchnnm.fem.nnm_study import (
    ModeRow,
    dof_harmonics,
    find_mode,
    harmonic_vector,
    locked_stretch,
    locking_mode,
    mode_row,
    read_modes_csv,
    resonating_mode,
)
from torchnnm.model import StructuralModel
from torchnnm.motion import OrbitSamples

ROWS = [
    ModeRow(10, 8.83, "symmetric wing (tip tanks) bending (78 % kinetic energy)"),
    ModeRow(15, 24.8, "symmetric wing (tip tanks) torsion (75 % kinetic energy)"),
    ModeRow(18, 32.3, "symmetric wing (tip tanks) torsion (90 % kinetic energy)"),
    ModeRow(19, 36.6, "antisymmetric wing (tip tanks) torsion (97 % kinetic energy)"),
]


def test_modes_are_found_by_description_and_share(tmp_path):
    assert find_mode(ROWS, "symmetric wing (tip tanks) torsion", min_share=50).mode == 15
    assert find_mode(ROWS, "symmetric wing (tip tanks) torsion", min_share=80).mode == 18
    with pytest.raises(ValueError, match="T-tail"):
        find_mode(ROWS, "symmetric T-tail bending")
    assert mode_row(ROWS, 19, "--mode-x").freq_hz == 36.6
    with pytest.raises(ValueError, match="--mode-x: mode 7"):
        mode_row(ROWS, 7, "--mode-x")
    path = tmp_path / "modes.csv"
    path.write_text('mode,freq_hz,description\n1,0.2,"rigid-body (suspension, symmetric)"\n'
                    "2,8.8,symmetric wing (tip tanks) bending (78 % kinetic energy)\n")
    rows = read_modes_csv(path)
    assert [r.mode for r in rows] == [1, 2] and rows[0].kinetic_share == 0.0 and rows[1].kinetic_share == 78.0
    with pytest.raises(FileNotFoundError, match="modes.csv"):
        read_modes_csv(tmp_path / "missing.csv")


def test_locked_stretch_is_the_flat_end_after_the_steep_softening():
    energy = np.array([0.01, 0.1, 1.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0])
    freq = np.array([32.34, 32.339, 32.30, 32.15, 31.90, 31.62, 31.610, 31.605, 31.601])
    np.testing.assert_array_equal(locked_stretch(energy, freq), [5, 6, 7, 8])
    softening = 32.34 - 0.02 * np.log(energy / 0.01)
    assert len(locked_stretch(energy, softening)) == 0  # uniform slope in ln E: no lock
    assert len(locked_stretch(energy[:2], freq[:2])) == 0


def test_harmonics_of_a_known_signal():
    time = np.arange(64) / 64 * 0.03
    phase = 2 * np.pi * np.arange(64) / 64
    displacement = np.stack([2e-3 * np.cos(phase) + 5e-5 * np.cos(3 * phase),
                             4e-4 * np.cos(phase) - 4e-4 * np.sin(3 * phase)], axis=1)
    samples = OrbitSamples(time, displacement, np.zeros_like(displacement))
    record = dof_harmonics(samples, np.eye(2), n_harmonics=9)
    assert record.ratio(0, 3) == pytest.approx(0.025, rel=1e-12)
    assert record.ratio(1, 3) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(harmonic_vector(displacement, 3), [5e-5, 4e-4j], atol=1e-18)
    summed = dof_harmonics(samples, np.array([[1.0, 1.0]]))
    assert summed.displacement.shape == (64, 1)


def test_resonating_mode_is_the_one_carrying_the_harmonic():
    mass = torch.diag(torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64))
    stiffness = torch.tensor([[2.0, -1.0, 0.0], [-1.0, 3.0, -1.0], [0.0, -1.0, 2.0]], dtype=torch.float64)
    model = StructuralModel(mass, stiffness)
    shapes = model.linear_modes().shapes
    phase = 2 * np.pi * np.arange(32) / 32
    displacement = np.outer(np.cos(phase), shapes[:, 0]) + 0.1 * np.outer(np.cos(3 * phase), shapes[:, 2])
    samples = OrbitSamples(phase, displacement, np.zeros_like(displacement))
    mode, share = resonating_mode(model, samples, 3)
    assert mode == 3 and share == pytest.approx(1.0, abs=1e-12)


def test_locking_mode_is_the_one_growing_along_the_stretch():
    """Mode 3 takes up amplitude over the last points while mode 2 stays a constant small share."""
    mass = torch.diag(torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64))
    stiffness = torch.tensor([[2.0, -1.0, 0.0], [-1.0, 3.0, -1.0], [0.0, -1.0, 2.0]], dtype=torch.float64)
    model = StructuralModel(mass, stiffness)
    modes = model.linear_modes()
    q1 = np.array([1.0, 1.2, 1.4, 1.5, 1.5])
    q2 = 0.3 * q1
    q3 = np.array([0.0, 0.0, 0.01, 0.2, 0.5])
    z0 = np.concatenate([(modes.shapes @ np.stack([q1, q2, q3])).T, np.zeros((5, 3))], axis=1)
    f1 = modes.freq_hz[0]
    lock = locking_mode(model, z0, np.full(5, 0.99 * f1), np.array([3, 4]), own_mode=1)
    assert lock.mode == 3 and lock.ratio == round(modes.freq_hz[2] / (0.99 * f1))
    assert lock.growth == pytest.approx(0.5 / 1.5 - 0.01 / 1.4, rel=1e-12)
    with pytest.raises(ValueError, match="non-empty"):
        locking_mode(model, z0, np.full(5, f1), np.array([], dtype=int), own_mode=1)

"""TOML model files: the issue's example, matrix files (.mtx, dense/sparse .npz), and bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.io
import scipy.sparse
import torch

from conftest import TWODOF_MASS, TWODOF_STIFFNESS, model_toml, write_model
from torchnnm.examples import example_path, list_examples
from torchnnm.io import ModelFileError, load_model

STIFFNESS_3 = np.array([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 2.0]])
MASS_3 = np.diag([2.0, 1.0, 1.5])


def test_the_issue_example_loads(tmp_path, twodof_text):
    model = load_model(write_model(tmp_path, twodof_text))
    assert model.name == "twodof"
    assert model.dof_labels == ("1:1", "2:1")
    assert model.mass.dtype == torch.float64
    np.testing.assert_array_equal(model.stiffness.detach().numpy(), TWODOF_STIFFNESS)
    z = torch.tensor([0.5, -0.3, 0.2, 0.1], dtype=torch.float64)
    x1, x2 = 0.5, -0.3
    expected = [0.2, 0.1, -(2 * x1 - x2) - 0.5 * x1**3, -(2 * x2 - x1)]  # seed Eq. (2)
    np.testing.assert_allclose(model.vector_field(z).numpy(), expected, rtol=1e-14)


def test_builtin_twodof_example_is_the_seed_system():
    assert "twodof" in list_examples()
    model = load_model(example_path("twodof"))
    np.testing.assert_allclose(model.linear_modes().freq_hz,
                               [1 / (2 * math.pi), math.sqrt(3) / (2 * math.pi)], rtol=1e-14)
    z = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    assert model.energy(z).item() == pytest.approx(0.5 * 2.0 + 0.5 / 4, rel=1e-14)


def test_default_labels_and_relative_spring(tmp_path):
    text = model_toml(MASS_3, STIFFNESS_3, [(["2", "0"], -0.25)])
    model = load_model(write_model(tmp_path, text))
    assert model.dof_labels == ("0", "1", "2")
    x = torch.tensor([0.1, 0.0, 0.4], dtype=torch.float64)
    force = model.nonlinear_force(x, torch.zeros(3, dtype=torch.float64))
    np.testing.assert_allclose(force.numpy(), [0.25 * 0.3**3, 0.0, -0.25 * 0.3**3], rtol=1e-14)


def _dense_npz(path, matrix):
    np.savez(path, matrix=matrix)


def _sparse_npz(path, matrix):
    scipy.sparse.save_npz(path, scipy.sparse.csr_matrix(matrix))


def _mtx(path, matrix):
    scipy.io.mmwrite(str(path), scipy.sparse.coo_matrix(matrix))


def _dense_mtx(path, matrix):
    scipy.io.mmwrite(str(path), matrix)


@pytest.mark.parametrize(
    ("suffix", "writer"),
    [(".npz", _dense_npz), (".npz", _sparse_npz), (".mtx", _mtx), (".mtx", _dense_mtx)],
    ids=["dense-npz", "sparse-npz", "sparse-mtx", "dense-mtx"],
)
def test_matrix_files_load(tmp_path, suffix, writer):
    (tmp_path / "sub").mkdir()
    writer(tmp_path / "sub" / f"M{suffix}", MASS_3)
    writer(tmp_path / "sub" / f"K{suffix}", STIFFNESS_3)
    text = model_toml(f"sub/M{suffix}", f"sub/K{suffix}", [(["1"], 2.0)], dofs=["1", "2", "3"])
    model = load_model(write_model(tmp_path, text))  # paths are relative to the TOML file
    np.testing.assert_array_equal(model.mass.detach().numpy(), MASS_3)
    np.testing.assert_array_equal(model.stiffness.detach().numpy(), STIFFNESS_3)
    assert model.stiffness.dtype == torch.float64


def _error(tmp_path, text, filename="model.toml") -> ModelFileError:
    path = write_model(tmp_path, text, filename)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert str(path) in str(info.value), "the error must name the file"
    return info.value


@pytest.mark.parametrize(
    ("mass", "stiffness", "key", "words"),
    [
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], TWODOF_STIFFNESS, "[model].mass", "square"),
        (TWODOF_MASS, [[2.0, -1.0], [-1.5, 2.0]], "[model].stiffness", "symmetric"),
        ([[1.0, 0.0], [0.0, -2.0]], TWODOF_STIFFNESS, "[model].mass", "positive definite"),
        ([[1.0, 3.0], [3.0, 1.0]], TWODOF_STIFFNESS, "[model].mass", "positive definite"),
        ([[1.0, 0.0], [0.0, float("nan")]], TWODOF_STIFFNESS, "[model].mass", "NaN"),
        (TWODOF_MASS, [[2.0, float("nan")], [float("nan"), 2.0]], "[model].stiffness", "NaN"),
        (TWODOF_MASS, np.eye(3), "[model].stiffness", "2x2"),
    ],
    ids=["mass-non-square", "stiffness-non-symmetric", "mass-indefinite", "mass-not-pd",
         "mass-nan", "stiffness-nan", "size-mismatch"],
)
def test_bad_matrices(tmp_path, mass, stiffness, key, words):
    err = _error(tmp_path, model_toml(mass, stiffness))
    assert err.key == key
    assert key in str(err) and words in str(err)


def test_nan_in_a_matrix_file(tmp_path):
    bad = np.array(TWODOF_STIFFNESS)
    bad[0, 1] = bad[1, 0] = np.nan
    _dense_npz(tmp_path / "K.npz", bad)
    err = _error(tmp_path, model_toml(TWODOF_MASS, "K.npz"))
    assert err.key == "[model].stiffness" and "NaN" in str(err)


def test_non_symmetric_sparse_matrix_file(tmp_path):
    _sparse_npz(tmp_path / "K.npz", np.array([[2.0, -1.0], [0.0, 2.0]]))
    err = _error(tmp_path, model_toml(TWODOF_MASS, "K.npz"))
    assert err.key == "[model].stiffness" and "symmetric" in str(err)


def test_unknown_dof_label(tmp_path):
    text = model_toml(TWODOF_MASS, TWODOF_STIFFNESS, [(["1:1", "7:3"], 1.0)], dofs=["1:1", "2:1"])
    err = _error(tmp_path, text)
    assert err.key == "nonlinearity[0].dofs"
    assert "'7:3'" in str(err) and "1:1" in str(err)


def test_unknown_nonlinearity_type(tmp_path):
    text = model_toml(TWODOF_MASS, TWODOF_STIFFNESS, [(["0"], 1.0)]).replace("cubic_spring", "cubic_sprnig")
    err = _error(tmp_path, text)
    assert err.key == "nonlinearity[0].type"
    assert "'cubic_sprnig'" in str(err) and "cubic_spring" in str(err)


def test_missing_model_file(tmp_path):
    path = tmp_path / "absent.toml"
    with pytest.raises(ModelFileError, match="file not found") as info:
        load_model(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", ["K.mtx", "K.npz"])
def test_missing_matrix_file(tmp_path, name):
    err = _error(tmp_path, model_toml(TWODOF_MASS, name))
    assert err.key == "[model].stiffness"
    assert str(tmp_path / name) in str(err)


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ("[model]\nstiffness = [[1.0]]\n", "[model].mass", "missing"),
        ("[other]\nx = 1\n", "[model]", "missing"),
        ("[model]\nmass = [[1.0]]\nstiffness = [[1.0]]\ndamping = 1\n", "[model].damping", "unknown"),
        ("[model\nmass = 1\n", "(syntax)", "TOML"),
        ('[model]\nmass = [[1.0]]\nstiffness = [[1.0]]\ndofs = ["a", "b"]\n', "[model].dofs", "1 label"),
    ],
    ids=["missing-mass", "missing-model-table", "unknown-key", "syntax", "label-count"],
)
def test_other_bad_files(tmp_path, text, key, words):
    err = _error(tmp_path, text)
    assert err.key == key and words in str(err)


def test_bad_element_table_names_the_key(tmp_path):
    text = model_toml(TWODOF_MASS, TWODOF_STIFFNESS, [(["0"], 1.0)]).replace("k3 = 1.0", 'k3 = "stiff"')
    err = _error(tmp_path, text)
    assert err.key == "nonlinearity[0]" and "'k3'" in str(err)

"""NASTRAN matrices in model files (OUTPUT4 and DMIG punch), read through pyyeti.

References: the matrices written by pyyeti's own writers from known arrays, and the linear
frequencies of those arrays from scipy's generalised symmetric eigensolver.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from torchnnm.io.model_file import ModelFileError, load_model

pyyeti = pytest.importorskip("pyyeti", reason="the NASTRAN readers need pyyeti: pip install 'torchnnm[nastran]'")
from pyyeti.nastran import bulk, op4  # noqa: E402

import pandas as pd  # noqa: E402  (pyyeti's DMIG tables)


def chain(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A grounded spring chain with unequal masses [kg] and springs [N/m]."""
    rng = np.random.default_rng(3)
    masses, springs = rng.uniform(0.5, 2.0, n), rng.uniform(1e3, 5e3, n)
    stiffness = np.diag(springs + np.r_[springs[1:], 0.0]) - np.diag(springs[1:], 1) - np.diag(springs[1:], -1)
    return np.diag(masses), stiffness


def frequencies(mass: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    return np.sqrt(scipy.linalg.eigh(stiffness, mass, eigvals_only=True)) / (2 * np.pi)


@pytest.mark.parametrize("binary", [True, False])
def test_op4_matrices_give_the_same_model_and_frequencies(tmp_path, binary):
    mass, stiffness = chain()
    op4.write(str(tmp_path / "model.op4"), {"MAA": mass, "KAA": stiffness}, binary=binary)
    labels = [f"{100 + i}:3" for i in range(6)]
    (tmp_path / "model.toml").write_text(
        '[model]\nmass = "model.op4:MAA"\nstiffness = "model.op4:kaa"\n'
        f"dofs = {labels!r}\n".replace("'", '"')
        + '[[nonlinearity]]\ntype = "cubic_spring"\ndofs = ["105:3"]\nk3 = 1e9\n')
    model = load_model(tmp_path / "model.toml")
    np.testing.assert_allclose(model.stiffness.detach().numpy(), stiffness, rtol=0 if binary else 1e-15)
    np.testing.assert_allclose(model.linear_modes().freq_hz, frequencies(mass, stiffness), rtol=1e-10)
    assert model.elements[0].dofs == (5,)


def dmig_frame(matrix: np.ndarray, ids: list[tuple[int, int]]) -> pd.DataFrame:
    index = pd.MultiIndex.from_tuples(ids, names=["id", "dof"])
    return pd.DataFrame(matrix, index=index, columns=index)


def test_dmig_punch_labels_its_dofs_and_takes_grid_labels_in_nonlinearity_tables(tmp_path):
    """Physical DOFs of grids 1203 and 1204 plus two SPOINTs (modal DOFs of a Craig-Bampton set); the
    stiffness is written in another DOF order than the mass and is reordered onto it."""
    mass, stiffness = chain()
    ids = [(1203, 1), (1203, 3), (1204, 3), (1204, 5), (9001, 0), (9002, 0)]
    order = [3, 0, 5, 1, 4, 2]
    shuffled = dmig_frame(stiffness[np.ix_(order, order)], [ids[i] for i in order])
    bulk.wtdmig(str(tmp_path / "model.pch"), {"MAAX": dmig_frame(mass, ids), "KAAX": shuffled})
    (tmp_path / "model.toml").write_text(
        '[model]\nmass = "model.pch:MAAX"\nstiffness = "model.pch:KAAX"\n'
        '[[nonlinearity]]\ntype = "cubic_spring"\ndofs = ["1203:3", "1204:3"]\nk3 = 1e9\n')
    model = load_model(tmp_path / "model.toml")
    assert model.dof_labels == ("1203:1", "1203:3", "1204:3", "1204:5", "q:9001", "q:9002")

    def as_punched(matrix: np.ndarray) -> np.ndarray:  # wtdmig writes 10 significant digits
        return np.vectorize(lambda x: float(f"{x:.9e}"))(matrix)

    np.testing.assert_allclose(model.stiffness.detach().numpy(), as_punched(stiffness), rtol=1e-15, atol=0)
    np.testing.assert_allclose(model.linear_modes().freq_hz, frequencies(as_punched(mass), as_punched(stiffness)),
                               rtol=1e-12)
    assert model.elements[0].dofs == (1, 2)
    done = subprocess.run([sys.executable, "-m", "torchnnm.cli", "backbone", str(tmp_path / "model.toml"),
                           "--mode", "1", "--energy-max", "1e-3", "--out", str(tmp_path / "run"), "--quiet",
                           "--no-detection"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "energy_max=0.001 reached" in done.stdout


def test_nastran_input_errors_name_the_file_the_matrix_and_what_is_expected(tmp_path, monkeypatch):
    mass, stiffness = chain()
    op4.write(str(tmp_path / "model.op4"), {"MAA": mass, "KAA": stiffness, "RECT": np.ones((6, 2)),
                                            "KUNS": stiffness + np.triu(np.ones((6, 6)), 1)})
    ids = [(1, 3), (2, 3), (3, 3), (4, 3), (5, 3), (6, 3)]
    other = [(1, 3), (2, 3), (3, 3), (4, 3), (5, 3), (7, 3)]
    bulk.wtdmig(str(tmp_path / "model.pch"), {"MAAX": dmig_frame(mass, ids), "KAAX": dmig_frame(stiffness, other)})

    def error(mass_entry: str, stiffness_entry: str) -> str:
        (tmp_path / "m.toml").write_text(f'[model]\nmass = "{mass_entry}"\nstiffness = "{stiffness_entry}"\n')
        with pytest.raises(ModelFileError) as caught:
            load_model(tmp_path / "m.toml")
        return str(caught.value)

    message = error("model.op4:MAA", "model.op4:KGG")
    assert "[model].stiffness" in message and "no matrix named 'KGG'" in message and "KAA" in message
    assert "must be square, got shape (6, 2)" in error("model.op4:MAA", "model.op4:RECT")
    assert "stiffness must be symmetric" in error("model.op4:MAA", "model.op4:KUNS")
    message = error("model.pch:MAAX", "model.pch:KAAX")
    assert "DOFs differ from the mass matrix's" in message and "7:3" in message and "6:3" in message
    assert "matrix file not found" in error("missing.op4:MAA", "model.op4:KAA")
    monkeypatch.setitem(sys.modules, "pyyeti.nastran", None)
    message = error("model.op4:MAA", "model.op4:KAA")
    assert "[model].mass" in message and "pip install 'torchnnm[nastran]'" in message


def test_dmig_matrices_that_nastran_wrote_to_output2_read_like_their_punch_input(tmp_path):
    """pyyeti's test data: DMIG matrices defined in a punch file (``matrix_factory.pch``: grids 1-3,
    all six components, and SPOINTs 10-12) and the OUTPUT2 file a NASTRAN run wrote from them
    (``matrix.op2``, the same matrices prefixed ``M``). Both routes must give the same labels and
    values, and the unsymmetric ``PATRN`` must be refused as a stiffness."""
    data = Path(pyyeti.__file__).parent / "tests" / "nastran_dmig_data"
    if not (data / "matrix.op2").is_file():
        pytest.skip(f"pyyeti's NASTRAN test data is not installed ({data})")
    labels = tuple(f"{grid}:{c}" for grid in (1, 2, 3) for c in range(1, 7)) + ("q:10", "q:11", "q:12")
    models = []
    for entry in (f"{data / 'matrix.op2'}:MIDENT", f"{data / 'matrix_factory.pch'}:IDENT"):
        (tmp_path / "m.toml").write_text(f'[model]\nmass = "{entry}"\nstiffness = "{entry}"\n')
        models.append(load_model(tmp_path / "m.toml"))
    for model in models:
        assert model.dof_labels == labels
        np.testing.assert_array_equal(model.stiffness.detach().numpy(), np.eye(21))
    (tmp_path / "m.toml").write_text(f'[model]\nmass = "{data / "matrix.op2"}:MIDENT"\n'
                                     f'stiffness = "{data / "matrix.op2"}:MPATRN"\n')
    with pytest.raises(ModelFileError, match=r"\[model\]\.stiffness: stiffness must be symmetric"):
        load_model(tmp_path / "m.toml")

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


EXTSEOUT_DATA = Path(pyyeti.__file__).parent / "tests" / "nas2cam_extseout"


def extseout_file(name: str) -> Path:
    """A file of pyyeti's NX NASTRAN superelement runs (inboard and outboard components, each
    reduced by Craig-Bampton onto grids 3, 11, 19, 27 plus modal SPOINTs, then assembled)."""
    path = EXTSEOUT_DATA / name
    if not path.is_file():
        pytest.skip(f"pyyeti's NASTRAN superelement test data is not installed ({path})")
    return path


def op4_model(tmp_path: Path, op4_file: Path, names: tuple[str, str], dofs: Path, spring: str):  # noqa: ANN201
    """The model of OP4 matrices ``names`` (mass, stiffness) labelled by ``dofs``, with a cubic
    spring table on the labels ``spring`` (a TOML list)."""
    (tmp_path / "m.toml").write_text(
        f'[model]\nmass = "{op4_file}:{names[0]}"\nstiffness = "{op4_file}:{names[1]}"\ndofs = "{dofs}"\n'
        f'[[nonlinearity]]\ntype = "cubic_spring"\ndofs = {spring}\nk3 = -1.0\n')
    return load_model(tmp_path / "m.toml")


def test_uset_of_a_nas2cam_run_labels_op4_matrices_and_the_frequencies_are_nastrans(tmp_path):
    """The assembled residual's ``KAA`` / ``MAA`` (OP4) with the a-set of the run's USET table
    (OP2). Reference: the eigenvalues NASTRAN itself computed from these matrices (``LAMBDA``)."""
    op4_file, op2_file = extseout_file("nas2cam.op4"), extseout_file("nas2cam.op2")
    model = op4_model(tmp_path, op4_file, ("MAA", "KAA"), op2_file, '["3:1", "11:1"]')
    labels = model.dof_labels
    assert len(labels) == 54
    assert labels[:2] == ("q:1995001", "q:1995002") and labels[22:24] == ("3:1", "3:2")
    assert labels[-1] == "q:2995008"
    assert list(model.elements[0].dofs) == [22, 28]  # "3:1" and "11:1" of the nonlinearity table
    nastran = np.sort(op4.read(str(op4_file))["lambda"].ravel())
    ours = np.sort(scipy.linalg.eigh(model.stiffness.detach().numpy(), model.mass.detach().numpy(),
                                     eigvals_only=True))
    elastic = nastran > 1.0  # the six rigid-body eigenvalues are round-off (|lambda| < 4e-8)
    assert elastic.sum() == 48
    # LAMBDA is stored in single precision: agreement to one float32 unit in the last place.
    np.testing.assert_allclose(ours[elastic], nastran[elastic], rtol=np.finfo(np.float32).eps)
    assert np.abs(ours[~elastic]).max() < 1e-5 * nastran[elastic].min()


def test_asm_file_of_an_external_superelement_labels_its_op4_matrices(tmp_path):
    """The outboard component's ``KXX`` / ``MXX`` with the DOF order of its ``.asm`` file (SECONCT:
    grids 3, 11, 19, 27, then SPOINTs 1995001-1995022). Reference: the fixed-interface eigenvalues
    that NASTRAN printed for the component (``outboard.out``, read by pyyeti's f06 reader); in a
    Craig-Bampton matrix they are the stiffness on the modal DOFs."""
    op4_file, asm_file = extseout_file("outboard.op4"), extseout_file("outboard.asm")
    model = op4_model(tmp_path, op4_file, ("MXX", "KXX"), asm_file, '["q:1995001"]')
    labels = model.dof_labels
    assert labels[:7] == ("3:1", "3:2", "3:3", "3:4", "3:5", "3:6", "11:1") and labels[23] == "27:6"
    assert labels[24:] == tuple(f"q:{1995001 + i}" for i in range(22))
    assert list(model.elements[0].dofs) == [24]
    printed = bulk.rdeigen(str(extseout_file("outboard.out")))[0]["eigenvalue"].to_numpy()
    modal = np.diag(model.stiffness.detach().numpy())[24:]
    np.testing.assert_allclose(modal, printed, rtol=5e-7)  # the f06 prints 7 significant digits


def test_dof_set_errors_name_the_file_and_what_is_expected(tmp_path):
    op4_file, op2_file = extseout_file("nas2cam.op4"), extseout_file("nas2cam.op2")
    dmig_op2 = Path(pyyeti.__file__).parent / "tests" / "nastran_dmig_data" / "matrix.op2"

    def error(dofs: str) -> str:
        (tmp_path / "m.toml").write_text(f'[model]\nmass = "{op4_file}:MAA"\nstiffness = "{op4_file}:KAA"\n'
                                         f'dofs = "{dofs}"\n')
        with pytest.raises(ModelFileError) as caught:
            load_model(tmp_path / "m.toml")
        return str(caught.value)

    assert "[model].dofs: DOF set file not found" in error("missing.asm")
    assert "no superelement 7; the file holds [0, 101, 102]" in error(f"{op2_file}:7")
    assert "holds 46 DOFs, the matrices 54" in error(f"{op2_file}:101")
    if dmig_op2.is_file():
        assert "no USET tables of a NAS2CAM run" in error(str(dmig_op2))
    assert "must be a list of strings" in error("labels.txt")


def test_matrix_data_block_written_by_output2_is_read_when_the_op2_has_no_such_dmig(tmp_path):
    """``KHH`` (the modal stiffness of the assembly run, written by ``PARAM,POST,-1``) with a unit
    modal mass. Reference: the generalised stiffnesses NASTRAN printed for that run (f06)."""
    op2_file = extseout_file("assemble.op2")
    np.savez(tmp_path / "unit_mass.npz", np.eye(54))
    (tmp_path / "m.toml").write_text(f'[model]\nmass = "unit_mass.npz"\nstiffness = "{op2_file}:khh"\n')
    model = load_model(tmp_path / "m.toml")
    printed = bulk.rdeigen(str(extseout_file("assemble.out")))[0]
    elastic = printed["eigenvalue"].to_numpy() > 1.0
    ours = np.diag(model.stiffness.detach().numpy())
    np.testing.assert_allclose(ours[elastic], printed["genstif"].to_numpy()[elastic], rtol=5e-7)  # 7 digits
    cycles = model.linear_modes().freq_hz
    np.testing.assert_allclose(cycles[-48:], printed["cycles"].to_numpy()[elastic], rtol=5e-7)
    (tmp_path / "m.toml").write_text(f'[model]\nmass = "unit_mass.npz"\nstiffness = "{op2_file}:MHH"\n')
    with pytest.raises(ModelFileError, match=r"no matrix named 'MHH'; the file holds \['KHH'\]"):
        load_model(tmp_path / "m.toml")

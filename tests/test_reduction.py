"""Craig-Bampton reduction: static exactness, accuracy on the small airframe, cache, export."""
from __future__ import annotations

import csv
import json
import time
from dataclasses import replace

import numpy as np
import pytest
import scipy.io
import scipy.linalg
import scipy.sparse

from torchnnm.elements import CubicSpring
from torchnnm.fem import AircraftConfig, build_aircraft
from torchnnm.fem.export import fuel_mass_patterns, write_model_files
from torchnnm.io import load_model
from torchnnm.reduction import (
    ReductionError,
    check_accuracy,
    craig_bampton,
    read_sparse_matrix,
)


def _chain(n: int = 40) -> tuple[scipy.sparse.csc_matrix, scipy.sparse.csc_matrix]:
    """Grounded spring-mass chain with uneven masses and stiffnesses."""
    rng = np.random.default_rng(3)
    k = rng.uniform(1.0, 3.0, n + 1)
    stiffness = scipy.sparse.diags([k[:-1] + k[1:], -k[1:-1], -k[1:-1]], [0, 1, -1]).tocsc()
    mass = scipy.sparse.diags(rng.uniform(0.5, 2.0, n)).tocsc()
    return stiffness, mass


def test_static_condensation_is_exact_for_boundary_loads():
    """Constraint modes make the reduced static flexibility at the boundary equal the full one."""
    stiffness, mass = _chain()
    boundary = [3, 17, 30]
    result = craig_bampton(stiffness, mass, boundary, n_modes=5)
    full = np.linalg.inv(stiffness.toarray())[np.ix_(boundary, boundary)]
    reduced = np.linalg.inv(result.stiffness)[:3, :3]
    np.testing.assert_allclose(reduced, full, rtol=1e-10)
    basis = result.expand(np.eye(result.n_reduced_dofs))
    np.testing.assert_allclose(basis.T @ stiffness @ basis, result.stiffness, atol=1e-10)
    np.testing.assert_allclose(basis.T @ mass @ basis, result.mass, atol=1e-12)


def test_invalid_inputs_name_the_argument():
    stiffness, mass = _chain(10)
    with pytest.raises(ReductionError, match="boundary_dofs"):
        craig_bampton(stiffness, mass, [0, 10], n_modes=2)
    with pytest.raises(ReductionError, match="n_modes"):
        craig_bampton(stiffness, mass, [0, 1], n_modes=9)
    with pytest.raises(ReductionError, match="square"):
        craig_bampton(stiffness[:, :9], mass, [0], n_modes=2)


def test_user_matrices_round_trip(tmp_path):
    stiffness, _ = _chain(12)
    scipy.io.mmwrite(str(tmp_path / "K.mtx"), stiffness)
    scipy.sparse.save_npz(tmp_path / "K.npz", stiffness)
    np.savez(tmp_path / "dense.npz", k=stiffness.toarray())
    for name in ("K.mtx", "K.npz", "dense.npz"):
        assert abs(read_sparse_matrix(tmp_path / name) - stiffness).max() == 0.0
    (tmp_path / "K.csv").write_text("1\n")
    with pytest.raises(ReductionError, match="unsupported"):
        read_sparse_matrix(tmp_path / "K.csv")
    with pytest.raises(ReductionError, match="not found"):
        read_sparse_matrix(tmp_path / "missing.npz")


@pytest.fixture(scope="module")
def reduced_airframe(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    airframe = build_aircraft(AircraftConfig(mesh_density=2.0))
    boundary = [6 * node + c for node in airframe.connection_nodes for c in range(6)]
    began = time.perf_counter()
    result = craig_bampton(airframe.stiffness, airframe.mass, boundary, n_modes=300, cache_dir=cache)
    seconds = time.perf_counter() - began
    accuracy = check_accuracy(result, airframe.stiffness, airframe.mass, cache_dir=cache)
    return airframe, boundary, result, accuracy, cache, seconds


def test_reduced_lnms_match_the_full_model_below_100_hz(reduced_airframe):
    airframe, _, result, accuracy, _, _ = reduced_airframe
    print(f"\n{airframe.n_dofs} -> {result.n_reduced_dofs} DOFs: {accuracy.summary()}")
    assert result.n_reduced_dofs == 48 + 300
    assert len(accuracy.full_hz) >= 30
    assert accuracy.mac_min > 0.999
    assert accuracy.freq_error_max < 2e-3
    # a Rayleigh-Ritz model bounds the full frequencies from above (up to the eigensolver round-off
    # on the 0.2 Hz suspension mode, whose eigenvalue is 1e-10 of the largest stiffness)
    assert (accuracy.reduced_hz >= accuracy.full_hz * (1 - 1e-7)).all()


def test_second_run_reads_the_cache(reduced_airframe):
    airframe, boundary, result, accuracy, cache, seconds = reduced_airframe
    began = time.perf_counter()
    again = craig_bampton(airframe.stiffness, airframe.mass, boundary, n_modes=300, cache_dir=cache)
    checked = check_accuracy(again, airframe.stiffness, airframe.mass, cache_dir=cache)
    elapsed = time.perf_counter() - began
    assert again.from_cache and not result.from_cache
    assert elapsed < 0.2 * seconds
    np.testing.assert_array_equal(again.stiffness, result.stiffness)
    np.testing.assert_array_equal(checked.mac, accuracy.mac)
    other = craig_bampton(airframe.stiffness, airframe.mass, boundary, n_modes=40, cache_dir=cache)
    assert not other.from_cache  # a different input is a different key


def test_an_op4_export_reads_back_through_the_model_file_with_the_same_frequencies(reduced_airframe, tmp_path):
    """``aircraft_build.py --op4``: KAA / MAA written by pyyeti, read by the model file's NASTRAN path."""
    pytest.importorskip("pyyeti", reason="OP4 export needs pyyeti: pip install 'torchnnm[nastran]'")
    airframe, _, result, accuracy, _, _ = reduced_airframe
    from_npz = load_model(write_model_files(tmp_path / "npz", airframe, result, accuracy))
    from_op4 = load_model(write_model_files(tmp_path / "op4", airframe, result, accuracy, matrix_format="op4"))
    assert 'mass = "aircraft.op4:MAA"' in (tmp_path / "op4" / "aircraft.toml").read_text()
    np.testing.assert_array_equal(from_op4.stiffness.detach().numpy(), result.stiffness)
    np.testing.assert_array_equal(from_op4.mass.detach().numpy(), result.mass)
    assert from_op4.dof_labels == from_npz.dof_labels
    np.testing.assert_allclose(from_op4.linear_modes().freq_hz, from_npz.linear_modes().freq_hz, rtol=1e-10)


def test_exported_model_file_loads_with_the_tank_springs(reduced_airframe, tmp_path):
    airframe, _, result, accuracy, _, _ = reduced_airframe
    path = write_model_files(tmp_path, airframe, result, accuracy)
    model = load_model(path)
    assert model.n_dofs == result.n_reduced_dofs
    springs = list(model.elements)
    assert len(springs) == 4 and all(isinstance(s, CubicSpring) and s.k3 == -1e13 for s in springs)
    for spring, attachment in zip(springs, airframe.attachments):
        assert model.dof_labels[spring.dofs[0]] == f"{attachment.wing_node + 1}:3"
        assert model.dof_labels[spring.dofs[1]] == f"{attachment.tank_node + 1}:3"
    eigenvalues = scipy.linalg.eigh(result.stiffness, result.mass, eigvals_only=True)
    expected = np.sqrt(eigenvalues) / (2 * np.pi)
    # Eigenvalues are accurate to round-off relative to the largest one, so the softest modes only
    # agree to an absolute tolerance on omega^2 (measured: 1e-8 relative on the 0.2 Hz mode in CI).
    computed = (2 * np.pi * model.linear_modes().freq_hz) ** 2
    np.testing.assert_allclose(computed, eigenvalues, rtol=1e-8, atol=1e-12 * eigenvalues.max())
    report = json.loads((tmp_path / "reduction.json").read_text())
    assert report["n_full_dofs"] == airframe.n_dofs and report["n_reduced_dofs"] == 348
    assert report["mac_min_0_100hz"] == pytest.approx(accuracy.mac_min)
    assert report["freq_err_max_0_100hz"] == pytest.approx(accuracy.freq_error_max)
    with (tmp_path / "modes.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["mode", "freq_hz", "description"]
    assert float(rows[9]["freq_hz"]) == pytest.approx(expected[9], rel=1e-5)


def test_fuel_mass_patterns_are_the_reduced_change_of_the_assembled_mass(reduced_airframe, tmp_path):
    """Reference: the airframe assembled again with 1 kg more fuel per tank. Its mass change on the
    tank nodes (the generator also takes the 2 kg off the fuselage's distributed mass to keep the
    total), reduced on the same basis ``T' dM T``, is the sum of the two tanks' patterns."""
    airframe, _, result, accuracy, _, _ = reduced_airframe
    patterns = fuel_mass_patterns(airframe, result)
    heavier = build_aircraft(replace(airframe.config, fuel_mass=airframe.config.fuel_mass + 1.0))
    on_tanks = np.zeros(airframe.n_dofs)
    on_tanks[[6 * node + c for node in airframe.groups["tanks"] for c in range(6)]] = 1.0
    tank_change = scipy.sparse.diags(on_tanks) @ (heavier.mass - airframe.mass) @ scipy.sparse.diags(on_tanks)
    assert tank_change.sum() == pytest.approx(3 * 2.0, rel=1e-12)  # 1 kg per tank in each of x, y, z
    basis = result.expand(np.eye(result.n_reduced_dofs))
    change = basis.T @ (tank_change @ basis)
    np.testing.assert_allclose(patterns["right"] + patterns["left"], change, atol=1e-12 * np.abs(change).max())
    # the airframe is mirror-symmetric: each tank's share of the change is the same size
    assert np.trace(patterns["right"]) == pytest.approx(np.trace(patterns["left"]), rel=1e-9)
    write_model_files(tmp_path, airframe, result, accuracy)
    stored = np.load(tmp_path / "fuel_mass.npz")
    np.testing.assert_array_equal(stored["right"], patterns["right"])
    assert float(stored["fuel_mass"]) == airframe.config.fuel_mass

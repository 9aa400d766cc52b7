"""Shapes on the airframe: expansion of reduced vectors, MAC, nodes of interest, PNG and GIF."""
from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg
from PIL import Image

from torchnnm.fem import AircraftConfig, build_aircraft
from torchnnm.fem.shapes import (
    airframe_of_model_files,
    animate_motion,
    draw_shapes,
    expansion_rows,
    largest_vertical_node,
    mass_mac,
    nodal_translations,
    rear_tank_tip,
    translation_dofs,
    wireframe_edges,
)
from torchnnm.motion import mac
from torchnnm.reduction import craig_bampton, lowest_modes

SMALL = AircraftConfig(mesh_density=2.0)
N_MODES = 80


@pytest.fixture(scope="module")
def airframe():
    return build_aircraft(SMALL)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("reduction")


@pytest.fixture(scope="module")
def reduction(airframe, cache):
    boundary = [6 * node + c for node in airframe.connection_nodes for c in range(6)]
    return craig_bampton(airframe.stiffness, airframe.mass, boundary, n_modes=N_MODES, cache_dir=cache)


@pytest.fixture(scope="module")
def reduced_modes(reduction):
    """(omega [rad/s], mass-normalised shapes (n_r, n_r)) of the reduced model."""
    eigenvalues, shapes = scipy.linalg.eigh(reduction.stiffness, reduction.mass)
    return np.sqrt(np.clip(eigenvalues, 0.0, None)), shapes


def test_expanded_reduced_modes_reproduce_the_full_modes(airframe, reduction, reduced_modes):
    count = 15
    omega_full, full = lowest_modes(airframe.stiffness, airframe.mass, count)
    omega_reduced, shapes = reduced_modes
    expanded = reduction.expand(shapes[:, :count])
    np.testing.assert_allclose(omega_reduced[:count], omega_full, rtol=2e-3)
    for k in range(count):
        assert mac(expanded[:, k], full[:, k]) > 0.999, f"mode {k + 1}"
        assert mass_mac(expanded[:, k], full[:, k], airframe.mass) > 0.999, f"mode {k + 1}"


def test_mass_mac_of_itself_scaled_and_orthogonal_modes(airframe, reduction, reduced_modes):
    _, shapes = reduced_modes
    a, b = shapes[:, 10], shapes[:, 11]
    assert mass_mac(a, a, reduction.mass) == pytest.approx(1.0, abs=1e-12)
    assert mass_mac(a, -3.7 * a, reduction.mass) == pytest.approx(1.0, abs=1e-12)
    assert mass_mac(a, b, reduction.mass) < 1e-20
    assert mac(a, -3.7 * a) == pytest.approx(1.0, abs=1e-12)
    mixed = a + 0.3 * b
    expanded = reduction.expand(np.stack([a, mixed], axis=1))
    assert mass_mac(expanded[:, 0], expanded[:, 1], airframe.mass) == pytest.approx(
        mass_mac(a, mixed, reduction.mass), rel=1e-9)
    assert mass_mac(a, mixed, reduction.mass) == pytest.approx(1.0 / 1.09, rel=1e-9)
    with pytest.raises(ValueError, match="zero shape"):
        mass_mac(np.zeros_like(a), a, reduction.mass)
    with pytest.raises(ValueError, match="must agree"):
        mass_mac(a[:-1], a[:-1], reduction.mass)


def test_expansion_rows_equal_rows_of_the_expanded_vectors(reduction, reduced_modes):
    _, shapes = reduced_modes
    dofs = [int(reduction.boundary_dofs[3]), int(reduction.interior_dofs[0]), 6 * 100 + 2]
    rows = expansion_rows(reduction, dofs)
    np.testing.assert_allclose(rows @ shapes[:, :5], reduction.expand(shapes[:, :5])[dofs], atol=1e-14)
    with pytest.raises(ValueError, match="dofs"):
        expansion_rows(reduction, [reduction.n_full_dofs])


def test_translations_and_nodes_of_interest(airframe, reduction, reduced_modes):
    n_nodes = airframe.coords.shape[0]
    full = np.arange(6.0 * n_nodes)
    translations = nodal_translations(full)
    assert translations.shape == (n_nodes, 3)
    np.testing.assert_array_equal(translations.ravel(), full[translation_dofs(n_nodes)])
    with pytest.raises(ValueError, match="6 DOFs per node"):
        nodal_translations(full[:-1])
    tip = rear_tank_tip(airframe, "right")
    right_tank = next(a for a in airframe.attachments if a.name == "right rear").tank_node
    tanks = airframe.groups["tanks"]
    same_side = tanks[np.sign(airframe.coords[tanks, 1]) == np.sign(airframe.coords[right_tank, 1])]
    assert tip in same_side and airframe.coords[tip, 0] == airframe.coords[same_side, 0].max()
    assert airframe.coords[rear_tank_tip(airframe, "left"), 1] == -airframe.coords[tip, 1]
    with pytest.raises(ValueError, match="side"):
        rear_tank_tip(airframe, "starboard")
    shape = np.zeros(6 * n_nodes)
    shape[6 * 17 + 2], shape[6 * 5 + 0] = -2.0, 5.0
    assert largest_vertical_node(shape) == 17


def test_drawing_writes_a_png_and_a_gif_with_one_frame_per_sample(tmp_path, airframe, reduction, reduced_modes):
    _, shapes = reduced_modes
    edges = wireframe_edges(airframe)
    assert edges.shape[1] == 2 and (edges[:, 0] < edges[:, 1]).all()
    assert len(np.unique(edges, axis=0)) == len(edges)
    full = reduction.expand(shapes[:, [9, 17]])
    png = draw_shapes(airframe, [full[:, 0], full[:, 1]], ["mode 10", "mode 18"], tmp_path / "shapes.png")
    with Image.open(png) as image:
        assert image.format == "PNG" and image.size[0] > image.size[1]
    frames = 6
    motion = np.cos(2 * np.pi * np.arange(frames) / frames)[:, None] * full[:, 0]
    gif = animate_motion(airframe, motion, tmp_path / "motion.gif", title="mode 10")
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == frames
    with pytest.raises(ValueError, match="one title per shape"):
        draw_shapes(airframe, [full[:, 0]], [], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="zero displacement"):
        draw_shapes(airframe, [np.zeros(airframe.n_dofs)], ["zero"], tmp_path / "zero.png")


def test_airframe_of_model_files_checks_the_matrices(tmp_path, reduction, cache):
    with pytest.raises(FileNotFoundError, match="reduction.json"):
        airframe_of_model_files(tmp_path, cache_dir=cache)
    (tmp_path / "reduction.json").write_text(json.dumps(
        {"mesh_density": SMALL.mesh_density, "n_fixed_interface_modes": N_MODES}))
    np.savez(tmp_path / "K.npz", stiffness=reduction.stiffness)
    fe_model, again = airframe_of_model_files(tmp_path, cache_dir=cache)
    assert again.from_cache and fe_model.n_dofs == reduction.n_full_dofs
    np.savez(tmp_path / "K.npz", stiffness=1.01 * reduction.stiffness)
    with pytest.raises(ValueError, match="K.npz"):
        airframe_of_model_files(tmp_path, cache_dir=cache)

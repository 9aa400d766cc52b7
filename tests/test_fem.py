"""The airframe generator: mass, rigid-body invariance, mirror symmetry, geometry, mode table."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse

from torchnnm.fem import AircraftConfig, build_aircraft
from torchnnm.fem.describe import describe_modes, mirror_map
from torchnnm.reduction import lowest_modes

SMALL = AircraftConfig(mesh_density=2.0)


@pytest.fixture(scope="module")
def airframe():
    return build_aircraft(SMALL)


def test_total_mass_is_the_table_1_value(airframe):
    for component in range(3):
        rigid = np.zeros(airframe.n_dofs)
        rigid[component::6] = 1.0
        assert rigid @ (airframe.mass @ rigid) == pytest.approx(1945.0, rel=1e-12)


def test_rigid_motions_only_load_the_landing_gear(airframe):
    """Translations and a yaw rotation strain nothing but the 3 gear springs to the ground."""
    gear = (SMALL.gear_longitudinal, SMALL.gear_lateral, SMALL.gear_vertical)
    for component in range(3):
        rigid = np.zeros(airframe.n_dofs)
        rigid[component::6] = 1.0
        assert rigid @ (airframe.stiffness @ rigid) == pytest.approx(3 * gear[component], rel=1e-8)
    x, y = airframe.coords[:, 0], airframe.coords[:, 1]
    yaw = np.zeros(airframe.n_dofs)
    yaw[0::6], yaw[1::6], yaw[5::6] = -y, x, 1.0
    grounded = np.abs(yaw @ (airframe.stiffness @ yaw))
    # the gear nodes are where K differs from an assembly with (practically) no gear springs
    elastic = build_aircraft(AircraftConfig(mesh_density=2.0, gear_vertical=1e-30, gear_lateral=1e-30,
                                            gear_longitudinal=1e-30))
    nodes = np.where(np.abs(airframe.stiffness.diagonal() - elastic.stiffness.diagonal())[2::6] > 0)[0]
    assert len(nodes) == 3
    expected = sum(gear[0] * y[n] ** 2 + gear[1] * x[n] ** 2 for n in nodes)
    assert grounded == pytest.approx(expected, rel=1e-7)


def test_matrices_are_symmetric_and_mirror_symmetric(airframe):
    stiffness, mass = airframe.stiffness, airframe.mass
    assert abs(stiffness - stiffness.T).max() <= 1e-12 * abs(stiffness).max()
    mirror = mirror_map(airframe.coords, airframe.groups)
    assert (mirror >= 0).all(), "every node has a mirror image about y = 0"
    signs = np.tile([1.0, -1.0, 1.0, -1.0, 1.0, -1.0], airframe.coords.shape[0])
    columns = (6 * mirror[:, None] + np.arange(6)).ravel()
    reflect = scipy.sparse.csr_matrix((signs, (np.arange(airframe.n_dofs), columns)))
    for matrix in (stiffness, mass):
        image = reflect @ matrix @ reflect.T
        assert abs(image - matrix).max() <= 1e-9 * abs(matrix).max()


def test_geometry_matches_table_1(airframe):
    coords = airframe.coords
    assert coords[:, 0].max() - coords[:, 0].min() == pytest.approx(10.4, abs=1e-9)
    # span over the tip tanks: tank axes at +-half_span, tank radius outside
    assert 2 * (coords[:, 1].max() + SMALL.tank_radius) == pytest.approx(10.1, abs=1e-9)
    wing_area = (SMALL.wing_root_chord + SMALL.wing_tip_chord) * SMALL.half_span
    assert wing_area == pytest.approx(18.0, rel=1e-3)


def test_attachments_are_coincident_vertical_springs(airframe):
    assert len(airframe.attachments) == 4
    assert len(set(airframe.connection_nodes)) == 8
    for attachment in airframe.attachments:
        wing, tank = attachment.wing_node, attachment.tank_node
        np.testing.assert_allclose(airframe.coords[wing], airframe.coords[tank], atol=1e-12)
        coupling = airframe.stiffness[6 * wing + 2, 6 * tank + 2]
        assert coupling == pytest.approx(-SMALL.connection_vertical, rel=1e-12)


def test_full_size_has_more_than_50000_dofs():
    assert build_aircraft(AircraftConfig()).n_dofs >= 50_000


def test_small_mesh_mode_table_resembles_table_2(airframe):
    omega, shapes = lowest_modes(airframe.stiffness, airframe.mass, 30)
    freq = omega / (2 * np.pi)
    names = describe_modes(airframe, shapes, freq)
    for k, (f, name) in enumerate(zip(freq, names)):
        print(f"{k + 1:3d} {f:8.3f} Hz  {name}")
    assert np.sum(freq < 4.0) == 9  # 6 suspension + 3 control-surface modes
    # the coarse mesh's wing-to-fuselage fittings are longer (nearest ring nodes are further
    # away), so its antisymmetric wing bending comes first; the full mesh's table is in
    # notes/issue-5.md
    bending = [f for f, n in zip(freq[9:11], names[9:11]) if n.startswith("symmetric wing") and "bending" in n]
    assert bending and 7.0 < bending[0] < 10.0  # paper: two-node wing bending 8.19 Hz
    # the wing torsions that move the tip tanks (higher wing torsions without the tanks come later)
    symmetric = [f for f, n in zip(freq, names) if n.startswith("symmetric wing (tip tanks) torsion")]
    antisymmetric = [f for f, n in zip(freq, names) if n.startswith("antisymmetric wing (tip tanks) torsion")]
    assert symmetric and 20.0 < symmetric[-1] < 40.0  # paper: symmetric wing torsion 31.08 Hz
    # paper: antisymmetric wing torsion 34.92 Hz, 12 % above the symmetric one
    assert antisymmetric and antisymmetric[-1] > 1.08 * symmetric[-1]
    # the tail: paper fin bending 9.86 Hz, fin torsion 16.18 Hz, first T-tail symmetric bending 21.22 Hz
    fin_bending = [f for f, n in zip(freq, names) if n.startswith("antisymmetric fin bending")]
    fin_torsion = [f for f, n in zip(freq, names) if n.startswith("antisymmetric fin torsion")]
    tail_symmetric = [f for f, n in zip(freq, names) if n.startswith("symmetric T-tail")]
    assert fin_bending and 8.0 < fin_bending[0] < 12.0
    assert fin_torsion and 14.0 < fin_torsion[0] < 20.0
    assert tail_symmetric and 18.0 < tail_symmetric[0] < 25.0
    # paper: front fuselage torsion 22.76 Hz, below the symmetric wing torsion
    front_torsion = [f for f, n in zip(freq, names) if n.startswith("antisymmetric front fuselage torsion")]
    assert front_torsion and 12.0 < front_torsion[0] < symmetric[-1]


@pytest.mark.parametrize("motion, expected", [("twist", "torsion"), ("lateral", "lateral bending"),
                                              ("vertical", "vertical bending")])
@pytest.mark.parametrize("half", ["front", "rear"])
def test_fuselage_deformations_are_named_from_the_rigid_ring_motions(airframe, motion, expected, half):
    """Rigid cross-section motions of the fuselage, largest in one half, get their own names."""
    from torchnnm.fem.describe import _fuselage_deformation
    nodes = airframe.groups["fuselage"]
    x, y, z = airframe.coords[nodes].T
    stations = np.round(x, 6)
    centre = {s: z[stations == s].mean() for s in np.unique(stations)}
    dz = z - np.array([centre[s] for s in stations])
    weight = np.exp(-((x - (0.2 if half == "front" else 0.8) * x.max()) ** 2))
    shape = np.zeros(airframe.n_dofs)
    if motion == "twist":
        shape[6 * nodes + 1], shape[6 * nodes + 2] = -weight * dz, weight * y
    else:
        shape[6 * nodes + (1 if motion == "lateral" else 2)] = weight
    assert _fuselage_deformation(airframe, shape) == f"{half} fuselage {expected}"


def test_invalid_config_names_the_field():
    with pytest.raises(ValueError, match="mesh_density"):
        AircraftConfig(mesh_density=0.5)
    with pytest.raises(ValueError, match="fuel_mass"):
        AircraftConfig(fuel_mass=-1.0)


def test_nastran_bulk_data_holds_the_model_mass(airframe, tmp_path):
    """Shell rho*t*area + bar rho*A*L + CONM2 masses, read back from the file by an external reader
    (pyyeti's card reader, not our writer's code), give 1945 kg; the card counts are the mesh's."""
    bulk = pytest.importorskip("pyyeti.nastran.bulk", reason="reading NASTRAN cards back needs pyyeti "
                                                             "(pip install 'torchnnm[nastran]')")
    from torchnnm.fem.nastran import write_bulk_data

    path = write_bulk_data(airframe, tmp_path / "aircraft.bdf")
    text = path.read_text()
    assert text.splitlines()[1] == "BEGIN BULK" and text.rstrip().endswith("ENDDATA")
    by_name = {name: bulk.rdcards(str(path), name, return_var="list")
               for name in ("GRID", "CQUAD4", "CBAR", "CBUSH", "CORD2R", "MAT1", "PSHELL", "PBAR", "CONM2")}
    mesh = airframe.mesh
    assert len(by_name["GRID"]) == mesh.n_nodes
    assert len(by_name["CQUAD4"]) == len(mesh.quads) and len(by_name["CBAR"]) == len(mesh.beams)
    assert len(by_name["CBUSH"]) == len(mesh.springs) == len(by_name["CORD2R"])
    grid = {int(f[0]): np.array([float(v) for v in f[2:5]]) for f in by_name["GRID"]}
    np.testing.assert_allclose(grid[1], airframe.coords[0], atol=1e-8)
    density = {int(f[0]): float(f[4]) for f in by_name["MAT1"]}
    shell = {int(f[0]): density[int(f[1])] * float(f[2]) for f in by_name["PSHELL"]}
    bar = {int(f[0]): density[int(f[1])] * float(f[2]) for f in by_name["PBAR"]}
    total = 0.0
    for f in by_name["CQUAD4"]:
        p1, p2, p3, p4 = (grid[int(v)] for v in f[2:6])
        total += shell[int(f[1])] * 0.5 * np.linalg.norm(np.cross(p3 - p1, p4 - p2))
    for f in by_name["CBAR"]:
        total += bar[int(f[1])] * np.linalg.norm(grid[int(f[3])] - grid[int(f[2])])
    total += sum(float(f[3]) for f in by_name["CONM2"])
    assert total == pytest.approx(1945.0, rel=1e-3)  # quads are not exactly planar

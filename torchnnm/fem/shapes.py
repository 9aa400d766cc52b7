"""NNM and LNM shapes on the airframe: expansion to the mesh, MAC, pictures and animations.

A reduced vector (Craig-Bampton coordinates, e.g. an NNM's initial displacement ``z0[:n]``) is
expanded with the reduction basis to the full model, whose DOFs are 6 per node
(``x, y, z, rx, ry, rz``); the pictures use the nodal translations only. The seed draws its NNMs
"in terms of the initial displacements that realize the periodic motion" (Kerschen et al. 2013,
Figs. 9-13) and compares shapes at low and high energy by the MAC (Eq. 13).

The wireframe is the mesh's shell edges and beams (springs join coincident nodes and are not
drawn); the tip tanks, tube beams on their axis, are drawn thicker so they stay visible.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from ..plotting import save_figure  # noqa: E402
from ..reduction import CraigBamptonResult, craig_bampton  # noqa: E402
from .aircraft import AircraftConfig, AircraftFeModel, build_aircraft  # noqa: E402

#: Largest drawn displacement as a fraction of the airframe's largest dimension.
DEFAULT_AMPLIFICATION = 0.1


def nodal_translations(full: np.ndarray) -> np.ndarray:
    """Translations ``(..., n_nodes, 3)`` [m] of full-model vectors ``(..., 6 n_nodes)``."""
    full = np.asarray(full, dtype=np.float64)
    if full.shape[-1] % 6:
        raise ValueError(f"full-model vectors must have 6 DOFs per node, got length {full.shape[-1]}")
    return full.reshape(*full.shape[:-1], -1, 6)[..., :3]


def translation_dofs(n_nodes: int) -> np.ndarray:
    """(3 n_nodes,) full-model indices of the nodal translations, node by node."""
    return (6 * np.arange(n_nodes)[:, None] + np.arange(3)).ravel()


def expansion_rows(reduction: CraigBamptonResult, dofs: Sequence[int]) -> np.ndarray:
    """Rows ``(k, n_r)`` of the reduction basis ``T`` for full-model DOFs ``dofs`` ``(k,)``.

    ``expansion_rows(r, dofs) @ reduced`` equals ``r.expand(reduced)[dofs]`` without expanding
    the whole mesh (time series of a few DOFs over many samples).
    """
    n_b = len(reduction.boundary_dofs)
    boundary = {int(dof): k for k, dof in enumerate(reduction.boundary_dofs)}
    interior = {int(dof): k for k, dof in enumerate(reduction.interior_dofs)}
    rows = np.zeros((len(dofs), reduction.n_reduced_dofs))
    for row, dof in zip(rows, dofs):
        if int(dof) in boundary:
            row[boundary[int(dof)]] = 1.0
        elif int(dof) in interior:
            k = interior[int(dof)]
            row[:n_b] = reduction.static_modes[k]
            row[n_b:] = reduction.fixed_interface_modes[k]
        else:
            raise ValueError(f"dofs: {dof} is not a DOF of the full model (0 to {reduction.n_full_dofs - 1})")
    return rows


def mass_mac(shape_a: np.ndarray, shape_b: np.ndarray, mass: np.ndarray | scipy.sparse.spmatrix) -> float:
    """Mass-weighted MAC ``(a'Mb)^2 / (a'Ma b'Mb)`` of two real shapes ``(n,)`` with ``M (n, n)``.

    Zero for M-orthogonal modes, one for a shape and any multiple of it. With a Craig-Bampton
    basis ``T`` it is the same for reduced shapes with ``T'MT`` as for their expansions with ``M``.
    """
    a, b = np.asarray(shape_a, dtype=np.float64), np.asarray(shape_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or mass.shape != (len(a), len(a)):
        raise ValueError(f"shapes (n,) and mass (n, n) must agree, got {a.shape}, {b.shape}, {mass.shape}")
    ma, mb = mass @ a, mass @ b
    denominator = float(a @ ma) * float(b @ mb)
    if denominator <= 0.0:
        raise ValueError("mass-weighted MAC of a zero shape is undefined")
    return float((a @ mb) ** 2 / denominator)


def wireframe_edges(fe_model: AircraftFeModel) -> np.ndarray:
    """(edges, 2) unique node pairs of the shell edges and beams of the mesh."""
    mesh = fe_model.mesh
    pairs = [pair for quad in mesh.quads for pair in
             ((quad[0], quad[1]), (quad[1], quad[2]), (quad[2], quad[3]), (quad[3], quad[0]))]
    pairs += [(beam[0], beam[1]) for beam in mesh.beams]
    edges = np.sort(np.asarray(pairs, dtype=int), axis=1)
    return np.unique(edges, axis=0)


def rear_tank_tip(fe_model: AircraftFeModel, side: str = "right") -> int:
    """Node index of the aft end of the ``side`` ("right" or "left") tip tank (largest x)."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    attachment = next(a for a in fe_model.attachments if a.name.startswith(side))
    tanks = fe_model.groups["tanks"]
    same_side = tanks[np.sign(fe_model.coords[tanks, 1]) == np.sign(fe_model.coords[attachment.tank_node, 1])]
    return int(same_side[np.argmax(fe_model.coords[same_side, 0])])


def largest_vertical_node(full_shape: np.ndarray) -> int:
    """Node index of the largest vertical (z) displacement of a full-model shape ``(6 n_nodes,)``."""
    return int(np.argmax(np.abs(nodal_translations(full_shape)[:, 2])))


def component_of(fe_model: AircraftFeModel, node: int) -> str:
    """Name of the component group holding ``node``."""
    return next(name for name, nodes in fe_model.groups.items() if node in set(nodes.tolist()))


def deformation_scale(coords: np.ndarray, translations: np.ndarray,
                      amplification: float = DEFAULT_AMPLIFICATION) -> float:
    """Factor that draws the largest of ``translations (..., n_nodes, 3)`` [m] at ``amplification``
    times the largest dimension of ``coords (n_nodes, 3)`` [m]."""
    size = float(np.ptp(coords, axis=0).max())
    largest = float(np.linalg.norm(translations, axis=-1).max())
    if largest == 0.0:
        raise ValueError("cannot scale a zero displacement for drawing")
    return amplification * size / largest


def _segments(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.stack([points[edges[:, 0]], points[edges[:, 1]]], axis=1)


def _setup_axes(axes: plt.Axes, coords: np.ndarray, title: str) -> None:
    low, high = coords.min(axis=0), coords.max(axis=0)
    centre, half = 0.5 * (low + high), 0.5 * float((high - low).max())
    axes.set_xlim(centre[0] - half, centre[0] + half)
    axes.set_ylim(centre[1] - half, centre[1] + half)
    axes.set_zlim(centre[2] - 0.5 * half, centre[2] + 0.5 * half)
    axes.set_box_aspect((1.0, 1.0, 0.5), zoom=1.5)
    axes.view_init(elev=28.0, azim=-125.0)
    axes.set_axis_off()
    axes.set_title(title, fontsize=9)


def _draw_frame(axes: plt.Axes, coords: np.ndarray, edges: np.ndarray, tank_edges: np.ndarray,
                deformed: np.ndarray) -> list:
    """Undeformed wireframe in grey, deformed in blue, tanks thicker; returns the deformed artists."""
    axes.add_collection3d(Line3DCollection(_segments(coords, edges), colors="0.8", linewidths=0.3))
    artists = [Line3DCollection(_segments(deformed, edges), colors="tab:blue", linewidths=0.5),
               Line3DCollection(_segments(deformed, tank_edges), colors="tab:red", linewidths=2.5)]
    for artist in artists:
        axes.add_collection3d(artist)
    return artists


def _tank_edges(fe_model: AircraftFeModel, edges: np.ndarray) -> np.ndarray:
    tanks = np.isin(edges, fe_model.groups["tanks"]).all(axis=1)
    return edges[tanks]


def draw_shapes(
    fe_model: AircraftFeModel,
    shapes: Sequence[np.ndarray],
    titles: Sequence[str],
    path: str | Path,
    *,
    amplification: float = DEFAULT_AMPLIFICATION,
) -> Path:
    """Draw full-model shapes ``(6 n_nodes,)`` [m] side by side on the airframe and save a PNG.

    Each shape is scaled on its own so that its largest translation is drawn at ``amplification``
    times the airframe size; titles should therefore state the true amplitude.
    """
    if len(shapes) != len(titles) or not shapes:
        raise ValueError(f"need one title per shape and at least one shape, got {len(shapes)} "
                         f"shapes and {len(titles)} titles")
    coords = fe_model.coords
    edges = wireframe_edges(fe_model)
    tank_edges = _tank_edges(fe_model, edges)
    figure = plt.figure(figsize=(5.5 * len(shapes), 4.5), dpi=110)
    for number, (shape, title) in enumerate(zip(shapes, titles)):
        axes = figure.add_subplot(1, len(shapes), number + 1, projection="3d")
        translations = nodal_translations(shape)
        deformed = coords + deformation_scale(coords, translations, amplification) * translations
        _setup_axes(axes, coords, title)
        _draw_frame(axes, coords, edges, tank_edges, deformed)
    return save_figure(figure, path)


def animate_motion(
    fe_model: AircraftFeModel,
    motion: np.ndarray,
    path: str | Path,
    *,
    title: str = "",
    fps: int = 12,
    amplification: float = DEFAULT_AMPLIFICATION,
) -> Path:
    """Write a GIF of full-model displacements ``motion (frames, 6 n_nodes)`` [m], one frame each.

    One scale for all frames (the largest translation over the motion is drawn at
    ``amplification`` times the airframe size), so the amplitudes of the frames compare.
    """
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim != 2 or len(motion) < 2:
        raise ValueError(f"motion must be (frames >= 2, 6 n_nodes), got shape {motion.shape}")
    coords = fe_model.coords
    edges = wireframe_edges(fe_model)
    tank_edges = _tank_edges(fe_model, edges)
    translations = nodal_translations(motion)
    scale = deformation_scale(coords, translations, amplification)
    figure = plt.figure(figsize=(6.0, 4.8), dpi=90)
    axes = figure.add_subplot(1, 1, 1, projection="3d")
    _setup_axes(axes, coords, title)
    artists = _draw_frame(axes, coords, edges, tank_edges, coords + scale * translations[0])
    all_edges = (edges, tank_edges)

    def update(frame: int) -> list:
        deformed = coords + scale * translations[frame]
        for artist, drawn in zip(artists, all_edges):
            artist.set_segments(_segments(deformed, drawn))
        return artists

    animation = FuncAnimation(figure, update, frames=len(motion), blit=False)
    path = Path(path)
    animation.save(path, writer=PillowWriter(fps=fps))
    plt.close(figure)
    return path


def airframe_of_model_files(
    folder: str | Path, *, cache_dir: str | Path | None = None
) -> tuple[AircraftFeModel, CraigBamptonResult]:
    """The mesh and Craig-Bampton basis behind model files written by
    :func:`torchnnm.fem.export.write_model_files` in ``folder``.

    The airframe is regenerated with the ``mesh_density`` and the number of fixed-interface modes
    stored in ``folder/reduction.json`` (the reduction is read from ``cache_dir`` when it holds
    it); the reduced stiffness must equal ``folder/K.npz``, otherwise the files come from another
    version of the generator and their shapes cannot be drawn on this mesh.
    """
    folder = Path(folder)
    report_path = folder / "reduction.json"
    if not report_path.is_file():
        raise FileNotFoundError(f"{report_path}: no reduction.json next to the model file "
                                "(write the folder with experiments/aircraft_build.py)")
    report = json.loads(report_path.read_text())
    fe_model = build_aircraft(AircraftConfig(mesh_density=float(report["mesh_density"])))
    boundary = [6 * node + c for node in fe_model.connection_nodes for c in range(6)]
    reduction = craig_bampton(fe_model.stiffness, fe_model.mass, boundary,
                              n_modes=int(report["n_fixed_interface_modes"]), cache_dir=cache_dir)
    with np.load(folder / "K.npz") as stored:
        stiffness = stored["stiffness"]
    if stiffness.shape != reduction.stiffness.shape or not np.allclose(
            stiffness, reduction.stiffness, rtol=1e-9, atol=1e-9 * np.abs(stiffness).max()):
        raise ValueError(f"{folder / 'K.npz'}: the reduced stiffness differs from the one this "
                         "generator builds now; rebuild the folder with experiments/aircraft_build.py")
    return fe_model, reduction

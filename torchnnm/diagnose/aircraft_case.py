"""The seed's aircraft scenario as a hidden-effect case: a linear model of the aircraft against a
campaign simulated from the aircraft with its four softening tank connections.

The aircraft is the built-in airframe (:mod:`torchnnm.fem`) on its small mesh (density 2: 3,180
DOFs), Craig-Bampton reduced to 348 DOFs and exported with the four ``cubic_spring`` tank
connections (``k3 = -1e13 N/m^3``, :func:`torchnnm.fem.export.write_model_files`).

Simulating the 348-DOF model in time (modes up to kHz) is too slow for a test, so the truth and the
nominal model are both the modal model (:func:`torchnnm.modal_model.modal_model`) of its lowest
``n_modes`` modes at as many sensor DOFs: the eight vertical tank-connection DOFs (wing and tank
side of each attachment) plus the translations of the full mesh that keep the mode-shape matrix
best conditioned (:func:`~torchnnm.modal_model.well_conditioned_dofs`). Why this truncation: the
modal model reproduces the kept modes exactly (frequencies, and shapes at its DOFs) and carries the
tank springs exactly, since the connection DOFs are among its DOFs, so the first-order backbone
shift of a kept mode, ``3/4 sum_e k3 (b_e' phi)^4 a^2``, is exact. What is lost is the response of
the discarded modes to the spring forces: the connections' residual flexibility, reported per
connection as the kept share of the static flexibility ``b' K^-1 b``.

The campaign: a swept sine through the wing-torsion band with a vertical force at the right front
tank, five levels scaled so that the linear model's largest tank-connection deformation reaches
``peak_deformation``, accelerations at every sensor with 1 % noise; levels 1, 3, 5 for estimation,
2, 4 for validation. The nominal model file is the linear modal model with the same modal damping.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from ..elements import CubicSpring
from ..fem import AircraftConfig, AircraftFeModel, build_aircraft
from ..fem.export import K3_PAPER, write_model_files
from ..io.model_file import load_model
from ..modal_model import modal_model, well_conditioned_dofs
from ..model import StructuralModel
from ..reduction import CraigBamptonResult, check_accuracy, craig_bampton
from .synthetic import USES, simulate_sweep, write_sweep_campaign
from .update import _table


@dataclass(frozen=True)
class AircraftCaseConfig:
    """Inputs of :func:`draw_aircraft_case`.

    airframe : the airframe generator's inputs (default: the small 3,180-DOF mesh)
    cb_modes : fixed-interface modes of the Craig-Bampton model (300: 348 DOFs)
    n_modes : lowest modes kept in the modal models (as many sensor DOFs)
    k3 : cubic stiffness of each tank connection [N/m^3] (negative: softening)
    damping_ratio : modal damping of every mode [-]
    sweep_band : (start, end) of the swept sine relative to the wing-torsion frequency [-]
    sweep_rate : [Hz/s]; tail : rest after the sweep [s]
    sample_rate : [Hz]; substeps : RK4 steps per sample of the truth simulation
    peak_deformation : largest tank-connection deformation of the linear model at the top level [m]
    noise : measurement noise relative to each channel's RMS; seed : of the noise
    """

    airframe: AircraftConfig = field(default_factory=lambda: AircraftConfig(mesh_density=2.0))
    cb_modes: int = 300
    n_modes: int = 30
    k3: float = K3_PAPER
    damping_ratio: float = 0.01
    sweep_band: tuple[float, float] = (0.937, 1.064)
    sweep_rate: float = 1.5
    tail: float = 1.5
    sample_rate: float = 256.0
    substeps: int = 4
    peak_deformation: float = 8e-4
    noise: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_modes < 1 or self.cb_modes < 1 or self.substeps < 1:
            raise ValueError(f"n_modes, cb_modes and substeps must be >= 1, got {self.n_modes}, "
                             f"{self.cb_modes}, {self.substeps}")
        if not (self.peak_deformation > 0 and self.sample_rate > 0 and self.damping_ratio >= 0 and self.noise >= 0):
            raise ValueError("peak_deformation and sample_rate must be > 0, damping_ratio and noise >= 0")
        start, end = self.sweep_band
        if not (0 < start < 1 < end and self.sweep_rate > 0):
            raise ValueError(f"sweep_band must be (start, end) with 0 < start < 1 < end (relative to the wing-torsion "
                             f"frequency) and sweep_rate > 0 [Hz/s], got {self.sweep_band}, {self.sweep_rate}")


@dataclass(frozen=True)
class AircraftCase:
    """Files and truth of the aircraft case.

    model_path : nominal (linear) modal model file; campaign_path : the campaign manifest
    aircraft_path : the 348-DOF Craig-Bampton model file with the four tank springs
    truth : the modal model with the four tank springs (the campaign's source)
    torsion_mode : 1-based number of the wing-torsion mode (:func:`wing_torsion_mode`)
    connections : the four tank connections, ``(wing label, tank label)``
    excitation : label of the force DOF; levels : force amplitudes [N]
    band : frequency band [Hz] for the diagnosis: the sweep and 0.5 Hz either side
    residual_flexibility : kept share of ``b' K^-1 b`` per connection (1 = no truncation error)
    """

    model_path: Path
    campaign_path: Path
    aircraft_path: Path
    truth: StructuralModel
    torsion_mode: int
    connections: tuple[tuple[str, str], ...]
    excitation: str
    levels: tuple[float, ...]
    band: tuple[float, float]
    residual_flexibility: tuple[float, ...]

    @property
    def locations(self) -> tuple:
        """Candidate locations of the diagnosis (:class:`~torchnnm.diagnose.DiagnoseConfig`): each tank
        connection alone, the four as one group of identical joints, and each connection DOF to ground."""
        return self.connections + (self.connections,) + tuple((label,) for pair in self.connections for label in pair)


def _reduced_aircraft(folder: Path, config: AircraftCaseConfig) -> tuple[Path, AircraftFeModel, CraigBamptonResult]:
    fe_model = build_aircraft(config.airframe)
    boundary = [6 * node + c for node in fe_model.connection_nodes for c in range(6)]
    cache = folder / "cache"
    reduction = craig_bampton(fe_model.stiffness, fe_model.mass, boundary, n_modes=config.cb_modes, cache_dir=cache)
    accuracy = check_accuracy(reduction, fe_model.stiffness, fe_model.mass, cache_dir=cache)
    return write_model_files(folder / "aircraft", fe_model, reduction, accuracy, k3=config.k3), fe_model, reduction


def wing_torsion_mode(modes_csv: Path, model: StructuralModel, n_modes: int) -> int:
    """1-based number of the symmetric wing-torsion mode that loads the tank connections most.

    Among the modes up to ``n_modes`` that an export's ``modes.csv`` describes as symmetric wing
    torsion with the tip tanks (a higher wing torsion without them can load the springs more), the one
    with the largest ``sum_e (b_e' phi)^2`` over the tank springs of ``model``: on
    the small mesh the first of them (24.6 Hz) hardly deforms the connections (``|b' phi|`` 5e-4
    against 1.1e-2 at 31.4 Hz), so the tank springs cannot show in it.
    """
    with modes_csv.open() as handle:
        torsion = [int(row["mode"]) for row in csv.DictReader(handle)
                   if row["description"].startswith("symmetric wing (tip tanks) torsion")
                   and int(row["mode"]) <= n_modes]
    if not torsion:
        raise ValueError(f"{modes_csv}: no symmetric wing torsion mode among the lowest {n_modes}")
    shapes = model.linear_modes().shapes
    localisation = np.stack([e.localisation.numpy() for e in model.elements])
    return max(torsion, key=lambda mode: float(np.sum((localisation @ shapes[:, mode - 1]) ** 2)))


def _sensors(fe_model: AircraftFeModel, full_shapes: np.ndarray, connection_labels: list[str]) -> list[int]:
    """Full-model DOF indices: the connection DOFs, then the best-conditioned node translations."""
    required = [6 * fe_model.node_of_label(label) + int(label.split(":")[1]) - 1 for label in connection_labels]
    translations = [dof for dof in range(fe_model.n_dofs) if dof % 6 < 3]
    return well_conditioned_dofs(full_shapes, full_shapes.shape[1], required=required, candidates=translations)


def _kept_flexibility(aircraft: StructuralModel, shapes: np.ndarray, omega: np.ndarray) -> tuple[float, ...]:
    """Per tank spring: ``sum over kept modes (b' phi)^2 / w^2`` over ``b' K^-1 b`` of the 348-DOF model."""
    out = []
    for element in aircraft.elements:
        b = element.localisation.numpy()
        full = float(b @ scipy.linalg.solve(aircraft.stiffness.detach().numpy(), b, assume_a="sym"))
        out.append(float(np.sum((b @ shapes) ** 2 / omega**2)) / full)
    return tuple(out)


def _write_nominal(path: Path, model: StructuralModel, damping_ratio: float) -> Path:
    np.savez(path.parent / "M.npz", mass=model.mass.detach().numpy())
    np.savez(path.parent / "K.npz", stiffness=model.stiffness.detach().numpy())
    lines = ["# Linear modal model of the aircraft (torchnnm.diagnose.aircraft_case)"]
    lines += _table("[model]", {"name": "aircraft-modal", "mass": "M.npz", "stiffness": "K.npz",
                                "dofs": list(model.dof_labels)})
    lines += [""] + _table("[damping]", {"modal": damping_ratio})
    path.write_text("\n".join(lines) + "\n")
    return path


def draw_aircraft_case(folder: str | Path, config: AircraftCaseConfig = AircraftCaseConfig()) -> AircraftCase:
    """Build the aircraft, its modal models and the campaign in ``folder``; return the case."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    aircraft_path, fe_model, reduction = _reduced_aircraft(folder, config)
    aircraft = load_model(aircraft_path)
    torsion = wing_torsion_mode(aircraft_path.parent / "modes.csv", aircraft, config.n_modes)
    eigenvalues, shapes = scipy.linalg.eigh(aircraft.stiffness.detach().numpy(), aircraft.mass.detach().numpy(),
                                            subset_by_index=[0, config.n_modes - 1])
    omega = np.sqrt(eigenvalues)
    connections = tuple((aircraft.dof_labels[e.dofs[0]], aircraft.dof_labels[e.dofs[1]]) for e in aircraft.elements)
    full_shapes = reduction.expand(shapes)
    sensors = _sensors(fe_model, full_shapes, [label for pair in connections for label in pair])
    labels = [fe_model.dof_label(dof) for dof in sensors]
    frequencies = omega / (2.0 * np.pi)
    nominal = modal_model(frequencies, config.damping_ratio, full_shapes[sensors], labels, name="aircraft-modal")
    springs = [CubicSpring(len(labels), [labels.index(w), labels.index(t)], config.k3) for w, t in connections]
    truth = modal_model(frequencies, config.damping_ratio, full_shapes[sensors], labels, springs, name="aircraft-truth")
    excitation = labels.index(connections[0][1])
    sweep = (config.sweep_band[0] * frequencies[torsion - 1], config.sweep_band[1] * frequencies[torsion - 1],
             config.sweep_rate)
    if not sweep[1] < 0.5 * config.sample_rate:
        raise ValueError(f"the sweep ends at {sweep[1]:.1f} Hz, above half the sample_rate {config.sample_rate} Hz")
    timing = {"excitation": excitation, "sweep": sweep, "tail": config.tail,
              "sample_rate": config.sample_rate, "substeps": config.substeps}
    _, states = simulate_sweep(nominal, [1.0], **timing)
    deformation = max(float((states[:, 0, : len(labels)] @ s.localisation).abs().max()) for s in springs)
    levels = tuple(config.peak_deformation / deformation * f for f in (0.2, 0.4, 0.6, 0.8, 1.0))
    data, _ = simulate_sweep(truth, list(levels), **timing)
    campaign_path = write_sweep_campaign(folder / "campaign.toml", "aircraft-tank-connections", data.numpy(), labels,
                                         excitation, levels, USES, sample_rate=config.sample_rate,
                                         noise=config.noise, seed=config.seed)
    return AircraftCase(_write_nominal(folder / "model.toml", nominal, config.damping_ratio), campaign_path,
                        aircraft_path, truth, torsion, connections, labels[excitation], levels,
                        (sweep[0] - 0.5, sweep[1] + 0.5), _kept_flexibility(aircraft, shapes, omega))

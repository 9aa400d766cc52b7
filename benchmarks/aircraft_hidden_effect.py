"""The seed's aircraft scenario as an independent hidden-effect case.

The structure is torchnnm's built-in airframe on its small mesh (density 2: 3,180 DOFs),
Craig-Bampton reduced to 348 DOFs with the four tip-tank attachments kept as physical DOFs. What
the tool under test is given, and what it is not:

- **Nominal model** (``nominal.toml``): the linear modal model of the lowest ``n_modes`` modes at as
  many sensor DOFs (``M = P^-T P^-1``, ``K = P^-T W^2 P^-1``, ``P`` the mass-normalised shapes at the
  sensors), with 1 % modal damping, in matrix files. The sensors are the eight vertical DOFs on the
  two sides of the four attachments (a test engineer instruments the joints) and the full mesh's
  translations that keep ``P`` best conditioned.
- **Truth**: the lowest ``truth_modes`` modes of the 348-DOF model (more than the nominal's: the
  real aircraft is not the truncated model), with a softening cubic-with-quintic law
  ``k3 d^3 + k5 d^5`` in each of the four attachments (``d`` the vertical deformation across it),
  integrated in modal coordinates by ``scipy.integrate.solve_ivp`` (DOP853). This integrator, the
  law and the modal truncation are this file's own: none of torchnnm's simulators, elements or
  modal-model code is used for the data.
- **Candidate locations** (:attr:`AircraftCase.locations`) come from the sensor layout alone
  (:func:`torchnnm.diagnose.sensor_geometry.locations_from_geometry`): every same-direction sensor
  pair within ``candidate_radius``, every group of congruent pairs, every sensor to ground. The
  truth's attachments are among them because they are instrumented, not because they are handed over.

The campaign: a linear swept sine through the wing-torsion band at the right front tank, five
levels scaled so that the nominal model's largest attachment deformation reaches
``peak_deformation``, accelerations at every sensor and the force, 1 % white noise
(:func:`hidden_effects.add_noise`), binary UFF58; levels 1, 3, 5 for estimation, 2, 4 for
validation. ``truth.json`` holds what the tool must not see.

CLI::

    python benchmarks/aircraft_hidden_effect.py --out DIR
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))

import hidden_effects as he  # noqa: E402

from torchnnm.diagnose.sensor_geometry import locations_from_geometry  # noqa: E402
from torchnnm.fem import AircraftConfig, AircraftFeModel, build_aircraft  # noqa: E402
from torchnnm.elements import PolynomialSpring  # noqa: E402
from torchnnm.fem.export import K3_PAPER, write_model_files  # noqa: E402
from torchnnm.modal_model import modal_model, well_conditioned_dofs  # noqa: E402
from torchnnm.model import StructuralModel  # noqa: E402
from torchnnm.reduction import CraigBamptonResult, check_accuracy, craig_bampton  # noqa: E402

RTOL = 1e-9
USES = ("estimation", "validation", "estimation", "validation", "estimation")
TANK_TORSION = "symmetric wing (tip tanks) torsion"


@dataclass(frozen=True)
class AircraftCaseConfig:
    """Inputs of :func:`build_case`.

    airframe : the airframe generator's inputs (default: the small 3,180-DOF mesh)
    cb_modes : fixed-interface modes of the Craig-Bampton model (300: 348 DOFs)
    n_modes : modes of the nominal modal model (as many sensor DOFs)
    truth_modes : modes of the truth (> n_modes: the nominal model is a truncation of it)
    k3 : cubic stiffness of each attachment [N/m^3] (negative: softening)
    quintic_share : ``-k5 d^2 / k3`` at ``d = peak_deformation``: the quintic term opposes the cubic
        by this share at the top level's nominal deformation [-]
    damping_ratio : modal damping of every mode, truth and nominal [-]
    sweep_band : (start, end) of the swept sine relative to the wing-torsion frequency [-]
    sweep_rate : [Hz/s]; tail : rest after the sweep [s]; sample_rate : [Hz]
    peak_deformation : largest attachment deformation of the nominal model at the top level [m]
    candidate_radius : largest sensor distance of a connection candidate [m]
    seed : of the noise
    """

    airframe: AircraftConfig = field(default_factory=lambda: AircraftConfig(mesh_density=2.0))
    cb_modes: int = 300
    n_modes: int = 30
    truth_modes: int = 40
    k3: float = K3_PAPER
    quintic_share: float = 0.1
    damping_ratio: float = 0.01
    sweep_band: tuple[float, float] = (0.937, 1.064)
    sweep_rate: float = 1.5
    tail: float = 1.5
    sample_rate: float = 256.0
    peak_deformation: float = 8e-4
    candidate_radius: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_modes <= self.truth_modes <= self.cb_modes:
            raise ValueError(f"need 1 <= n_modes <= truth_modes <= cb_modes, got {self.n_modes}, "
                             f"{self.truth_modes}, {self.cb_modes}")
        if not (self.peak_deformation > 0 and self.sample_rate > 0 and self.damping_ratio >= 0
                and self.candidate_radius > 0 and 0 <= self.quintic_share < 1):
            raise ValueError("peak_deformation, sample_rate and candidate_radius must be > 0, damping_ratio >= 0, "
                             "0 <= quintic_share < 1")
        start, end = self.sweep_band
        if not (0 < start < 1 < end and self.sweep_rate > 0):
            raise ValueError(f"sweep_band must be (start, end) with 0 < start < 1 < end (relative to the wing-torsion "
                             f"frequency) and sweep_rate > 0 [Hz/s], got {self.sweep_band}, {self.sweep_rate}")

    @property
    def k5(self) -> float:
        """Quintic coefficient [N/m^5]."""
        return -self.quintic_share * self.k3 / self.peak_deformation**2


@dataclass(frozen=True)
class ModalTruth:
    """``q'' + 2 zeta w q' + w^2 q = p F(t) - C' f(C q)``, read out as ``a = S q''`` at the sensors.

    omega : (m,) natural frequencies [rad/s]; zeta : modal damping ratio [-]
    excitation : (m,) mass-normalised shapes at the force DOF [1/sqrt(kg)]
    couplings : (c, m) deformation across each attachment per unit modal coordinate, ``b_e' phi``
    sensors : (s, m) shapes at the sensor DOFs; law : attachment force ``f(d)`` [N], or None
    """

    omega: np.ndarray
    zeta: float
    excitation: np.ndarray
    couplings: np.ndarray
    sensors: np.ndarray
    law: he.CubicQuintic | None

    def linear_response(self, force: np.ndarray, fs: float, pad: float = 30.0) -> np.ndarray:
        """Modal coordinates (m, samples) of the linear part to sampled ``force``, by FFT with zero padding."""
        total = int(2 ** math.ceil(math.log2(force.size + pad * fs)))
        w = 2 * np.pi * np.fft.rfftfreq(total, 1 / fs)
        receptance = self.excitation[:, None] / (self.omega[:, None] ** 2 - w**2 + 2j * self.zeta * self.omega[:, None] * w)
        return np.fft.irfft(receptance * np.fft.rfft(force, total), total)[:, : force.size]

    def simulate(self, sweep: he.SweptSine, times: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modal displacements and accelerations (m, samples) from rest; ``scale`` (m,) sets atol per coordinate."""
        m = self.omega.size
        stiffness, damping = self.omega**2, 2 * self.zeta * self.omega
        law, couplings = self.law, self.couplings

        def accelerations(t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
            a = self.excitation * sweep.at(t) - stiffness * q - damping * v
            if law is not None:
                a -= couplings.T @ law.force(couplings @ q, None)
            return a

        def rhs(t: float, y: np.ndarray) -> np.ndarray:
            return np.concatenate([y[m:], accelerations(t, y[:m], y[m:])])

        atol = RTOL * np.concatenate([scale, scale * self.omega])
        solution = solve_ivp(rhs, (times[0], times[-1]), np.zeros(2 * m), method="DOP853", t_eval=times,
                             rtol=RTOL, atol=atol)
        if solution.status != 0:
            raise RuntimeError(f"DOP853 failed: {solution.message}")
        q, v = solution.y[:m], solution.y[m:]
        a = np.stack([accelerations(t, q[:, k], v[:, k]) for k, t in enumerate(times)], axis=1)
        return q, a


@dataclass(frozen=True)
class AircraftCase:
    """Files and truth of the aircraft case.

    folder : where the case lives; model_path, campaign_path : ``nominal.toml``, ``campaign.toml``
    aircraft_path : the 348-DOF Craig-Bampton model file with the four tank springs (cubic, for reference)
    truth : the modal truth that made the data
    torsion_mode : 1-based number of the tank-loading symmetric wing torsion among the nominal modes
    frequencies : (truth_modes,) natural frequencies of the 348-DOF model [Hz]
    connections : the four attachments, ``(wing label, tank label)``
    labels : sensor DOF labels; coordinates : (sensors, 3) their node positions [m]
    excitation : label of the force DOF; levels : force amplitudes [N]
    band : frequency band [Hz] for the diagnosis: the sweep and 0.5 Hz either side
    locations : candidate locations from the sensor geometry (module docstring)
    reference : the nominal model with the truth's springs (polynomial, ``k3``, ``k5``) as a torchnnm
        model: what the diagnosis can reach at best, since it adds laws, not modes
    full_reference : the truth's ``truth_modes`` modes at as many DOFs (the attachments' among them)
        with its springs, as a torchnnm model
    Both are for NNM backbones only: the data do not come from them.
    """

    folder: Path
    model_path: Path
    campaign_path: Path
    aircraft_path: Path
    truth: ModalTruth
    torsion_mode: int
    frequencies: np.ndarray
    connections: tuple[tuple[str, str], ...]
    labels: tuple[str, ...]
    coordinates: np.ndarray
    excitation: str
    levels: tuple[float, ...]
    band: tuple[float, float]
    locations: tuple
    reference: StructuralModel
    full_reference: StructuralModel


def _reduced_aircraft(folder: Path, config: AircraftCaseConfig) -> tuple[Path, AircraftFeModel, CraigBamptonResult]:
    fe_model = build_aircraft(config.airframe)
    boundary = [6 * node + c for node in fe_model.connection_nodes for c in range(6)]
    cache = folder / "cache"
    reduction = craig_bampton(fe_model.stiffness, fe_model.mass, boundary, n_modes=config.cb_modes, cache_dir=cache)
    accuracy = check_accuracy(reduction, fe_model.stiffness, fe_model.mass, cache_dir=cache)
    return write_model_files(folder / "aircraft", fe_model, reduction, accuracy, k3=config.k3), fe_model, reduction


def _tank_torsion_mode(modes_csv: Path, couplings: np.ndarray, n_modes: int) -> int:
    """1-based number of the symmetric wing torsion with the tip tanks that deforms the attachments most
    (the first of them, 24.6 Hz on the small mesh, hardly does)."""
    with modes_csv.open() as handle:
        torsion = [int(row["mode"]) for row in csv.DictReader(handle)
                   if row["description"].startswith(TANK_TORSION) and int(row["mode"]) <= n_modes]
    if not torsion:
        raise ValueError(f"{modes_csv}: no symmetric wing torsion mode among the lowest {n_modes}")
    return max(torsion, key=lambda mode: float(np.sum(couplings[:, mode - 1] ** 2)))


def _write_nominal(path: Path, shapes: np.ndarray, omega: np.ndarray, labels: list[str], zeta: float) -> Path:
    """The nominal modal model as matrices at the sensors: ``M = P^-T P^-1``, ``K = P^-T W^2 P^-1``."""
    inverse = np.linalg.inv(shapes)
    mass = inverse.T @ inverse
    stiffness = inverse.T @ (omega[:, None] ** 2 * inverse)
    np.savez(path.parent / "M.npz", mass=0.5 * (mass + mass.T))
    np.savez(path.parent / "K.npz", stiffness=0.5 * (stiffness + stiffness.T))
    dofs = ", ".join(f'"{label}"' for label in labels)
    path.write_text("# Linear modal model of the aircraft (benchmarks/aircraft_hidden_effect.py)\n"
                    f'[model]\nname = "aircraft-modal"\nmass = "M.npz"\nstiffness = "K.npz"\ndofs = [{dofs}]\n\n'
                    f"[damping]\nmodal = {zeta!r}\n")
    return path


def build_case(folder: str | Path, config: AircraftCaseConfig = AircraftCaseConfig()) -> AircraftCase:
    """Build the aircraft, the nominal model, the truth and the campaign in ``folder``; return the case."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    aircraft_path, fe_model, reduction = _reduced_aircraft(folder, config)
    matrices = np.load(aircraft_path.parent / "M.npz"), np.load(aircraft_path.parent / "K.npz")
    mass, stiffness = matrices[0]["mass"], matrices[1]["stiffness"]
    eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass, subset_by_index=[0, config.truth_modes - 1])
    omega = np.sqrt(eigenvalues)
    attachments = [(6 * a.wing_node + 2, 6 * a.tank_node + 2) for a in fe_model.attachments]
    connections = tuple((fe_model.dof_label(w), fe_model.dof_label(t)) for w, t in attachments)
    full_shapes = reduction.expand(shapes)
    couplings = np.stack([full_shapes[w] - full_shapes[t] for w, t in attachments])
    torsion = _tank_torsion_mode(aircraft_path.parent / "modes.csv", couplings, config.n_modes)

    required = [dof for pair in attachments for dof in pair]
    translations = [dof for dof in range(fe_model.n_dofs) if dof % 6 < 3]
    sensors = well_conditioned_dofs(full_shapes[:, : config.n_modes], config.n_modes, required=required,
                                    candidates=translations)
    labels = [fe_model.dof_label(dof) for dof in sensors]
    coordinates = fe_model.coords[[dof // 6 for dof in sensors]]
    excitation = labels.index(connections[0][1])
    model_path = _write_nominal(folder / "nominal.toml", full_shapes[sensors, : config.n_modes],
                                omega[: config.n_modes], labels, config.damping_ratio)

    f_torsion = omega[torsion - 1] / (2 * np.pi)
    f0, f1 = config.sweep_band[0] * f_torsion, config.sweep_band[1] * f_torsion
    if not f1 < 0.5 * config.sample_rate:
        raise ValueError(f"the sweep ends at {f1:.1f} Hz, above half the sample_rate {config.sample_rate} Hz")
    unit = he.SweptSine(1.0, f0, f1, duration=(f1 - f0) / config.sweep_rate, tail=config.tail)
    times = np.arange(int(round(unit.length * config.sample_rate))) / config.sample_rate
    nominal = ModalTruth(omega[: config.n_modes], config.damping_ratio, full_shapes[sensors[excitation], : config.n_modes],
                         couplings[:, : config.n_modes], full_shapes[sensors, : config.n_modes], None)
    deformation = float(np.abs(nominal.couplings @ nominal.linear_response(unit(times), config.sample_rate)).max())
    levels = tuple(config.peak_deformation / deformation * f for f in (0.2, 0.4, 0.6, 0.8, 1.0))

    truth = ModalTruth(omega, config.damping_ratio, full_shapes[sensors[excitation]], couplings, full_shapes[sensors],
                       he.CubicQuintic(config.k3, config.k5))
    rng = np.random.default_rng(config.seed)
    manifest = ["[campaign]", 'name = "aircraft-tank-attachments"']
    runs = []
    for k, (level, use) in enumerate(zip(levels, USES)):
        sweep = he.SweptSine(level, f0, f1, duration=unit.duration, tail=config.tail)
        scale = np.abs(truth.linear_response(sweep(times), config.sample_rate)).max(axis=1) + 1e-30
        q, a = truth.simulate(sweep, times, scale)
        rows = np.vstack([sweep(times)[None], truth.sensors @ a])
        noisy, _ = he.add_noise(rows, rng, "white", config.sample_rate, (f0, f1), force_row=0)
        file = f"sweep_L{k + 1}.uff"
        he.write_time_uff(folder / file, config.sample_rate, [labels[excitation]] + labels,
                          ["force"] + ["acceleration"] * len(labels), noisy, labels[excitation], f"aircraft L{k + 1}")
        manifest += ["", "[[run]]", f'file = "{file}"', 'kind = "swept_sine"', f'level = "{level:.6g} N"', f'use = "{use}"']
        runs.append({"file": file, "level_N": level, "use": use,
                     "max_attachment_deformation_m": float(np.abs(couplings @ q).max())})
    campaign_path = folder / "campaign.toml"
    campaign_path.write_text("\n".join(manifest) + "\n")
    locations = locations_from_geometry(labels, coordinates, config.candidate_radius)
    truth_dofs = well_conditioned_dofs(full_shapes, config.truth_modes, required=required, candidates=translations)
    (folder / "truth.json").write_text(json.dumps({
        "PRIVATE": "never give this file to the tool under test", "generator": "benchmarks/aircraft_hidden_effect.py",
        "effect": "cubic_stiffness", "law": "k3 d^3 + k5 d^5", "k3": config.k3, "k5": config.k5,
        "connections": connections, "truth_modes": config.truth_modes, "torsion_mode": torsion,
        "frequencies_hz": (omega / (2 * np.pi)).tolist(), "runs": runs,
        "config": {key: value for key, value in asdict(config).items() if key != "airframe"}}, indent=1))
    return AircraftCase(folder, model_path, campaign_path, aircraft_path, truth, torsion, omega / (2 * np.pi),
                        connections, tuple(labels), coordinates, labels[excitation], levels,
                        (f0 - 0.5, f1 + 0.5), locations,
                        _with_springs(full_shapes[sensors, : config.n_modes], omega[: config.n_modes], labels,
                                      connections, config),
                        _with_springs(full_shapes[truth_dofs], omega, [fe_model.dof_label(dof) for dof in truth_dofs],
                                      connections, config))


def _with_springs(shapes: np.ndarray, omega: np.ndarray, labels: list[str],
                  connections: tuple[tuple[str, str], ...], config: AircraftCaseConfig) -> StructuralModel:
    """The modal model of ``shapes`` (m, m) at ``labels`` with the truth's law in each attachment."""
    springs = [PolynomialSpring(len(labels), [labels.index(w), labels.index(t)], [3, 5], [config.k3, config.k5])
               for w, t in connections]
    return modal_model(omega / (2 * np.pi), 0.0, shapes, labels, springs, name="aircraft-truth-law")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Write the aircraft hidden-effect case (module docstring).")
    parser.add_argument("--out", required=True, type=Path, help="folder for the case (created)")
    args = parser.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        parser.error(f"--out {args.out} is not empty: choose a new folder (nothing is overwritten)")
    case = build_case(args.out)
    print(f"{case.campaign_path}: wing torsion = mode {case.torsion_mode} ({case.frequencies[case.torsion_mode - 1]:.3f} "
          f"Hz), levels {', '.join(f'{level:.1f}' for level in case.levels)} N, {len(case.locations)} candidate locations")


if __name__ == "__main__":
    main()

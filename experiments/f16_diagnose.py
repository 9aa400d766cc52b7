"""The diagnose workflow on the F-16 ground vibration test (Noel & Schoukens 2017), real data.

1. Campaign: the seven sine sweeps, each band-limited to 5-11 Hz on the whole record, cut to the
   part of the sweep between 9.3 and 6.1 Hz and resampled to 50 Hz; levels 1, 3, 5, 7 estimation,
   2, 4, 6 validation (the benchmark's split).
2. Linear model from level 1 (4.8 N sweep), at the three accelerometers 1:3, 2:3, 3:3 and one modal
   pseudo-DOF ``100:3``:
   - four modes: the 5.2 Hz wing bending below the window, 6.65 Hz, the 7.3 Hz wing torsion and
     9.2 Hz, from single-mode fits of the H1 FRFs; real residues at the three accelerometers by
     linear least squares over 4.6-10.2 Hz; mass-normalised shapes from the driving point 1:3.
     Three sensors carry four modes, so a fourth, unmeasured row completes the shape matrix (a
     vector orthogonal to the measured rows: it changes nothing at the sensors);
   - refined by output error on the level-1 window (frequencies, damping ratios and measured shape
     rows; ``scipy.optimize.least_squares``), each record's initial state fitted
     (``initial_state="fitted"``: four near-band modes, three sensors). The bending mode moves to
     about 4 Hz: inside the window it is the residual flexibility of the modes below;
   - written as a physical model: ``M = Phi^-T Phi^-1``, ``K = Phi^-T W^2 Phi^-1``, modal damping.
3. ``diagnose`` on FRFs (the route of the result): H1 FRFs of each whole sweep (16384-sample Hann
   segments, 6-9.8 Hz, 156 lines) as ``kind = "frf"`` runs at the sweep's force amplitude, fitted by
   first-harmonic balance. The slow sweep (0.05 Hz/s) is quasi-stationary at the nonlinear levels
   (damping 1-2.4 %: the response settles within 0.05-0.1 Hz of sweep), and the force there stays
   within 10 % of its amplitude (it drops to half at level 1's resonance, where the model is linear).
   Candidate connections: between the three sensors and from each to ground (not the pseudo-DOF).
4. ``diagnose`` on the time-history windows (the second route, reported next to the first), 2 s of
   each window left out, the initial state fitted: a resonance passage that moves by several
   seconds of sweep makes this output error non-convex.
5. The benchmark's figure of merit (its Eq. 1), ``e_RMS = sqrt(mean_t (y_mod - y)^2)`` [m/s^2] of
   simulated against measured accelerations, per validation window, for the linear model and each
   route's updated model (simulation from the validation force; the initial state's free response,
   8 coefficients per record, is fitted to the record), and the time-history gaps of all windows.

Usage: ``python experiments/f16_diagnose.py --out DIR [--data FOLDER]``; writes DIR/report.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import scipy.optimize
import scipy.signal
import torch

from torchnnm.diagnose import DiagnoseConfig, diagnose
from torchnnm.diagnose.measurements import MeasuredRun, band_limit, prepare_runs
from torchnnm.diagnose.simulate import SimulationConfig, Simulator, gap, run_gaps, weighted_residuals
from torchnnm.diagnose.update import _table
from torchnnm.gvt.frf import fit_mode, h1_frf
from torchnnm.gvt.records import TimeHistory
from torchnnm.io.campaign import Campaign, Run, read_campaign, write_campaign
from torchnnm.io.f16 import CHANNELS, SINE_SWEEP_AMPLITUDE, F16DataError, data_folder, find_file, list_files, read_f16
from torchnnm.io.model_file import load_model
from torchnnm.model import StructuralModel

MODE_BANDS = ((4.9, 5.5), (6.3, 6.95), (6.95, 7.7), (8.8, 9.6))  # Hz
RESIDUE_BAND = (4.6, 10.2)
WINDOW_HZ = (9.3, 6.1)  # instantaneous sweep frequency at the start and end of the window
SWEEP_HZ = (15.0, 2.0)  # the benchmark's sweep, linear in time over the record
PRE_BAND = (5.0, 11.0)
FS_OUT = 50.0
BAND = (6.0, 9.8)
TRANSIENT = 2.0  # s
SENSORS = ["1:3", "2:3", "3:3"]
DOFS = SENSORS + ["100:3"]  # the last: modal pseudo-DOF completing the shape matrix
LOCATIONS = (("1:3", "2:3"), ("1:3", "3:3"), ("2:3", "3:3"), ("1:3",), ("2:3",), ("3:3",))
SIMULATION = SimulationConfig(BAND, transient=TRANSIENT, initial_state="fitted")
FRF_SEGMENT = 16384  # samples (41 s at 400 Hz; 0.024 Hz lines)
ESTIMATION_LEVELS = (1, 3, 5, 7)  # the benchmark's split


def frf_modes(folder: Path | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies [Hz] (4,), damping ratios (4,) and measured shape rows (3, 4) from level 1's H1 FRFs."""
    record = read_f16(find_file("swept_sine", 1, folder).path)
    frfs = h1_frf(record, segment_length=16384, band=(4.0, 10.5))
    estimates = [fit_mode(frfs[1], band) for band in MODE_BANDS]  # at 2:3, where torsion dominates
    omega = np.array([2 * np.pi * e.frequency for e in estimates])
    zeta = np.array([e.damping_ratio for e in estimates])
    f = frfs[0].frequency
    keep = (f >= RESIDUE_BAND[0]) & (f <= RESIDUE_BAND[1])
    w = 2 * np.pi * f[keep]
    basis = 1.0 / (omega[None, :] ** 2 - w[:, None] ** 2 + 2j * zeta * omega * w[:, None])
    design = np.hstack([basis, np.ones((w.size, 1)), 1j * np.ones((w.size, 1))])
    stacked = np.vstack([design.real, design.imag])
    residues = np.zeros((len(SENSORS), len(MODE_BANDS)))
    for i, frf in enumerate(frfs):
        receptance = frf.values[keep] / -(w**2)
        solution, *_ = np.linalg.lstsq(stacked, np.concatenate([receptance.real, receptance.imag]), rcond=None)
        residues[i] = solution[: len(MODE_BANDS)]
    if np.any(residues[0] <= 0):
        raise RuntimeError(f"driving-point residues must be positive, got {residues[0]}")
    return omega / (2 * np.pi), zeta, residues / np.sqrt(residues[0])  # phi_ir = A_ir / sqrt(A_er)


class ModalParameters:
    """Frequencies, damping ratios and measured shape rows as one vector; the unmeasured row is fixed."""

    def __init__(self, freq_hz: np.ndarray, zeta: np.ndarray, measured_shapes: np.ndarray) -> None:
        self.n = freq_hz.size
        self.unmeasured = np.linalg.svd(measured_shapes)[2][-1] * np.abs(measured_shapes).max()
        self.initial = np.concatenate([freq_hz, zeta, measured_shapes.ravel()])

    def unpack(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n
        return p[:n], p[n:2 * n], np.vstack([p[2 * n:].reshape(len(SENSORS), n), self.unmeasured])

    def model(self, p: np.ndarray) -> StructuralModel:
        freq, zeta, shapes = self.unpack(p)
        omega, inverse = 2 * np.pi * freq, np.linalg.inv(shapes)
        matrices = [inverse.T @ inverse, inverse.T @ np.diag(omega**2) @ inverse,
                    inverse.T @ np.diag(2 * zeta * omega) @ inverse]
        mass, stiffness, damping = (torch.as_tensor(0.5 * (a + a.T)) for a in matrices)
        return StructuralModel(mass, stiffness, [], dof_labels=DOFS, name="f16-linear", damping=damping)


def level_1_runs(manifest: Path, model: StructuralModel) -> list[MeasuredRun]:
    runs, _, _ = prepare_runs(model, read_campaign(manifest, dof_labels=DOFS), BAND)
    return [r for r in runs if r.level == "4.8 N"]


def linear_model(folder: Path | None, manifest: Path, path: Path) -> dict:
    """Identify the 4-mode model from level 1 (module docstring) and write it to ``path``."""
    freq, zeta, shapes = frf_modes(folder)
    parameters = ModalParameters(freq, zeta, shapes)
    runs = level_1_runs(manifest, parameters.model(parameters.initial))

    def residual(p: np.ndarray) -> np.ndarray:
        model = parameters.model(p)
        return weighted_residuals(Simulator(model, runs, SIMULATION, fallback=False)(), runs, SIMULATION).numpy()

    gap_frf = gap(Simulator(parameters.model(parameters.initial), runs, SIMULATION, fallback=False)(), runs,
                  SIMULATION)
    solution = scipy.optimize.least_squares(residual, parameters.initial, x_scale=np.abs(parameters.initial) + 1e-3,
                                            diff_step=1e-6, max_nfev=200)
    freq, zeta, shapes = parameters.unpack(solution.x)
    order = np.argsort(freq)
    model = parameters.model(solution.x)
    gap_level_1 = gap(Simulator(model, runs, SIMULATION, fallback=False)(), runs, SIMULATION)
    lines = ["# Linear 4-mode model of the F-16 at the interface sensors and one modal pseudo-DOF (100:3),",
             "# identified on level 1 (4.8 N sweep): experiments/f16_diagnose.py"]
    lines += _table("[model]", {"name": "f16-linear", "mass": model.mass.detach().numpy().tolist(),
                                "stiffness": model.stiffness.detach().numpy().tolist(), "dofs": DOFS})
    lines += [""] + _table("[damping]", {"modal": zeta[order].tolist()})
    path.write_text("\n".join(lines) + "\n")
    return {"frequency_hz": freq[order].tolist(), "damping_ratio": zeta[order].tolist(),
            "shapes": shapes[:, order].tolist(), "gap_level_1_frf_fit": gap_frf, "gap_level_1": gap_level_1,
            "output_error_evaluations": int(solution.nfev)}


def campaign(folder: Path | None, manifest: Path) -> None:
    """Band-limited, windowed, resampled sweeps as a campaign (UFF 58b next to ``manifest``)."""
    runs = []
    for file in list_files(folder):
        if file.kind != "swept_sine":
            continue
        record = read_f16(file.path)
        n = record.data.shape[1]
        duration = n / record.sample_rate
        rate = (SWEEP_HZ[0] - SWEEP_HZ[1]) / duration
        start, stop = ((SWEEP_HZ[0] - f) / rate * record.sample_rate for f in WINDOW_HZ)
        filtered = band_limit(record.data, record.sample_rate, PRE_BAND)[:, int(start):int(stop)]
        samples = int(round(filtered.shape[1] * FS_OUT / record.sample_rate))
        data = scipy.signal.resample(filtered, samples, axis=1)
        use = "estimation" if file.level_number in ESTIMATION_LEVELS else "validation"
        runs.append(Run(f"sweep_level{file.level_number}.uff", "swept_sine", file.level,
                        TimeHistory(FS_OUT, CHANNELS, data), use=use))
    write_campaign(manifest, Campaign("f16-gvt-2014-sweeps-6-9Hz", tuple(runs)))


def frf_campaign(folder: Path | None, manifest: Path) -> None:
    """H1 FRFs of each whole sweep in ``BAND`` as ``frf`` runs at the sweep's force amplitude."""
    runs = []
    for file in list_files(folder):
        if file.kind != "swept_sine":
            continue
        frfs = h1_frf(read_f16(file.path), segment_length=FRF_SEGMENT, band=BAND)
        use = "estimation" if file.level_number in ESTIMATION_LEVELS else "validation"
        runs.append(Run(f"frf_level{file.level_number}.uff", "frf", file.level, tuple(frfs),
                        force_amplitude=SINE_SWEEP_AMPLITUDE[file.level_number], use=use))
    write_campaign(manifest, Campaign("f16-gvt-2014-sweep-frfs-6-9.8Hz", tuple(runs)))


def window_gaps(model_path: Path, manifest: Path) -> dict[str, float]:
    """Time-history gap of every window on the model of ``model_path``."""
    model = load_model(model_path)
    runs, _, _ = prepare_runs(model, read_campaign(manifest, dof_labels=model.dof_labels), BAND)
    return {r.level: g for r, g in zip(runs, run_gaps(Simulator(model, runs, SIMULATION)(), runs, SIMULATION))}


def e_rms(model_path: Path, manifest: Path, config: SimulationConfig) -> dict[str, float]:
    """Benchmark Eq. 1 over the three accelerations of each validation run [m/s^2]."""
    model = load_model(model_path)
    runs, _, _ = prepare_runs(model, read_campaign(manifest, dof_labels=model.dof_labels), config.band)
    runs = [r for r in runs if r.use == "validation"]
    simulated = Simulator(model, runs, config)()
    start = int(round(config.transient * runs[0].sample_rate))
    return {r.level: float(np.sqrt(np.mean((s.numpy()[:, start:] - r.response[:, start:]) ** 2)))
            for r, s in zip(runs, simulated)}


def _summary(report: dict) -> dict:
    return {key: report[key] for key in ("effect", "decision", "gap_before", "gap_after", "validation", "estimation")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--data", type=Path, default=None, help="F-16 data folder (default: the shipped one)")
    args = parser.parse_args()
    if args.out.exists() and (not args.out.is_dir() or any(args.out.iterdir())):
        parser.error(f"--out {args.out}: exists and is not an empty folder; the experiment writes its campaigns, "
                     "models and reports there and replaces nothing: choose another --out")
    try:
        data_folder(args.data)
    except F16DataError as error:
        parser.error(f"--data: {error}")
    run(args)


def run(args: argparse.Namespace) -> None:
    """The experiment on ``args.data`` into the empty or new folder ``args.out``."""
    torch.set_num_threads(1)
    began = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    windows = args.out / "campaign" / "campaign.toml"
    campaign(args.data, windows)
    linear_path = args.out / "f16_linear.toml"
    modes = linear_model(args.data, windows, linear_path)
    print(f"linear model from level 1: gap {modes['gap_level_1_frf_fit']:.3f} (FRF fit) -> {modes['gap_level_1']:.3f} "
          f"(output error), modes {np.round(modes['frequency_hz'], 3).tolist()} Hz", flush=True)
    frfs = args.out / "frf_campaign" / "campaign.toml"
    frf_campaign(args.data, frfs)
    report = diagnose(linear_path, frfs, args.out, DiagnoseConfig(band=BAND, locations=LOCATIONS, max_iterations=4))
    time_route = diagnose(linear_path, windows, args.out / "time_route",
                          DiagnoseConfig(band=BAND, transient=TRANSIENT, initial_state=SIMULATION.initial_state,
                                         locations=LOCATIONS, max_iterations=4))
    updated = {"frf_route": args.out / "model_updated.toml", "time_route": args.out / "time_route" / "model_updated.toml"}
    report["f16"] = {
        "linear_model": modes,
        "time_route": _summary(time_route),
        "e_rms_validation_m_s2": {"linear": e_rms(linear_path, windows, SIMULATION),
                                  **{k: e_rms(v, windows, SIMULATION) for k, v in updated.items()},
                                  "mode": "simulation from the validation force, initial-state free response fitted, "
                                          "band 6-9.8 Hz, window 9.3-6.1 Hz"},
        "window_gaps": {"linear": window_gaps(linear_path, windows),
                        **{k: window_gaps(v, windows) for k, v in updated.items()}},
        "interface_named": sorted(report["effect"]["dofs"]) == ["2:3", "3:3"],
        "published": "clearance and friction at the right-wing-to-payload interface (sensors 2-3)",
        "seconds": time.perf_counter() - began,
    }
    (args.out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    print(json.dumps({"frf_route": _summary(report), **{k: report["f16"][k] for k in
                      ("time_route", "e_rms_validation_m_s2", "window_gaps", "seconds")}}, indent=1, default=float))


if __name__ == "__main__":
    main()

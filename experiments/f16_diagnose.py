"""The diagnose workflow on the F-16 ground vibration test (Noel & Schoukens 2017), real data.

1. Linear model from level 1 (4.8 N sweep): three modes in 6-10 Hz (6.6, 7.3 wing torsion, 9.2 Hz)
   from single-mode fits of the H1 FRFs, real residues at the three accelerometers by linear
   least squares, mass-normalised shapes from the driving point 1:3, written as a physical model
   at the DOFs 1:3, 2:3, 3:3 (``M = Phi^-T Phi^-1``, ``K = Phi^-T W^2 Phi^-1``, modal damping).
2. Campaign: the seven sine sweeps, each band-limited to 5-11 Hz on the whole record, cut to the
   part of the sweep between 9.3 and 6.1 Hz and resampled to 50 Hz; levels 1, 3, 5, 7 estimation,
   2, 4, 6 validation (the benchmark's split).
3. ``diagnose`` in the band 6-9.8 Hz, 5 s of each window left out (initial-state transient).
4. The benchmark's figure of merit (its Eq. 1), ``e_RMS = sqrt(mean_t (y_mod - y)^2)`` [m/s^2] of
   simulated against measured accelerations, per validation run, for the linear and updated model.

Usage: ``python experiments/f16_diagnose.py --out DIR [--data FOLDER]``; writes DIR/report.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import scipy.signal
import torch

from torchnnm.diagnose import DiagnoseConfig, diagnose
from torchnnm.diagnose.measurements import band_limit, prepare_runs
from torchnnm.diagnose.simulate import SimulationConfig, simulate_runs
from torchnnm.diagnose.update import _table
from torchnnm.gvt.frf import fit_mode, h1_frf
from torchnnm.gvt.records import TimeHistory
from torchnnm.io.campaign import Campaign, Run, read_campaign, write_campaign
from torchnnm.io.f16 import CHANNELS, find_file, list_files, read_f16
from torchnnm.io.model_file import load_model

MODE_BANDS = ((6.3, 6.95), (6.95, 7.7), (8.8, 9.6))  # Hz
FIT_BAND = (6.2, 9.8)
WINDOW_HZ = (9.3, 6.1)  # instantaneous sweep frequency at the start and end of the window
SWEEP_HZ = (15.0, 2.0)  # the benchmark's sweep, linear in time over the record
PRE_BAND = (5.0, 11.0)
FS_OUT = 50.0
DOFS = ["1:3", "2:3", "3:3"]


def linear_model(folder: Path | None, path: Path) -> dict:
    """Identify the 3-mode model from level 1 and write it to ``path``; returns the modal data."""
    record = read_f16(find_file("swept_sine", 1, folder).path)
    frfs = h1_frf(record, segment_length=16384, band=(5.5, 10.5))
    estimates = [fit_mode(frfs[1], band) for band in MODE_BANDS]  # at 2:3, where torsion dominates
    omega = np.array([2 * np.pi * e.frequency for e in estimates])
    zeta = np.array([e.damping_ratio for e in estimates])
    f = frfs[0].frequency
    keep = (f >= FIT_BAND[0]) & (f <= FIT_BAND[1])
    w = 2 * np.pi * f[keep]
    basis = 1.0 / (omega[None, :] ** 2 - w[:, None] ** 2 + 2j * zeta * omega * w[:, None])
    residues = np.zeros((3, 3))
    for i, frf in enumerate(frfs):
        receptance = frf.values[keep] / -(w**2)
        design = np.hstack([basis, np.ones((w.size, 1)), 1j * np.ones((w.size, 1))])
        stacked = np.vstack([design.real, design.imag])
        target = np.concatenate([receptance.real, receptance.imag])
        solution, *_ = np.linalg.lstsq(stacked, target, rcond=None)
        residues[i] = solution[:3]
    if np.any(residues[0] <= 0):
        raise RuntimeError(f"driving-point residues must be positive, got {residues[0]}")
    shapes = residues / np.sqrt(residues[0])  # phi_ir = A_ir / phi_er with phi_er = sqrt(A_er)
    inverse = np.linalg.inv(shapes)
    mass = inverse.T @ inverse
    stiffness = inverse.T @ np.diag(omega**2) @ inverse
    lines = ["# Linear 3-mode model of the F-16 at the interface sensors, from level 1 (4.8 N sweep)"]
    lines += _table("[model]", {"name": "f16-linear", "mass": (0.5 * (mass + mass.T)).tolist(),
                                "stiffness": (0.5 * (stiffness + stiffness.T)).tolist(), "dofs": DOFS})
    lines += [""] + _table("[damping]", {"modal": zeta.tolist()})
    path.write_text("\n".join(lines) + "\n")
    return {"frequency_hz": (omega / 2 / np.pi).tolist(), "damping_ratio": zeta.tolist(), "shapes": shapes.tolist()}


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
        use = "estimation" if file.level_number in (1, 3, 5, 7) else "validation"
        runs.append(Run(f"sweep_level{file.level_number}.uff", "swept_sine", file.level,
                        TimeHistory(FS_OUT, CHANNELS, data), use=use))
    write_campaign(manifest, Campaign("f16-gvt-2014-sweeps-6-9Hz", tuple(runs)))


def e_rms(model_path: Path, manifest: Path, config: SimulationConfig) -> dict[str, float]:
    """Benchmark Eq. 1 over the three accelerations of each validation run [m/s^2]."""
    model = load_model(model_path)
    runs, _, _ = prepare_runs(model, read_campaign(manifest, dof_labels=model.dof_labels), config.band)
    runs = [r for r in runs if r.use == "validation"]
    with torch.no_grad():
        simulated = simulate_runs(model, runs, config)
    start = int(round(config.transient * runs[0].sample_rate))
    return {r.level: float(np.sqrt(np.mean((s.numpy()[:, start:] - r.response[:, start:]) ** 2)))
            for r, s in zip(runs, simulated)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--data", type=Path, default=None, help="F-16 data folder (default: the shipped one)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    began = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    modes = linear_model(args.data, args.out / "f16_linear.toml")
    manifest = args.out / "campaign" / "campaign.toml"
    campaign(args.data, manifest)
    # The windows are cut from the middle of a sweep: simulated from their measured first state.
    config = DiagnoseConfig(band=(6.0, 9.8), transient=5.0, initial_state="measured", substeps=2, max_iterations=4)
    first = diagnose(args.out / "f16_linear.toml", manifest, args.out / "pass1", config)
    # "Clearance and friction": a second pass on the updated model looks for a further effect.
    report = diagnose(args.out / "pass1" / "model_updated.toml", manifest, args.out, config)
    report["effects"] = [first["effect"]] + ([report["effect"]] if report["effect"]["type"] != "none" else [])
    report["pass2"] = {key: report[key] for key in ("effect", "candidates", "discrepancies", "gap_before", "gap_after")}
    for key in ("effect", "candidates", "discrepancies", "gap_before"):
        report[key] = first[key]
    report["validation"] = {"gap_before": first["validation"]["gap_before"], "gap_after": report["validation"]["gap_after"],
                            "gap_after_pass1": first["validation"]["gap_after"]}
    sim = SimulationConfig(config.band, config.substeps, config.transient, config.initial_state)
    linear = e_rms(args.out / "f16_linear.toml", manifest, sim)
    updated = e_rms(args.out / "model_updated.toml", manifest, sim)
    report["f16"] = {
        "linear_model": modes,
        "e_rms_validation_m_s2": {"linear": linear, "updated": updated,
                                  "mode": "simulation (validation input only), band 6-9.8 Hz, window 9.3-6.1 Hz"},
        "interface_named": sorted(report["effect"]["dofs"]) == ["2:3", "3:3"],
        "published": "clearance and friction at the right-wing-to-payload interface (sensors 2-3)",
        "seconds": time.perf_counter() - began,
    }
    (args.out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    print(json.dumps({"effect": report["effect"], "gap_before": report["gap_before"], "gap_after": report["gap_after"],
                      "validation": report["validation"], "e_rms": report["f16"]["e_rms_validation_m_s2"],
                      "seconds": report["f16"]["seconds"]}, indent=1, default=float))


if __name__ == "__main__":
    main()

"""The seed's aircraft scenario: diagnose a linear aircraft model against a campaign simulated from the
aircraft with its four softening tank connections, and compare wing-torsion backbones.

Builds the small airframe (3,180 DOFs), its 348-DOF Craig-Bampton model with the four cubic tank
springs (k3 = -1e13 N/m^3) and the 30-mode modal models of it (truth with the springs, nominal
without; see torchnnm/diagnose/aircraft_case.py for why this truncation), simulates a five-level
swept-sine campaign from the truth, runs ``diagnose`` on the nominal model and draws the NNM backbone
of the tank-loading symmetric wing-torsion mode of the truth, the updated and the nominal model
and of the 348-DOF aircraft itself (what the truncation leaves out) against the measured points. Writes ``DIR/case/`` (model files, campaign), ``DIR/diagnosis/``
(report.md/json, model_updated.toml, figures), ``DIR/torsion_backbone.png`` and
``DIR/aircraft_diagnose.json`` (the numbers of the note).

Usage: ``python experiments/aircraft_diagnose.py --out DIR [--rate 0.5]``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchnnm.diagnose import DiagnoseConfig, diagnose  # noqa: E402
from torchnnm.diagnose.aircraft_case import AircraftCaseConfig, draw_aircraft_case  # noqa: E402
from torchnnm.diagnose.backbone import BackboneConfig, BackboneCurve, backbone_curve  # noqa: E402
from torchnnm.diagnose.candidates import Location  # noqa: E402
from torchnnm.io.model_file import load_model  # noqa: E402


def shift_error(truth: BackboneCurve, model: BackboneCurve, f0: float) -> float:
    """Largest ``|shift_model - shift_truth| / max |shift_truth|`` at the truth's points, the model's
    curve interpolated in amplitude squared."""
    inside = truth.amplitude <= model.amplitude[-1]
    at = np.interp(truth.amplitude[inside] ** 2, model.amplitude**2, model.freq_hz)
    return float(np.abs(at - truth.freq_hz[inside]).max() / np.abs(truth.freq_hz[inside] - f0).max())


def plot(path: Path, curves: dict[str, BackboneCurve], measured: list[dict], title: str, xlabel: str) -> None:
    figure, ax = plt.subplots(figsize=(6.5, 4.2))
    for (label, curve), style in zip(curves.items(), ("k-", "C1--", "C0:", "C2-.")):
        ax.plot(curve.amplitude * 1e3, curve.freq_hz, style, label=label)
    for use, marker in (("estimation", "ko"), ("validation", "ks")):
        points = [p for p in measured if p["use"] == use]
        if points:
            ax.plot([p["amplitude_m"] * 1e3 for p in points], [p["freq_hz"] for p in points], marker,
                    mfc="none" if use == "validation" else "k", label=f"measured ({use})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("frequency [Hz]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--rate", type=float, default=0.5,
                        help="sweep rate [Hz/s] (0.92-1.08 x the wing-torsion frequency)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    began = time.perf_counter()
    config = AircraftCaseConfig(sweep_band=(0.92, 1.08), sweep_rate=args.rate, tail=2.0)
    case = draw_aircraft_case(args.out / "case", config)
    built = time.perf_counter() - began
    f0 = float(case.truth.linear_modes().freq_hz[case.torsion_mode - 1])
    print(f"case in {built:.0f} s: wing torsion = mode {case.torsion_mode} ({f0:.4f} Hz), "
          f"levels {', '.join(f'{level:.0f}' for level in case.levels)} N at {case.excitation}; kept share of "
          f"the connection flexibility {', '.join(f'{s:.3f}' for s in case.residual_flexibility)}")
    report = diagnose(case.model_path, case.campaign_path, args.out / "diagnosis", DiagnoseConfig(
        band=case.band, locations=case.locations, backbone=BackboneConfig(mode=case.torsion_mode)))
    diagnosed = time.perf_counter() - began - built
    updated = load_model(args.out / "diagnosis" / "model_updated.toml")
    nominal = load_model(case.model_path)
    direction = Location(case.connections[0]).vector(updated)
    measured = report["backbone"].get("measured", [])
    amplitude = max([p["amplitude_m"] for p in measured] or [config.peak_deformation])
    curves = {name: backbone_curve(model, case.torsion_mode, direction, amplitude)
              for name, model in (("truth (4 hidden tank springs)", case.truth), ("updated model", updated),
                                  ("nominal model", nominal))}
    truth, model = curves["truth (4 hidden tank springs)"], curves["updated model"]
    # The 348-DOF Craig-Bampton aircraft itself: what the 30-mode truncation of the truth leaves out.
    aircraft = load_model(case.aircraft_path)
    full = backbone_curve(aircraft, case.torsion_mode, Location(case.connections[0]).vector(aircraft), amplitude)
    curves["348-DOF aircraft (4 tank springs)"] = full
    plot(args.out / "torsion_backbone.png", curves, measured,
         f"wing torsion (mode {case.torsion_mode}): NNM backbones",
         f"amplitude at {'-'.join(case.connections[0])} [mm]")
    summary = {
        "torsion_mode": case.torsion_mode, "torsion_hz": f0, "connections": [list(c) for c in case.connections],
        "sensors": list(nominal.dof_labels), "levels_n": list(case.levels), "excitation": case.excitation,
        "kept_connection_flexibility": list(case.residual_flexibility), "true_k3": config.k3,
        "effect": report["effect"], "decision": report["decision"],
        "gap": {"all": [report["gap_before"], report["gap_after"]],
                "validation": [report["validation"]["gap_before"], report["validation"]["gap_after"]]},
        "torsion_backbone": {
            "amplitude_max_m": amplitude,
            "truth_shift_rel": float(truth.freq_hz[-1] / f0 - 1), "truth_amplitude_m": float(truth.amplitude[-1]),
            "updated_shift_error_rel": shift_error(truth, model, f0),
            "truncation_shift_error_rel": shift_error(full, truth, f0),
            "updated_vs_348_dof_shift_error_rel": shift_error(full, model, f0),
            "full_shift_rel": float(full.freq_hz[-1] / f0 - 1), "full_seconds": full.seconds,
            **{name: curve.as_dict() for name, curve in curves.items()},
        },
        "seconds": {"case": built, "diagnose": diagnosed, "total": time.perf_counter() - began},
    }
    (args.out / "aircraft_diagnose.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    effect = report["effect"]
    print(f"named: {effect['type']} at {effect.get('connections', effect['dofs'])} {effect['parameters']} "
          f"+- {effect['uncertainty']} (truth k3 = {config.k3:g} at all four)")
    print(f"gap {report['gap_before']:.4f} -> {report['gap_after']:.4f}; validation "
          f"{report['validation']['gap_before']:.4f} -> {report['validation']['gap_after']:.4f}")
    print(f"wing-torsion backbone to {truth.amplitude[-1]:.3g} m: truth shift {truth.freq_hz[-1] / f0 - 1:+.4%}, "
          f"updated model's shift error {summary['torsion_backbone']['updated_shift_error_rel']:.2%} of it; "
          f"348-DOF aircraft shift {full.freq_hz[-1] / f0 - 1:+.4%}, 30-mode truth's error "
          f"{summary['torsion_backbone']['truncation_shift_error_rel']:.2%} of it ({full.seconds:.0f} s)")
    print(f"wrote {args.out / 'aircraft_diagnose.json'}, {args.out / 'torsion_backbone.png'}, "
          f"{args.out / 'diagnosis' / 'report.md'} ({time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()

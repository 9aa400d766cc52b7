"""The seed's aircraft scenario: diagnose a linear aircraft model against a campaign simulated from the
aircraft with its four softening tank attachments, and compare wing-torsion backbones.

The case is the independent one of ``benchmarks/aircraft_hidden_effect.py``: the small airframe
(3,180 DOFs), its 348-DOF Craig-Bampton model, a 30-mode linear modal model at 30 sensors as the
nominal model, and data integrated by DOP853 from the 40 lowest modes with a cubic-with-quintic law
in each attachment. Candidate locations come from the sensor geometry. Runs ``diagnose`` and draws
the NNM backbone of the tank-loading symmetric wing torsion of the updated model, the nominal model,
the nominal modes with the truth's law (what a diagnosis can reach: it adds laws, not modes) and the
40-mode truth, against the measured points. Writes ``DIR/case/`` (model files, campaign,
truth.json), ``DIR/diagnosis/`` (report.md/json, model_updated.toml, figures),
``DIR/torsion_backbone.png`` and ``DIR/aircraft_diagnose.json`` (the numbers of the note).

Usage: ``python experiments/aircraft_diagnose.py --out DIR [--rate 0.5]``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import aircraft_hidden_effect as ah  # noqa: E402

from torchnnm.diagnose import DiagnoseConfig, diagnose  # noqa: E402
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
    if args.out.exists() and any(args.out.iterdir()):
        parser.error(f"--out {args.out} is not empty: choose a new folder (nothing is overwritten)")
    torch.set_num_threads(1)
    began = time.perf_counter()
    config = ah.AircraftCaseConfig(sweep_band=(0.92, 1.08), sweep_rate=args.rate, tail=2.0)
    case = ah.build_case(args.out / "case", config)
    built = time.perf_counter() - began
    f0 = float(case.frequencies[case.torsion_mode - 1])
    print(f"case in {built:.0f} s: wing torsion = mode {case.torsion_mode} ({f0:.4f} Hz), levels "
          f"{', '.join(f'{level:.0f}' for level in case.levels)} N at {case.excitation}, "
          f"{len(case.locations)} candidate locations")
    report = diagnose(case.model_path, case.campaign_path, args.out / "diagnosis", DiagnoseConfig(
        band=case.band, locations=case.locations, backbone=BackboneConfig(mode=case.torsion_mode)))
    diagnosed = time.perf_counter() - began - built
    updated = load_model(args.out / "diagnosis" / "model_updated.toml")
    nominal = load_model(case.model_path)
    measured = report["backbone"].get("measured", [])
    amplitude = max([p["amplitude_m"] for p in measured] or [config.peak_deformation])
    models = {"truth law on the nominal modes": case.reference, "40-mode truth": case.full_reference,
              "updated model": updated, "nominal model": nominal}
    curves = {name: backbone_curve(model, case.torsion_mode, Location(case.connections[0]).vector(model), amplitude)
              for name, model in models.items()}
    reachable, full, model = curves["truth law on the nominal modes"], curves["40-mode truth"], curves["updated model"]
    plot(args.out / "torsion_backbone.png", curves, measured,
         f"wing torsion (mode {case.torsion_mode}): NNM backbones",
         f"amplitude at {'-'.join(case.connections[0])} [mm]")
    summary = {
        "torsion_mode": case.torsion_mode, "torsion_hz": f0, "connections": [list(c) for c in case.connections],
        "sensors": list(case.labels), "levels_n": list(case.levels), "excitation": case.excitation,
        "candidate_locations": len(case.locations), "true_k3": config.k3, "true_k5": config.k5,
        "effect": report["effect"], "decision": report["decision"],
        "gap": {"all": [report["gap_before"], report["gap_after"]],
                "validation": [report["validation"]["gap_before"], report["validation"]["gap_after"]]},
        "torsion_backbone": {
            "amplitude_max_m": amplitude,
            "updated_shift_error_rel": shift_error(reachable, model, f0),
            "truncation_shift_error_rel": shift_error(full, reachable, f0),
            "updated_vs_40_mode_truth_shift_error_rel": shift_error(full, model, f0),
            **{name: curve.as_dict() for name, curve in curves.items()},
        },
        "seconds": {"case": built, "diagnose": diagnosed, "total": time.perf_counter() - began},
    }
    (args.out / "aircraft_diagnose.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    effect = report["effect"]
    print(f"named: {effect['type']} at {effect.get('connections', effect['dofs'])} {effect['parameters']} "
          f"+- {effect['uncertainty']} (truth k3 = {config.k3:g}, k5 = {config.k5:g} at all four)")
    print(f"gap {report['gap_before']:.4f} -> {report['gap_after']:.4f}; validation "
          f"{report['validation']['gap_before']:.4f} -> {report['validation']['gap_after']:.4f}")
    tb = summary["torsion_backbone"]
    print(f"wing-torsion backbone to {amplitude:.3g} m: updated model's shift error "
          f"{tb['updated_shift_error_rel']:.2%} of the truth law's on the nominal modes; the 40-mode truth "
          f"differs from that by {tb['truncation_shift_error_rel']:.2%}, from the updated model by "
          f"{tb['updated_vs_40_mode_truth_shift_error_rel']:.2%}")
    print(f"wrote {args.out / 'aircraft_diagnose.json'}, {args.out / 'torsion_backbone.png'}, "
          f"{args.out / 'diagnosis' / 'report.md'} ({time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()

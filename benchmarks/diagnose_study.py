"""Many-seed hidden-effect study of ``torchnnm diagnose``: confusion matrix and rates.

For every hidden type of :data:`torchnnm.diagnose.synthetic.HIDDEN_TYPES` and ``--seeds`` seeds
(odd seeds with 2 % random spring errors in the nominal model), a case is drawn, diagnosed and
scored: type right, location right (connection, or mode for a damping error), relative error of
the fitted amplitude parameter, validation gap shrunk. A hidden ``none`` with linear errors has the
nominal model's own spring errors as its only discrepancy: naming ``none`` or a linear error type
(at any location, the errors are spread over every spring) is right there, a nonlinear type wrong.

Usage: ``python benchmarks/diagnose_study.py [--seeds 3] [--out DIR]`` (about a minute per case
on 2 loaded cores).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from torchnnm.diagnose import diagnose
from torchnnm.diagnose.synthetic import HIDDEN_TYPES, draw_case

TRUTH_KEY = {"cubic_stiffness": ("k3", "k3"), "quadratic_stiffness": ("coefficients", "k2"),
             "clearance": ("stiffness", "stiffness"), "friction": ("force", "force"),
             "nonlinear_damping": ("c", "c"), "linear_stiffness_error": ("k", "k"),
             "linear_damping_error": ("dzeta", "dzeta")}
LINEAR_ANSWERS = ("none", "linear_stiffness_error", "linear_damping_error")


def run_study(folder: Path, seeds_per_type: int = 3, types: tuple[str, ...] = HIDDEN_TYPES) -> dict:
    """Diagnose every (type, seed) case under ``folder``; returns the confusion matrix and rates."""
    confusion = {t: {} for t in types}
    cases = []
    for t_index, kind in enumerate(types):
        for s in range(seeds_per_type):
            seed = 100 * t_index + s
            began = time.perf_counter()
            case = draw_case(folder / f"{kind}_{seed}", seed, effect=kind, linear_error=0.02 if s % 2 else 0.0)
            report = diagnose(case.model_path, case.campaign_path, folder / f"{kind}_{seed}" / "out", progress=False)
            named = report["effect"]["type"]
            confusion[kind][named] = confusion[kind].get(named, 0) + 1
            linear_only = kind == "none" and s % 2 == 1
            type_ok = named in LINEAR_ANSWERS if linear_only else named == kind
            if linear_only:
                location_ok = type_ok
            elif kind == "linear_damping_error":
                location_ok = named == kind and report["effect"].get("mode") == case.truth.mode + 1
            else:
                location_ok = sorted(report["effect"]["dofs"]) == sorted(case.truth.dofs)
            error = None
            if named == kind and kind in TRUTH_KEY:
                spec_key, report_key = TRUTH_KEY[kind]
                truth = case.truth.parameters[spec_key]
                truth = truth[0] if isinstance(truth, list) else truth
                error = abs(report["effect"]["parameters"][report_key] / truth - 1.0)
            val = report["validation"]
            if kind != "none":
                shrink = val["gap_after"] < val["gap_before"]
            else:
                shrink = type_ok and val["gap_after"] <= val["gap_before"]
            cases.append({"type": kind, "seed": seed, "linear_error": bool(s % 2), "named": named,
                          "type_ok": bool(type_ok), "location_ok": bool(location_ok), "parameter_error": error,
                          "validation_before": val["gap_before"], "validation_after": val["gap_after"],
                          "validation_shrinks": bool(shrink), "seconds": time.perf_counter() - began})
            print(f"{kind:24s} seed {seed:4d} lin.err {bool(s % 2)!s:5s} -> {named:24s} loc {location_ok!s:5s} "
                  f"param err {error if error is None else round(error, 4)!s:8s} val gap {val['gap_before']:.3f} -> "
                  f"{val['gap_after']:.3f}  {cases[-1]['seconds']:.0f} s", flush=True)
    n = len(cases)
    errors = [c["parameter_error"] for c in cases if c["parameter_error"] is not None]
    return {
        "confusion": confusion,
        "counts": {t: seeds_per_type for t in types},
        "type_rate": sum(c["type_ok"] for c in cases) / n,
        "location_rate": sum(c["location_ok"] for c in cases) / n,
        "validation_shrink_rate": sum(c["validation_shrinks"] for c in cases) / n,
        "median_parameter_error": float(np.median(errors)) if errors else float("nan"),
        "cases": cases,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--types", nargs="*", default=list(HIDDEN_TYPES))
    args = parser.parse_args()
    torch.set_num_threads(1)
    folder = args.out or Path(tempfile.mkdtemp(prefix="diagnose_study_"))
    study = run_study(folder, args.seeds, tuple(args.types))
    names = list(args.types)
    print("\nconfusion matrix (rows: hidden, columns: named)")
    print(" " * 24 + "".join(f"{n[:10]:>11s}" for n in names))
    for t in names:
        print(f"{t:24s}" + "".join(f"{study['confusion'][t].get(n, 0):11d}" for n in names))
    for key in ("type_rate", "location_rate", "validation_shrink_rate", "median_parameter_error"):
        print(f"{key}: {study[key]:.3f}")
    (folder / "study.json").write_text(json.dumps(study, indent=2, default=float))
    print(f"details: {folder / 'study.json'}")


if __name__ == "__main__":
    main()

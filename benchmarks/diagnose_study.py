"""Score ``torchnnm diagnose`` on the independent hidden-effect test bed (``benchmarks/hidden_effects.py``).

Campaigns are generated (or reused from ``--cache``) by a simulator that shares no code with torchnnm.
Each one is copied without ``truth.json`` into a neutral work folder (``case_000``, ...), diagnosed,
and scored against its truth:

- type right: ``effect.type`` equals the truth's type;
- location right: ``set(effect.dofs) == set(truth.dofs)`` (for ``linear_damping_error``: the report's
  1-based ``effect.mode`` equals the truth's; not checked for ``none``);
- gap at least halved (hidden effects only): ``gap_after < 0.5 gap_before`` over all runs (the practice
  README's rule), and the same on the validation runs alone (an effect sized to show only at the top,
  estimation, level leaves nothing to halve there);
- ``none`` answered for a hidden effect (count) and on ``none`` cases (rate);
- 2-sigma coverage of the true parameters where the report's parameter means the same thing as the
  truth's (``truth.comparable``), when the type is right;
- median diagnose seconds.

``--practice DIR`` scores the seven practice campaigns the same way.

Usage::

    python benchmarks/diagnose_study.py [--cache runs/testbed] [--structures chain,grid,twin_tank] [--types ...]
        [--seeds 5 | --seeds 1,4,0,2,3] [--jobs 2] [--quick] [--practice DIR] [--summary FILE]
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import hidden_effects  # noqa: E402  (the generator: no torchnnm inside)

TYPES = hidden_effects.TYPES
COVERAGE_SIGMAS = 2.0


def copy_without_truth(source: Path, target: Path) -> None:
    """Copy a campaign folder as a user would hold it: every file but ``truth.json``."""
    shutil.rmtree(target, ignore_errors=True)
    target.mkdir(parents=True)
    for item in source.iterdir():
        if item.is_file() and item.name != "truth.json" and not item.name.startswith("selfcheck"):
            shutil.copy2(item, target / item.name)


def practice_comparable(truth: dict[str, Any]) -> dict[str, float]:
    """Report parameters of the practice set's truths that mean the same as the tool's."""
    p = truth.get("parameters", {})
    if truth["type"] == "cubic_stiffness" and "k3" in p and "k5" not in p:
        return {"k3": float(p["k3"])}
    if truth["type"] == "nonlinear_damping" and "c2" in p:
        return {"c": float(p["c2"])}
    if truth["type"] == "linear_stiffness_error" and "k_true" in p:
        return {"k": float(p["k_true"]) - float(p["k_nominal"])}
    return {}


def score_case(truth: dict[str, Any], report: dict[str, Any], comparable: dict[str, float]) -> dict[str, Any]:
    """One row of the study: the truth, the answer and each criterion (``None`` where not applicable)."""
    effect = report["effect"]
    kind, named = truth["type"], effect["type"]
    if kind == "none":
        location_ok = None
    elif kind == "linear_damping_error":
        location_ok = named == kind and effect.get("mode") == truth.get("mode")
    else:
        location_ok = set(effect.get("dofs", [])) == set(truth["dofs"])
    validation = report["validation"]
    halved = None if kind == "none" else bool(validation["gap_after"] <= 0.5 * validation["gap_before"])
    gap_halved = None if kind == "none" else bool(report["gap_after"] < 0.5 * report["gap_before"])
    coverage = {}
    if named == kind:
        for key, value in comparable.items():
            estimate, sigma = effect["parameters"].get(key), effect.get("uncertainty", {}).get(key)
            if estimate is not None and sigma is not None and sigma == sigma:
                coverage[key] = {"true": value, "estimate": estimate, "sigma": sigma,
                                 "covered": bool(abs(estimate - value) <= COVERAGE_SIGMAS * sigma)}
    return {"type": kind, "named": named, "type_ok": named == kind, "location_ok": location_ok,
            "truth_dofs": truth.get("dofs", []), "named_dofs": effect.get("dofs", []),
            "truth_mode": truth.get("mode"), "named_mode": effect.get("mode"),
            "validation_halved": halved, "gap_halved": gap_halved, "validation_before": validation["gap_before"],
            "validation_after": validation["gap_after"], "gap_before": report["gap_before"],
            "gap_after": report["gap_after"], "coverage": coverage, "seconds": report.get("seconds")}


def diagnose_folders(folders: list[Path], work: Path, comparable_of=None) -> list[dict[str, Any]]:  # noqa: ANN001
    """Diagnose each campaign folder (a copy without truth) in turn and score it."""
    from torchnnm.diagnose import diagnose

    rows = []
    for number, folder in enumerate(folders):
        truth = json.loads((folder / "truth.json").read_text())
        case = work / f"case_{number:03d}"
        copy_without_truth(folder, case)
        began = time.perf_counter()
        try:
            report = diagnose(case / "nominal.toml", case / "campaign.toml", case / "out", progress=False)
        except Exception as error:  # a crash is a result of the study, not the end of it
            rows.append({"case": folder.name, "type": truth["type"], "named": "error", "error": repr(error),
                         "type_ok": False, "location_ok": None if truth["type"] == "none" else False,
                         "validation_halved": None if truth["type"] == "none" else False,
                         "gap_halved": None if truth["type"] == "none" else False, "coverage": {},
                         "seconds": time.perf_counter() - began})
            print(f"{folder.name:42s} ERROR {error!r}", flush=True)
            continue
        comparable = comparable_of(truth) if comparable_of else truth.get("comparable", {})
        row = {"case": folder.name, "work": str(case), **score_case(truth, report, comparable)}
        if row["seconds"] is None:
            row["seconds"] = time.perf_counter() - began
        rows.append(row)
        where = row["named_dofs"] or (f"mode {row['named_mode']}" if row["named_mode"] else "-")
        print(f"{folder.name:42s} -> {row['named']:24s} {str(where):24s} type {row['type_ok']!s:5s} "
              f"loc {row['location_ok']!s:5s} val {row['validation_before']:.3f}->{row['validation_after']:.3f} "
              f"{row['seconds']:.0f} s", flush=True)
    return rows


def _rate(values: list[bool]) -> float | None:
    return sum(values) / len(values) if values else None


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Confusion matrix (rows truth, columns answer) and the rates of the module docstring."""
    answers = list(TYPES) + sorted({r["named"] for r in rows} - set(TYPES))
    confusion = {t: {a: 0 for a in answers} for t in TYPES}
    for r in rows:
        confusion.setdefault(r["type"], {a: 0 for a in answers})[r["named"]] += 1
    hidden = [r for r in rows if r["type"] != "none"]
    nones = [r for r in rows if r["type"] == "none"]
    covered = [c["covered"] for r in rows for c in r["coverage"].values()]
    seconds = [r["seconds"] for r in rows if r.get("seconds") is not None]
    return {
        "cases": len(rows), "answers": answers, "confusion": confusion,
        "type_rate": _rate([r["type_ok"] for r in rows]),
        "location_rate": _rate([r["location_ok"] for r in hidden if r["location_ok"] is not None]),
        "validation_halved_rate": _rate([r["validation_halved"] for r in hidden]),
        "gap_halved_rate": _rate([r["gap_halved"] for r in hidden]),
        "right_rate": _rate([r["type_ok"] and r["location_ok"] is not False and r.get("gap_halved") is not False
                             for r in rows]),
        "none_for_hidden_effect": sum(r["named"] == "none" for r in hidden),
        "hidden_effect_cases": len(hidden),
        "none_on_none_rate": _rate([r["named"] == "none" for r in nones]),
        "coverage_2sigma": _rate(covered), "coverage_count": len(covered),
        "median_seconds": statistics.median(seconds) if seconds else None,
        "rows": rows,
    }


def print_summary(title: str, summary: dict[str, Any]) -> None:
    answers = summary["answers"]
    print(f"\n== {title}: {summary['cases']} cases; confusion matrix (rows: truth, columns: answer)")
    print(" " * 24 + "".join(f"{a[:11]:>12s}" for a in answers))
    for t, row in summary["confusion"].items():
        if sum(row.values()):
            print(f"{t:24s}" + "".join(f"{row.get(a, 0):12d}" for a in answers))

    def fmt(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.3f}"

    print(f"type rate {fmt(summary['type_rate'])}; location rate {fmt(summary['location_rate'])}; "
          f"gap halved {fmt(summary['gap_halved_rate'])}, validation gap halved "
          f"{fmt(summary['validation_halved_rate'])} (hidden effects); right (type, location, gap halved: the "
          f"practice README's rule) {fmt(summary['right_rate'])}")
    print(f"'none' for a hidden effect: {summary['none_for_hidden_effect']} of {summary['hidden_effect_cases']}; "
          f"'none' on none cases: {fmt(summary['none_on_none_rate'])}")
    print(f"2-sigma coverage of comparable true parameters: {fmt(summary['coverage_2sigma'])} "
          f"({summary['coverage_count']} parameters); median diagnose time {fmt(summary['median_seconds'])} s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, default=Path("runs/testbed"))
    parser.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary folder)")
    parser.add_argument("--structures", default="chain,grid")
    parser.add_argument("--types", default=",".join(TYPES))
    parser.add_argument("--seeds", default="5",
                        help="a count (seeds 0..N-1, type by type) or a comma-separated list, run seed by seed "
                             "(e.g. 1,4,0,2,3: every type of seed 1 first)")
    parser.add_argument("--jobs", type=int, default=1, help="generation processes (diagnose runs serially)")
    parser.add_argument("--quick", action="store_true",
                        help="seed 0 of every type, on the chain (even type index) or the grid (odd)")
    parser.add_argument("--practice", type=Path, default=None, help="also score the practice campaigns of DIR")
    parser.add_argument("--summary", type=Path, default=None, help="JSON summary (default: CACHE/summary.json)")
    args = parser.parse_args(argv)
    import torch

    if args.practice is not None and not any((p / "truth.json").is_file() for p in
                                             (args.practice.iterdir() if args.practice.is_dir() else [])):
        parser.error(f"--practice {args.practice}: not a folder of practice campaigns (none of its folders holds a "
                     "truth.json); the practice set is ../shared/data/hidden_effect_practice")
    torch.set_num_threads(1)
    types = args.types.split(",")
    structures = args.structures.split(",")
    if args.quick:
        todo = [hidden_effects.draw_spec(structures[k % len(structures)], t, 0) for k, t in enumerate(types)]
    else:
        if "," in args.seeds:
            todo = [hidden_effects.draw_spec(structure, t, int(seed)) for seed in args.seeds.split(",") if seed.strip()
                    for structure in structures for t in types]
        else:
            todo = hidden_effects.specs(structures, types, int(args.seeds))
    began = time.perf_counter()
    args.cache.mkdir(parents=True, exist_ok=True)
    missing = [s for s in todo if not hidden_effects.is_complete(args.cache / s.folder_name)]
    not_generated: dict[str, str] = {}
    if missing:
        print(f"generating {len(missing)} campaigns into {args.cache} ...", flush=True)
        not_generated = hidden_effects.generate_campaigns(missing, args.cache, args.jobs)
        for name in not_generated:
            print(f"{name}: left out of the scores", flush=True)
    todo = [s for s in todo if s.folder_name not in not_generated]
    generation_seconds = time.perf_counter() - began
    work = args.work or Path(tempfile.mkdtemp(prefix="diagnose_study_"))
    results: dict[str, Any] = {"generation_seconds": generation_seconds, "work": str(work),
                               "not_generated": not_generated}
    rows = diagnose_folders([args.cache / s.folder_name for s in todo], work / "testbed")
    results["testbed"] = summarise(rows)
    print_summary("test bed", results["testbed"])
    if args.practice is not None:
        folders = sorted(p for p in args.practice.iterdir() if (p / "truth.json").is_file())
        rows = diagnose_folders(folders, work / "practice", comparable_of=practice_comparable)
        results["practice"] = summarise(rows)
        print_summary("practice", results["practice"])
    summary = args.summary or args.cache / "summary.json"
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(results, indent=1, default=float))
    print(f"\nsummary: {summary}")


if __name__ == "__main__":
    main()

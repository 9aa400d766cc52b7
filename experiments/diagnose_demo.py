"""The diagnose workflow end to end on the built-in example: a hidden effect found, named, fitted.

Writes a small example into ``--out``, generated on the fly: a 4-DOF chain whose truth carries one
hidden effect (``--effect``, default a clearance; connection and size drawn by ``--seed``), the
nominal ``model.toml`` and a five-level swept-sine campaign (UFF 58b); then runs the same code as
``torchnnm diagnose model.toml campaign.toml --out DIR/diagnosis`` and prints the truth next to
what was found (seed 2: a softening clearance to ground at 4:1).

Usage: ``python experiments/diagnose_demo.py --out DIR [--effect clearance] [--seed 2]``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from torchnnm.diagnose import diagnose
from torchnnm.diagnose.synthetic import HIDDEN_TYPES, draw_case


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--effect", default="clearance", choices=HIDDEN_TYPES)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--linear-error", type=float, default=0.0, help="relative spring errors of the nominal model")
    args = parser.parse_args()
    torch.set_num_threads(1)
    began = time.perf_counter()
    case = draw_case(args.out, args.seed, effect=args.effect, linear_error=args.linear_error)
    print(f"example written: {case.model_path}, {case.campaign_path}")
    report = diagnose(case.model_path, case.campaign_path, args.out / "diagnosis")
    print(f"hidden: {case.truth.type} at {list(case.truth.dofs)} {case.truth.parameters}")
    print(f"named:  {report['effect']['type']} at {report['effect']['dofs']} {report['effect']['parameters']} "
          f"+- {report['effect']['uncertainty']}")
    print(f"gap {report['gap_before']:.4f} -> {report['gap_after']:.4f}; validation "
          f"{report['validation']['gap_before']:.4f} -> {report['validation']['gap_after']:.4f}")
    print(f"report: {args.out / 'diagnosis' / 'report.md'}  ({time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()

"""``torchnnm diagnose MODEL.toml CAMPAIGN.toml --out DIR``: the command-line hook.

``torchnnm/cli.py`` wires it in with ``add_parser(subparsers)`` and dispatches to ``run(args)``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..cli_types import positive_int
from .choices import INITIAL_STATES, METHODS


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``diagnose`` sub-command on ``subparsers``."""
    parser = subparsers.add_parser(
        "diagnose",
        help="find where a campaign and a model disagree, name the missing effect, add it, show the gap",
        description="Find -> name -> add -> show. Writes DIR/report.md, DIR/report.json and DIR/model_updated.toml.",
    )
    parser.add_argument("model", help="model file (TOML)")
    parser.add_argument("campaign", help="campaign manifest (TOML) of UFF 58 runs")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--band", type=float, nargs=2, metavar=("F_LOW", "F_HIGH"),
                        help="analysis band [Hz] (default: the band every run's force excites)")
    parser.add_argument("--substeps", type=positive_int, default=2, help="RK4 steps per sample interval (default 2)")
    parser.add_argument("--transient", type=float, default=0.0,
                        help="seconds at the start of each run left out of the comparison (default 0)")
    parser.add_argument("--initial-state", choices=INITIAL_STATES, default="rest",
                        help="state each run is simulated from: 'rest' (records that start before the "
                             "excitation; default), 'measured' (the first reconstructed state, on the modes "
                             "near the band) or 'fitted' (the near-band modes' free response fitted to each "
                             "record)")
    parser.add_argument("--location", action="append", metavar="DOF[,DOF][;DOF[,DOF]...]",
                        help="candidate location, one DOF label (to ground) or two comma-separated; several "
                             "such connections separated by ';' are a group of identical joints sharing one "
                             "effect; repeatable (default: every connection of the stiffness matrix)")
    parser.add_argument("--min-improvement", type=float, default=0.0,
                        help="smallest reduction of the screening residual for a candidate to be fitted (default 0)")
    parser.add_argument("--linear-background", action="store_true",
                        help="screen nonlinear candidates also together with linear changes at every connection and "
                             "mode (nominal models with distributed linear errors)")
    parser.add_argument("--overwrite", action="store_true", help="replace a diagnosis already in --out")
    parser.add_argument("--screening", choices=METHODS + ("auto",), default="auto",
                        help="residual the candidate effects are ranked on: 'output' (the response residual), "
                             "'equation' (the equation error of the measured states) or 'auto' (default: "
                             "equation unless cond(M) > 1e6)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.set_defaults(handler=run)
    return parser


def parse_location(text: str) -> tuple:
    """``"a,b"`` -> ``("a", "b")``; ``"a,b;c,d"`` (a group) -> ``(("a", "b"), ("c", "d"))``."""
    members = [tuple(part.strip() for part in member.split(",")) for member in text.split(";")]
    return members[0] if len(members) == 1 else tuple(members)


def run(args: argparse.Namespace) -> int:
    """Run the diagnosis for parsed ``args``; returns the exit status (2 for invalid input)."""
    from .workflow import DiagnoseConfig, diagnose  # torch: only once the command runs

    locations = tuple(parse_location(item) for item in args.location) if args.location else None
    if args.band is not None and not 0.0 <= args.band[0] < args.band[1]:
        print(f"torchnnm diagnose: error: --band {args.band[0]:g} {args.band[1]:g}: needs 0 <= F_LOW < F_HIGH [Hz]",
              file=sys.stderr)
        return 2
    if Path(args.out).exists() and not Path(args.out).is_dir():
        print(f"torchnnm diagnose: error: --out {args.out}: is a file, not a folder", file=sys.stderr)
        return 2
    try:
        config = DiagnoseConfig(
            band=None if args.band is None else (args.band[0], args.band[1]), substeps=args.substeps,
            transient=args.transient, initial_state=args.initial_state,
            screening=args.screening, locations=locations, min_improvement=args.min_improvement,
            linear_background=args.linear_background,
        )
        report = diagnose(args.model, args.campaign, args.out, config, progress=False if args.quiet else None,
                          overwrite=args.overwrite)
    except (ValueError, KeyError) as err:
        print(f"torchnnm diagnose: error: {err}", file=sys.stderr)
        return 2
    effect = report["effect"]
    print(f"effect: {effect['type']} at {effect['dofs']} {effect['parameters']}")
    print(f"gap ({report['gap_metric']}): {report['gap_before']:.4f} -> {report['gap_after']:.4f}; "
          f"validation {report['validation']['gap_before']:.4f} -> {report['validation']['gap_after']:.4f}")
    return 0

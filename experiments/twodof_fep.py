"""Seed Fig. 1: frequency-energy plot of the two-DOF system (S11+ and S11- backbones to 100 J).

    python experiments/twodof_fep.py [--resume] [--set TABLE.KEY=VALUE ...]

A thin wrapper around ``torchnnm run experiments/twodof_fep.toml``: it runs the config, then
prints where each backbone starts (the linear frequencies 1/(2 pi) and sqrt(3)/(2 pi) Hz) and
where it ends, from the run's index.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from torchnnm.batch import read_index
from torchnnm.cli import main as torchnnm_main
from torchnnm.experiment import load_experiment

CONFIG = Path(__file__).with_name("twodof_fep.toml")
LINEAR_HZ = {"mode1": 1.0 / (2.0 * math.pi), "mode2": math.sqrt(3.0) / (2.0 * math.pi)}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args(argv)
    command = ["run", str(CONFIG), *(["--resume"] if args.resume else [])]
    command += [item for override in args.overrides for item in ("--set", override)]
    status = torchnnm_main(command)
    run_dir = load_experiment(CONFIG, args.overrides).output.dir
    for row in read_index(run_dir):
        linear = LINEAR_HZ.get(row["branch"], math.nan)
        print(f"{row['branch']}: {row['points']} points, f = {float(row['freq_first_hz']):.6f} Hz "
              f"(linear {linear:.6f} Hz) at {float(row['energy_first']):.3g} J -> "
              f"{float(row['freq_last_hz']):.6f} Hz at {float(row['energy_last']):.4g} J")
    print(f"figure: {run_dir / 'fep.png'}")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

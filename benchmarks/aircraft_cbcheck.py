"""An independent check of torchnnm's Craig-Bampton reduction of the airframe: ``pyyeti.cb.cbcheck``.

    python benchmarks/aircraft_cbcheck.py --model runs/aircraft/aircraft.toml [--out cbcheck.txt]

Reads the reduced model through the model file (``experiments/aircraft_build.py``, npz or
``--op4``), rebuilds the airframe mesh at the same density for the boundary grids' coordinates,
and runs pyyeti's Craig-Bampton model checks on it (mass and stiffness symmetry, rigid-body
mass properties from the geometry-based rigid-body modes, the stiffness seen by those modes, the
fixed-interface frequencies, free-free frequencies). The boundary is the first ``6 x nodes`` DOFs
labelled ``"node:component"``; the reference DOFs are the six of the first boundary node.

The airframe stands on its landing gear (springs to ground inside the reduced component), so the
component is not free-free: the rigid-body stiffness check reports the gear's stiffness, and the
lowest free-free frequencies are the suspension modes, not zeros. The full report goes to
``--out``; the lines printed are its summary.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
from pyyeti import cb
from pyyeti.nastran import n2p

from torchnnm.fem import AircraftConfig, build_aircraft
from torchnnm.io import load_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--mesh-density", type=float, default=AircraftConfig().mesh_density)
    parser.add_argument("--out", type=Path, default=Path("cbcheck.txt"))
    args = parser.parse_args()
    model = load_model(args.model)
    physical = [label for label in model.dof_labels if re.fullmatch(r"\d+:[1-6]", label)]
    nodes = list(dict.fromkeys(int(label.split(":")[0]) for label in physical))
    if physical != [f"{node}:{c}" for node in nodes for c in range(1, 7)]:
        raise SystemExit(f"{args.model}: the boundary DOFs must come first, six per node")
    fe_model = build_aircraft(AircraftConfig(mesh_density=args.mesh_density))
    xyz = np.array([fe_model.coords[node - 1] for node in nodes])
    uset = n2p.addgrid(None, nodes, "b", 0, xyz, 0)
    bset = np.arange(len(physical))
    mass, stiffness = model.mass.detach().numpy(), model.stiffness.detach().numpy()
    with args.out.open("w") as handle:
        result = cb.cbcheck(handle, mass, stiffness, bset, bset[:6], uset, uref=nodes[0])
    print(f"{args.model}: {model.n_dofs} DOFs, {len(nodes)} boundary grids; report in {args.out}")
    report = args.out.read_text().splitlines()
    for line in report:
        if "(should be" in line or line.startswith(("Mass matrix", "Stiffness matrix")):
            print(line.strip())
    rigid = result.rbg.T @ mass[np.ix_(bset, bset)] @ result.rbg  # geometry-based rigid-body modes on the b-set
    print(f"rigid-body mass from the geometry-based modes, T1 T2 T3: {np.diag(rigid)[:3].round(1)} kg; "
          f"lowest fixed-interface frequencies {np.asarray(result.cb_frq)[:5].round(3)} Hz")
    start = report.index("FREE-FREE MODES:")
    print("free-free frequencies [Hz]:", " ".join(line.split()[-1] for line in report[start + 4:start + 14]))


if __name__ == "__main__":
    main()

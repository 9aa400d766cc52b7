"""Build the full-scale airframe, Craig-Bampton reduce it and write the torchnnm model files.

    python experiments/aircraft_build.py --out runs/aircraft [--mesh-density 11] [--modes 500] [--op4] [--bdf]

Writes ``aircraft.toml``, ``K.npz``, ``M.npz`` (with ``--op4``: ``KAA`` / ``MAA`` in the NASTRAN OUTPUT4
file ``aircraft.op4``), ``reduction.json`` and ``modes.csv`` (and with
``--bdf`` the full model as NASTRAN bulk data ``aircraft.bdf``) into ``--out``; the reduction and its accuracy check are cached in ``--cache`` (default
``~/.cache/torchnnm/reduction``), so a second run only rebuilds the mesh.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from torchnnm.fem import AircraftConfig, build_aircraft
from torchnnm.fem.export import write_model_files
from torchnnm.fem.nastran import write_bulk_data
from torchnnm.reduction import check_accuracy, craig_bampton


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--mesh-density", type=float, default=AircraftConfig().mesh_density)
    parser.add_argument("--modes", type=int, default=500)
    parser.add_argument("--max-hz", type=float, default=100.0)
    parser.add_argument("--bdf", action="store_true", help="also write NASTRAN bulk data aircraft.bdf")
    parser.add_argument("--op4", action="store_true",
                        help="write the reduced matrices as KAA / MAA in the NASTRAN OUTPUT4 file aircraft.op4 "
                             "(pyyeti) instead of K.npz / M.npz")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "torchnnm" / "reduction")
    args = parser.parse_args()
    began = time.perf_counter()
    fe_model = build_aircraft(AircraftConfig(mesh_density=args.mesh_density))
    print(f"built {fe_model.n_dofs} DOFs in {time.perf_counter() - began:.1f} s")
    boundary = [6 * node + c for node in fe_model.connection_nodes for c in range(6)]
    began = time.perf_counter()
    reduction = craig_bampton(fe_model.stiffness, fe_model.mass, boundary, n_modes=args.modes,
                              cache_dir=args.cache)
    print(f"Craig-Bampton -> {reduction.n_reduced_dofs} DOFs in {time.perf_counter() - began:.1f} s"
          f" ({'cache hit' if reduction.from_cache else 'computed'})")
    began = time.perf_counter()
    accuracy = check_accuracy(reduction, fe_model.stiffness, fe_model.mass, max_hz=args.max_hz,
                              cache_dir=args.cache)
    print(f"accuracy check in {time.perf_counter() - began:.1f} s: {accuracy.summary()}")
    path = write_model_files(args.out, fe_model, reduction, accuracy, matrix_format="op4" if args.op4 else "npz")
    print(f"wrote {path}")
    if args.bdf:
        print(f"wrote {write_bulk_data(fe_model, args.out / 'aircraft.bdf')}")
    print((args.out / "modes.csv").read_text())


if __name__ == "__main__":
    main()

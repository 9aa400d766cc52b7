"""Reproduce the published F-16 GVT observations with torchnnm's characterisation tools.

1. The wing-torsion mode near 7.3 Hz (H1 FRF at sensor 2:3, single-mode fit in 6.8-7.8 Hz) drops
   in frequency and gains damping from level 1 to level 7 (sine sweeps and full-grid multisines).
2. The restoring force surface across sensors 2-3 (seed Eqs. 14-15 written at the wing side 2:3:
   ``-x_2''`` against ``x_2 - x_3``), over the part of the sweep that crosses the resonance, with
   its zero-velocity stiffness section and zero-displacement damping section.

Usage: python experiments/f16_characterise.py [--data FOLDER] [--figures DIR]   (about 10 s)
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from torchnnm.gvt.frf import fit_mode, h1_frf
from torchnnm.gvt.plots import plot_frf_overlay, plot_modal_parameters, plot_restoring_force_surface
from torchnnm.gvt.records import TimeHistory
from torchnnm.gvt.restoring_force import RestoringForceSurface, restoring_force_surface
from torchnnm.io.f16 import MULTISINE_RMS, SINE_SWEEP_AMPLITUDE, find_file, read_f16

BAND = (6.8, 7.8)


def torsion_frf(kind: str, level: int, folder: str | None):
    record = read_f16(find_file(kind, level, folder).path)
    if kind == "multisine":  # 9 periods of 8192 samples; the first holds transients
        record = TimeHistory(record.sample_rate, record.channels, record.data[:, 8192:])
        frfs = h1_frf(record, segment_length=8192, window="boxcar", band=(5.5, 9.0))
    else:
        frfs = h1_frf(record, segment_length=16384, band=(5.5, 9.0))
    return next(f for f in frfs if f.response.label == "2:3")


def surface(level: int, folder: str | None) -> RestoringForceSurface:
    record = read_f16(find_file("swept_sine", level, folder).path)
    wing, payload = record.channel("2:3", "acceleration"), record.channel("3:3", "acceleration")
    full = restoring_force_surface(wing, payload, record.sample_rate, band=(5.0, 10.0))
    peak = int(np.argmax(np.abs(payload)))
    window = slice(max(0, peak - 4000), peak + 4000)  # +-10 s = +-0.5 Hz of sweep around resonance
    return RestoringForceSurface(full.displacement[window], full.velocity[window], full.restoring[window])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="F-16 data folder (default: $TORCHNNM_F16_DATA or ../shared/data/f16_gvt)")
    parser.add_argument("--figures", type=Path, default=None, help="write PNG figures to this folder")
    args = parser.parse_args()
    for kind, levels in (("swept_sine", SINE_SWEEP_AMPLITUDE), ("multisine", MULTISINE_RMS)):
        print(f"\n{kind}: wing-torsion mode at sensor 2:3 ({BAND[0]}-{BAND[1]} Hz fit)")
        print("level  force[N]   f[Hz]   zeta[%]  fit residual")
        frfs, estimates = [], []
        for level, force in levels.items():
            frf = torsion_frf(kind, level, args.data)
            estimate = fit_mode(frf, BAND)
            frfs.append(frf)
            estimates.append(estimate)
            print(f"{level:5d}  {force:7.1f}  {estimate.frequency:7.3f}  {100 * estimate.damping_ratio:7.3f}  {estimate.residual:8.3f}")
        if args.figures:
            args.figures.mkdir(parents=True, exist_ok=True)
            plot_frf_overlay(frfs, [f"level {k}" for k in levels]).savefig(args.figures / f"f16_{kind}_frf_overlay.png", dpi=120)
            plot_modal_parameters(list(levels.values()), estimates).savefig(args.figures / f"f16_{kind}_modal.png", dpi=120)
    print("\nrestoring force surface, -x''(2:3) vs relative motion 2:3 - 3:3 (sweep, +-10 s around resonance)")
    print("level  max|d|[um]  k_inner[1/s^2]  k_outer[1/s^2]  outer/inner  c_inner[1/s]  c_outer[1/s]")
    for level in SINE_SWEEP_AMPLITUDE:
        rfs = surface(level, args.data)
        inner, outer = rfs.section_stiffness()
        c_inner, c_outer = rfs.section_damping()
        print(f"{level:5d}  {1e6 * np.abs(rfs.displacement).max():10.1f}  {inner:14.4g}  {outer:14.4g}  {outer / inner:11.3f}  {c_inner:12.4g}  {c_outer:12.4g}")
        if args.figures and level in (1, 7):
            plot_restoring_force_surface(rfs).savefig(args.figures / f"f16_rfs_level{level}.png", dpi=120)


if __name__ == "__main__":
    main()

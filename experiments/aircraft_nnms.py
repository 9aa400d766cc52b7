"""Section IV of Kerschen et al. (2013) on the reduced airframe: four NNMs, their shapes, the tongue.

    python experiments/aircraft_nnms.py --out runs/aircraft-section4 \
        [--model runs/aircraft/aircraft.toml] [--energy-max 40] [--max-points 30] \
        [--reuse-torsion runs/aircraft-nnm-mode18-session3] [--reuse KEY=DIR ...]

Computes the backbones of symmetric T-tail bending, two-node wing bending, symmetric and
antisymmetric wing torsion (modal_splitting, Floquet stability and events), or reads the
symmetric torsion from ``--reuse-torsion`` (any NNM from ``--reuse KEY=DIR``, KEY one of
ttail, wing_bending, sym_torsion, antisym_torsion). Writes into ``--out``: one folder per NNM
(``branch.csv``, ``branch.npz``, ``events.csv``, ``fep.png``), ``fep_all.png``, shapes at the
lowest and highest energy on the airframe (``shape_<nnm>.png``), an animation of one NNM over a
period (``motion_<nnm>.gif``), the seed's Fig. 13 along the frequency-locked end of the
symmetric torsion (``tongue.png``), ``report.md`` and ``report.json``, and a copy of the model
files (``aircraft.toml``, ``K.npz``, ``M.npz``, ``reduction.json``, ``modes.csv``), so that
``torchnnm backbone OUT/aircraft.toml --mode K`` works on the folder.

On the symmetric torsion it also follows the tongues of the internal resonances located on the
backbone whose k is in ``--tongue-ratios`` (the paper's 5:1 and 9:1; ``sym_torsion/tongue_K``),
and, where the backbone ends locked onto a tongue, the backbone beyond it: a detour through a
model with the locking mode detuned (:mod:`torchnnm.detour`), repeated for up to ``--hops``
tongues in a row (``sym_torsion_beyond_1``, ``_2``; reusable with ``--reuse``), drawn together
in ``fep_sym_torsion_tongues.png``.
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from torchnnm.branch import Branch, read_branch
from torchnnm.continuation import ContinuationConfig, StartGuess, StopConfig, linear_mode_start
from torchnnm.detour import default_margin, past_tongue
from torchnnm.events import DetectionConfig, read_events_csv
from torchnnm.fem.nnm_study import (
    BranchCurve,
    dof_harmonics,
    find_mode,
    json_ready,
    locked_stretch,
    locking_mode,
    markdown_table,
    modal_amplitudes,
    mode_row,
    plot_normalised_feps,
    plot_tongue,
    read_modes_csv,
    resonating_mode,
)
from torchnnm.fem.shapes import (
    airframe_of_model_files,
    animate_motion,
    component_of,
    draw_shapes,
    expansion_rows,
    largest_vertical_node,
    mass_mac,
    rear_tank_tip,
    translation_dofs,
)
from torchnnm.fem import AircraftFeModel
from torchnnm.flow import Flow
from torchnnm.integrators import AbstractIntegrator, ModalSplittingIntegrator
from torchnnm.io import load_model
from torchnnm.model import StructuralModel
from torchnnm.motion import mac, sample_orbit
from torchnnm.nnm import compute_branch, make_phase, plot_branch_folder
from torchnnm.plotting import FepCurve, plot_fep
from torchnnm.shooting import ShootingProblem
from torchnnm.reduction import CraigBamptonResult

MODEL_FILES = ("aircraft.toml", "K.npz", "M.npz", "reduction.json", "modes.csv")
TORSION = "sym_torsion"
MAX_HOPS = 4


def beyond_key(hop: int) -> str:
    """Output folder / ``--reuse`` key of the symmetric torsion's backbone beyond its ``hop``-th tongue."""
    return f"{TORSION}_beyond_{hop}"


@dataclass(frozen=True)
class NnmSpec:
    """One NNM of the study: how to find its linear mode and what the seed reports for it.

    paper_hz : linear frequency in the seed's Table 2 [Hz];  paper_mac : MAC of the low- and
    high-energy shapes quoted in section IV.B (None: not quoted);  paper_change : the seed's
    frequency change over its energy range, in words;  energy_start : first point [J] (None: the
    library's default, where nonlinear forces are 1e-4 of the linear ones)
    resonance_max_ratio : highest k of the k:1 resonances watched (None: the library's 11.5)
    min_points : smallest point budget of this NNM (``--max-points`` raises it, never lowers it)
    """

    key: str
    title: str
    prefix: str
    min_share: float
    paper_hz: float
    paper_mac: float | None
    paper_change: str
    energy_start: float | None = None
    resonance_max_ratio: float | None = None
    min_points: int = 0


NNMS = (
    NnmSpec("ttail", "symmetric T-tail bending", "symmetric T-tail bending", 50.0, 21.22, None,
            "practically unchanged (Fig. 9)", energy_start=1e-2),
    NnmSpec("wing_bending", "two-node wing bending", "symmetric wing (tip tanks) bending", 50.0, 8.19,
            0.99, "slight decrease (Fig. 10)"),
    NnmSpec(TORSION, "symmetric wing torsion", "symmetric wing (tip tanks) torsion", 80.0, 31.08, 0.98,
            "31.08 -> ~30.6 Hz at the 3:1 tongue, about -1.6 % (Figs. 11, 13a)"),
    # Watching up to 5.5:1 only: with the default 11.5 the watch located 16 resonances (4:1 to 11:1)
    # below 11 J at ~6 corrections each (18.7 s per point). 80 points: the branch locks near 35.3 Hz
    # from 13.5 J and folds there (see notes/issue-5.md).
    NnmSpec("antisym_torsion", "antisymmetric wing torsion", "antisymmetric wing (tip tanks) torsion",
            80.0, 34.92, 0.97, "about -5 % (Fig. 12)", resonance_max_ratio=5.5, min_points=80),
)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--model", type=Path, default=Path("runs/aircraft/aircraft.toml"),
                        help="aircraft.toml written by experiments/aircraft_build.py")
    parser.add_argument("--energy-max", type=float, default=40.0, help="stop each backbone here [J]")
    parser.add_argument("--max-points", type=int, default=30, help="largest number of points per backbone")
    parser.add_argument("--reuse-torsion", type=Path, default=None,
                        help="branch folder of the symmetric wing torsion to read instead of computing it")
    parser.add_argument("--reuse", action="append", default=[], metavar="KEY=DIR",
                        help="branch folder to read instead of computing NNM KEY (repeatable)")
    for spec in NNMS:
        parser.add_argument(f"--mode-{spec.key.replace('_', '-')}", type=int, default=None,
                            help=f"linear mode of {spec.title} (default: from modes.csv)")
    parser.add_argument("--animate", choices=[spec.key for spec in NNMS], default=TORSION,
                        help="NNM whose highest-energy motion is animated")
    parser.add_argument("--frames", type=int, default=32, help="frames of the animation (divides 256)")
    parser.add_argument("--resonance-harmonic", type=int, default=3,
                        help="harmonic k of the k:1 tongue analysed on the symmetric torsion")
    parser.add_argument("--tongue-ratios", type=int, nargs="*", default=[5, 9],
                        help="k of the k:1 resonances on the symmetric torsion whose tongues are followed")
    parser.add_argument("--tongue-points", type=int, default=8, help="points per side of each followed tongue")
    parser.add_argument("--hops", type=int, default=2,
                        help=f"tongues in a row to detour past on the symmetric torsion (0-{MAX_HOPS})")
    parser.add_argument("--steps-per-period", type=int, default=256)
    parser.add_argument("--cutoff-hz", type=float, default=1500.0)
    parser.add_argument("--splitting-order", type=int, choices=(2, 4), default=2)
    parser.add_argument("--tongue-stability", action=argparse.BooleanOptionalAction, default=True,
                        help="Floquet stability and events on the followed tongues too (--no-tongue-stability: "
                             "faster, the tongues' Floquet events cost more than the tongues)")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "torchnnm" / "reduction",
                        help="Craig-Bampton cache folder")
    return parser.parse_args()


def check_args(args: argparse.Namespace) -> None:
    """Fail early, naming the argument, before any long computation."""
    if not args.model.is_file():
        raise SystemExit(f"--model: no such file {args.model} "
                         "(build it with: python experiments/aircraft_build.py --out runs/aircraft)")
    for name in MODEL_FILES[1:]:
        if not (args.model.parent / name).is_file():
            raise SystemExit(f"--model: {args.model.parent / name} is missing next to the model file")
    if not args.energy_max > 0:
        raise SystemExit(f"--energy-max must be positive, got {args.energy_max}")
    if args.max_points < 3:
        raise SystemExit(f"--max-points must be >= 3, got {args.max_points}")
    if args.frames < 2 or args.steps_per_period % args.frames:
        raise SystemExit(f"--frames must be >= 2 and divide --steps-per-period, got {args.frames}")
    if not 0 <= args.hops <= MAX_HOPS:
        raise SystemExit(f"--hops must be in 0..{MAX_HOPS}, got {args.hops}")
    if args.tongue_points < 2 or any(k < 2 for k in args.tongue_ratios):
        raise SystemExit(f"--tongue-points must be >= 2 and --tongue-ratios >= 2, got {args.tongue_points}, "
                         f"{args.tongue_ratios}")
    args.reused = reused_folders(args)


def reused_folders(args: argparse.Namespace) -> dict[str, Path]:
    """NNM key -> branch folder to read, from ``--reuse KEY=DIR`` and ``--reuse-torsion DIR``."""
    keys = [spec.key for spec in NNMS] + [beyond_key(hop) for hop in range(1, MAX_HOPS + 1)]
    reused = {}
    for text in args.reuse:
        key, _, folder = text.partition("=")
        if key not in keys or not folder:
            raise SystemExit(f"--reuse: expected KEY=DIR with KEY one of {', '.join(keys)}, got {text!r}")
        reused[key] = Path(folder)
    if args.reuse_torsion is not None:
        reused[TORSION] = args.reuse_torsion
    for key, folder in reused.items():
        if not (folder / "branch.csv").is_file():
            option = "--reuse-torsion" if folder == args.reuse_torsion else "--reuse"
            raise SystemExit(f"{option}: no branch.csv in {folder} (for {key})")
    return reused


def choose_modes(args: argparse.Namespace, modes_csv: Path) -> dict[str, int]:
    """Linear mode number per NNM key: the option if given, else the first matching description."""
    rows = read_modes_csv(modes_csv)
    chosen = {}
    for spec in NNMS:
        option = f"--mode-{spec.key.replace('_', '-')}"
        given = getattr(args, f"mode_{spec.key}")
        try:
            row = mode_row(rows, given, option) if given is not None else find_mode(
                rows, spec.prefix, min_share=spec.min_share)
        except ValueError as err:
            raise SystemExit(f"{option}: {err}" if given is None else str(err)) from None
        chosen[spec.key] = row.mode
    return chosen


def copy_model_files(model: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in MODEL_FILES:
        source = model if name == "aircraft.toml" else model.parent / name
        shutil.copyfile(source, out / name)


def backbone(spec: NnmSpec, mode: int, args: argparse.Namespace, model: StructuralModel,
             integrator: AbstractIntegrator) -> tuple[Branch, float | None]:
    """The NNM branch of ``spec`` in ``OUT/<key>``, computed or copied from its ``--reuse``
    folder; returns it with its computing time [s] (from the folder's ``timing.json`` when
    reused, None if it has none)."""
    folder = args.out / spec.key
    source = args.reused.get(spec.key)
    if source is not None:
        stored = read_branch(source)
        if stored.meta.get("mode") != mode:
            raise SystemExit(f"--reuse: {source} holds mode {stored.meta.get('mode')}, "
                             f"{spec.title} is mode {mode}")
        if source.resolve() != folder.resolve():
            shutil.copytree(source, folder, dirs_exist_ok=True)
        timing = folder / "timing.json"
        seconds = json.loads(timing.read_text())["seconds"] if timing.is_file() else None
    else:
        config = nnm_config(args, spec)
        torsion = spec.key == TORSION and bool(args.tongue_ratios)
        tongue_config = config if args.tongue_stability else replace(config, detection=DetectionConfig(enabled=False))
        result = compute_branch(model, mode=mode, config=config, integrator=integrator,
                                energy_start=spec.energy_start, out=folder,
                                follow_tongues=args.tongue_points if torsion else 0,
                                tongue_ratios=args.tongue_ratios, tongue_config=tongue_config)
        print(result.summary(), flush=True)
        seconds = result.seconds
        (folder / "timing.json").write_text(json.dumps({"seconds": seconds}) + "\n")
    plot_branch_folder(folder, title=f"{spec.title} (mode {mode})")
    return read_branch(folder), seconds


def nnm_config(args: argparse.Namespace, spec: NnmSpec) -> ContinuationConfig:
    """Continuation settings of one NNM of the study (stability, events, resonance watch)."""
    detection = (DetectionConfig() if spec.resonance_max_ratio is None
                 else DetectionConfig(resonance_max_ratio=spec.resonance_max_ratio))
    return ContinuationConfig(
        stop=StopConfig(energy_max=args.energy_max, max_points=max(args.max_points, spec.min_points)),
        detection=detection)


def beyond_tongues(torsion: Branch, mode: int, args: argparse.Namespace, model: StructuralModel,
                   integrator: AbstractIntegrator) -> list[dict]:
    """The symmetric torsion's backbone beyond each tongue it locks onto, ``--hops`` in a row.

    Each hop names the mode the branch locked onto (:func:`locking_mode`), starts from the last
    point at least two margins before its ``f_j / k``, detours past the tongue
    (:func:`torchnnm.detour.past_tongue`) and continues the backbone from there with the NNM's
    own settings into ``OUT/sym_torsion_beyond_<hop>`` (or copies it from ``--reuse``).
    """
    spec = next(s for s in NNMS if s.key == TORSION)
    config = nnm_config(args, spec)
    start = linear_mode_start(model, mode, energy=spec.energy_start)
    problem = ShootingProblem(Flow(model, integrator), make_phase("velocity", start, model))
    hops, branch = [], torsion
    for hop in range(1, args.hops + 1):
        key, folder = beyond_key(hop), args.out / beyond_key(hop)
        stretch = locked_stretch(branch.energy, branch.freq_hz)
        if len(stretch) < 3:
            hops.append({"hop": hop, "found": False,
                         "reason": f"the branch does not end on a frequency-locked stretch ({len(stretch)} points)"})
            break
        lock = locking_mode(model, branch.z0, branch.freq_hz, stretch, mode)
        record = {"hop": hop, "locked_mode": lock.mode, "locked_mode_hz": lock.mode_hz, "ratio": lock.ratio,
                  "locked_growth": lock.growth, "tongue_hz": lock.mode_hz / lock.ratio}
        source = args.reused.get(key)
        if source is not None:
            if source.resolve() != folder.resolve():
                shutil.copytree(source, folder, dirs_exist_ok=True)
            record.update(json.loads((folder / "detour.json").read_text()) if (folder / "detour.json").is_file()
                          else {"found": True, "reused": str(source)})
        else:
            f_tongue, margin = lock.mode_hz / lock.ratio, default_margin(lock.ratio)
            side = 1.0 if branch.freq_hz[0] > f_tongue else -1.0
            before = [i for i in range(int(stretch[0]))
                      if side * (branch.freq_hz[i] - f_tongue) > 2.0 * margin * f_tongue]
            if not before:
                record.update(found=False, reason=f"no point of the branch is {2 * margin:.2g} before {f_tongue:.6g} Hz")
                hops.append(record)
                break
            began = time.perf_counter()
            detour = past_tongue(problem, torch.as_tensor(branch.z0[before[-1]]), float(branch.period[before[-1]]),
                                 mode=lock.mode, ratio=lock.ratio, config=config)
            record.update(found=detour.found, reason=detour.reason, start_point=before[-1],
                          start_energy=float(branch.energy[before[-1]]), start_freq_hz=float(branch.freq_hz[before[-1]]),
                          detuned_hz=detour.detuned_hz, detour_points=len(detour.detour),
                          relaxations=detour.relaxations, detour_seconds=time.perf_counter() - began)
            print(f"hop {hop}: {lock} -> {detour.reason} ({record['detour_seconds']:.0f} s)", flush=True)
            if not detour.found:
                hops.append(record)
                break
            energy = float(model.energy(detour.z0))
            result = compute_branch(model, mode=mode, config=config, integrator=integrator, out=folder,
                                    start=StartGuess(mode, detour.z0, detour.period, energy, start.phase_dof))
            print(result.summary(), flush=True)
            record["branch_seconds"] = result.seconds
            (folder / "detour.json").write_text(json.dumps(json_ready(record), indent=2) + "\n")
            (folder / "timing.json").write_text(json.dumps({"seconds": result.seconds + record["detour_seconds"]}) + "\n")
        plot_branch_folder(folder, title=f"symmetric wing torsion beyond its {lock.ratio}:1 tongue (mode {lock.mode})")
        branch = read_branch(folder)
        events = read_events_csv(folder / "events.csv")
        grows = locking_mode(model, branch.z0, branch.freq_hz, np.arange(len(branch)), mode)
        modal = modal_amplitudes(model, branch.z0[[0, -1]])
        record.update(growing_mode=grows.mode, growing_mode_hz=grows.mode_hz, growing_ratio=grows.ratio,
                      growing_over_own=[float(modal[grows.mode - 1, i] / modal[mode - 1, i]) for i in (0, 1)])
        record.update(energy=[float(branch.energy[0]), float(branch.energy[-1])],
                      freq_hz=[float(branch.freq_hz[0]), float(branch.freq_hz[-1])], points=len(branch),
                      events=" ".join(f"{e['type']}@{float(e['energy']):.3g}J" for e in events) or "-")
        hops.append(record)
    return hops


def tongue_folders(folder: Path, model: StructuralModel) -> list[dict]:
    """The tongues followed from a branch (``folder/tongue_K``): event, side, range, and how much of
    the resonating mode the last point holds against the NNM's own (modal amplitudes)."""
    tongues = []
    for path in sorted(folder.glob("tongue_*"), key=lambda p: int(p.name.split("_")[1])):
        if not (path / "branch.csv").is_file():
            continue
        stored = read_branch(path)
        meta = stored.meta
        detail, mode = str(meta.get("event", "")), meta.get("tongue_mode")
        record = {"folder": path.name, "side": meta.get("side"), "event": detail, "points": len(stored),
                  "stop_reason": meta.get("stop_reason"), "mode": mode}
        if len(stored):
            record.update(energy=[float(stored.energy[0]), float(stored.energy[-1])],
                          freq_hz=[float(stored.freq_hz[0]), float(stored.freq_hz[-1])])
            if mode is not None:
                modal = modal_amplitudes(model, stored.z0[[0, -1]])
                own = int(stored.meta["mode"]) - 1
                record["mode_over_own"] = [float(modal[mode - 1, i] / modal[own, i]) for i in (0, 1)]
                record["ratio"] = round(float(model.linear_modes().freq_hz[mode - 1]) / float(stored.freq_hz[0]))
        tongues.append(record)
    return tongues


def plot_torsion_tongues(out: Path, torsion: Branch, hops: list[dict], tongues: list[dict]) -> Path:
    """The symmetric torsion's backbone, the backbones beyond its tongues and the followed tongues."""
    curves = [FepCurve("backbone", torsion.energy, torsion.freq_hz)]
    for record in hops:
        folder = out / beyond_key(record["hop"])
        if (folder / "branch.csv").is_file():
            stored = read_branch(folder)
            curves.append(FepCurve(f"beyond the {record['ratio']}:1 (mode {record['locked_mode']})",
                                   stored.energy, stored.freq_hz))
    for record in tongues:
        if record["points"]:
            stored = read_branch(out / TORSION / record["folder"])
            curves.append(FepCurve(f"{record['folder']} (mode {record['mode']}, side {record['side']})",
                                   stored.energy, stored.freq_hz, tongue=True))
    return plot_fep(curves, out / "fep_sym_torsion_tongues.png",
                    title="symmetric wing torsion: backbone, beyond its tongues, followed tongues")


def shape_macs(fe_model: AircraftFeModel, reduction: CraigBamptonResult, branch: Branch,
               n: int, high_point: int = -1) -> dict[str, float]:
    """MAC of the initial displacements at the first and the ``high_point`` point: plain on the
    full mesh's translations, and mass-weighted (reduced matrices = expanded, see mass_mac)."""
    low, high = branch.z0[0, :n], branch.z0[high_point, :n]
    dofs = translation_dofs(fe_model.coords.shape[0])
    expanded = reduction.expand(np.stack([low, high], axis=1))[dofs]
    return {"mac_translations": mac(expanded[:, 0], expanded[:, 1]),
            "mac_mass": mass_mac(low, high, reduction.mass)}


def before_lock_macs(fe_model: AircraftFeModel, reduction: CraigBamptonResult, branch: Branch,
                     n: int) -> dict[str, float]:
    """MACs of the first point against the last one before the frequency-locked stretch (the
    backbone proper; on the stretch a higher mode enters the shape), if there is such a stretch."""
    stretch = locked_stretch(branch.energy, branch.freq_hz)
    if len(stretch) == 0:
        return {}
    before = int(stretch[0]) - 1
    macs = shape_macs(fe_model, reduction, branch, n, high_point=before)
    return {"before_lock_point": before, "before_lock_energy": float(branch.energy[before]),
            "before_lock_freq_hz": float(branch.freq_hz[before]),
            **{f"before_lock_{key}": value for key, value in macs.items()}}


def tongue_study(branch: Branch, model: StructuralModel, flow: Flow, fe_model: AircraftFeModel,
                 reduction: CraigBamptonResult, harmonic: int, out: Path) -> dict:
    """The seed's Fig. 13 on the locked end of the symmetric torsion backbone: time series and
    harmonics of the vertical displacement at the rear tip of the right tank and at the node of
    largest vertical motion of the mode resonating at ``harmonic`` times the NNM frequency."""
    stretch = locked_stretch(branch.energy, branch.freq_hz)
    if len(stretch) < 3:
        return {"found": False, "reason": f"no frequency-locked stretch of >= 3 points ({len(stretch)})"}
    chosen = [int(stretch[0]), int(stretch[len(stretch) // 2]), int(stretch[-1])]
    n = model.n_dofs
    samples = [sample_orbit(flow, torch.as_tensor(branch.z0[i]), float(branch.period[i]), n_samples=128)
               for i in chosen]
    torsion_mode = int(branch.meta["mode"])
    resonant, share = resonating_mode(model, samples[-1], harmonic, exclude=[torsion_mode])
    resonant_shape = reduction.expand(model.linear_modes().shapes[:, resonant - 1])
    tank, other = rear_tank_tip(fe_model, "right"), largest_vertical_node(resonant_shape)
    rows = expansion_rows(reduction, [6 * tank + 2, 6 * other + 2])
    records = [dof_harmonics(s, rows) for s in samples]
    labels = ["uz rear tip of right tank", f"uz node {other + 1} ({component_of(fe_model, other)})"]
    linear_hz = model.linear_modes().omega / (2 * np.pi)
    first = max(0, chosen[0] - 3)
    plot_tongue(branch.energy[first:], branch.freq_hz[first:], [c - first for c in chosen], records, labels,
                out / "tongue.png",
                title=f"frequency-locked end of the symmetric wing torsion; {harmonic} x f vs mode "
                      f"{resonant} at {linear_hz[resonant - 1]:.4g} Hz")
    draw_shapes(fe_model, [reduction.expand(branch.z0[i, :n]) for i in chosen],
                [f"{'abc'[k]}) {branch.energy[i]:.3g} J, {branch.freq_hz[i]:.5g} Hz" for k, i in enumerate(chosen)],
                out / "tongue_shapes.png")
    return {
        "found": True,
        "points": chosen,
        "energy": [float(branch.energy[i]) for i in chosen],
        "freq_hz": [float(branch.freq_hz[i]) for i in chosen],
        "harmonic": harmonic,
        "resonating_mode": resonant,
        "resonating_mode_hz": float(linear_hz[resonant - 1]),
        "resonating_share_of_harmonic": share,
        "harmonic_times_freq_hz": [harmonic * float(branch.freq_hz[i]) for i in chosen],
        "nodes": {"tank_rear_tip": tank + 1, "resonating": other + 1,
                  "resonating_component": component_of(fe_model, other)},
        "ratio_tank": [r.ratio(0, harmonic) for r in records],
        "ratio_resonating": [r.ratio(1, harmonic) for r in records],
        "amplitudes_tank": [r.content.amplitudes[0, 1:] for r in records],
        "amplitudes_resonating": [r.content.amplitudes[1, 1:] for r in records],
    }


def animate(branch: Branch, flow: Flow, reduction: CraigBamptonResult, fe_model: AircraftFeModel,
            spec: NnmSpec, frames: int, out: Path) -> Path:
    """GIF of the highest-energy orbit of ``branch`` over one period, expanded to the mesh."""
    samples = sample_orbit(flow, torch.as_tensor(branch.z0[-1]), float(branch.period[-1]), n_samples=frames)
    motion = reduction.expand(samples.displacement.T).T
    return animate_motion(fe_model, motion, out / f"motion_{spec.key}.gif",
                          title=f"{spec.title}: {branch.energy[-1]:.3g} J, {branch.freq_hz[-1]:.5g} Hz")


def write_report(out: Path, results: dict, tongue: dict, hops: list[dict], tongues: list[dict],
                 args: argparse.Namespace) -> None:
    """``report.md`` (tables, figures, what was not reproduced) and ``report.json``."""
    rows = []
    for spec in NNMS:
        r = results[spec.key]
        rows.append([spec.title, r["mode"], f"{spec.paper_hz:.2f}", f"{r['linear_hz']:.3f}",
                     f"{r['energy'][0]:.3g} -> {r['energy'][1]:.3g}",
                     f"{r['freq_hz'][0]:.4f} -> {r['freq_hz'][1]:.4f} ({100 * r['relative_change']:+.3f} %)",
                     spec.paper_change, "-" if spec.paper_mac is None else spec.paper_mac,
                     f"{r['mac_translations']:.4f} / {r['mac_mass']:.4f}", r["points"],
                     cost_cell(r["seconds"], r["points"]), r["events"]])
    table = markdown_table(["NNM", "mode", "paper Hz", "ours Hz", "energy [J]", "frequency [Hz]",
                            "paper change", "paper MAC", "MAC low/high (mesh / mass)", "points", "cost",
                            "events"], rows)
    lines = [
        "# Section IV of Kerschen et al. (2013) on the torchnnm airframe",
        "",
        f"Model: `{args.model}` (copied here with its matrices, `reduction.json` and `modes.csv`). "
        f"Integrator modal_splitting of order {args.splitting_order}, {args.steps_per_period} steps per period, "
        f"static condensation above {args.cutoff_hz:g} Hz, default Floquet tolerances. Energy up to "
        f"{args.energy_max:g} J, at most {args.max_points} points per backbone.",
        "",
        table,
        "",
        "MAC low/high: initial displacements `z0[:n]` of the first and last point, expanded to the "
        "full mesh (plain MAC of the nodal translations) and mass-weighted (reduced matrices).",
        "",
        *[line for spec in NNMS for line in before_lock_lines(spec.title, results[spec.key])],
        "## Figures",
        "",
        "![all backbones](fep_all.png)",
        "",
        *[f"![{spec.title}]({spec.key}/fep.png)\n\n![{spec.title} shapes](shape_{spec.key}.png)\n" for spec in NNMS],
        f"Animation: [motion_{args.animate}.gif](motion_{args.animate}.gif)",
        "",
        "## The frequency-locked end of the symmetric wing torsion (seed Fig. 13)",
        "",
    ]
    lines += tongue_lines(tongue)
    lines += ["", "## Tongues of the symmetric wing torsion and the backbone beyond them", ""]
    lines += followed_tongue_lines(tongues, args) + [""] + hop_lines(hops)
    lines += ["", "![symmetric torsion with its tongues](fep_sym_torsion_tongues.png)", ""]
    lines += ["", "## Not reproduced", ""] + not_reproduced_lines(results, tongues, hops, args)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps(json_ready({"nnms": results, "tongue": tongue, "beyond": hops,
                                                            "followed_tongues": tongues}), indent=2) + "\n")


def cost_cell(seconds: float | None, points: int) -> str:
    """Computing time of a backbone [s] and per point, or "reused" when it was read back."""
    return "reused (not timed)" if seconds is None else f"{seconds:.0f} s ({seconds / points:.1f} s/point)"


def before_lock_lines(title: str, result: dict) -> list[str]:
    """An NNM's MAC against the last point before its frequency-locked stretch, if it has one."""
    if "before_lock_point" not in result:
        return []
    return [f"{title[0].upper() + title[1:]}, first point against point {result['before_lock_point']} "
            f"({result['before_lock_energy']:.3g} J, {result['before_lock_freq_hz']:.4f} Hz, the last "
            f"before the frequency-locked stretch): MAC {result['before_lock_mac_translations']:.4f} "
            f"(mesh) / {result['before_lock_mac_mass']:.4f} (mass).", ""]


def followed_tongue_lines(tongues: list[dict], args: argparse.Namespace) -> list[str]:
    """Table of the tongues followed from the resonances located on the symmetric torsion."""
    if not tongues:
        return [f"No internal resonance with k in {args.tongue_ratios} was located on the backbone, so no "
                "tongue was followed from it."]
    rows = [[t["folder"], t["event"][:60], t["side"], t["points"],
             "-" if not t["points"] else f"{t['energy'][0]:.3g} -> {t['energy'][1]:.3g}",
             "-" if not t["points"] else f"{t['freq_hz'][0]:.5f} -> {t['freq_hz'][1]:.5f}",
             "-" if "mode_over_own" not in t else f"{t['mode_over_own'][0]:.3g} -> {t['mode_over_own'][1]:.3g}",
             t["stop_reason"]] for t in tongues]
    return [f"Tongues followed from the located k:1 resonances with k in {args.tongue_ratios} (seeded "
            "jump at the tongue's period, both signs of the resonating mode; no stability analysis "
            "along them). Last column but one: modal amplitude of the resonating mode over the "
            "torsion's, first -> last point.", "",
            markdown_table(["folder", "event", "side", "points", "energy [J]", "freq [Hz]",
                            "q_j / q_torsion", "stopped"], rows)]


def hop_lines(hops: list[dict]) -> list[str]:
    """Table of the backbones beyond the tongues the symmetric torsion locked onto."""
    if not hops:
        return ["No detour past a tongue was asked for (--hops 0)."]
    rows = []
    for h in hops:
        locked = ("-" if "locked_mode" not in h else
                  f"{h['ratio']}:1 with mode {h['locked_mode']} ({h['locked_mode_hz']:.2f} Hz; tongue at "
                  f"{h['tongue_hz']:.4f} Hz)")
        if not h.get("found", False):
            rows.append([h["hop"], locked, "-", "-", "-", "-", "-", f"not found: {h.get('reason', '')}"])
            continue
        detour = ("reused" if "detuned_hz" not in h else
                  f"from {h['start_energy']:.3g} J / {h['start_freq_hz']:.4f} Hz, mode at {h['detuned_hz']:.1f} Hz, "
                  f"{h['detour_points']} points, {h['relaxations']} relaxation(s), {h['detour_seconds']:.0f} s")
        grows = (f"mode {h['growing_mode']} ({h['growing_mode_hz']:.2f} Hz, {h['growing_ratio']}:1): "
                 f"{h['growing_over_own'][0]:.3g} -> {h['growing_over_own'][1]:.3g}")
        rows.append([h["hop"], locked, detour, f"{h['energy'][0]:.3g} -> {h['energy'][1]:.3g}",
                     f"{h['freq_hz'][0]:.5f} -> {h['freq_hz'][1]:.5f}", h["points"], grows, h["events"]])
    return ["Backbone beyond each tongue the branch locked onto (hop 1: past the symmetric torsion's "
            "lock; hop 2: past the lock of hop 1's branch): the locking mode is detuned, the detuned "
            "backbone followed past the tongue, the detuning relaxed at fixed period, and the backbone "
            "continued from there with stability and events (`sym_torsion_beyond_<hop>/`). Growing "
            "mode: the linear mode whose modal amplitude relative to the torsion's grows most along "
            "that branch, first -> last point.", "",
            markdown_table(["hop", "locked onto", "detour", "energy [J]", "freq [Hz]", "points", "growing mode",
                            "events"], rows)]


def not_reproduced_lines(results: dict, tongues: list[dict], hops: list[dict],
                         args: argparse.Namespace) -> list[str]:
    """Differences from the seed's section IV that the numbers above show, one bullet each."""
    lines = [f"- Linear frequencies: {spec.title} {results[spec.key]['linear_hz']:.2f} Hz against the paper's "
             f"{spec.paper_hz:.2f} Hz" for spec in NNMS
             if abs(results[spec.key]["linear_hz"] / spec.paper_hz - 1.0) > 0.1]
    short = [spec.title for spec in NNMS if results[spec.key]["energy"][1] < args.energy_max]
    if short:
        lines.append(f"- Stopped below {args.energy_max:g} J: {', '.join(short)} (see the energy column).")
    followed = {t.get("ratio") for t in tongues if t["points"]}
    beyond = {h["growing_ratio"]: h for h in hops if h.get("found") and "growing_ratio" in h}
    for k in args.tongue_ratios:
        if k in followed:
            continue
        if k in beyond:
            h = beyond[k]
            lines.append(f"- The {k}:1 tongue is not followed from a located resonance on the backbone: the branch "
                         f"of hop {h['hop']} (beyond the {h['ratio']}:1 tongue with mode {h['locked_mode']}) turns "
                         f"into it, mode {h['growing_mode']} growing {h['growing_over_own'][0]:.3g} -> "
                         f"{h['growing_over_own'][1]:.3g} of the torsion.")
        else:
            lines.append(f"- No {k}:1 tongue: none was located on the backbone (or its seed fell back onto it) "
                         "and no branch beyond a tongue turned into one.")
    lines += [
        "- The 3:1 tongue is the backbone continued into it (it captures the continuation), not a "
        "branch switched onto as in the paper; the backbone beyond it comes from the detour.",
        "- The paper's wing-bending softening is larger than ours; our tip-tank connections barely "
        "deform in wing bending.",
    ]
    return lines


def tongue_lines(tongue: dict) -> list[str]:
    if not tongue["found"]:
        return [f"Not found: {tongue['reason']}."]
    k = tongue["harmonic"]
    rows = [[name, f"{e:.4g}", f"{f:.5f}", f"{kf:.3f}", f"{rt:.4f}", f"{rr:.4f}"]
            for name, e, f, kf, rt, rr in zip("abc", tongue["energy"], tongue["freq_hz"],
                                              tongue["harmonic_times_freq_hz"], tongue["ratio_tank"],
                                              tongue["ratio_resonating"])]
    return [
        f"Points {tongue['points']} of the branch (beginning, middle, end of the locked stretch). "
        f"Harmonic {k} of the orbit at the end is carried mostly by linear mode "
        f"{tongue['resonating_mode']} ({tongue['resonating_mode_hz']:.4f} Hz, "
        f"{100 * tongue['resonating_share_of_harmonic']:.0f} % of the harmonic's modal amplitudes). "
        f"Vertical displacement at the rear tip of the right tank (node {tongue['nodes']['tank_rear_tip']}) "
        f"and at node {tongue['nodes']['resonating']} ({tongue['nodes']['resonating_component']}, "
        f"largest vertical motion of that mode).",
        "",
        markdown_table(["point", "energy [J]", "freq [Hz]", f"{k} x freq [Hz]", f"A{k}/A1 tank",
                        f"A{k}/A1 resonating node"], rows),
        "",
        "![tongue](tongue.png)",
        "",
        "![tongue shapes](tongue_shapes.png)",
    ]


def main() -> None:
    args = parse_args()
    check_args(args)
    torch.set_num_threads(1)
    copy_model_files(args.model, args.out)
    modes = choose_modes(args, args.out / "modes.csv")
    model = load_model(args.out / "aircraft.toml")
    integrator = ModalSplittingIntegrator(steps_per_period=args.steps_per_period, cutoff_hz=args.cutoff_hz,
                                          order=args.splitting_order)
    flow = Flow(model, integrator)
    began = time.perf_counter()
    fe_model, reduction = airframe_of_model_files(args.out, cache_dir=args.cache)
    print(f"airframe and reduction in {time.perf_counter() - began:.1f} s", flush=True)
    linear_hz = model.linear_modes().omega / (2 * np.pi)
    results, branches = {}, {}
    for spec in NNMS:
        branch, seconds = backbone(spec, modes[spec.key], args, model, integrator)
        branches[spec.key] = branch
        n = model.n_dofs
        draw_shapes(fe_model, [reduction.expand(branch.z0[i, :n]) for i in (0, -1)],
                    [f"{spec.title}: {branch.energy[i]:.3g} J, {branch.freq_hz[i]:.5g} Hz" for i in (0, -1)],
                    args.out / f"shape_{spec.key}.png")
        events = read_events_csv(args.out / spec.key / "events.csv")
        results[spec.key] = {
            "mode": modes[spec.key], "linear_hz": float(linear_hz[modes[spec.key] - 1]),
            "paper_hz": spec.paper_hz, "paper_mac": spec.paper_mac,
            "energy": [float(branch.energy[0]), float(branch.energy[-1])],
            "freq_hz": [float(branch.freq_hz[0]), float(branch.freq_hz[-1])],
            "relative_change": float(branch.freq_hz[-1] / branch.freq_hz[0] - 1.0),
            "points": len(branch), "seconds": seconds,
            "events": " ".join(f"{e['type']}@{float(e['energy']):.3g}J" for e in events) or "-",
            **shape_macs(fe_model, reduction, branch, n),
        }
        results[spec.key].update(before_lock_macs(fe_model, reduction, branch, n))
        print(f"{spec.key}: {results[spec.key]}", flush=True)
    plot_normalised_feps([BranchCurve(spec.title, results[spec.key]["linear_hz"], branches[spec.key].energy,
                                      branches[spec.key].freq_hz) for spec in NNMS], args.out / "fep_all.png")
    spec = next(s for s in NNMS if s.key == args.animate)
    print(f"wrote {animate(branches[spec.key], flow, reduction, fe_model, spec, args.frames, args.out)}")
    tongue = tongue_study(branches[TORSION], model, flow, fe_model, reduction, args.resonance_harmonic, args.out)
    print(f"tongue: {tongue}", flush=True)
    hops = beyond_tongues(branches[TORSION], modes[TORSION], args, model, integrator)
    tongues = tongue_folders(args.out / TORSION, model)
    print(f"wrote {plot_torsion_tongues(args.out, branches[TORSION], hops, tongues)}")
    write_report(args.out, results, tongue, hops, tongues, args)
    print(f"wrote {args.out / 'report.md'}, {args.out / 'report.json'}")


if __name__ == "__main__":
    main()

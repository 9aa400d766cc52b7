"""Show: figures and ``report.md`` of a diagnosis (``report.json`` is written by the workflow)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import StructuralModel  # noqa: E402
from .find import _frfs, affected_band  # noqa: E402
from .measurements import MeasuredRun  # noqa: E402



def _save(figure, path: Path) -> None:  # noqa: ANN001 - a matplotlib Figure
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)

def _where(entry: dict[str, Any]) -> str:
    """``"a-b"`` for one connection, ``"a-b+c-d"`` for a group, ``""`` for none."""
    return "+".join("-".join(labels) for labels in entry.get("connections", [entry["dofs"]]) if labels)


def _plot_frfs(path: Path, band: dict[str, Any], runs: Sequence[MeasuredRun], before, after, model) -> None:
    low, high = band["band_hz"]
    width = high - low
    window = (max(low - 0.5 * width, 1e-3), high + 0.5 * width)
    figure, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (title, simulated) in zip(axes, (("before", before), ("after", after))):
        for i, run in enumerate(runs):
            measured = _frfs(model, run, run.response, window)
            predicted = _frfs(model, run, simulated[i], window)
            s = [str(h.response) for h in measured].index(band["sensor"])
            line, = ax.semilogy(measured[s].frequency, np.abs(measured[s].values), lw=1.2, label=f"{run.level} measured")
            ax.semilogy(predicted[s].frequency, np.abs(predicted[s].values), "--", color=line.get_color(), lw=1.0)
        ax.set_title(f"{title}: {band['sensor']} (solid measured, dashed model)")
        ax.set_xlabel("frequency [Hz]")
    axes[0].set_ylabel("|FRF| [SI/N]")
    axes[0].legend(fontsize=7)
    _save(figure, path)


def _plot_frequency_amplitude(path: Path, band: dict[str, Any], report: dict[str, Any]) -> None:
    figure, ax = plt.subplots(figsize=(6, 4))
    for key, label, style in (("discrepancies", "model before", "s--"), ("discrepancies_after", "model after", "o-")):
        rows = [d for d in report[key] if d["mode"] == band["mode"]]  # ascending level already
        levels = [d["level"] for d in rows]
        if key == "discrepancies":
            ax.plot(levels, [d["freq_measured_hz"] for d in rows], "k^", label="measured")
        ax.plot(levels, [d["freq_simulated_hz"] for d in rows], style, label=label)
    ax.set_xlabel("level")
    ax.set_ylabel("identified natural frequency [Hz]")
    ax.set_title(f"mode {band['mode']}: frequency against excitation level")
    ax.legend()
    _save(figure, path)


def _plot_frf_trends(path: Path, band: dict[str, Any], report: dict[str, Any]) -> None:
    """Identified frequency and damping of one FRF band against the controlled force amplitude:
    measured, model before and model after."""
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
    for key, label, style in (("frf_discrepancies", "model before", "s--"),
                              ("frf_discrepancies_after", "model after", "o-")):
        rows = [d for d in report[key] if d["mode"] == band["mode"]]  # ascending force already
        force = [d["force_amplitude_n"] for d in rows]
        if key == "frf_discrepancies":
            top.plot(force, [d["freq_measured_hz"] for d in rows], "k^", label="measured")
            bottom.plot(force, [100 * d["damping_measured"] for d in rows], "k^", label="measured")
        top.plot(force, [d["freq_simulated_hz"] for d in rows], style, label=label)
        bottom.plot(force, [100 * d["damping_simulated"] for d in rows], style, label=label)
    top.set_ylabel("natural frequency [Hz]")
    bottom.set_ylabel("damping ratio [%]")
    bottom.set_xlabel("force amplitude [N]")
    top.set_title(f"mode {band['mode']} from the stepped-sine FRFs")
    top.legend(fontsize=8)
    _save(figure, path)


def _frf_find_lines(report: dict[str, Any]) -> list[str]:
    """Section-1 table of the FRF runs: per band and force level, before and after the update."""
    rows = report.get("frf_discrepancies", [])
    if not rows:
        return []
    after = {(d["mode"], d["run"]): d for d in report.get("frf_discrepancies_after", [])}
    lines = ["", "Stepped-sine (FRF) runs: single-mode fits of the first-harmonic FRFs at each controlled force "
                 "amplitude (model after the update in the last two columns):", "",
             "| band [Hz] | force [N] | use | f meas [Hz] | f model [Hz] | zeta meas | zeta model | shift | "
             "band error | significant | kind | f after [Hz] | zeta after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in rows:
        a = after.get((d["mode"], d["run"]))
        lines.append(
            f"| {d['band_hz'][0]:.3g}-{d['band_hz'][1]:.3g} | {d['force_amplitude_n']:.4g} | {d['use']} | "
            f"{d['freq_measured_hz']:.4f} | {d['freq_simulated_hz']:.4f} | {d['damping_measured']:.5f} | "
            f"{d['damping_simulated']:.5f} | {d['freq_shift_rel']:+.4f} | {d['response_error']:.3f} | "
            f"{d['significant']} | {d['kind']} | " + (f"{a['freq_simulated_hz']:.4f} | {a['damping_simulated']:.5f} |"
                                                         if a else "- | - |"))
    return lines


def _relative_motion_lines(report: dict[str, Any]) -> list[str]:
    """Section-1 table: the relative motion across each measured connection at the lowest and the top level."""
    trends = report.get("relative_motion", [])
    if not trends:
        return []
    lines = ["", "Relative motion across the measured connections, |H_i - H_j| / max(|H_i|, |H_j|) over the "
                 "half-power lines, at the lowest and the highest level (measured +- its standard error; model):", "",
             "| connection | runs | band [Hz] | lowest level | highest level | model lowest | model highest | "
             "significant |", "|---|---|---|---|---|---|---|---|"]
    for t in trends:
        low, high = t["levels"][0], t["levels"][-1]
        lines.append(f"| {'-'.join(t['dofs'])} | {t['kind']} | {t['band_hz'][0]:.3g}-{t['band_hz'][1]:.3g} | "
                     f"{low['measured']:.4f} +- {low['measured_sigma']:.4f} | "
                     f"{high['measured']:.4f} +- {high['measured_sigma']:.4f} | {low['model']:.4f} | "
                     f"{high['model']:.4f} | {t['significant']} |")
    strongest = report.get("relative_motion_strongest")
    if strongest:
        lines += ["", f"Strongest: {strongest['note']}."]
    return lines


def _plot_backbone(path: Path, backbone: dict[str, Any]) -> None:
    """Nominal and updated backbones (frequency against deformation amplitude) and the measured points."""
    figure, ax = plt.subplots(figsize=(6.5, 4.2))
    for key, style in (("nominal", "--"), ("updated", "-")):
        curve = backbone[key]
        ax.plot(np.asarray(curve["amplitude_m"]) * 1e3, curve["freq_hz"], style,
                label=f"{key} model backbone ({curve['kind']})")
    for use, marker in (("estimation", "ko"), ("validation", "ks")):
        points = [p for p in backbone["measured"] if p["use"] == use]
        if points:
            ax.plot([p["amplitude_m"] * 1e3 for p in points], [p["freq_hz"] for p in points], marker,
                    mfc="none" if use == "validation" else "k", label=f"measured ({use})")
    fit = backbone.get("fit")
    fitted = [p for p in (fit or {}).get("points", []) if p["freq_fitted_hz"] is not None]
    if fitted:
        ax.plot([p["amplitude_m"] * 1e3 for p in fitted], [p["freq_fitted_hz"] for p in fitted], "rx",
                label="backbone fit: NNM at the measured amplitudes")
    ax.set_xlabel(f"amplitude at {'-'.join(backbone['dofs'])} [mm]")
    ax.set_ylabel("frequency [Hz]")
    ax.set_title(f"mode {backbone['mode']}: NNM backbone against the measurement")
    ax.legend(fontsize=8)
    _save(figure, path)


def _backbone_lines(backbone: dict[str, Any]) -> list[str]:
    lines = ["", "### Backbone", "", f"{backbone['note']}."]
    if backbone["status"] == "skipped":
        return lines
    lines += ["", f"Amplitude: {backbone['amplitude_measure']} ({'-'.join(backbone['dofs'])}).", "",
              "| level | use | amplitude [m] | f measured [Hz] | f updated backbone [Hz] |", "|---|---|---|---|---|"]
    for p in backbone["measured"]:
        at = p["freq_updated_backbone_hz"]
        lines.append(f"| {p['level']} | {p['use']} | {p['amplitude_m']:.4g} | {p['freq_hz']:.4f} | "
                     f"{'-' if at is None else f'{at:.4f}'} |")
    for key in ("nominal", "updated"):
        curve = backbone[key]
        lines += ["", f"{key}: {len(curve['freq_hz'])} points, {curve['freq_hz'][0]:.4f} -> "
                      f"{curve['freq_hz'][-1]:.4f} Hz ({curve['stop_reason']}; {curve['seconds']:.1f} s)"]
    return lines + _backbone_fit_lines(backbone.get("fit"))


def _backbone_fit_lines(fit: dict[str, Any] | None) -> list[str]:
    if not fit:
        return []
    lines = ["", f"Backbone fit ({fit['method']}): {fit['outcome']} after {fit['iterations']} iterations "
                 f"({fit['seconds']:.1f} s); {fit['message']}.", "",
             "| parameter | time-domain fit (start) | backbone fit | std |", "|---|---|---|---|"]
    for name, entry in fit["parameters"].items():
        std = "-" if entry["std"] is None else f"{entry['std']:.3g}"
        lines.append(f"| {name} | {entry['start']:.5g} | {entry['value']:.5g} | {std} |")
    rms = fit["rms_hz"]
    lines += ["", "RMS frequency residual [Hz], start -> backbone fit: " + "; ".join(
        f"{use} {_hz(rms[use]['start'])} -> {_hz(rms[use]['fitted'])}" for use in ("estimation", "validation")) + "; "
        + fit["validation"] + "."]
    return lines


def _hz(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def _excitation_lines(report: dict[str, Any]) -> list[str]:
    excitation = report.get("excitation")
    if not excitation:
        return []
    lines = ["## 0. Excitation", "", "Unexcited bands (not analysed): " + ", ".join(
        f"{low:.3g}-{high:.3g} Hz" for low, high in excitation["unexcited_bands_hz"]) + "."]
    unobserved = [m for m in excitation["modes"] if not m["observed"]]
    if unobserved:
        lines.append("Model modes not observed (outside the excitation or without coherence; never a discrepancy): "
                     + ", ".join(f"{m['mode']} ({m['freq_hz']:.3g} Hz)" for m in unobserved) + ".")
    if report.get("noise_floor") is not None:
        lines.append(f"Noise floor (gap an exact model would leave): {report['noise_floor']:.4f}.")
    return lines + [""]


def write_report(
    out: Path, report: dict[str, Any], runs: Sequence[MeasuredRun], before, after,
    model: StructuralModel, updated: StructuralModel,
) -> None:
    """Write the figures and ``report.md`` into ``out``; adds ``report["figures"]``."""
    band = affected_band(report["bands"])
    figures = []
    if band is not None:
        _plot_frfs(out / "frf_before_after.png", band, runs, before, after, model)
        _plot_frequency_amplitude(out / "frequency_amplitude.png", band, report)
        figures = ["frf_before_after.png", "frequency_amplitude.png"]
    frf_band = affected_band(report.get("frf_bands", []))
    if frf_band is not None:
        _plot_frf_trends(out / "frf_frequency_damping_force.png", frf_band, report)
        figures.append("frf_frequency_damping_force.png")
    if report["backbone"]["status"] != "skipped":
        _plot_backbone(out / "backbone.png", report["backbone"])
        figures.append("backbone.png")
    report["figures"] = figures
    effect = report["effect"]
    lines = [
        f"# Model-discrepancy diagnosis: {Path(report['model']).name} against {Path(report['campaign']).name}",
        "",
        f"Split: {report['split']}. Analysis band {report['analysis_band_hz'][0]:.3g}-"
        f"{report['analysis_band_hz'][1]:.3g} Hz. Runs simulated from the {report['initial_state']} initial state. "
        f"Candidates ranked on the {report['screening']} error ({report['screening_reason']}). "
        f"Gap metric: {report['gap_metric']}.",
        "",
        *_excitation_lines(report),
        "## 1. Find",
        "",
        "| band [Hz] | level | use | f meas [Hz] | f model [Hz] | shift | dzeta | peak ratio | band error | significant | kind |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in report["discrepancies"]:
        lines.append(
            f"| {d['band_hz'][0]:.3g}-{d['band_hz'][1]:.3g} | {d['level']} | {d['use']} | {d['freq_measured_hz']:.4f} | "
            f"{d['freq_simulated_hz']:.4f} | {d['freq_shift_rel']:+.4f} | {d['damping_change']:+.4f} | "
            f"{d['peak_ratio']:.3f} | {d['response_error']:.3f} | {d['significant']} | {d['kind']} |"
        )
    lines += _frf_find_lines(report)
    lines += _relative_motion_lines(report)
    lines += ["", f"Localisation ({report['screening']}-error RSS reduction of the best effect at each connection):", ""]
    lines += [f"- {item['location']}: {item['rss_reduction']:.3f}" for item in report["localisation"]]
    lines += ["", "## 2. Name", "", f"Screening ({report['screening']} error), best 10 of {len(report['candidates'])}:", "",
              "| rank | type | where | dBIC | RSS reduction |", "|---|---|---|---|---|"]
    for rank, c in enumerate(report["candidates"][:10], 1):
        where = _where(c) or (f"mode {c['mode']}" if "mode" in c else "")
        lines.append(f"| {rank} | {c['type']} | {where} | {c['delta_bic']:.1f} | {c['rss_reduction']:.3f} |")
    lines += ["", "Shortlist fitted by output error (the simulated response against the measured one):", "",
              "| type | where | estimation gap | t to best | probability |", "|---|---|---|---|---|"]
    for c in report["fitted_candidates"]:
        where = _where(c) or (f"mode {c['mode']}" if "mode" in c else "")
        lines.append(f"| {c['type']} | {where} | {c['estimation_gap']:.4f} | {c['t_to_best']:.1f} | "
                     f"{c['probability']:.3f} |")
    if len(report["ties"]) > 1:
        lines += ["", "Tied (cannot be told apart within the noise): " + ", ".join(
            f"{c['type']} at {_where(c) or c.get('mode')} (p {c['probability']:.2f})" for c in report["ties"]) + "."]
    for twin in report.get("not_separated", []):
        lines += ["", f"Not separated by these data: {twin['type']} at {'-'.join(twin['dofs'])} ({twin['reason']})."]
    even = report.get("even_term_test")
    if even is not None and even.get("status") == "skipped":
        lines += ["", f"Second-harmonic test not made: {even['reason']}."]
    elif even is not None and even.get("status") == "screened":
        lines += ["", f"Second-harmonic test screened out on the unexcited lines {even['band_hz'][0]:.3g}-"
                      f"{even['band_hz'][1]:.3g} Hz: k2 d^2 added to the named effect (linearised) would be "
                      f"{even['t_linearised']:.1f} standard errors better there and remove "
                      f"{100 * even['explained_share_linearised']:.1f} % of the residual power (the fits are made "
                      f"from {even['screen_threshold_t']:g} and {100 * even['screen_threshold_explained']:g} %)."]
    elif even is not None:
        lines += ["", f"Second-harmonic test on the unexcited lines {even['band_hz'][0]:.3g}-{even['band_hz'][1]:.3g} Hz "
                      f"(gap there: named effect {even['harmonic_gap_named']:.3f}, cubic "
                      f"{even['harmonic_gap_cubic']:.3f}, k2 d^2 + k3 d^3 {even['harmonic_gap_with_even_term']:.3f}): "
                      f"the even term is {even['t_over_symmetric']:.1f} standard errors better than the better "
                      "symmetric law "
                      f"(threshold {even['threshold']:g}), removes {100 * even['explained_share']:.1f} % of the "
                      f"residual power there (at least {100 * even['min_explained_share']:g} %), and is "
                      f"{even['t_over_named']:.1f} better than the named effect; "
                      + ("significant." if even["significant"] else "not significant.")]
    lines += ["", f"Decision: {report['decision']}.", "", "## 3. Add", ""]
    lines.append(f"Effect **{effect['type']}** at {_where(effect) or effect.get('mode', '-')}:")
    for key, value in effect["parameters"].items():
        sigma = effect["uncertainty"].get(key)
        lines.append(f"- {key} = {value:.6g}" + (f" +- {sigma:.3g} (1 sigma)" if sigma is not None else " (fixed)"))
    if report["fit"]:
        lines.append(f"- fit: {report['fit']['method']}; {report['fit']['status']} ({report['fit']['message']})")
    lines += ["", "Updated model: `model_updated.toml`.", "", "## 4. Show", "",
              "| set | gap before | gap after |", "|---|---|---|",
              f"| all runs | {report['gap_before']:.4f} | {report['gap_after']:.4f} |",
              f"| estimation | {report['estimation']['gap_before']:.4f} | {report['estimation']['gap_after']:.4f} |",
              f"| validation | {report['validation']['gap_before']:.4f} | {report['validation']['gap_after']:.4f} |",
              "", "| run | level | use | gap before | gap after | noise floor |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['run']} | {r['level']} | {r['use']} | {r['gap_before']:.4f} | {r['gap_after']:.4f} | "
              f"{'-' if r['noise_floor'] is None else format(r['noise_floor'], '.4f')} |" for r in report["runs"]]
    lines += _backbone_lines(report["backbone"])
    lines += [""] + [f"![{name}]({name})" for name in figures]
    (out / "report.md").write_text("\n".join(lines) + "\n")

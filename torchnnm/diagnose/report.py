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
from .find import _frfs  # noqa: E402
from .measurements import MeasuredRun  # noqa: E402


def _affected_band(report: dict[str, Any]) -> dict[str, Any] | None:
    bands = report["bands"]
    if not bands:
        return None
    rank = {"amplitude_dependent": 0, "amplitude_independent": 1, "none": 2}
    return min(bands, key=lambda b: (rank[b["kind"]], -abs(b["freq_shift_trend_per_log_amplitude"])))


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
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _plot_frequency_amplitude(path: Path, band: dict[str, Any], report: dict[str, Any]) -> None:
    figure, ax = plt.subplots(figsize=(6, 4))
    for key, label, style in (("discrepancies", "model before", "s--"), ("discrepancies_after", "model after", "o-")):
        rows = [d for d in report[key] if d["band_hz"] == band["band_hz"]]  # ascending level already
        levels = [d["level"] for d in rows]
        if key == "discrepancies":
            ax.plot(levels, [d["freq_measured_hz"] for d in rows], "k^", label="measured")
        ax.plot(levels, [d["freq_simulated_hz"] for d in rows], style, label=label)
    ax.set_xlabel("level")
    ax.set_ylabel("identified natural frequency [Hz]")
    ax.set_title(f"mode {band['mode']}: frequency against excitation level")
    ax.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_report(
    out: Path, report: dict[str, Any], runs: Sequence[MeasuredRun], before, after,
    model: StructuralModel, updated: StructuralModel,
) -> None:
    """Write the figures and ``report.md`` into ``out``; adds ``report["figures"]``."""
    band = _affected_band(report)
    figures = []
    if band is not None:
        _plot_frfs(out / "frf_before_after.png", band, runs, before, after, model)
        _plot_frequency_amplitude(out / "frequency_amplitude.png", band, report)
        figures = ["frf_before_after.png", "frequency_amplitude.png"]
    report["figures"] = figures
    effect = report["effect"]
    lines = [
        f"# Model-discrepancy diagnosis: {Path(report['model']).name} against {Path(report['campaign']).name}",
        "",
        f"Split: {report['split']}. Analysis band {report['analysis_band_hz'][0]:.3g}-"
        f"{report['analysis_band_hz'][1]:.3g} Hz. Gap metric: {report['gap_metric']}.",
        "",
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
    lines += ["", "Localisation (equation-error RSS reduction of the best effect at each connection):", ""]
    lines += [f"- {'-'.join(item['dofs'])}: {item['rss_reduction']:.3f}" for item in report["localisation"]]
    lines += ["", "## 2. Name", "", "| rank | type | dofs | score | dBIC | RSS reduction | with linear background |",
              "|---|---|---|---|---|---|---|"]
    for rank, c in enumerate(report["candidates"][:10], 1):
        where = "-".join(c["dofs"]) or (f"mode {c['mode']}" if "mode" in c else "")
        lines.append(f"| {rank} | {c['type']} | {where} | {c['score']:.3f} | {c['delta_bic']:.1f} | "
                     f"{c['rss_reduction']:.3f} | {c['with_linear_background']} |")
    lines += ["", f"Decision: {report['decision']}.", "", "## 3. Add", ""]
    lines.append(f"Effect **{effect['type']}** at {effect['dofs'] or effect.get('mode', '-')}:")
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
              "", "| run | level | use | gap before | gap after |", "|---|---|---|---|---|"]
    lines += [f"| {r['run']} | {r['level']} | {r['use']} | {r['gap_before']:.4f} | {r['gap_after']:.4f} |"
              for r in report["runs"]]
    lines += [""] + [f"![{name}]({name})" for name in figures]
    (out / "report.md").write_text("\n".join(lines) + "\n")

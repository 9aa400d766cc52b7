"""Find: how the motion across each measured connection changes with the force level.

A joint that softens or slips lets its two sides move more against each other as the level rises,
while a linear model keeps their ratio. This is read from the data alone, before any candidate is
fitted, so it can point at a connection that the model cannot act through (a nominal model without
the connection's own flexibility puts every fitted effect elsewhere).

Per resonance band and per candidate connection whose two DOFs are measured in the same quantity
and direction, at each level: the relative motion ``r = |H_i - H_j| / max(|H_i|, |H_j|)`` on the
lines of the measured half-power band (the most responsive channel's peak to ``1/sqrt(2)`` of it,
followed from level to level as it shifts, while it stays nearest to the band's linear mode),
its median and, as its standard error, the sample standard deviation over those lines over
``sqrt(lines)`` (it holds the ratio's own change across the band, so it errs large); the same for
the nominal model's FRFs on the model's own half-power lines (a linear model keeps the ratio at its
resonance; at the measured, shifted peak it would be off resonance). A level whose peak is not
closed inside the lines gives no value. The trend is the change of ``r`` from the lowest to
the highest level, measured against the model's; it is ``significant`` beyond 3 standard errors.

This is a fact of the data, not a localisation by itself: a joint that changes the mode shape
moves the relative motion across other connections too, and on the 13-DOF practice campaigns the
strongest trend lay elsewhere than at the hidden joint. It is telling where a connection the model
holds nearly rigid (a small ``receptance_ratio``) parts with the level, as at the F-16's payload
interface.

The model's ``receptance_ratio`` ``|H_ii + H_jj - 2 H_ij| / max(|H_ii|, |H_jj|)`` (displacement
receptances at the lowest level's peak) says how much an element across the connection can move
the structure in the model, against one at either side to ground.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..gvt.records import FrequencyResponse
from ..model import StructuralModel

SIGNIFICANCE = 3.0
"""Standard errors beyond which the measured change of the relative motion, less the model's, counts."""


@dataclass(frozen=True)
class LevelResponses:
    """One run's FRFs over the analysis band: every measured channel, and the nominal model's on the same lines.

    amplitude : the run's force amplitude [N]; measured / predicted : one FRF per response channel
    """

    run: str
    amplitude: float
    measured: Sequence[FrequencyResponse]
    predicted: Sequence[FrequencyResponse]


@dataclass(frozen=True)
class RelativeMotionTrend:
    """The relative motion across one connection in one band, over the levels (ascending force).

    measured / measured_sigma / model : (levels,) relative motion ``r`` [-] and its standard error
    freq_hz : (levels,) the measured peak line [Hz]; growth : ``r`` at the top level over the lowest's
    receptance_ratio : the model's receptance across the connection over that at either side
    """

    dofs: tuple[str, str]
    kind: Literal["frf", "time_history"]
    mode: int
    band_hz: tuple[float, float]
    runs: tuple[str, ...]
    amplitude: np.ndarray
    freq_hz: np.ndarray
    measured: np.ndarray
    measured_sigma: np.ndarray
    model: np.ndarray
    receptance_ratio: float

    @property
    def growth_measured(self) -> float:
        return float(self.measured[-1] / self.measured[0])

    @property
    def growth_model(self) -> float:
        return float(self.model[-1] / self.model[0])

    @property
    def excess_change(self) -> float:
        """Change of the measured ``r`` from the lowest to the top level less the model's change."""
        return float((self.measured[-1] - self.measured[0]) - (self.model[-1] - self.model[0]))

    @property
    def significant(self) -> bool:
        sigma = float(np.hypot(self.measured_sigma[-1], self.measured_sigma[0]))
        return abs(self.excess_change) > SIGNIFICANCE * sigma

    def as_dict(self) -> dict[str, Any]:
        """The report's ``relative_motion`` entry."""
        return {"dofs": list(self.dofs), "kind": self.kind, "mode": self.mode, "band_hz": list(self.band_hz),
                "levels": [{"run": r, "force_amplitude_n": float(a), "freq_hz": float(f), "measured": float(m),
                            "measured_sigma": float(s), "model": float(p)}
                           for r, a, f, m, s, p in zip(self.runs, self.amplitude, self.freq_hz, self.measured,
                                                       self.measured_sigma, self.model)],
                "growth_measured": self.growth_measured, "growth_model": self.growth_model,
                "excess_change": self.excess_change, "significant": self.significant,
                "receptance_ratio": self.receptance_ratio}


def measured_pairs(locations: Sequence[Sequence[str]], channels: Sequence[FrequencyResponse]) -> list[tuple[str, str]]:
    """The two-DOF connections among ``locations`` whose DOFs both carry a channel of one quantity and
    share a direction (the relative motion of two transducers measuring different things is no deformation)."""
    quantity = {c.response.label: c.response.quantity for c in channels}
    pairs = []
    for location in locations:
        if len(location) != 2 or not all(label in quantity for label in location):
            continue
        first, second = location
        if quantity[first] == quantity[second] and first.partition(":")[2] == second.partition(":")[2]:
            pairs.append((first, second))
    return list(dict.fromkeys(pairs))


def _ratio(frfs: Sequence[FrequencyResponse], pair: tuple[str, str], lines: np.ndarray) -> np.ndarray:
    by_label = {f.response.label: f.values[lines] for f in frfs}
    h_i, h_j = by_label[pair[0]], by_label[pair[1]]
    return np.abs(h_i - h_j) / np.maximum(np.abs(h_i), np.abs(h_j)).clip(1e-300)


def _peak_line(magnitude: np.ndarray, start: int) -> int:
    """The local maximum of ``magnitude`` reached by climbing from line ``start``."""
    peak = start
    while True:
        neighbours = [i for i in (peak - 1, peak + 1) if 0 <= i < magnitude.size and magnitude[i] > magnitude[peak]]
        if not neighbours:
            return peak
        peak = max(neighbours, key=lambda i: magnitude[i])


def _half_power_lines(magnitude: np.ndarray, peak: int) -> np.ndarray | None:
    """The lines around ``peak`` down to ``1/sqrt(2)`` of it; ``None`` if that band is not closed."""
    low = high = peak
    while low > 0 and magnitude[low - 1] >= magnitude[peak] / np.sqrt(2):
        low -= 1
    while high + 1 < magnitude.size and magnitude[high + 1] >= magnitude[peak] / np.sqrt(2):
        high += 1
    if low == 0 or high == magnitude.size - 1:
        return None
    return np.arange(low, high + 1)


def _followed_resonance(frfs_by_level: Sequence[Sequence[FrequencyResponse]], band: tuple[float, float],
                        modes_hz: np.ndarray, mode: int) -> list[np.ndarray | None]:
    """Per level, the half-power lines of the resonance of linear mode ``mode`` (0-based into
    ``modes_hz`` [Hz]): at the lowest level the peak of the most responsive channel inside
    ``band`` (not on its edge: that is a neighbour's tail), at each further level the local
    maximum climbed to from the previous level's peak frequency, so that a resonance that shifts
    with the level is followed out of its linear band. Once the peak lies nearer (in ratio) to
    another mode's linear frequency, it is that mode's, and the rest of the levels give ``None``."""
    first = frfs_by_level[0]
    inside = np.flatnonzero((first[0].frequency >= band[0]) & (first[0].frequency <= band[1]))
    if inside.size < 3:
        return [None] * len(frfs_by_level)
    strongest = max(first, key=lambda f: np.abs(f.values[inside]).max())
    peak = int(inside[np.argmax(np.abs(strongest.values[inside]))])
    if peak in (inside[0], inside[-1]):
        return [None] * len(frfs_by_level)
    out: list[np.ndarray | None] = []
    freq = float(strongest.frequency[peak])
    for frfs in frfs_by_level:
        same = [f for f in frfs if f.response == strongest.response]
        if not same:  # this run does not measure the channel the resonance is followed on
            out.append(None)
            continue
        magnitude = np.abs(same[0].values)
        peak = _peak_line(magnitude, int(np.argmin(np.abs(same[0].frequency - freq))))
        freq = float(same[0].frequency[peak])
        if int(np.argmin(np.abs(np.log(freq / modes_hz)))) != mode:
            return out + [None] * (len(frfs_by_level) - len(out))
        out.append(_half_power_lines(magnitude, peak))
    return out


def receptance_ratio(model: StructuralModel, pair: tuple[str, str], freq_hz: float) -> float:
    """``|H_ii + H_jj - 2 H_ij| / max(|H_ii|, |H_jj|)`` of the model's displacement receptance at
    ``freq_hz``; NaN where the undamped model resonates exactly there (no receptance)."""
    omega = 2.0 * np.pi * freq_hz
    dynamic = (model.stiffness.detach().numpy() - omega**2 * model.mass.detach().numpy()
               + 1j * omega * model.damping.numpy())
    i, j = model.dof_index(pair[0]), model.dof_index(pair[1])
    try:
        columns = np.linalg.solve(dynamic, np.eye(model.n_dofs)[:, [i, j]])
    except np.linalg.LinAlgError:
        return float("nan")
    h_ii, h_jj, h_ij = columns[i, 0], columns[j, 1], columns[i, 1]
    return float(abs(h_ii + h_jj - 2.0 * h_ij) / max(abs(h_ii), abs(h_jj)))


def relative_motion_trend(model: StructuralModel, pair: tuple[str, str], kind: Literal["frf", "time_history"],
                          mode: int, band: tuple[float, float],
                          levels: Sequence[LevelResponses]) -> RelativeMotionTrend | None:
    """The trend across ``pair`` in ``band`` (``mode``: 1-based) over ``levels`` in ascending force;
    ``None`` with fewer than two levels that resolve the resonance on at least three lines."""
    kept = []
    modes_hz = model.linear_modes().freq_hz
    measured_lines = _followed_resonance([level.measured for level in levels], band, modes_hz, mode - 1)
    model_lines = _followed_resonance([level.predicted for level in levels], band, modes_hz, mode - 1)
    for level, lines, linear_lines in zip(levels, measured_lines, model_lines):
        measured_labels = {f.response.label for f in level.measured}
        if lines is None or linear_lines is None or lines.size < 3 or not set(pair) <= measured_labels:
            continue
        measured = _ratio(level.measured, pair, lines)
        strongest = max(level.measured, key=lambda f: np.abs(f.values[lines]).max())
        peak_freq = float(strongest.frequency[lines[np.argmax(np.abs(strongest.values[lines]))]])
        kept.append((level, peak_freq, float(np.median(measured)), float(np.std(measured, ddof=1)) / np.sqrt(lines.size),
                     float(np.median(_ratio(level.predicted, pair, linear_lines)))))
    if len(kept) < 2:
        return None
    return RelativeMotionTrend(
        dofs=pair, kind=kind, mode=mode, band_hz=band, runs=tuple(k[0].run for k in kept),
        amplitude=np.array([k[0].amplitude for k in kept]), freq_hz=np.array([k[1] for k in kept]),
        measured=np.array([k[2] for k in kept]), measured_sigma=np.array([k[3] for k in kept]),
        model=np.array([k[4] for k in kept]), receptance_ratio=receptance_ratio(model, pair, kept[0][1]))


def strongest_trend(trends: Sequence[RelativeMotionTrend]) -> RelativeMotionTrend | None:
    """The significant trend with the largest relative growth beyond the model's, if any."""
    significant = [t for t in trends if t.significant and t.excess_change > 0]
    return max(significant, key=lambda t: t.growth_measured / t.growth_model, default=None)

"""Measured runs arranged on the model's DOFs: forces, response channels, reconstructed states.

A campaign run holds a force channel at each excitation DOF and response channels (displacement,
velocity or acceleration) at model DOF labels. For the comparison every run is band-limited to the
analysis band ``[f_low, f_high]`` [Hz]; where every model DOF carries a response channel, the full
state ``x, v, a`` is reconstructed by spectral integration / differentiation in that band (the
restoring-force-surface practice, seed Eq. 14-15), on which the screening evaluates candidate forces.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..gvt.records import Channel, TimeHistory
from ..io.campaign import Campaign
from ..model import StructuralModel

_ORDER = {"displacement": 0, "velocity": 1, "acceleration": 2}
EXPANSION_MARGIN = 0.05  # modes within this relative distance of the band span the expanded motion


@dataclass(frozen=True, eq=False)
class MeasuredRun:
    """One time-history run on the model DOFs.

    Attributes
    ----------
    name : the run's file name (report key)
    level : free-text level; amplitude : force RMS [N] (orders the levels)
    use : ``"estimation"`` or ``"validation"``
    sample_rate : [Hz]
    excitation : (T, n) external force on the model DOFs as recorded [N]: what simulations are
        driven by (band-limiting the force before simulating it leaks out-of-band transients, the
        sweep's onset and the record's wrap-around, into the band)
    force : (T, n) the same, band-limited (the Find stage's and the equation-error screening's force)
    channels : response channels; response : (n_channels, T) band-limited measurement [SI]
    states : ``(x, v, a)`` each (T, n) [m, m/s, m/s^2]; unmeasured DOFs are expanded on the model's modes
        near the band; ``None`` when there are fewer sensors than such modes
    raw : (n_channels, T) the response channels as recorded (the noise floor is read off them)
    """

    name: str
    level: str
    amplitude: float
    use: str
    sample_rate: float
    excitation: np.ndarray
    force: np.ndarray
    channels: tuple[Channel, ...]
    response: np.ndarray
    states: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    raw: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return self.force.shape[0]


def band_limit(signal: np.ndarray, sample_rate: float, band: tuple[float, float], order: int = 0) -> np.ndarray:
    """Band-pass ``signal`` (..., T) to ``band`` [Hz] and apply ``(i w)^order`` (negative: integrate)."""
    spectrum = np.fft.rfft(signal, axis=-1)
    omega = 2.0 * np.pi * np.fft.rfftfreq(signal.shape[-1], 1.0 / sample_rate)
    keep = (omega >= 2.0 * np.pi * band[0]) & (omega <= 2.0 * np.pi * band[1])
    if order < 0:
        keep &= omega > 0  # no static part of an integrated signal
    factor = np.zeros(omega.shape, dtype=complex)
    factor[keep] = (1j * omega[keep]) ** order
    return np.fft.irfft(spectrum * factor, n=signal.shape[-1], axis=-1)


def split_uses(campaign: Campaign) -> tuple[list[str], str]:
    """The use of each run: the manifest's ``use`` where given; otherwise an interleaved split.

    Without any ``use`` key the runs of each kind, ordered by level as listed, alternate
    estimation / validation starting with estimation (levels 1, 3, 5... estimate; 2, 4... validate,
    the F-16 benchmark's convention), so both sets span the amplitude range.
    """
    given = [run.use for run in campaign.runs]
    if all(use is not None for use in given):
        return list(given), "from the campaign's use keys"
    if any(use is not None for use in given):
        missing = [run.file for run in campaign.runs if run.use is None]
        raise ValueError(f"campaign: either every [[run]] or none gives 'use'; missing in {missing}")
    uses, count = [], {}
    for run in campaign.runs:
        index = count.get(run.kind, 0)
        count[run.kind] = index + 1
        uses.append("estimation" if index % 2 == 0 else "validation")
    if "validation" not in uses:
        uses = ["estimation"] * len(uses)
        return uses, "single run per kind: every run used for estimation, none left for validation"
    return uses, "interleaved by level within each kind (1st, 3rd, ... estimation; 2nd, 4th, ... validation)"


def prepare_runs(
    model: StructuralModel, campaign: Campaign, band: tuple[float, float]
) -> tuple[list[MeasuredRun], list[str], str]:
    """Arrange the time-history runs of ``campaign`` on ``model``; returns runs, skipped notes, split."""
    uses, split = split_uses(campaign)
    runs, skipped = [], []
    labels = set(model.dof_labels)
    for run, use in zip(campaign.runs, uses):
        if not isinstance(run.data, TimeHistory):
            continue  # FRF runs: torchnnm.diagnose.frf_runs
        record = run.data
        n = model.n_dofs
        force = np.zeros((record.data.shape[1], n))
        channels, rows = [], []
        for channel, row in zip(record.channels, record.data):
            if channel.label not in labels:
                raise ValueError(
                    f"{run.file}: channel {channel} is at a label the model lacks; model DOFs: "
                    f"{list(model.dof_labels)[:20]}"
                )
            if channel.quantity == "force":
                force[:, model.dof_index(channel.label)] += row
            else:
                channels.append(channel)
                rows.append(row)
        forces = [c for c in record.channels if c.quantity == "force"]
        if not forces or not channels:
            skipped.append(f"{run.file}: needs a force channel and at least one response channel (it has "
                           f"{len(forces)} force and {len(channels)} response channels)")
            continue
        if not np.any(force):
            skipped.append(f"{run.file}: {'its force channels' if len(forces) > 1 else 'its force channel'} "
                           f"({', '.join(str(c) for c in forces)}) {'hold' if len(forces) > 1 else 'holds'} only "
                           "zeros: the run was not excited")
            continue
        fs = record.sample_rate
        excitation, force = force, band_limit(force.T, fs, band).T
        response = band_limit(np.asarray(rows), fs, band)
        states = _states(model, channels, np.asarray(rows), fs, band)
        amplitude = float(np.sqrt(np.mean(force**2, axis=0)).max())
        runs.append(MeasuredRun(run.file, run.level, amplitude, use, fs, excitation, force, tuple(channels),
                                response, states, np.asarray(rows)))
    return runs, skipped, split


def displacement(run: MeasuredRun, label: str, band: tuple[float, float]) -> np.ndarray | None:
    """Displacement (T,) [m] at DOF ``label`` band-limited to ``band`` [Hz], from its measured channel.

    Displacement channels are preferred (no integration), then velocity, then acceleration;
    ``None`` when no response channel sits at ``label``.
    """
    at_label = [i for i, channel in enumerate(run.channels) if channel.label == label]
    if not at_label:
        return None
    best = min(at_label, key=lambda i: _ORDER[run.channels[i].quantity])
    return band_limit(run.response[best], run.sample_rate, band, -_ORDER[run.channels[best].quantity])


def _states(
    model: StructuralModel, channels: list[Channel], rows: np.ndarray, sample_rate: float, band: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    chosen: dict[int, int] = {}
    for i, channel in enumerate(channels):
        dof = model.dof_index(channel.label)
        # Prefer displacement (no integration), then velocity, then acceleration.
        if dof not in chosen or _ORDER[channel.quantity] < _ORDER[channels[chosen[dof]].quantity]:
            chosen[dof] = i
    x = np.zeros((model.n_dofs, rows.shape[1]))
    for dof, i in chosen.items():
        x[dof] = band_limit(rows[i], sample_rate, band, -_ORDER[channels[i].quantity])
    if len(chosen) < model.n_dofs:
        # Unmeasured DOFs from the model's modes near the band (modal expansion, SEREP-like): the band-limited
        # motion lives on those modes. Impossible with fewer sensors than such modes.
        modes = model.linear_modes()
        near = (modes.freq_hz >= band[0] * (1 - EXPANSION_MARGIN)) & (modes.freq_hz <= band[1] * (1 + EXPANSION_MARGIN))
        shapes = modes.shapes[:, near]
        measured = sorted(chosen)
        if shapes.shape[1] == 0 or len(measured) < shapes.shape[1]:
            return None
        coordinates = np.linalg.lstsq(shapes[measured], x[measured], rcond=None)[0]
        unmeasured = [dof for dof in range(model.n_dofs) if dof not in chosen]
        x[unmeasured] = shapes[unmeasured] @ coordinates
    v = band_limit(x, sample_rate, band, 1)
    a = band_limit(x, sample_rate, band, 2)
    return x.T, v.T, a.T

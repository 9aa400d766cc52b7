"""Show: the NNM backbone of the affected mode against the measured frequency-amplitude points.

The backbone is the branch of nonlinear normal modes of a model's conservative part (no viscous
damping, no dissipative element) continued from its linear mode with the NNM engine
(:class:`~torchnnm.continuation.Continuation`, no event detection). Along it, the amplitude is the
first-harmonic amplitude [m] of the deformation ``d = b' x`` at the location where the discrepancy
was localised (``b = e_i - e_j`` across a connection, ``e_i`` to ground), from one period of the
orbit (:func:`~torchnnm.motion.sample_orbit`).

The measured points are, per level, the natural frequency the Find stage identified in the mode's
band (single-mode fit of the H1 FRF) against the peak of the measured deformation band-limited to
that band: the sweep passes the resonance once, where the band-limited deformation peaks, and the
band limit keeps its fundamental only, as the first-harmonic amplitude of the backbone does.

A model whose conservative part is linear (the effect is friction or nonlinear damping) has the
linear frequency as its backbone: it is drawn flat, and the note says so.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..continuation import Continuation, ContinuationConfig, StepSizeConfig, StopConfig, linear_mode_start
from ..elements import AbstractElement, ConnectionElement
from ..events import DetectionConfig
from ..flow import Flow
from ..integrators import AbstractIntegrator, ModalSplittingIntegrator, TorchdiffeqIntegrator
from ..model import StructuralModel
from ..motion import sample_orbit
from ..shooting import ShootingProblem, VelocityPhase
from .backbone_fit import BackboneFitConfig, MeasuredPoint, fit_backbone
from .candidates import LINEAR_DAMPING, LINEAR_STIFFNESS, NONE, Location
from .find import affected_band
from .harmonic import describing_function
from .measurements import MeasuredRun, displacement

AMPLITUDE_MEASURE = "first-harmonic amplitude of the deformation at the location [m]"


@dataclass(frozen=True)
class BackboneConfig:
    """How far and how finely the backbone is continued.

    margin : continue to ``margin`` times the largest measured amplitude
    start_fraction : start at this fraction of that target amplitude (quasi-linear)
    freq_ratio : stop when the frequency leaves ``[f0 / freq_ratio, f0 * freq_ratio]``
        (a softening branch that escapes, a hardening one far beyond the test)
    max_points : continuation points at most
    steps_per_period : steps of the modal splitting integrator per period
    n_samples : samples of one period for the first-harmonic amplitude
    mode : the mode (1-based) drawn; default the mode of the band that carries the discrepancy
    """

    margin: float = 1.2
    start_fraction: float = 0.02
    freq_ratio: float = 2.0
    max_points: int = 40
    steps_per_period: int = 128
    n_samples: int = 64
    mode: int | None = None

    def __post_init__(self) -> None:
        if not self.margin >= 1.0:
            raise ValueError(f"margin must be >= 1, got {self.margin}")
        if not 0.0 < self.start_fraction < 1.0:
            raise ValueError(f"start_fraction must be in (0, 1), got {self.start_fraction}")
        if not self.freq_ratio > 1.0:
            raise ValueError(f"freq_ratio must be > 1, got {self.freq_ratio}")
        if self.mode is not None and self.mode < 1:
            raise ValueError(f"mode must be a 1-based mode number or None, got {self.mode}")
        if self.max_points < 2 or self.steps_per_period < 8 or self.n_samples < 8:
            raise ValueError("max_points must be >= 2, steps_per_period and n_samples >= 8, got "
                             f"{self.max_points}, {self.steps_per_period}, {self.n_samples}")


@dataclass(frozen=True)
class BackboneCurve:
    """A backbone in the frequency-amplitude plane.

    freq_hz, amplitude, energy : (k,) frequency [Hz], first-harmonic deformation amplitude [m],
        energy [J] per point
    kind : ``"continued"`` (NNM branch) or ``"linear"`` (the conservative part is linear: flat)
    stop_reason : why the continuation stopped; n_rhs_evals : vector-field evaluations; seconds
    orbits : ``(z0, T)`` per point (a continued curve);  phase_dof : their phase-condition DOF
    """

    freq_hz: np.ndarray
    amplitude: np.ndarray
    energy: np.ndarray
    kind: str
    stop_reason: str
    n_rhs_evals: int
    seconds: float
    orbits: tuple[tuple[torch.Tensor, float], ...] = ()
    phase_dof: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "freq_hz": self.freq_hz.tolist(), "amplitude_m": self.amplitude.tolist(),
                "energy_j": self.energy.tolist(), "stop_reason": self.stop_reason,
                "n_rhs_evals": self.n_rhs_evals, "seconds": self.seconds}


def conservative_part(model: StructuralModel) -> StructuralModel:
    """``model`` without viscous damping and without its dissipative (non-conservative) elements."""
    return model.conservative_part()


def _integrator(model: StructuralModel, config: BackboneConfig) -> AbstractIntegrator:
    # Connection elements allow the modal splitting: exact linear part (so the low-amplitude end is
    # the linear frequency to round-off) at a fraction of the cost of an adaptive solve with tangents.
    if all(isinstance(e, ConnectionElement) for e in model.elements):
        return ModalSplittingIntegrator(steps_per_period=config.steps_per_period)
    return TorchdiffeqIntegrator(rtol=1e-9, atol=1e-9)


def first_harmonic(flow: Flow, z0: torch.Tensor, period: float, direction: np.ndarray, n_samples: int) -> float:
    """First-harmonic amplitude [m] of ``d = direction' x`` over one period [s] from ``z0`` (2n,)."""
    samples = sample_orbit(flow, z0, period, n_samples=n_samples)
    spectrum = np.fft.rfft(samples.displacement @ direction)
    return float(2.0 * np.abs(spectrum[1]) / n_samples)


def backbone_curve(
    model: StructuralModel, mode: int, direction: np.ndarray, amplitude_max: float,
    config: BackboneConfig = BackboneConfig(),
) -> BackboneCurve:
    """Backbone of linear mode ``mode`` (1-based) of ``model``'s conservative part.

    direction : (n,) localisation vector ``b`` of the deformation ``d = b' x``
    amplitude_max : largest measured deformation amplitude [m]; the branch is continued until its
        first-harmonic amplitude passes ``config.margin * amplitude_max``
    """
    began = time.perf_counter()
    conservative = conservative_part(model)
    modes = conservative.linear_modes()
    omega = float(modes.omega[mode - 1])
    coupling = float(modes.shapes[:, mode - 1] @ direction)
    if not amplitude_max > 0:
        raise ValueError(f"amplitude_max must be positive [m], got {amplitude_max}")
    if abs(coupling) <= 1e-9 * float(np.abs(modes.shapes[:, mode - 1]).max()) * float(np.abs(direction).max()):
        raise ValueError(f"mode {mode} does not deform the given direction (b' phi = {coupling:.3g})")
    target = config.margin * amplitude_max
    if not conservative.elements:
        flat = np.array([modes.freq_hz[mode - 1]] * 2)
        return BackboneCurve(flat, np.array([0.0, target]), 0.5 * (omega * np.array([0.0, target]) / coupling) ** 2,
                             "linear", "the conservative part is linear", 0, time.perf_counter() - began)
    # Linear estimate of the energy at a deformation amplitude A: modal amplitude A / |b' phi|.
    energy = lambda amplitude: 0.5 * (omega * amplitude / coupling) ** 2
    start = linear_mode_start(conservative, mode, energy=energy(config.start_fraction * target))
    flow = Flow(conservative, _integrator(conservative, config))
    problem = ShootingProblem(flow, VelocityPhase(start.phase_dof, conservative.n_dofs))
    f0 = omega / (2.0 * math.pi)
    stop = StopConfig(energy_max=100.0 * energy(target), freq_min_hz=f0 / config.freq_ratio,
                      freq_max_hz=f0 * config.freq_ratio, max_points=config.max_points)
    continuation = Continuation(problem, start.z0, start.period, ContinuationConfig(
        step=StepSizeConfig(ds=0.1, ds_max=0.5), stop=stop, detection=DetectionConfig(enabled=False)))
    freq, amplitude, energies, orbits, evaluations = [], [], [], [], 0
    stop_reason = None
    for point in continuation:
        orbits.append((point.z0.detach().clone(), float(point.period) / point.harmonic))  # the minimal period
        freq.append(point.freq_hz)
        energies.append(point.energy)
        amplitude.append(first_harmonic(flow, point.z0, point.period, direction, config.n_samples))
        evaluations += point.n_rhs_evals
        if amplitude[-1] >= target:
            stop_reason = f"amplitude {amplitude[-1]:.4g} m passed {target:.4g} m"
            break
    stop_reason = stop_reason or continuation.stop_reason or "no point converged"
    return BackboneCurve(np.array(freq), np.array(amplitude), np.array(energies), "continued", stop_reason,
                         evaluations, time.perf_counter() - began, tuple(orbits), start.phase_dof)


def measured_points(
    runs: Sequence[MeasuredRun], rows: Sequence[Mapping[str, Any]], location: Location, band: tuple[float, float],
) -> list[dict[str, Any]]:
    """Per level of the band: identified frequency [Hz] and peak band-limited deformation [m].

    rows : the Find stage's records of this band (``run``, ``level``, ``use``, ``freq_measured_hz``)
    Levels whose run lacks a response channel at a location DOF are left out.
    """
    by_name = {run.name: run for run in runs}
    points = []
    for row in rows:
        run = by_name[row["run"]]
        parts = [displacement(run, label, band) for label in location.labels]
        if any(part is None for part in parts):
            continue
        deformation = parts[0] - (parts[1] if len(parts) == 2 else 0.0)
        points.append({"run": run.name, "level": row["level"], "use": row["use"],
                       "freq_hz": float(row["freq_measured_hz"]), "amplitude_m": float(np.abs(deformation).max())})
    return points


def _skipped(note: str, **extra: Any) -> dict[str, Any]:
    return {"status": "skipped", "note": note, **extra}


def show_backbone(
    model: StructuralModel, updated: StructuralModel, effect: Mapping[str, Any], bands: Sequence[Mapping[str, Any]],
    discrepancies: Sequence[Mapping[str, Any]], runs: Sequence[MeasuredRun], config: BackboneConfig = BackboneConfig(),
    added: Sequence[AbstractElement] = (),
) -> dict[str, Any]:
    """The ``backbone`` entry of the report: nominal and updated backbones, the measured points and
    the Gauss-Newton fit of the added elements' parameters to them (:mod:`.backbone_fit`).

    effect : the report's effect (``type``, ``dofs``: the amplitude is taken at its first connection)
    bands : the report's bands (``band_hz``, ``mode``, ``kind``); the one of ``config.mode`` is drawn, or
        else the amplitude-dependent one whose mode the added elements move most at the measured
        amplitudes (:func:`predicted_shift`; a band at the edge of the excitation can show a steep
        but spurious trend)
    discrepancies : the Find stage's records (per band and level)
    added : the elements the update added to ``updated`` (their parameters are fitted)
    """
    if effect["type"] in (NONE, LINEAR_STIFFNESS, LINEAR_DAMPING):
        return _skipped(f"the effect is {effect['type']}: linear, so the backbone is the linear frequency "
                        "of the mode (no amplitude dependence to draw)")
    if config.mode is None:
        band = _informative_band(updated, added, bands, discrepancies, runs, Location(tuple(effect["dofs"])))
    else:
        band = next((b for b in bands if b["mode"] == config.mode), None)
        if band is None:
            return _skipped(f"mode {config.mode} has no band the Find stage could resolve (outside the analysis "
                            "band, or too few frequency lines in it: a longer record resolves it)")
    if band is None:
        return _skipped("no resonance band inside the analysis band")
    location = Location(tuple(effect["dofs"]))
    mode = int(band["mode"])
    rows = [d for d in discrepancies if d["mode"] == band["mode"]]
    measured = measured_points(runs, rows, location, tuple(band["band_hz"]))
    common = {"mode": mode, "band_hz": list(band["band_hz"]), "dofs": list(location.labels),
              "amplitude_measure": AMPLITUDE_MEASURE, "measured": measured}
    if not measured:
        return _skipped(f"no measured response at {list(location.labels)} to compare with", **common)
    direction = location.vector(updated)
    shape = updated.linear_modes().shapes[:, mode - 1]
    if abs(float(shape @ direction)) <= 1e-9 * float(np.abs(shape).max()):
        return _skipped(f"mode {mode} does not deform {'-'.join(location.labels)}", **common)
    amplitude_max = max(p["amplitude_m"] for p in measured)
    nominal_curve = backbone_curve(model, mode, direction, amplitude_max, config)
    updated_curve = backbone_curve(updated, mode, direction, amplitude_max, config)
    for point in measured:
        point["freq_updated_backbone_hz"] = _at_amplitude(updated_curve, point["amplitude_m"])
    linear = updated_curve.kind == "linear"
    note = (f"the updated model's conservative part is linear ({effect['type']} is dissipative): its backbone "
            "is the linear frequency, drawn flat; the measured frequency change comes from the dissipative effect"
            if linear else f"NNM backbone of mode {mode} of the conservative part (no damping), "
                           f"continued to {config.margin:g} x the largest measured amplitude")
    fit = None if linear else _fit(updated, added, measured, direction, updated_curve, config)
    return {"status": "linear" if linear else "computed", "note": note, **common,
            "nominal": nominal_curve.as_dict(), "updated": updated_curve.as_dict(), "fit": fit,
            "figure": "backbone.png"}


def predicted_shift(model: StructuralModel, elements: Sequence[AbstractElement], mode: int, direction: np.ndarray,
                    amplitude: float) -> float:
    """First-order relative frequency change of linear mode ``mode`` (1-based) of ``model`` when the
    deformation ``direction' x`` moves at ``amplitude`` [m]: ``sum_e (Re N_e(a_e) - Re N_e(0))
    (b_e' phi)^2 / (2 w^2)`` over the connection ``elements`` (describing functions ``N_e`` at
    their own deformation amplitudes ``a_e`` in the mode's shape)."""
    modes = model.linear_modes()
    phi, omega = modes.shapes[:, mode - 1], float(modes.omega[mode - 1])
    coupling = abs(float(direction @ phi))
    if coupling == 0.0 or omega <= 0.0:
        return 0.0
    change = 0.0
    for element in elements:
        if not isinstance(element, ConnectionElement):
            continue
        share = float(element.localisation.numpy() @ phi)
        values = describing_function(element, np.array([amplitude * abs(share) / coupling, 0.0]), omega)
        change += float(values[0].real - values[1].real) * share * share
    return abs(change) / (2.0 * omega * omega)


def _informative_band(updated: StructuralModel, added: Sequence[AbstractElement], bands: Sequence[Mapping[str, Any]],
                      discrepancies: Sequence[Mapping[str, Any]], runs: Sequence[MeasuredRun], location: Location
                      ) -> Mapping[str, Any] | None:
    """The amplitude-dependent band whose mode the added elements move most at its largest measured
    deformation (:func:`predicted_shift`): the backbone that the measurement can check. Without a
    prediction (no added connection element, no measured point) the Find stage's
    :func:`~torchnnm.diagnose.find.affected_band`."""
    dependent = [b for b in bands if b["kind"] == "amplitude_dependent"] or list(bands)
    direction = location.vector(updated)
    scores = []
    for band in dependent:
        rows = [d for d in discrepancies if d["mode"] == band["mode"]]
        points = measured_points(runs, rows, location, tuple(band["band_hz"]))
        if points:
            top = max(p["amplitude_m"] for p in points)
            scores.append((predicted_shift(updated, added, int(band["mode"]), direction, top), band))
    best = max(scores, key=lambda item: item[0], default=(0.0, None))
    return best[1] if best[0] > 0.0 else affected_band(bands)


def _fit(updated: StructuralModel, added: Sequence[AbstractElement], measured: Sequence[Mapping[str, Any]],
         direction: np.ndarray, curve: BackboneCurve, config: BackboneConfig) -> dict[str, Any] | None:
    """The ``fit`` entry: the added conservative elements' parameters fitted to the measured points."""
    conservative = updated.conservative_part()
    indices = [i for i, e in enumerate(conservative.elements) if any(e is a for a in added)]
    if not indices or curve.phase_dof is None:
        return None
    points = [MeasuredPoint(p["amplitude_m"], p["freq_hz"], p["use"], p["level"]) for p in measured]
    fit = fit_backbone(conservative, indices, points, direction, (curve.amplitude, curve.orbits),
                       phase_dof=curve.phase_dof, integrator=_integrator(conservative, config),
                       config=BackboneFitConfig(n_samples=config.n_samples))
    return fit.as_dict()


def _at_amplitude(curve: BackboneCurve, amplitude: float) -> float | None:
    """Backbone frequency [Hz] at a deformation amplitude [m], on the first rising part of the curve."""
    turning = np.flatnonzero(np.diff(curve.amplitude) <= 0)
    end = int(turning[0]) + 1 if turning.size else curve.amplitude.size
    if end < 2 or not curve.amplitude[0] <= amplitude <= curve.amplitude[end - 1]:
        return None
    return float(np.interp(amplitude, curve.amplitude[:end], curve.freq_hz[:end]))

"""Is the named joint asymmetric? The second-harmonic test on the lines above the excited band.

A quadratic stiffness ``k2 d^2`` (a joint stiffer in compression than in tension) acts on the first
harmonic only at second order: an effective softening ``~ k2^2 a^2``, the amplitude law of a cubic,
and with a higher even term a softening that a friction joint imitates. Inside the excited band a
symmetric law explains it, and the screening names one. The even term's own signature is the
second harmonic (and a static offset, which accelerometers do not see). For the modes in the upper
half of a sweep it lies above the band, on lines the force does not excite, where the measurement
holds only noise and the nonlinear harmonics (a symmetric law's third harmonic lands there too, but
at ``3 f``, not ``2 f``).

So, once an effect is named at a connection, ``k2 d^2 + k3 d^3`` and ``k3 d^3`` alone are fitted
there on the analysis band and the unexcited lines above it (:func:`harmonic_band`, up to twice the
band's top), and the named effect is evaluated on the same lines. The quadratic type is named when

- on the harmonic lines, the even term lowers the cost of the symmetric laws (the better of the
  cubic alone and the named effect) by at least ``EVEN_TERM_T`` standard errors of the paired noise
  test (:func:`~torchnnm.diagnose.select.paired_t`), the significance the workflow asks of any named
  effect against ``none``: the data hold a second harmonic (judged there alone: in the band one
  more coefficient always fits a little better);
- it removes at least ``MIN_EXPLAINED`` of the residual power there: a harmonic a spectrum shows;
- and ``k2 d^2 + k3 d^3`` costs less than the named effect on both sets of lines together.

The test's fits cost some 30 simulations of the estimation runs. They are made only where a
linearised screen finds a second harmonic to explain: ``k2 d^2`` added to the named effect at a
probe coefficient (two simulations on the harmonic lines; the second harmonic is linear in ``k2`` to
first order), fitted by linear least squares on the lines, must reach half of each bar above
(``SCREEN_SHARE``). A symmetric joint leaves the lines with its own odd harmonics and noise, which
``k2`` cannot fit; an asymmetric one puts its second harmonic there, which the column fits.

The fits weigh each channel's rows on the harmonic lines as its rows in the band (by the band's
measured norm): one output error over band and lines, which identifies ``k2`` from the second
harmonic and ``k3`` from the band. A significant test names that fit, refined to the workflow's
iteration count. The solver keeps the static line (:mod:`~torchnnm.diagnose.localised`): the even
term's mean force offsets the joint.

Measured figures are in ``notes/issue-14.md`` (session 12).
"""
from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..elements import AbstractElement, ElementSpecError
from ..elements.polynomial_spring import PolynomialSpring
from ..gvt.records import TimeHistory
from ..io.campaign import Campaign
from ..model import StructuralModel
from .candidates import Location
from .fit import FitResult, FitStatus, fit_parameters
from .localised import NotConverged
from .measurements import MeasuredRun, prepare_runs
from .select import paired_t
from .simulate import SimulationConfig, Simulator, residual_segments, weighted_residuals

EFFECT = "quadratic_stiffness"
POWERS = (2, 3)
EVEN_TERM_T = 3.0
"""Paired cost difference, in standard errors, above which the even term is named."""
MIN_EXPLAINED = 0.05
"""Share of the harmonic lines' residual power the even term must remove: a second harmonic that a
spectrum shows. The paired test alone is not enough there: fitting k2 to those lines biases it, and
on a none campaign it gave t = 3.1 for a power change of 7e-5."""
BAND_MARGIN = 1.02
"""The harmonic lines start this factor above the excited band's top (its edge still carries force)."""
MIN_WIDTH = 1.2
"""A harmonic band narrower than this ratio of its edges (Nyquist close to the band) is not tested."""
NYQUIST_SHARE = 0.9
SCREEN_SHARE = 0.5
"""Share of ``EVEN_TERM_T`` and of ``MIN_EXPLAINED`` the linearised screen must reach before the fits
are made (a margin for the linearisation: it may only spare the fits where the test cannot pass)."""


class EvenTermSkipped(enum.Enum):
    """Why the second-harmonic test was not made; the value is the report's sentence."""

    NO_CONNECTION_EFFECT = "no connection effect was named: the test looks for an even term at its location"
    NO_TIME_HISTORY = ("no time-history estimation run: the second harmonic and the static offset are measured on "
                       "time histories (first-harmonic FRFs carry neither)")
    NO_HARMONIC_LINES = "no frequency lines between 1.02 x the band's top and twice it lie below 0.9 x Nyquist"
    NO_DEFORMATION = ("no estimation run on the harmonic lines, or no measured deformation at the location (a DOF "
                      "without a sensor)")
    NOT_CONVERGED = "a simulation or a fit of the test did not converge"

    def as_dict(self) -> dict[str, Any]:
        return {"status": "skipped", "reason": self.value}


def harmonic_band(band: tuple[float, float], sample_rate: float) -> tuple[float, float] | None:
    """The unexcited lines ``(f_low, f_high)`` [Hz] that carry the second harmonics of the band's upper
    half: from just above the band to twice its top (or 0.9 Nyquist); ``None`` when too narrow."""
    low = BAND_MARGIN * band[1]
    high = min(2.0 * band[1], NYQUIST_SHARE * sample_rate / 2.0)
    return (low, high) if high >= MIN_WIDTH * low else None


def polynomial_elements(model: StructuralModel, location: Location, k2: float, k3: float) -> list[AbstractElement]:
    """``k2 d^2 + k3 d^3`` [N] at every connection of ``location``."""
    return [PolynomialSpring(model.n_dofs, member.indices(model), list(POWERS), [k2, k3])
            for member in location.members]


@dataclass(frozen=True)
class EvenTermCheck:
    """Outcome of the test at one connection.

    band_hz : the harmonic lines compared [Hz]
    fit : the ``(k2 [N/m^2], k3 [N/m^3])`` fit on the analysis band and the harmonic lines
    t : how many standard errors the better symmetric law on the harmonic lines (the named effect,
        or the cubic alone fitted like ``fit``) costs more than ``fit`` there
    t_named : how many standard errors the named effect costs more than ``fit`` (negative: less)
    gap_named, gap_cubic, gap_even : the gap on the harmonic lines of the named effect, of the
        cubic alone and of ``fit`` [-]
    """

    band_hz: tuple[float, float]
    fit: FitResult
    t: float
    t_named: float
    gap_named: float
    gap_cubic: float
    gap_even: float

    @property
    def explained(self) -> float:
        """Share of the symmetric laws' (the better of the named effect and the cubic) residual power on
        the harmonic lines that the even term removes [-]."""
        reference = min(self.gap_named, self.gap_cubic)
        return 1.0 - (self.gap_even / reference) ** 2 if reference > 0 else 0.0

    @property
    def significant(self) -> bool:
        return self.t >= EVEN_TERM_T and self.explained >= MIN_EXPLAINED and self.t_named > 0.0

    def note(self, named: str) -> str:
        """The decision's sentence for a significant test that replaced the ``named`` effect type."""
        return (f"the second-harmonic test: on the unexcited lines {self.band_hz[0]:.3g}-{self.band_hz[1]:.3g} Hz "
                f"above the band, k2 d^2 + k3 d^3 (fitted there and in the band) is {self.t:.1f} standard errors "
                f"(>= {EVEN_TERM_T:g}) better than the better of the cubic alone and {named} (removing "
                f"{100 * self.explained:.0f} % of the residual power there), and over both {self.t_named:.1f} "
                f"better than {named}: the joint is asymmetric, named {EFFECT}")

    def as_dict(self) -> dict[str, Any]:
        return {"band_hz": list(self.band_hz), "k2": float(self.fit.values[0]), "k3": float(self.fit.values[1]),
                "t_over_symmetric": self.t, "t_over_named": self.t_named, "threshold": EVEN_TERM_T,
                "explained_share": self.explained, "min_explained_share": MIN_EXPLAINED,
                "harmonic_gap_named": self.gap_named, "harmonic_gap_cubic": self.gap_cubic,
                "harmonic_gap_with_even_term": self.gap_even, "significant": self.significant}


@dataclass(frozen=True)
class EvenTermScreen:
    """The linearised screen at one connection, where it spared the test's fits (module docstring).

    band_hz : the harmonic lines [Hz]
    k2 : the least-squares ``k2`` [N/m^2] added to the named effect, from the probe's column
    t : how many standard errors the named effect alone costs more on the lines than with that ``k2``
    explained : share of the named effect's residual power on the lines that ``k2`` removes [-]
    """

    band_hz: tuple[float, float]
    k2: float
    t: float
    explained: float

    def summary(self) -> str:
        return (f"k2 d^2 added to the named effect would be {self.t:.1f} standard errors better on the unexcited "
                f"lines {self.band_hz[0]:.3g}-{self.band_hz[1]:.3g} Hz and remove {100 * self.explained:.1f} % of "
                f"their residual power (the fits are made from {SCREEN_SHARE * EVEN_TERM_T:g} and "
                f"{100 * SCREEN_SHARE * MIN_EXPLAINED:g} %): no second harmonic to explain")

    def as_dict(self) -> dict[str, Any]:
        return {"status": "screened", "band_hz": list(self.band_hz), "k2_linearised": self.k2,
                "t_linearised": self.t, "explained_share_linearised": self.explained,
                "screen_threshold_t": SCREEN_SHARE * EVEN_TERM_T,
                "screen_threshold_explained": SCREEN_SHARE * MIN_EXPLAINED, "significant": False}


def screen_lines(band: tuple[float, float], named_lines: np.ndarray, probed_lines: np.ndarray, probe: float,
                 segments: np.ndarray) -> EvenTermScreen:
    """The linearised screen from the harmonic lines' residual rows of the named effect alone
    (``named_lines``) and with ``k2 = probe`` [N/m^2] added (``probed_lines``), on ``segments``."""
    column = (probed_lines - named_lines) / probe
    norm = float(column @ column)
    k2 = -float(column @ named_lines) / norm if norm > 0.0 else 0.0
    predicted = named_lines + k2 * column
    power = float(named_lines @ named_lines)
    explained = 1.0 - float(predicted @ predicted) / power if power > 0.0 else 0.0
    return EvenTermScreen(band, k2, paired_t(named_lines, predicted, segments), explained)


def _screen_passes(screen: EvenTermScreen) -> bool:
    return screen.t >= SCREEN_SHARE * EVEN_TERM_T and screen.explained >= SCREEN_SHARE * MIN_EXPLAINED


def _deformation_scale(model: StructuralModel, runs: Sequence[MeasuredRun], location: Location) -> float | None:
    """Largest measured deformation [m] of the location's first connection, ``None`` without states."""
    scales = [float(np.abs(location.deformation(model, run.states[0])).max()) for run in runs
              if run.states is not None]
    return max(scales) if scales else None


def _band_weights(runs: Sequence[MeasuredRun], main_runs: Sequence[MeasuredRun], config: SimulationConfig
                  ) -> np.ndarray:
    """Per row of the harmonic lines' weighted residual: the channel's measured norm there over its norm
    in the band (the same runs and channels, in the same order)."""
    parts = []
    for run, main in zip(runs, main_runs):
        start = int(round(config.transient * run.sample_rate))
        own = np.linalg.norm(run.response[:, start:], axis=1)
        band = np.linalg.norm(main.response[:, start:], axis=1)
        parts.append(np.repeat(own / np.maximum(band, 1e-300), run.n_samples - start))
    return np.concatenate(parts)


def _connection_stiffness(model: StructuralModel, location: Location) -> float:
    """``|b' K b|`` [N/m] of the location's first connection: the force scale of its deformation."""
    b = location.vector(model)
    return float(abs(b @ model.stiffness.detach().numpy() @ b))


def check_even_term(
    model: StructuralModel,
    campaign: Campaign,
    location: Location,
    named: Sequence[AbstractElement],
    main_runs: Sequence[MeasuredRun],
    main_residual: Callable[[list[AbstractElement]], np.ndarray],
    main_segments: np.ndarray,
    main_pairs: int,
    config: SimulationConfig,
    *,
    max_iterations: int,
    final_iterations: int,
    motions_of: Simulator | None = None,
) -> EvenTermCheck | EvenTermScreen | EvenTermSkipped:
    """The second-harmonic test at ``location`` for the ``named`` effect's elements (module docstring).

    main_runs : the time-history estimation runs on the analysis band (their states give the
        deformation scale at ``location``)
    main_residual : added elements -> weighted residual of the estimation runs on the analysis band
        (the fits' residual), with its ``main_segments`` and ``main_pairs`` (run, channel) pairs
    max_iterations : Levenberg-Marquardt iterations of the test's fits; ``final_iterations`` those of
        the even fit's refinement when the test is significant (the check's ``fit`` is then that one)
    motions_of : the estimation runs' simulator on the band, whose converged motions start the
        solves on the harmonic lines
    Returns why, where the test cannot be made (:class:`EvenTermSkipped`), and the screen where it
    spared the fits (:class:`EvenTermScreen`).
    """
    rates = [run.data.sample_rate for run in campaign.runs if isinstance(run.data, TimeHistory)]
    if not rates:
        return EvenTermSkipped.NO_TIME_HISTORY
    band = harmonic_band(config.band, min(rates))
    if band is None:
        return EvenTermSkipped.NO_HARMONIC_LINES
    harmonic_config = SimulationConfig(band, config.substeps, config.transient, config.initial_state,
                                       excited_band=config.padding_band)
    runs = [r for r in prepare_runs(model, campaign, band)[0] if r.use == "estimation"]
    scale = _deformation_scale(model, main_runs, location)
    if not runs or not scale:
        return EvenTermSkipped.NO_DEFORMATION
    simulator = Simulator(model, runs, harmonic_config, fallback=False, motions_of=motions_of)
    harmonic_segments = residual_segments(runs, harmonic_config, int(main_segments.max()) + 1)
    segments = np.concatenate([main_segments, harmonic_segments])
    n_harmonic = harmonic_segments.size
    harmonic_pairs = sum(len(r.channels) for r in runs)

    # The fits see the harmonic lines at their physical weight: each channel's rows scaled like the
    # band's (by the band's measured norm, not by the lines' own small one), so that the joint fit is
    # the output error over the band and the lines together. The tests below divide it back out.
    weight = _band_weights(runs, main_runs, harmonic_config)

    def stacked_of(elements: list[AbstractElement]) -> np.ndarray:
        return np.concatenate([main_residual(elements),
                               weight * weighted_residuals(simulator(elements), runs, harmonic_config).numpy()])

    def polynomial(values: np.ndarray) -> np.ndarray:
        return stacked_of(polynomial_elements(model, location, float(values[0]), float(values[1])))

    def fit_from_rest(free: list[int], rest: np.ndarray, columns: list[np.ndarray]) -> FitResult | None:
        """Fit the ``free`` coefficients (0: k2, 1: k3) from one Gauss-Newton step at zero (the response
        is nearly linear in small coefficients); ``columns``: the residual's slope in each of them there."""
        start = np.linalg.lstsq(np.stack([columns[k] for k in free], axis=1), -rest, rcond=None)[0]
        start = np.where(start == 0.0, probes[free], start)

        def residual(values: np.ndarray) -> np.ndarray:
            full = np.zeros(2)
            full[free] = values
            return polynomial(full)

        fit = fit_parameters(residual, list(start), n_pairs=main_pairs + harmonic_pairs, segments=segments,
                             max_iterations=max_iterations)
        return None if fit.status == FitStatus.DIVERGED else fit

    force = 0.01 * _connection_stiffness(model, location)
    probes = np.array([force / scale, force / scale**2])  # coefficients making 1 % of the linear force
    try:
        named_lines = weighted_residuals(simulator(list(named)), runs, harmonic_config).numpy()
        probed = list(named) + polynomial_elements(model, location, float(probes[0]), 0.0)
        probed_lines = weighted_residuals(simulator(probed), runs, harmonic_config).numpy()
    except (NotConverged, ElementSpecError):
        return EvenTermSkipped.NOT_CONVERGED
    screen = screen_lines(band, named_lines, probed_lines, float(probes[0]), harmonic_segments)
    if not _screen_passes(screen):
        return screen
    try:
        named_residual = np.concatenate([main_residual(list(named)), weight * named_lines])
        rest = polynomial(np.zeros(2))
        columns = [(polynomial(probes * (np.arange(2) == k)) - rest) / probes[k] for k in range(2)]
        even, cubic = fit_from_rest([0, 1], rest, columns), fit_from_rest([1], rest, columns)
    except (NotConverged, ElementSpecError):
        return EvenTermSkipped.NOT_CONVERGED
    if even is None or cubic is None:
        return EvenTermSkipped.NOT_CONVERGED

    def lines(residual: np.ndarray) -> np.ndarray:
        """The harmonic lines' rows at their own normalisation (the gap there)."""
        return residual[-n_harmonic:] / weight

    def harmonic_gap(residual: np.ndarray) -> float:
        tail = lines(residual)
        return float(np.sqrt(tail @ tail / harmonic_pairs))

    # The even term's evidence is the harmonic lines alone (in the band one more coefficient always
    # fits a little better), against the symmetric law that explains them best: the cubic fitted
    # there, or the named effect (whose own third harmonic may fit them better than that fit).

    symmetric = min((cubic.residual, named_residual), key=lambda r: float(lines(r) @ lines(r)))
    t_harmonic = paired_t(lines(symmetric), lines(even.residual), harmonic_segments)
    check = EvenTermCheck(band, even, t_harmonic, paired_t(named_residual, even.residual, segments),
                          harmonic_gap(named_residual), harmonic_gap(cubic.residual), harmonic_gap(even.residual))
    if check.significant and final_iterations > max_iterations:
        try:
            refined = fit_parameters(polynomial, list(even.values), n_pairs=main_pairs + harmonic_pairs,
                                     segments=segments, max_iterations=final_iterations)
        except (NotConverged, ElementSpecError):
            refined = even
        if refined.status != FitStatus.DIVERGED and refined.cost <= even.cost:
            check = dataclasses.replace(check, fit=refined)
    return check


def fit_on_band(model: StructuralModel, location: Location, check: EvenTermCheck,
                band_residual: Callable[[list[AbstractElement]], np.ndarray], n_pairs: int, segments: np.ndarray,
                *, max_iterations: int) -> FitResult:
    """``k2, k3`` refitted on the analysis band alone from ``check``'s fit over band and lines, like every
    named effect (the gap a user judges the model by is the band's); ``check.fit`` if the refit diverges.

    band_residual : added elements -> weighted residual of the estimation runs on the band, with its
        ``n_pairs`` (run, channel) pairs and ``segments``
    """
    def residual(values: np.ndarray) -> np.ndarray:
        return band_residual(polynomial_elements(model, location, float(values[0]), float(values[1])))

    fit = fit_parameters(residual, list(check.fit.values), n_pairs=n_pairs, segments=segments,
                         max_iterations=max_iterations)
    return check.fit if fit.status == FitStatus.DIVERGED else fit


TWIN_TYPES = ("cubic_stiffness",)
"""Named types an even term imitates on the first harmonic: ``k2 d^2`` softens it ``~ k2^2 a^2``, the
amplitude law of a cubic."""


def untested_twin(effect: dict[str, Any], not_made: EvenTermSkipped | EvenTermScreen) -> dict[str, Any] | None:
    """The report's ``not_separated`` entry: ``quadratic_stiffness`` at the named connection, where the
    named type is one an even term imitates and the test could not be made for want of time histories
    (first-harmonic FRFs hold neither the second harmonic nor the offset); ``None`` otherwise."""
    if not_made is not EvenTermSkipped.NO_TIME_HISTORY or effect.get("type") not in TWIN_TYPES:
        return None
    return {"type": EFFECT, "dofs": list(effect.get("dofs", [])),
            "reason": (f"an even term k2 d^2 at the same connection acts on the first harmonic as a softening "
                       f"~ k2^2 a^2, the amplitude law of {effect['type']}; its own signature, the second "
                       "harmonic and the static offset, is not in first-harmonic FRFs: a time-history run "
                       "(a sweep) at the top level separates the two")}


def effect_entry(location: Location, fit: FitResult, check: EvenTermCheck, probability: float
                 ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The report's effect and the updated model's ``[[nonlinearity]]`` tables for ``k2 d^2 + k3 d^3``
    with the coefficients of ``fit`` (over the band and the harmonic lines, after a significant ``check``)."""
    k2, k3 = (float(v) for v in fit.values)
    effect: dict[str, Any] = {
        "type": EFFECT, "dofs": list(location.labels), "parameters": {"k2": k2, "k3": k3},
        "uncertainty": {"k2": float(fit.sigma[0]), "k3": float(fit.sigma[1])},
        "probability": probability, "fixed": {"powers": list(POWERS)}, "element_type": PolynomialSpring.type_name,
        "even_term": check.as_dict(),
    }
    if location.group:
        effect["connections"] = [list(m.labels) for m in location.members]
    tables = [{"type": PolynomialSpring.type_name, "dofs": list(m.labels), "powers": list(POWERS),
               "coefficients": [k2, k3]} for m in location.members]
    return effect, tables

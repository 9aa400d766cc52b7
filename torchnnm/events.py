"""Bifurcation and turning-point events along a branch: detection, bracketing and localisation.

Test quantities between consecutive points ``a`` and ``b``:

``fold``  sign change of ``dE/ds`` (turning point in energy) or of ``dT/ds`` (in frequency);
``bp``    change of the number of real multipliers > 1: a pair collided at +1 (k:1 tongue onset);
``pd``    change of the number of real multipliers < -1: a pair collided at -1 (period doubling);
``ns``    change of the number of complex multipliers off the circle (Neimark-Sacker / Krein).

Counting multipliers rather than following the sign of ``det(A - I)`` also catches two pairs that
cross at once (the determinant keeps its sign there). Events are only reported between points
whose trivial-pair drift is within tolerance. Localisation shrinks a bracket of pseudo-arclength
``sigma`` from ``a`` (corrected points on the hyperplane ``p_a'(y - y_a) = sigma``) until it is
below ``locate_tol`` relative to ``|y_a|``.
"""
from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.optimize
import torch

from .floquet import FloquetResult

EventType = Literal["fold", "bp", "pd", "ns"]
EventStatus = Literal["located", "guess", "bracketed"]
"""located: the bracket was shrunk below ``locate_tol``; guess: localisation stopped before (a probe
failed, or ``max_bisections``); bracketed: not localised (an internal resonance with
``DetectionConfig.locate_resonances`` off), known to lie between two points of the branch."""
EVENT_COLUMNS = ("type", "energy", "freq_hz", "arclength", "status", "detail", "after_point",
                 "period", "multipliers_before", "multipliers_after")


@dataclass(frozen=True)
class DetectionConfig:
    """Event detection settings.

    enabled : compute events at all
    locate_tol : localisation stops when the bracket is below ``locate_tol * |y_a|`` (the energy
        of the event is then known to about ``2 * locate_tol`` relative; test functions carry
        integration noise of ~1e-6, so much tighter values only cost time)
    max_bisections : cap on bisection steps per event (status stays ``guess`` if reached)
    resonance_max_ratio : the internal-resonance watch (:mod:`torchnnm.resonance`) follows the
        multiplier pairs of the linear modes up to this frequency ratio to the NNM (0: no watch)
    resonance_coupling_tol : ... and only those that receive at least this share (relative to the
        largest) of the nonlinear force of the branch's first orbit
    ns_locate_tol : ``locate_tol`` of Neimark-Sacker events (Krein collisions) whose colliding
        pair cannot be followed (:func:`krein_angle`): they are bisected on the multiplier count,
        each halving costs a corrected point with its multipliers, and no branch is switched there
        (on the aircraft a 1e-5 bracket took ~15 halvings per event); a followed pair has a smooth
        test function and is located to ``locate_tol``
    locate_resonances : shrink the bracket of each internal resonance the watch sees; off, a
        passage that the multiplier counts do not see (no change of stability at the points) is
        reported ``bracketed`` at the secant root of its rotation, with no corrected point: on the
        548-DOF aircraft such localisations took 3-15 corrections each and most of the backbone's
        time. Changes of stability (bp, pd, ns on the counts) and folds are located either way, and
        a tongue can be switched onto from a bracketed resonance (its seed is a jump).
    """

    enabled: bool = True
    locate_tol: float = 1e-5
    max_bisections: int = 30
    resonance_max_ratio: float = 11.5
    resonance_coupling_tol: float = 1e-3
    ns_locate_tol: float = 1e-3
    locate_resonances: bool = True

    def __post_init__(self) -> None:
        if not self.ns_locate_tol > 0:
            raise ValueError(f"ns_locate_tol must be positive, got {self.ns_locate_tol}")
        if self.resonance_max_ratio < 0:
            raise ValueError(f"resonance_max_ratio must be >= 0 (0 = no watch), got {self.resonance_max_ratio}")
        if not 0 < self.resonance_coupling_tol <= 1:
            raise ValueError(f"resonance_coupling_tol must be in (0, 1], got {self.resonance_coupling_tol}")
        if not self.locate_tol > 0:
            raise ValueError(f"locate_tol must be positive, got {self.locate_tol}")
        if self.max_bisections < 0:
            raise ValueError(f"max_bisections must be >= 0, got {self.max_bisections}")


@dataclass(frozen=True)
class Probe:
    """What localisation needs of a corrected point: its test quantities and location."""

    energy: float
    freq_hz: float
    period: float
    arclength: float
    energy_slope: float
    period_slope: float
    floquet: FloquetResult | None
    z0: torch.Tensor
    tangent: torch.Tensor
    y: torch.Tensor
    resonance: tuple[np.ndarray, np.ndarray] | None = None  # (sine, cosine) of the watched modes


@dataclass(frozen=True)
class Event:
    """A special point between branch points ``after_point`` and ``after_point + 1``.

    type : fold | bp | pd | ns;  status : :data:`EventStatus`
    detail : e.g. "energy fold", "1 pair at +1"
    energy [J], freq_hz [Hz], period [s], arclength : location of the (located) point; of a
        ``bracketed`` event, energy, freq_hz and arclength are the secant estimate between the
        bracket's points and period, z0 and tangent those of the point nearer it
    multipliers_before / multipliers_after : non-trivial multipliers at the bracket ends
    z0 : the located orbit;  tangent : scaled direction of the parent branch there (branch
        switching starts along the null vector orthogonal to it)
    mode : 1-based number of the linear mode an internal resonance is with (the watch's); ``None``
        for events found on the multiplier counts
    """

    type: EventType
    status: EventStatus
    detail: str
    after_point: int
    energy: float
    freq_hz: float
    period: float
    arclength: float
    multipliers_before: np.ndarray
    multipliers_after: np.ndarray
    z0: torch.Tensor
    tangent: torch.Tensor
    mode: int | None = None


@dataclass(frozen=True)
class Bracket:
    """A shrunk bracket: pseudo-arclengths from the step's start point and the probes there;
    ``status`` is ``located`` once it is below ``locate_tol * |y_a|``."""

    low: float
    low_probe: Probe
    high: float
    high_probe: Probe
    status: Literal["located", "guess"]


def _counts(floquet: FloquetResult) -> dict[str, int]:
    return {"bp": floquet.n_positive, "pd": floquet.n_negative, "ns": floquet.n_complex}


def _test_value(kind: str, probe: Probe) -> float:
    """Quantity whose change across the bracket signals the event ``kind``."""
    if kind == "energy fold":
        return float(np.sign(probe.energy_slope))
    if kind == "frequency fold":
        return float(np.sign(probe.period_slope))
    if kind.startswith("resonance"):
        return float(np.sign(_resonance_sine(kind, probe)))
    assert probe.floquet is not None
    return float(_counts(probe.floquet)[kind])


def _resonance_sine(kind: str, probe: Probe) -> float:
    """Rotation test function of the watched mode named by ``kind = "resonance <position>"``."""
    assert probe.resonance is not None
    return float(probe.resonance[0][int(kind.split()[1])])


FLAT_PERIOD_SLOPE = 1e-8
"""Period component of the scaled unit tangent below which a branch is flat in frequency: a sign
change of round-off there (an exactly linear branch: 1e-17) is no frequency fold."""


def detect(a: Probe, b: Probe) -> list[str]:
    """Kinds of change between consecutive points: 'energy fold', 'frequency fold', 'bp', 'pd', 'ns'."""
    kinds = [k for k in ("energy fold", "frequency fold") if _test_value(k, a) * _test_value(k, b) < 0]
    if max(abs(a.period_slope), abs(b.period_slope)) < FLAT_PERIOD_SLOPE:
        kinds = [k for k in kinds if k != "frequency fold"]
    if a.floquet is not None and b.floquet is not None and a.floquet.reliable and b.floquet.reliable:
        kinds += [k for k in ("bp", "pd", "ns") if _test_value(k, a) != _test_value(k, b)]
    return kinds


def krein_angle(a: Probe, b: Probe) -> float | None:
    """Angle [rad] in ``(0, pi)`` of the multiplier pair that left (or returned to) the unit circle
    as a complex quadruplet between ``a`` and ``b``: that of the outside multiplier, at the end
    where the quadruplet is off the circle, farthest from every outside multiplier at the other
    end. ``None`` unless exactly one quadruplet changed (the count changed by 2)."""
    assert a.floquet is not None and b.floquet is not None
    change = b.floquet.n_complex - a.floquet.n_complex
    if abs(change) != 2:
        return None
    off, on = (b.floquet, a.floquet) if change > 0 else (a.floquet, b.floquet)
    outside, others = _outside_upper(off), _outside_upper(on)
    distance = [np.min(np.abs(np.angle(m) - np.angle(others))) if others.size else np.inf for m in outside]
    return float(np.angle(outside[int(np.argmax(distance))]))


def _outside_upper(floquet: FloquetResult) -> np.ndarray:
    """The complex multipliers off the circle outside it with a positive imaginary part."""
    upper = floquet.multipliers[floquet.multipliers.imag > 0]
    return upper[np.argsort(-np.abs(upper))][: floquet.n_complex // 2]


def krein_discriminant(probe: Probe, angle: float) -> float:
    """``Re(exp(-2 i t) (mu1 - mu2)^2)`` of the two upper-half multipliers nearest to ``angle``,
    ``t`` their mean angle: ``-4 sin^2`` of half their angular distance while both are on the
    unit circle, ``(r - 1/r)^2`` once they have collided into ``r exp(i t), exp(i t) / r``; it
    passes zero linearly with the pair's collision, where the multiplier count only jumps."""
    assert probe.floquet is not None
    multipliers = probe.floquet.multipliers[probe.floquet.multipliers.imag >= 0]
    nearest = multipliers[np.argsort(np.abs(np.angle(multipliers) - angle))[:2]]
    if nearest.size < 2:
        return 0.0
    mean = 0.5 * np.angle(nearest[0] * nearest[1])
    return float(np.real(np.exp(-2j * mean) * (nearest[0] - nearest[1]) ** 2))


def _smooth_value(kind: str, probe: Probe, angle: float | None = None) -> float | None:
    """A smooth test function that changes sign at a single event of ``kind``, if there is one.

    Folds: the energy or period slope. bp / pd: ``det(A -+ I)`` over the non-trivial multipliers,
    which changes sign when one pair crosses +1 / -1 (not for two at once: then counts are used).
    ns: the :func:`krein_discriminant` of the pair at ``angle`` (:func:`krein_angle`).
    """
    if kind == "ns":
        return None if angle is None or probe.floquet is None else krein_discriminant(probe, angle)
    if kind == "energy fold":
        return probe.energy_slope
    if kind == "frequency fold":
        return probe.period_slope
    if kind.startswith("resonance"):
        return _resonance_sine(kind, probe)
    if kind in ("bp", "pd") and probe.floquet is not None:
        shift = 1.0 if kind == "bp" else -1.0
        return float(np.real(np.prod(probe.floquet.multipliers - shift)))
    return None


def locate(
    kind: str,
    a: Probe,
    b: Probe,
    sigma_b: float,
    probe_at: Callable[[float, torch.Tensor, bool], Probe | None],
    *,
    scale: float,
    after_point: int,
    config: DetectionConfig,
) -> Event:
    """Shrink the bracket ``(0, sigma_b)`` of pseudo-arclength from ``a`` around the event.

    With a smooth test function that changes sign across the bracket the Illinois variant of
    regula falsi is used (superlinear); otherwise, e.g. for a symmetric double crossing, plain
    bisection on the multiplier count. ``probe_at(sigma, y, with_floquet)`` corrects the point at
    ``sigma`` from the guess ``y`` interpolated between the bracket ends (``None`` when the corrector
    fails; the event then keeps status ``guess``), with or without its multipliers.
    """
    bracket = shrink_bracket(kind, a, b, 0.0, sigma_b, probe_at, scale=scale, config=config)
    low_probe, high_probe, status = bracket.low_probe, bracket.high_probe, bracket.status
    best = high_probe if kind in ("bp", "pd", "ns") else _closer_to_extremum(kind, low_probe, high_probe)
    type_name: EventType = "fold" if kind.endswith("fold") else kind  # type: ignore[assignment]
    detail = kind if type_name == "fold" else _crossing_detail(kind, a, b)
    return event_at(best, type_name, status, detail, a, b, after_point=after_point)


def event_at(best: Probe, type_name: EventType, status: EventStatus, detail: str,
             a: Probe, b: Probe, *, after_point: int, mode: int | None = None) -> Event:
    """The event at probe ``best`` of the bracket ``(a, b)``."""
    return Event(
        type=type_name,
        status=status,
        detail=detail,
        after_point=after_point,
        energy=best.energy,
        freq_hz=best.freq_hz,
        period=best.period,
        arclength=best.arclength,
        multipliers_before=a.floquet.multipliers if a.floquet else np.array([]),
        multipliers_after=b.floquet.multipliers if b.floquet else np.array([]),
        z0=best.z0,
        # At a branch point the null space is two-dimensional and the SVD picks either null
        # vector; the parent branch's direction is the one from the start of the bracket.
        tangent=a.tangent if type_name != "fold" else best.tangent,
        mode=mode,
    )


def shrink_bracket(
    kind: str,
    a: Probe,
    b: Probe,
    sigma_a: float,
    sigma_b: float,
    probe_at: Callable[[float, torch.Tensor, bool], Probe | None],
    *,
    scale: float,
    config: DetectionConfig,
) -> Bracket:
    """The bracket ``(sigma_a, sigma_b)`` shrunk around the change of ``kind``'s test quantity
    (see :func:`locate`).

    With a smooth test function that changes sign across the bracket, Brent's method
    (:func:`scipy.optimize.brentq`: inverse quadratic interpolation, secant and bisection, and a
    last step of the tolerance across the root so that the bracket closes) places the probes;
    otherwise, or once a Krein pair's discriminant disagrees with the multiplier count, the
    bracket is halved on the count.
    """
    bracket = _Shrinking(kind, a, b, sigma_a, sigma_b, probe_at)
    width = config.locate_tol * scale
    if bracket.smooth:
        try:
            _, outcome = scipy.optimize.brentq(bracket.smooth_value, sigma_a, sigma_b, xtol=width,
                                               rtol=4 * np.finfo(float).eps, maxiter=max(config.max_bisections, 1),
                                               full_output=True, disp=False)
        except _ProbeFailed:
            return bracket.result("guess")
        except _CountDisagrees:
            bracket.smooth = False
        else:
            closed = outcome.converged and bracket.high - bracket.low <= width * (1 + 1e-9)
            return bracket.result("located" if closed else "guess")
    if kind == "ns":
        width = max(width, config.ns_locate_tol * scale)
    for _ in range(config.max_bisections + 1):
        if bracket.high - bracket.low <= width:
            return bracket.result("located")
        try:
            bracket.count_side(0.5 * (bracket.low + bracket.high))
        except _ProbeFailed:
            break
    return bracket.result("guess")


class _ProbeFailed(Exception):
    """The corrector did not converge at a probe."""


class _CountDisagrees(Exception):
    """A probe's Krein discriminant and multiplier count put it on different sides."""


class _Shrinking:
    """Probes of one bracket being shrunk: the nearest probe on each side of the change."""

    def __init__(self, kind: str, a: Probe, b: Probe, sigma_a: float, sigma_b: float,
                 probe_at: Callable[[float, torch.Tensor, bool], Probe | None]) -> None:
        self.kind, self.probe_at = kind, probe_at
        self.left_value = _test_value(kind, a)
        self.angle = krein_angle(a, b) if kind == "ns" else None
        f_a, f_b = _smooth_value(kind, a, self.angle), _smooth_value(kind, b, self.angle)
        self.smooth = f_a is not None and f_b is not None and f_a * f_b < 0
        self.left_sign = float(np.sign(f_a)) if self.smooth else 0.0
        self.low, self.low_probe, self.high, self.high_probe = sigma_a, a, sigma_b, b
        self.values = {sigma_a: f_a, sigma_b: f_b}

    def _probe(self, sigma: float) -> Probe:
        weight = (sigma - self.low) / (self.high - self.low)
        # the rotation test function of a watched mode needs only the monodromy, not the
        # multipliers (an eigenvalue problem of size 2n - 2)
        probe = self.probe_at(sigma, self.low_probe.y + weight * (self.high_probe.y - self.low_probe.y),
                              not self.kind.startswith("resonance"))
        if probe is None:
            raise _ProbeFailed
        return probe

    def _keep(self, sigma: float, probe: Probe, on_left: bool) -> None:
        """Make ``probe`` at ``sigma`` the bracket's end on its side (if it lies inside)."""
        if not self.low <= sigma <= self.high:
            return
        if on_left:
            self.low, self.low_probe = sigma, probe
        else:
            self.high, self.high_probe = sigma, probe

    def smooth_value(self, sigma: float) -> float:
        """The test function at ``sigma`` (a corrected probe unless it is a bracket end)."""
        if sigma in self.values:
            return self.values[sigma]
        probe = self._probe(sigma)
        value = _smooth_value(self.kind, probe, self.angle)
        assert value is not None
        on_left = value * self.left_sign > 0
        if self.kind == "ns" and on_left != (_test_value(self.kind, probe) == self.left_value):
            # another multiplier came nearer to the angle than the colliding pair: the count decides
            self._keep(sigma, probe, _test_value(self.kind, probe) == self.left_value)
            raise _CountDisagrees
        self.values[sigma] = value
        if value == 0.0:
            self.low = self.high = sigma
            self.low_probe = self.high_probe = probe
        else:
            self._keep(sigma, probe, on_left)
        return value

    def count_side(self, sigma: float) -> None:
        """Probe ``sigma`` and keep it on the side its test quantity's value puts it."""
        probe = self._probe(sigma)
        self._keep(sigma, probe, _test_value(self.kind, probe) == self.left_value)

    def result(self, status: Literal["located", "guess"]) -> Bracket:
        return Bracket(self.low, self.low_probe, self.high, self.high_probe, status)


def _closer_to_extremum(kind: str, low: Probe, high: Probe) -> Probe:
    if kind == "energy fold":
        return low if abs(low.energy_slope) < abs(high.energy_slope) else high
    return low if abs(low.period_slope) < abs(high.period_slope) else high


def _crossing_detail(kind: str, a: Probe, b: Probe) -> str:
    change = int(_test_value(kind, b) - _test_value(kind, a))
    where = {"bp": "+1", "pd": "-1", "ns": "a complex value"}[kind]
    verb = "left the unit circle" if change > 0 else "returned to the unit circle"
    count = abs(change) // 2 if kind == "ns" else abs(change)
    return f"{count} multiplier(s) {verb} at {where}"


def _format_multipliers(values: np.ndarray) -> str:
    return " ".join(f"{v.real:.8g}{v.imag:+.8g}j" for v in values)


def _event_row(event: Event) -> list[object]:
    return [event.type, repr(event.energy), repr(event.freq_hz), repr(event.arclength),
            event.status, event.detail, event.after_point, repr(event.period),
            _format_multipliers(event.multipliers_before), _format_multipliers(event.multipliers_after)]


def write_events_csv(events: Sequence[Event], path: str | Path, *, append: bool = False) -> None:
    """Write (or append to) ``events.csv``: columns ``type, energy, freq_hz, arclength, status, ...``.

    Appending to a missing or empty file writes the header first; rows are flushed at once.
    """
    path = Path(path)
    header = not append or not path.is_file() or path.stat().st_size == 0
    with path.open("a" if append else "w", newline="") as handle:
        writer = csv.writer(handle)
        if header:
            writer.writerow(EVENT_COLUMNS)
        writer.writerows(_event_row(event) for event in events)


def read_events_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of an ``events.csv`` as dicts keyed by :data:`EVENT_COLUMNS` (empty if absent)."""
    path = Path(path)
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return [row for row in csv.DictReader(handle) if row.get("type")]


EVENT_STORE = "events.json"
"""Every located event with its orbit and tangent, next to ``events.csv``: what a resumed run needs
to follow the branches that start at events found before it was stopped."""


def _complex_list(values: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in np.asarray(values, dtype=complex)]


def event_record(event: Event) -> dict[str, object]:
    """``event`` as a JSON-ready dict; floats as Python writes them, so they read back exactly."""
    return {"type": event.type, "status": event.status, "detail": event.detail, "after_point": event.after_point,
            "energy": event.energy, "freq_hz": event.freq_hz, "period": event.period, "arclength": event.arclength,
            "multipliers_before": _complex_list(event.multipliers_before),
            "multipliers_after": _complex_list(event.multipliers_after),
            "z0": event.z0.detach().numpy().tolist(), "tangent": event.tangent.detach().numpy().tolist(),
            "mode": event.mode}


def event_from_record(record: dict[str, object]) -> Event:
    """The :class:`Event` of :func:`event_record`."""
    def complex_array(pairs: object) -> np.ndarray:
        return np.array([complex(re, im) for re, im in pairs], dtype=complex)

    return Event(record["type"], record["status"], record["detail"], int(record["after_point"]),
                 float(record["energy"]), float(record["freq_hz"]), float(record["period"]),
                 float(record["arclength"]), complex_array(record["multipliers_before"]),
                 complex_array(record["multipliers_after"]),
                 torch.tensor(record["z0"], dtype=torch.float64), torch.tensor(record["tangent"], dtype=torch.float64),
                 None if record["mode"] is None else int(record["mode"]))


def read_event_store(directory: str | Path) -> list[Event]:
    """The events of ``directory/events.json`` in the order found (empty if absent)."""
    path = Path(directory) / EVENT_STORE
    if not path.is_file():
        return []
    return [event_from_record(record) for record in json.loads(path.read_text())]


def write_event_store(events: Sequence[Event], directory: str | Path) -> None:
    """Replace ``directory/events.json`` atomically with ``events``."""
    path = Path(directory) / EVENT_STORE
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps([event_record(e) for e in events]))
    os.replace(temporary, path)

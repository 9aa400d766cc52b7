"""Internal-resonance watch: the multiplier pair of a linear mode passing through +1 within a step.

Count-based detection (:mod:`torchnnm.events`) sees a k:1 tongue only when the multiplier pair of
the resonating mode is off the unit circle at one of the two points of a step. On a full-scale
model the tongues are narrow: the pair reaches +1, becomes real over a short stretch of the
backbone and returns, often inside one continuation step, and many other pairs lie near +1.

The watch follows the pairs of a few linear modes individually. For mode ``k`` with
mass-normalised shape ``phi_k``, the monodromy restricted to its modal plane

    B_k = [phi_k' M, 0; 0, phi_k' M] Phi [phi_k, 0; 0, phi_k]          (2 x 2)

is close to the rotation of the mode over one period, ``[[cos t, sin t / w], [-w sin t, cos t]]``
with ``t = w_eff T`` (the effective frequency ``w_eff`` includes the stiffness the orbit adds).
Its entry ``B_k[0, 1]``, scaled by the linear ``w_k``, is a smooth function ``~ sin t`` that changes
sign each time ``t`` passes a multiple of ``pi``; where ``tr(B_k) / 2 > 0`` at both ends of the
step the pair passed +1, i.e. ``w_eff = m w`` for an integer ``m``: an ``m:1`` internal resonance.
The bracket is then shrunk on that function and the multipliers at its root tell whether the
pair left the circle (a branch point whose tongue can be followed).

Watched modes: above the NNM's frequency, with frequency ratio up to ``max_ratio``, whose shape
receives a share of at least ``coupling_tol`` (relative to the largest) of the nonlinear force of
the first orbit of the branch; a mode the nonlinearity does not load cannot form a tongue.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from .events import DetectionConfig, Event, Probe, event_at, shrink_bracket
from .model import StructuralModel


# a located passage must show a non-trivial multiplier this close to +1 (on the S11+ tongue of the
# 2-DOF system, where mode 2 dominates the orbit, its block changes sign with no pair near +1)
PASSAGE_TOL = 0.05


@dataclass(frozen=True)
class ResonanceWatch:
    """The watched modes of one branch.

    numbers : (w,) 1-based mode numbers;  freq_hz : (w,) linear frequencies [Hz]
    shapes : (n, w) mass-normalised shapes;  mass_shapes : (n, w) ``M shapes``
    """

    numbers: np.ndarray
    freq_hz: np.ndarray
    shapes: torch.Tensor
    mass_shapes: torch.Tensor

    @classmethod
    def for_branch(cls, model: StructuralModel, z0: torch.Tensor, freq_hz: float, *,
                   max_ratio: float, coupling_tol: float) -> ResonanceWatch | None:
        """Watch for a branch whose first orbit starts at ``z0`` ``(2n,)`` with frequency ``freq_hz``.

        ``max_ratio`` : largest linear frequency ratio ``f_k / f`` watched (0: no watch);
        ``coupling_tol`` : smallest share of the nonlinear force (relative to the largest) a
        watched mode receives. ``None`` when nothing is watched.
        """
        if max_ratio == 0 or not model.elements:
            return None
        n = model.n_dofs
        modes = model.linear_modes()
        with torch.no_grad():
            force = model.nonlinear_force(z0[:n], z0[n:]).numpy()
        share = np.abs(modes.shapes.T @ force)
        if not share.max() > 0:
            return None
        ratio = modes.freq_hz / freq_hz
        chosen = np.flatnonzero((ratio > 1.5) & (ratio <= max_ratio)
                                & (share >= coupling_tol * share.max()))
        if chosen.size == 0:
            return None
        shapes = torch.as_tensor(modes.shapes[:, chosen], dtype=model.mass.dtype)
        return cls(numbers=chosen + 1, freq_hz=modes.freq_hz[chosen], shapes=shapes,
                   mass_shapes=model.mass @ shapes)

    def rotation(self, monodromy: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """``(sine, cosine)`` of each watched mode, each ``(w,)``, from the monodromy ``(2n, 2n)``.

        ``sine = w_k B_k[0, 1]`` (smooth, signed) and ``cosine = tr(B_k) / 2``; see the module doc.
        """
        n = self.shapes.shape[0]
        with torch.no_grad():
            from_velocity = monodromy[:n, n:] @ self.shapes          # (n, w): x(T) from v0 = phi_k
            b01 = (self.mass_shapes * from_velocity).sum(0)
            b00 = (self.mass_shapes * (monodromy[:n, :n] @ self.shapes)).sum(0)
            b11 = (self.mass_shapes * (monodromy[n:, n:] @ self.shapes)).sum(0)
        omega = torch.as_tensor(2 * np.pi * self.freq_hz, dtype=b01.dtype)
        return (omega * b01).numpy(), (0.5 * (b00 + b11)).numpy()

    def crossings(self, sine_a: np.ndarray, cosine_a: np.ndarray, sine_b: np.ndarray,
                  cosine_b: np.ndarray) -> list[int]:
        """Positions (into the watched modes) whose pair passed +1 between two points: the
        rotation changed sign while the block stayed elliptic near +1 (``0 < cos < 1``) at both
        ends; a pair that is real at an end (``cos > 1``) has no rotation to follow."""
        near_plus_one = (cosine_a > 0) & (cosine_a < 1) & (cosine_b > 0) & (cosine_b < 1)
        passed = (np.sign(sine_a) != np.sign(sine_b)) & near_plus_one
        return [int(j) for j in np.flatnonzero(passed)]

    def describe(self, position: int, freq_hz: float) -> str:
        """e.g. ``"mode 52 (92.1 Hz, 2.98 x the NNM frequency)"``."""
        f = self.freq_hz[position]
        return f"mode {self.numbers[position]} ({f:.4g} Hz, {f / freq_hz:.3g} x the NNM frequency)"


def locate_resonance(
    position: int,
    watch: ResonanceWatch,
    a: Probe,
    b: Probe,
    sigma_b: float,
    probe_at: Callable[[float, torch.Tensor, bool], Probe | None],
    *,
    scale: float,
    after_point: int,
    config: DetectionConfig,
) -> Event | None:
    """The ``bp`` where the watched mode at ``position`` resonates between ``a`` and ``b``.

    The bracket is shrunk on the mode's rotation test function. When the pair is off the circle
    at the root (it left and returns inside the step), the branch point where it left is located
    between ``a`` and the root on the multiplier count; otherwise the root itself is reported (the
    unstable stretch, if any, is narrower than the localisation tolerance). ``None`` when no
    multiplier at the root lies within ``PASSAGE_TOL`` of +1: the sign change came from the mode
    mixing with the orbit's own motion (its modal block is then no rotation of one pair).
    """
    kind = f"resonance {position}"
    root = shrink_bracket(kind, a, b, 0.0, sigma_b, probe_at, scale=scale, config=config)
    low_value = abs(float(root.low_probe.resonance[0][position]))
    high_value = abs(float(root.high_probe.resonance[0][position]))
    best, sigma_best = ((root.low_probe, root.low) if low_value < high_value
                        else (root.high_probe, root.high))
    if best.floquet is None:  # shrunk without multipliers: the root is re-corrected with them
        best = probe_at(sigma_best, best.y, True) or best
    name = watch.describe(position, a.freq_hz)
    closest = (float(np.abs(best.floquet.multipliers - 1).min())
               if best.floquet is not None and best.floquet.multipliers.size else None)
    if closest is not None and closest > PASSAGE_TOL:
        return None
    if best.floquet is not None and a.floquet is not None and best.floquet.n_positive != a.floquet.n_positive:
        leave = shrink_bracket("bp", a, best, 0.0, sigma_best, probe_at, scale=scale, config=config)
        return event_at(leave.high_probe, "bp", leave.status,
                        f"multiplier pair of {name} left the unit circle at +1 (internal resonance)",
                        a, b, after_point=after_point, mode=int(watch.numbers[position]))
    closest_text = "" if closest is None else f"; closest multiplier |mu - 1| = {closest:.1e}"
    return event_at(best, "bp", root.status,
                    f"multiplier pair of {name} passed +1 (internal resonance; unstable stretch, "
                    f"if any, narrower than locate_tol{closest_text})", a, b, after_point=after_point,
                    mode=int(watch.numbers[position]))


def bracketed_resonance(position: int, watch: ResonanceWatch, a: Probe, b: Probe, *, after_point: int) -> Event:
    """The resonance of the watched mode at ``position`` between ``a`` and ``b``, not localised.

    Its energy, frequency and arclength are the secant estimate, where the line through the mode's
    rotation test function at ``a`` and ``b`` vanishes; its orbit (``z0``, ``period``, ``tangent``)
    is the nearer point's, from which :meth:`~torchnnm.continuation.Continuation.tongue_state` can
    seed the tongue. No multiplier is checked at the passage (:func:`locate_resonance` does).
    """
    sine_a, sine_b = float(a.resonance[0][position]), float(b.resonance[0][position])
    share = sine_a / (sine_a - sine_b)  # in [0, 1]: the sines have opposite signs
    nearer = a if share < 0.5 else b
    event = event_at(nearer, "bp", "bracketed",
                     f"multiplier pair of {watch.describe(position, a.freq_hz)} passed +1 between points "
                     f"{after_point} and {after_point + 1} (internal resonance, not located: "
                     "locate_resonances is off)", a, b, after_point=after_point, mode=int(watch.numbers[position]))
    return replace(event, energy=a.energy + share * (b.energy - a.energy),
                   freq_hz=a.freq_hz + share * (b.freq_hz - a.freq_hz),
                   arclength=a.arclength + share * (b.arclength - a.arclength))

"""Elastic-slip (Jenkins) friction joint: a spring ``stiffness`` in series with a Coulomb slider.

A bolted or riveted joint sticks at small amplitude, where it is a linear spring of stiffness ``k_t``,
and slips beyond the deformation ``r = F_s / k_t``, where its force saturates at the slip force
``F_s``. Its force is hysteretic: it depends on the deformation history, not on the current state.
With the slider position ``p`` the play operator of half width ``r``,

    p_k = clip(p_{k-1}, d_k - r, d_k + r),    p_{-1} = 0 (from rest),

the joint force is ``k_t (d - p)``. The stuck stiffness ``k_t`` belongs to the linear model (the
structure's ``K`` holds it, as an FE model of a bolted joint does), so the element adds the slip,

    s = -k_t p,

which is zero while the joint has never slipped. Its conservative part is therefore the stuck
structure: backbones leave the element out (it is dissipative) and keep ``k_t`` in ``K``.

Because the law has memory it is evaluated along a deformation *history* (time on the last axis):
:meth:`JenkinsFriction.history_law` from rest, :meth:`JenkinsFriction.periodic_law` on the steady
loop of one period. The solvers that carry histories use them (the frequency-domain forced response,
the first-harmonic balance, the equation-error screening); a solver that evaluates the law at
single states (time stepping, the NNM engine) gets :class:`MemoryLawError`.

The play operator is a composition of clips, and clips compose into clips
(``clip(clip(x, a1, b1), a2, b2) = clip(x, clip(a1, a2, b2), clip(b1, a2, b2))``), so the whole
history comes out of an associative scan of ``log2 T`` vectorised passes instead of a loop over
the samples.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from .base import ConnectionElement, ElementSpecError, number, read_float, reject_unknown_keys, resolve_connection_dofs


PERIODIC_OVERSAMPLING = 8
"""The steady loop runs on the period's FFT interpolation at 8x its samples: a loop's corners fall
between samples (128 samples per period: 2.5e-4 relative error of the describing function; 8x: <= 1.2e-5)."""


class MemoryLawError(TypeError):
    """A hysteretic law was asked for its force at single states, without the deformation history."""


def play(d: np.ndarray, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Slider positions ``p`` and the slipping samples of the play operator, both ``(..., T)``.

    d : deformation history ``(..., T)`` [m], time on the last axis, from ``p = 0``
    half_width : ``r > 0`` [m]
    """
    d = np.asarray(d, dtype=float)
    low, high = d - half_width, d + half_width
    lower, upper = low.copy(), high.copy()  # prefix compositions clip(x, lower_k, upper_k)
    shift = 1
    while shift < d.shape[-1]:
        lo_now, hi_now = lower[..., shift:], upper[..., shift:]
        new_lower = np.clip(lower[..., :-shift], lo_now, hi_now)
        new_upper = np.clip(upper[..., :-shift], lo_now, hi_now)
        lower[..., shift:], upper[..., shift:] = new_lower, new_upper
        shift *= 2
    p = np.clip(0.0, lower, upper)
    previous = np.concatenate([np.zeros(d.shape[:-1] + (1,)), p[..., :-1]], axis=-1)
    slipping = (previous < low) | (previous > high)
    return p, slipping


def play_tangent(slipping: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Linearised slider motion ``dp`` ``(..., T)`` for a deformation perturbation ``w`` ``(..., T)``.

    A sample that slips follows the deformation (``dp_k = w_k``); a stuck one keeps the last slipping
    sample's value; before the first slip ``dp = 0``.
    """
    index = np.where(slipping, np.arange(slipping.shape[-1]), -1)
    anchor = np.maximum.accumulate(index, axis=-1)
    taken = np.take_along_axis(w, np.maximum(anchor, 0), axis=-1)
    return np.where(anchor >= 0, taken, 0.0)


def _resample(signal: np.ndarray, n_out: int) -> np.ndarray:
    """Band-limited resampling of ``(..., T)`` to ``(..., n_out)`` samples by FFT (zero padding or truncation)."""
    n_in = signal.shape[-1]
    spectrum = np.fft.rfft(signal, axis=-1)
    lines = min(spectrum.shape[-1], n_out // 2 + 1)
    resized = np.zeros(signal.shape[:-1] + (n_out // 2 + 1,), dtype=complex)
    resized[..., :lines] = spectrum[..., :lines]
    if n_out < n_in and n_out % 2 == 0:
        resized[..., -1] = resized[..., -1].real  # the new Nyquist line of a real signal is real
    return np.fft.irfft(resized, n=n_out, axis=-1) * (n_out / n_in)


def band_limited_play(d: np.ndarray, half_width: float, oversampling: int
                      ) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray], np.ndarray]:
    """The play operator on band-limited samples: positions ``(..., T)``, their linearisation, and the
    slipping fraction ``(...)``.

    Sampled at a few points per period, a deformation's peaks fall between samples and the slider
    stops short of them; the slider's kinks also alias. With ``oversampling = U`` the samples are
    interpolated by FFT to ``U T`` points, the operator runs there, and its output is low-passed
    back (both maps are linear, so the tangent is ``down . play' . up``).
    """
    n = d.shape[-1]
    if oversampling <= 1:
        p, slipping = play(d, half_width)
        return p, (lambda w: play_tangent(slipping, w)), slipping.mean(axis=-1)
    fine = oversampling * n
    p, slipping = play(_resample(d, fine), half_width)
    return (_resample(p, n), (lambda w: _resample(play_tangent(slipping, _resample(w, fine)), n)),
            slipping.mean(axis=-1))


class JenkinsFriction(ConnectionElement):
    """Slip of a Jenkins joint (module docstring): ``s = -stiffness * p(d)`` [N], ``stiffness`` in ``K``.

    stiffness : stuck stiffness ``k_t > 0`` [N/m], already part of the model's stiffness matrix
    slip_displacement : ``r = F_s / k_t > 0`` [m], the deformation at which the joint slips
    """

    type_name = "jenkins_friction"
    parameter_names = ("stiffness", "slip_displacement")
    conservative = False
    has_memory = True

    def __init__(self, n_dofs: int, dofs: Sequence[int], stiffness: float, slip_displacement: float) -> None:
        super().__init__(n_dofs, dofs)
        if not stiffness > 0:
            raise ElementSpecError(f"'stiffness' must be > 0 [N/m] (the stuck joint's stiffness), got {stiffness}")
        if not slip_displacement > 0:
            raise ElementSpecError(f"'slip_displacement' must be > 0 [m], got {slip_displacement}")
        self.stiffness = float(stiffness)
        self.slip_displacement = float(slip_displacement)

    @property
    def slip_force(self) -> float:
        """``F_s = k_t r`` [N]."""
        return float(self.stiffness) * float(self.slip_displacement)

    def law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        raise MemoryLawError(
            f"{self.type_name} at DOFs {self.dofs} is hysteretic: its force depends on the deformation history. "
            "It is supported by diagnose (frequency-domain forced response, stepped-sine balance, screening); "
            "time stepping and NNM continuation take memoryless elements only (backbones leave it out as "
            "dissipative and keep its stuck stiffness in K)")

    def law_potential(self, d: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(d)

    def history_law(self, d: np.ndarray | torch.Tensor, oversampling: int = 1) -> np.ndarray:
        """Slip force ``(..., T)`` [N] along the deformation history ``d`` ``(..., T)`` [m], from rest.

        oversampling : ``U > 1`` treats ``d`` as band-limited samples: the play operator runs on
            their FFT interpolation at ``U T`` points and the force is low-passed back to ``T``
            (:func:`band_limited_play`); ``1`` runs it on the samples as they are.
        """
        return self.history_tangent(np.asarray(d, dtype=float), oversampling)[0]

    def history_tangent(self, d: np.ndarray, oversampling: int = 1
                        ) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray], np.ndarray]:
        """Slip force ``(..., T)``, its linearisation ``w -> ds`` along the history (``w`` like ``d``),
        and the fraction of each record's samples that slip ``(...)``."""
        k = float(self.stiffness)
        p, tangent, slipping = band_limited_play(np.asarray(d, dtype=float), float(self.slip_displacement),
                                                 oversampling)
        return -k * p, (lambda w: -k * tangent(w)), slipping

    def periodic_law(self, d: torch.Tensor, d_dot: torch.Tensor) -> torch.Tensor:
        """Slip force on the steady loop of one period sampled along the last axis of ``d`` [m].

        The history is run over two periods from rest and the second is returned: the play operator
        is periodic once it has passed the period's extremes. ``d_dot`` is not used (rate independent).
        """
        samples = torch.as_tensor(d).detach().numpy()
        twice = np.concatenate([samples, samples], axis=-1)
        force = self.history_law(twice, PERIODIC_OVERSAMPLING)[..., samples.shape[-1]:]
        return torch.as_tensor(force, dtype=torch.float64)

    periodic_law.memory = True  # type: ignore[attr-defined]  # read by the harmonic balance's AFT

    def cosine_first_harmonic(self, amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First harmonic ``T`` [N] of the slip force on the steady loop of ``d = a cos(wt)``, and
        ``dT/da`` [N/m], both complex like ``amplitude`` (``a`` [m], any shape); closed form.

        The joint (stuck spring and slider) is the elastoplastic element, whose describing function is
        ``k (b - sin(2b) / 2) / pi + 4 i k r (a - r) / (pi a^2)`` with ``cos b = 1 - 2 r / a`` for
        ``a > r`` and ``k`` (stuck) below; the slip force is the joint's less the stuck spring's, so
        ``T = a (N_joint - k)``. The harmonic balance's AFT uses it instead of running the play operator
        on the sampled loop (its error there: about 1e-5 at 8x oversampling).
        """
        k, r = float(self.stiffness), float(self.slip_displacement)
        a = np.asarray(amplitude, dtype=float)
        slipping = a > r
        safe = np.where(slipping, a, 2.0 * r)
        u = 1.0 - 2.0 * r / safe
        b = np.arccos(u)
        root = np.sqrt(np.clip(1.0 - u * u, 0.0, None))
        first = safe * k * (b - np.sin(2.0 * b) / 2.0) / np.pi - safe * k + 4j * k * r * (safe - r) / (np.pi * safe)
        slope = k * (b - np.sin(2.0 * b) / 2.0 - 4.0 * r * root / safe) / np.pi - k + 4j * k * r * r / (np.pi * safe**2)
        return np.where(slipping, first, 0.0 + 0.0j), np.where(slipping, slope, 0.0 + 0.0j)

    @property
    def harmonic_law(self) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        return self.periodic_law

    @classmethod
    def from_spec(
        cls, spec: Mapping[str, Any], resolve_dof: Callable[[str, str], int], n_dofs: int
    ) -> JenkinsFriction:
        reject_unknown_keys(spec, {"dofs", "stiffness", "slip_force", "slip_displacement"})
        stiffness = read_float(spec, "stiffness")
        if ("slip_force" in spec) == ("slip_displacement" in spec):
            raise ElementSpecError("give exactly one of 'slip_force' [N] and 'slip_displacement' [m]")
        if "slip_force" in spec:
            slip_force = read_float(spec, "slip_force")
            if not slip_force > 0:
                raise ElementSpecError(f"'slip_force' must be > 0 [N], got {slip_force}")
            if not stiffness > 0:
                raise ElementSpecError(f"'stiffness' must be > 0 [N/m] (the stuck joint's stiffness), got {stiffness}")
            displacement = slip_force / stiffness
        else:
            displacement = read_float(spec, "slip_displacement")
        return cls(n_dofs, resolve_connection_dofs(spec, resolve_dof), stiffness, displacement)

    def extra_repr(self) -> str:
        return f"dofs={self.dofs}, stiffness={number(self.stiffness):g}, slip_displacement={number(self.slip_displacement):g}"

"""A backbone held on an internal-resonance tongue: the frequency locked while the energy swings.

Where a k:1 internal resonance with mode ``j`` couples strongly, continuation along a backbone can
turn onto the tongue and stay there: the frequency locks near ``f_j / k`` while the energy goes up
and down, the orbit's modal energy moving to mode ``j`` and back (the uniform 20-DOF chain's
softening mode 1 on the 7:1 tongue of mode 7: 0.114 <-> 1.90 J within 0.25 % of 0.0227 Hz). A
backbone that merely passes a tongue turns back in energy at most twice there before its frequency
moves on (the same chain's 3:1 tongue of mode 3). So a branch whose energy turns back
``StopConfig.tongue_folds`` times while its frequency stays within ``tongue_band`` (relative), with
an orbit on that stretch dominated by another linear mode whose frequency is an integer multiple
of the branch's, is stopped with the pair named; :func:`torchnnm.detour.past_tongue` reaches the
backbone beyond.

The modal energy share of mode ``i`` at ``z0 = (x0, v0)`` is ``(w_i^2 q_i^2 + p_i^2) / sum`` with
``q = Phi' M x0``, ``p = Phi' M v0``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .model import StructuralModel

DOMINANT_SHARE = 0.5
"""Smallest modal energy share of the resonating mode at one orbit of the locked stretch."""
RATIO_TOL = 0.02
"""Largest relative distance of ``f_j / f`` from the integer ``k``."""


@dataclass
class TongueLock:
    """Watches a branch point by point (:meth:`add`) for the lock described in the module docstring.

    folds : energy turns on the locked stretch that end the branch (0: never);  band : relative
    width of the frequency band that counts as locked
    """

    model: StructuralModel
    folds: int = 3
    band: float = 5e-3
    _energy: list[float] = field(default_factory=list, init=False, repr=False)
    _freq: list[float] = field(default_factory=list, init=False, repr=False)
    _shares: list[np.ndarray] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        modes = self.model.linear_modes()
        self._omega, self._freq_hz = modes.omega, modes.freq_hz
        self._to_modal = self.model.mass.detach().numpy() @ modes.shapes

    def shares(self, z0: np.ndarray) -> np.ndarray:
        """Modal energy shares ``(n,)`` of the orbit starting at ``z0`` ``(2n,)``."""
        n = self.model.n_dofs
        q, p = z0[:n] @ self._to_modal, z0[n:] @ self._to_modal
        energy = self._omega**2 * q**2 + p**2
        return energy / max(float(energy.sum()), np.finfo(float).tiny)

    def add(self, z0: np.ndarray, energy: float, freq_hz: float) -> str | None:
        """Record the next point; the reason to stop there, or ``None``."""
        self._energy.append(float(energy))
        self._freq.append(float(freq_hz))
        self._shares.append(self.shares(np.asarray(z0, dtype=np.float64)))
        if self.folds == 0 or len(self._freq) < 3:
            return None
        freq = np.asarray(self._freq)
        start = len(freq) - 1
        while start > 0 and freq[start - 1:].max() <= (1.0 + self.band) * freq[start - 1:].min():
            start -= 1
        steps = np.diff(np.asarray(self._energy[start:]))
        signs = np.sign(steps[steps != 0])
        turns = int(np.count_nonzero(signs[1:] != signs[:-1]))
        if turns < self.folds:
            return None
        own = int(np.argmax(self._shares[0]))
        window = np.asarray(self._shares[start:])
        window[:, own] = 0.0
        j = int(np.unravel_index(np.argmax(window), window.shape)[1])
        share = float(window[:, j].max())
        f = float(np.median(freq[start:]))
        k = int(round(self._freq_hz[j] / f))
        if share < DOMINANT_SHARE or k < 2 or abs(self._freq_hz[j] / (k * f) - 1.0) > RATIO_TOL:
            return None
        span = float(freq[start:].max() / freq[start:].min() - 1.0)
        energies = self._energy[start:]
        return (f"the branch is held on the {k}:1 internal-resonance tongue of mode {j + 1} "
                f"({self._freq_hz[j]:.6g} Hz): over its last {len(energies)} points the frequency stayed within "
                f"{span:.1e} of {f:.6g} Hz (f_{j + 1} / {k} = {self._freq_hz[j] / k:.6g} Hz) while the energy turned "
                f"back {turns} times between {min(energies):.4g} and {max(energies):.4g} J, mode {j + 1} carrying "
                f"up to {share:.0%} of the orbit's modal energy; the backbone beyond the tongue is reached with "
                "torchnnm.detour.past_tongue")

"""The tongue-lock stop rule (torchnnm.tongue_lock) on constructed branches of a 2-DOF model whose
linear modes are known in closed form: 1 rad/s and 3.0 rad/s (shapes at 30 degrees)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchnnm.continuation import StopConfig
from torchnnm.model import StructuralModel
from torchnnm.tongue_lock import TongueLock

ANGLE = math.radians(30.0)
SHAPES = np.array([[math.cos(ANGLE), -math.sin(ANGLE)], [math.sin(ANGLE), math.cos(ANGLE)]])
F1, F2 = 1.0 / (2 * math.pi), 3.0 / (2 * math.pi)


def model() -> StructuralModel:
    stiffness = SHAPES @ np.diag([1.0, 9.0]) @ SHAPES.T
    return StructuralModel(torch.eye(2, dtype=torch.float64), torch.as_tensor(stiffness))


def orbit(share_of_mode_2: float, energy: float) -> np.ndarray:
    """``z0 = (x0, 0)`` whose modal energies are split ``(1 - s, s)`` and sum to ``energy``."""
    q = np.sqrt(2 * energy * np.array([1 - share_of_mode_2, share_of_mode_2]) / np.array([1.0, 9.0]))
    return np.concatenate([SHAPES @ q, np.zeros(2)])


def feed(lock: TongueLock, energies, freqs, shares) -> list:  # noqa: ANN001
    return [lock.add(orbit(s, e), e, f) for e, f, s in zip(energies, freqs, shares)]


def test_modal_energy_shares_of_a_constructed_orbit():
    np.testing.assert_allclose(TongueLock(model()).shares(orbit(0.3, 2.0)), [0.7, 0.3], rtol=1e-12)


def test_a_branch_swinging_in_energy_at_the_locked_frequency_is_stopped_naming_the_pair():
    """Backbone of mode 1 softening to f_2 / 3, then three energy turns within 0.1 % of it while mode 2
    takes up to 90 % of the modal energy: stopped at the third turn, as a 3:1 tongue of mode 2."""
    lock_freq = F2 / 3 * 0.998
    approach = np.linspace(F1, lock_freq * 1.01, 6)
    energies = [0.01, 0.02, 0.04, 0.08, 0.1, 0.12] + [0.2, 0.5, 0.9, 0.5, 0.2, 0.6, 1.0, 0.6]
    freqs = list(approach) + [lock_freq * (1 + 1e-3 * (k % 2)) for k in range(8)]
    shares = [0.0, 0.0, 0.01, 0.02, 0.05, 0.1] + [0.3, 0.6, 0.9, 0.6, 0.3, 0.7, 0.9, 0.7]
    reasons = feed(TongueLock(model()), energies, freqs, shares)
    assert reasons[:-1] == [None] * (len(reasons) - 1)  # the third turn is at the last point
    assert reasons[-1].startswith("the branch is held on the 3:1 internal-resonance tongue of mode 2 (0.477465 Hz)")
    assert "turned back 3 times between 0.2 and 1 J" in reasons[-1] and "up to 90%" in reasons[-1]


@pytest.mark.parametrize("case", ["passing", "linear", "far_from_integer", "disabled"])
def test_branches_that_are_not_held_on_a_tongue_are_not_stopped(case):
    energies = [0.2, 0.5, 0.9, 0.5, 0.2, 0.6, 1.0, 0.6]
    lock_freq, shares, folds = F2 / 3, [0.3, 0.6, 0.9, 0.6, 0.3, 0.7, 0.9, 0.7], 3
    if case == "passing":  # two turns, then the frequency moves on: the backbone passed the tongue
        energies, shares = [0.2, 0.5, 0.9, 0.5, 0.2, 0.4, 0.6, 0.8], [0.3, 0.6, 0.9, 0.6, 0.3, 0.1, 0.0, 0.0]
        freqs = [lock_freq] * 6 + [lock_freq * 0.98, lock_freq * 0.96]
    elif case == "linear":  # a nearly linear branch zig-zags in energy, but mode 1 keeps it all
        freqs, shares = [F1] * 8, [0.0] * 8
    elif case == "far_from_integer":  # mode 2 dominates, but f_2 / f = 3.5
        freqs = [F2 / 3.5] * 8
    else:
        freqs, folds = [lock_freq] * 8, 0
    assert feed(TongueLock(model(), folds=folds), energies, freqs, shares) == [None] * 8


def test_stop_config_refuses_bad_tongue_settings():
    with pytest.raises(ValueError, match="tongue_folds"):
        StopConfig(tongue_folds=-1)
    with pytest.raises(ValueError, match="tongue_band"):
        StopConfig(tongue_band=0.0)

"""The linear response by FFT (torchnnm.diagnose.feedback) against scipy's state-space simulation."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from torchnnm.diagnose.feedback import LinearResponse
from torchnnm.diagnose.measurements import band_limit
from torchnnm.gvt.records import Channel
from torchnnm.model import StructuralModel

FS, N = 200.0, 2000  # 10 s record
BAND = (2.0, 30.0)


def _model() -> StructuralModel:
    mass = np.diag([1.0, 2.0, 1.5])
    stiffness = 4e3 * np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.5]])
    damping = 1e-4 * stiffness + np.diag([0.0, 0.0, 2.0])  # a dashpot at DOF 3: not proportional
    return StructuralModel(mass, stiffness, dof_labels=["1:1", "2:1", "3:1"], damping=damping)


def _burst(t: np.ndarray) -> np.ndarray:
    """Hann-windowed 9 Hz bursts at DOF 2 in 0-2 s and 8-9.8 s, smooth at their ends [N].

    The structure still rings at the record's end (10 s): a circular (unpadded) convolution would
    wrap that into the record's start.
    """
    window = np.where(t < 2.0, np.sin(math.pi * t / 2.0) ** 2, 0.0)
    window += np.where((t > 8.0) & (t < 9.8), np.sin(math.pi * (t - 8.0) / 1.8) ** 2, 0.0)
    force = np.zeros((t.size, 3))
    force[:, 1] = 50.0 * window * np.sin(2 * math.pi * 9.0 * t)
    return force


def test_linear_response_matches_a_state_space_simulation_from_rest():
    model = _model()
    channels = [Channel("1:1", "displacement"), Channel("2:1", "velocity"), Channel("3:1", "acceleration")]
    response = LinearResponse(model, channels, N, FS, BAND)(_burst(np.arange(N) / FS))

    mass, damping, stiffness = (t.numpy() for t in (model.mass, model.damping, model.stiffness))
    minv = np.linalg.inv(mass)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-minv @ stiffness, -minv @ damping]])
    b = np.vstack([np.zeros((3, 3)), minv])
    c = np.vstack([np.eye(6)[[0, 4]], (a @ np.eye(6))[5:6]])  # x1, v2, the state part of a3
    d = np.vstack([np.zeros((2, 3)), b[5:6]])
    fine = 32  # lsim interpolates the input linearly: a fine grid makes that exact enough
    t_fine = np.arange(N * fine) / (FS * fine)
    _, y, _ = scipy.signal.lsim((a, b, c, d), _burst(t_fine), t_fine)
    reference = band_limit(y[::fine].T, FS, BAND)
    scale = np.abs(reference).max(axis=1, keepdims=True)
    error = np.abs(response - reference).max(axis=1, keepdims=True) / scale
    assert error.max() < 1e-4, error.ravel()
    assert np.all(scale > 0)
    with pytest.raises(KeyError, match="7:1"):
        LinearResponse(model, [Channel("7:1", "displacement")], N, FS, BAND)

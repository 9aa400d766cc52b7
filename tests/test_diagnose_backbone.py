"""NNM backbone of the Show stage (torchnnm.diagnose.backbone) against exact solutions."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special
import torch

from torchnnm.diagnose.backbone import BackboneConfig, backbone_curve, conservative_part
from torchnnm.elements import CubicSpring, DryFriction
from torchnnm.model import StructuralModel

MASS, STIFFNESS, K3 = 2.0, 800.0, 4.0e7  # kg, N/m, N/m^3


def _duffing(amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact frequency [Hz] and first-harmonic amplitude [m] of ``m x'' + k x + k3 x^3 = 0``, peak ``X``.

    ``x = X cn(w t, k)`` with ``w^2 = (k + k3 X^2) / m`` and ``k^2 = k3 X^2 / (2 (k + k3 X^2))``; the
    period is ``4 K(k) / w`` and the first Fourier coefficient of ``cn`` is
    ``2 pi / (k K) q^(1/2) / (1 + q)``, ``q = exp(-pi K' / K)`` (Abramowitz & Stegun 16.23.2).
    """
    omega = np.sqrt((STIFFNESS + K3 * amplitude**2) / MASS)
    parameter = K3 * amplitude**2 / (2.0 * (STIFFNESS + K3 * amplitude**2))  # k^2
    quarter, quarter_complement = scipy.special.ellipk(parameter), scipy.special.ellipk(1.0 - parameter)
    nome = np.exp(-math.pi * quarter_complement / quarter)
    first = 2.0 * math.pi / (np.sqrt(parameter) * quarter) * np.sqrt(nome) / (1.0 + nome)
    return omega / (4.0 * quarter), amplitude * first


def test_backbone_of_a_duffing_oscillator_is_exact():
    """Frequency and first-harmonic amplitude along the branch against the elliptic-function solution."""
    model = StructuralModel([[MASS]], [[STIFFNESS]], [CubicSpring(1, [0], K3)], dof_labels=["1:1"])
    curve = backbone_curve(model, 1, np.array([1.0]), 3.0e-3, BackboneConfig(steps_per_period=256))
    assert curve.kind == "continued" and curve.amplitude[-1] >= 1.2 * 3.0e-3
    # Peak amplitude from the energy at the turning point: E = k X^2 / 2 + k3 X^4 / 4.
    peak = np.sqrt((-STIFFNESS + np.sqrt(STIFFNESS**2 + 4.0 * K3 * curve.energy)) / K3)
    freq, first = _duffing(peak)
    assert freq[-1] > 1.2 * freq[0]  # a strongly nonlinear end (about 25 % shift)
    # Second-order splitting with 256 steps per period: frequency error ~ (2 pi / 256)^2 / 24 = 3e-5.
    assert curve.freq_hz == pytest.approx(freq, rel=1e-4)
    assert curve.amplitude == pytest.approx(first, rel=1e-3)
    assert curve.freq_hz[0] == pytest.approx(math.sqrt(STIFFNESS / MASS) / (2 * math.pi), rel=1e-3)


def test_a_dissipative_effect_leaves_a_flat_backbone_at_the_linear_frequency():
    stiffness = torch.tensor([[1500.0, -600.0], [-600.0, 1100.0]], dtype=torch.float64)
    mass = torch.diag(torch.tensor([1.0, 1.5], dtype=torch.float64))
    friction = DryFriction(2, [0, 1], 2.0, 1e-3)
    model = StructuralModel(mass, stiffness, [friction], dof_labels=["1:1", "2:1"], damping=0.01 * stiffness)
    conservative = conservative_part(model)
    assert len(conservative.elements) == 0 and not conservative.damping.any()
    curve = backbone_curve(model, 2, np.array([1.0, -1.0]), 0.01)
    root = torch.sqrt(torch.diagonal(mass))
    eigenvalues = torch.linalg.eigvalsh(stiffness / torch.outer(root, root))  # M^-1/2 K M^-1/2, M diagonal
    assert curve.kind == "linear" and curve.n_rhs_evals == 0
    assert curve.freq_hz == pytest.approx([math.sqrt(float(eigenvalues[1])) / (2 * math.pi)] * 2, rel=1e-12)
    assert curve.amplitude == pytest.approx([0.0, 0.012])


def test_a_direction_the_mode_does_not_deform_is_refused():
    model = StructuralModel(np.eye(2), [[2.0, -1.0], [-1.0, 2.0]], [CubicSpring(2, [0, 1], 1.0)])
    with pytest.raises(ValueError, match="does not deform"):
        backbone_curve(model, 1, np.array([1.0, -1.0]), 0.1)  # mode 1 moves both DOFs alike
    with pytest.raises(ValueError, match="amplitude_max"):
        backbone_curve(model, 2, np.array([1.0, -1.0]), 0.0)


@pytest.mark.parametrize("field, value", [("margin", 0.5), ("start_fraction", 1.5), ("freq_ratio", 1.0),
                                          ("max_points", 1)])
def test_bad_backbone_options_name_the_option(field, value):
    with pytest.raises(ValueError, match=field):
        BackboneConfig(**{field: value})

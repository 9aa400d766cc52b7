"""Damping in model files and the damped, forced vector field."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
import scipy.linalg
import torch

from torchnnm.elements import CubicSpring
from torchnnm.io import ModelFileError, load_model
from torchnnm.model import ModelError, StructuralModel

MASS = [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.0]]
STIFFNESS = [[5.0, -2.0, 0.0], [-2.0, 4.0, -1.0], [0.0, -1.0, 3.0]]


def _file(tmp_path, damping: str):
    path = tmp_path / "d.toml"
    path.write_text(
        textwrap.dedent(
            f"""
            [model]
            mass = {MASS}
            stiffness = {STIFFNESS}
            [damping]
            """
        )
        + textwrap.dedent(damping)
    )
    return path


def test_rayleigh_damping(tmp_path):
    model = load_model(_file(tmp_path, "rayleigh = [0.1, 0.02]\n"))
    expected = 0.1 * np.array(MASS) + 0.02 * np.array(STIFFNESS)
    np.testing.assert_allclose(model.damping.numpy(), expected, rtol=1e-15)


def test_modal_damping_ratios_per_mode_with_the_last_repeating(tmp_path):
    model = load_model(_file(tmp_path, "modal = [0.01, 0.03]\n"))
    eigenvalues, shapes = scipy.linalg.eigh(STIFFNESS, MASS)
    omega = np.sqrt(eigenvalues)
    modal = shapes.T @ model.damping.numpy() @ shapes
    np.testing.assert_allclose(modal, np.diag(2 * np.array([0.01, 0.03, 0.03]) * omega), atol=1e-14)
    scalar = load_model(_file(tmp_path, "modal = 0.02\n"))
    np.testing.assert_allclose(np.diag(shapes.T @ scalar.damping.numpy() @ shapes), 0.04 * omega, rtol=1e-12)


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("rayleigh = [0.1]\n", "[damping].rayleigh"),
        ("rayleigh = [0.1, -1.0]\n", "[damping].rayleigh"),
        ('modal = "x"\n', "[damping].modal"),
        ("modal = 0.1\nrayleigh = [0.0, 0.0]\n", "[damping]"),
        ("viscous = 1.0\n", "[damping].viscous"),
    ],
)
def test_bad_damping_tables_name_the_key(tmp_path, body, key):
    with pytest.raises(ModelFileError) as info:
        load_model(_file(tmp_path, body))
    assert f": {key}:" in str(info.value)


def test_default_is_undamped_and_nnm_vector_field_ignores_damping():
    damped = StructuralModel(MASS, STIFFNESS, [CubicSpring(3, [0], 2.0)], damping=np.eye(3))
    undamped = StructuralModel(MASS, STIFFNESS, [CubicSpring(3, [0], 2.0)])
    assert torch.all(undamped.damping == 0) and undamped.damping.dtype == torch.float64
    z = torch.randn(4, 6, dtype=torch.float64)
    torch.testing.assert_close(damped.vector_field(z), undamped.vector_field(z), rtol=0, atol=0)
    torch.testing.assert_close(undamped.forced_vector_field(z, torch.zeros(4, 3, dtype=torch.float64)), undamped.vector_field(z))
    with pytest.raises(ModelError, match="damping"):
        StructuralModel(MASS, STIFFNESS, damping=np.ones((2, 2)))


def test_forced_vector_field_is_newtons_law_and_balances_energy():
    c = 0.05 * np.array(STIFFNESS) + 0.1 * np.eye(3)
    model = StructuralModel(MASS, STIFFNESS, [CubicSpring(3, [1, 2], 4.0)], damping=c)
    z = torch.randn(5, 6, dtype=torch.float64, requires_grad=True)
    force = torch.randn(5, 3, dtype=torch.float64)
    rate = model.forced_vector_field(z, force)
    x, v = z.detach().split(3, dim=-1)
    m, k, cc = (torch.as_tensor(np.array(a), dtype=torch.float64) for a in (MASS, STIFFNESS, c))
    f_nl = model.nonlinear_force(x, v)
    residual = rate.detach()[:, 3:] @ m + v @ cc + x @ k + f_nl - force
    assert residual.abs().max() < 1e-12
    # dE/dt = v' (f - C v): the input power minus the viscous dissipation.
    (grad,) = torch.autograd.grad(model.energy(z).sum(), z)
    power = (grad * rate).sum(-1)
    expected = (v * force).sum(-1) - ((v @ cc) * v).sum(-1)
    torch.testing.assert_close(power.detach(), expected, rtol=1e-10, atol=1e-12)
    # Broadcast: one state, a batch of three force levels.
    batched = model.forced_vector_field(z[0].detach(), force[:3])
    assert batched.shape == (3, 6)

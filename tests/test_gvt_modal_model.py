"""The modal model form: modes in, a physical model that reproduces them out."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest
import scipy.linalg
import torch

from torchnnm.elements import CubicSpring
from torchnnm.gvt import Channel, stepped_sine
from torchnnm.io import ModelFileError
from torchnnm.modal_model import load_modal_model, modal_model, well_conditioned_dofs
from torchnnm.model import ModelError, StructuralModel

MASS = np.array([[2.0, 0.3], [0.3, 1.0]])
STIFFNESS = np.array([[900.0, -300.0], [-300.0, 500.0]])


def _modes():
    eigenvalues, shapes = scipy.linalg.eigh(STIFFNESS, MASS)
    return np.sqrt(eigenvalues) / (2 * np.pi), shapes


def test_modes_of_a_physical_model_rebuild_it_exactly():
    frequencies, shapes = _modes()
    model = modal_model(frequencies, [0.01, 0.03], shapes, ["2:3", "3:3"])
    np.testing.assert_allclose(model.mass.detach().numpy(), MASS, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.stiffness.detach().numpy(), STIFFNESS, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(model.linear_modes().freq_hz, frequencies, rtol=1e-12)
    modal_damping = shapes.T @ model.damping.numpy() @ shapes
    np.testing.assert_allclose(modal_damping, np.diag(2 * np.array([0.01, 0.03]) * 2 * np.pi * frequencies), atol=1e-10)


def test_modal_model_with_an_element_runs_a_virtual_test_like_a_physical_one():
    frequencies, shapes = _modes()
    element = CubicSpring(2, [0, 1], 1e5)
    modal = modal_model(frequencies, 0.02, shapes, ["2:3", "3:3"], [element])
    physical = StructuralModel(MASS, STIFFNESS, [CubicSpring(2, [0, 1], 1e5)], dof_labels=["2:3", "3:3"], damping=modal.damping)
    z = torch.randn(3, 4, dtype=torch.float64) * 0.01
    torch.testing.assert_close(modal.vector_field(z), physical.vector_field(z), rtol=1e-10, atol=1e-9)
    kwargs = dict(excitation_dof="2:3", sensors=[Channel("3:3", "acceleration")], frequencies=[2.0, 3.0], levels=[1.0],
                  settle_periods=3, measure_periods=1, steps_per_period=16, n_harmonics=2, carry_state=False)
    torch.testing.assert_close(stepped_sine(modal, **kwargs).harmonics, stepped_sine(physical, **kwargs).harmonics, rtol=1e-9, atol=1e-12)


def test_non_square_shapes_are_rejected():
    with pytest.raises(ModelError, match="as many"):
        modal_model([5.0], 0.01, np.ones((2, 1)), ["1:3", "2:3"])


def test_toml_form(tmp_path):
    frequencies, shapes = _modes()
    path = tmp_path / "modal.toml"
    path.write_text(
        textwrap.dedent(
            f"""
            [modal_model]
            dofs = ["2:3", "3:3"]
            frequencies = {frequencies.tolist()}
            damping = 0.02
            shapes = {shapes.tolist()}
            [[nonlinearity]]
            type = "clearance_spring"
            dofs = ["2:3", "3:3"]
            gap = 1e-3
            stiffness = -100.0
            """
        )
    )
    model = load_modal_model(path)
    np.testing.assert_allclose(model.mass.detach().numpy(), MASS, rtol=1e-10, atol=1e-10)
    assert model.elements[0].gap == 1e-3
    path.write_text(path.read_text().replace("damping = 0.02", "damping = [0.1, 0.2, 0.3]"))
    with pytest.raises(ModelFileError, match=r"\[modal_model\].damping"):
        load_modal_model(path)


def test_well_conditioned_dofs_keep_the_required_rows_and_beat_random_choices():
    """Greedy pivoted Gram-Schmidt: required rows first, a square selection far better conditioned
    than random selections of the same size (the rows of a smooth mode set are nearly collinear
    next to each other)."""
    x = np.linspace(0.0, 1.0, 200)
    shapes = np.stack([np.sin((k + 1) * np.pi * x) for k in range(8)], axis=1)  # (200, 8) string modes
    chosen = well_conditioned_dofs(shapes, 8, required=[3, 100])
    assert chosen[:2] == [3, 100] and len(set(chosen)) == 8
    condition = np.linalg.cond(shapes[chosen])
    rng = np.random.default_rng(0)
    random = [np.linalg.cond(shapes[rng.choice(200, 8, replace=False)]) for _ in range(50)]
    assert condition < np.median(random)
    assert condition < 10.0
    with pytest.raises(ValueError, match="count"):
        well_conditioned_dofs(shapes, 9)
    with pytest.raises(ValueError, match="linearly dependent"):
        well_conditioned_dofs(np.ones((4, 2)), 2, required=[0, 1])

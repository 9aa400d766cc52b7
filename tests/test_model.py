"""StructuralModel and CubicSpring against hand-written formulas, finite differences, exact modes."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchnnm.elements import ELEMENT_TYPES, AbstractElement, CubicSpring, DryFriction, NonlinearDamper
from torchnnm.model import ModelError, StructuralModel

F64 = torch.float64


def three_dof_model() -> StructuralModel:
    mass = torch.tensor([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 1.5]], dtype=F64)
    stiffness = torch.tensor([[3.0, -1.0, 0.0], [-1.0, 2.5, -1.2], [0.0, -1.2, 2.0]], dtype=F64)
    elements = [CubicSpring(3, [0], 0.7), CubicSpring(3, [1, 2], -0.4)]
    return StructuralModel(mass, stiffness, elements, dof_labels=["a", "b", "c"])


def test_vector_field_matches_hand_written_equations():
    model = three_dof_model()
    rng = np.random.default_rng(0)
    z = rng.normal(size=6)
    x, v = z[:3], z[3:]
    force = np.array([0.7 * x[0] ** 3, -0.4 * (x[1] - x[2]) ** 3, 0.4 * (x[1] - x[2]) ** 3])
    accel = -np.linalg.solve(model.mass.detach().numpy(), model.stiffness.detach().numpy() @ x + force)
    got = model.vector_field(torch.tensor(z, dtype=F64))
    assert got.dtype == F64
    np.testing.assert_allclose(got.numpy(), np.concatenate([v, accel]), rtol=1e-13, atol=1e-13)


def test_vector_field_is_batched():
    model = three_dof_model()
    batch = torch.randn(4, 5, 6, dtype=F64)
    got = model.vector_field(batch)
    assert got.shape == (4, 5, 6)
    torch.testing.assert_close(got[2, 3], model.vector_field(batch[2, 3]), rtol=1e-14, atol=1e-14)


def test_energy_matches_hand_written_formula():
    model = three_dof_model()
    z = np.array([0.3, -0.2, 0.5, 1.0, 0.4, -0.7])
    x, v = z[:3], z[3:]
    mass, stiffness = model.mass.detach().numpy(), model.stiffness.detach().numpy()
    expected = (0.5 * v @ mass @ v + 0.5 * x @ stiffness @ x
                + 0.25 * 0.7 * x[0] ** 4 - 0.25 * 0.4 * (x[1] - x[2]) ** 4)
    assert model.energy(torch.tensor(z, dtype=F64)).item() == pytest.approx(expected, rel=1e-14)


def test_energy_is_conserved_by_the_vector_field():
    """dE/dt = grad E . g(z) = 0 for a conservative model (the basis of every conservation test)."""
    model = three_dof_model()
    z = torch.randn(6, dtype=F64, requires_grad=True)
    (gradient,) = torch.autograd.grad(model.energy(z), z)
    rate = gradient @ model.vector_field(z.detach())
    assert abs(rate.item()) < 1e-13 * gradient.norm().item() * model.vector_field(z.detach()).norm().item()


def test_tangent_operator_matches_central_differences():
    model = three_dof_model()
    z = torch.tensor([0.3, -0.2, 0.5, 1.0, 0.4, -0.7], dtype=F64)
    operator = model.tangent_operator(z)
    step = 1e-6
    columns = []
    for i in range(6):
        e = torch.zeros(6, dtype=F64)
        e[i] = step
        columns.append((model.vector_field(z + e) - model.vector_field(z - e)) / (2 * step))
    torch.testing.assert_close(operator, torch.stack(columns, dim=1), rtol=1e-8, atol=1e-9)


class _PairCoupling(AbstractElement):
    """A force that is not of connection form (rank two): ``f = a (x_i^2 x_j, x_i x_j^2) + c v_i x_j``."""

    type_name = "test_pair_coupling"
    conservative = False

    def force(self, x, v):
        i, j = self.dofs
        force = torch.zeros_like(x)
        force[..., i] = 0.8 * x[..., i] ** 2 * x[..., j] + 0.3 * v[..., i] * x[..., j]
        force[..., j] = 0.8 * x[..., i] * x[..., j] ** 2
        return force

    def potential(self, x):
        return torch.zeros(x.shape[:-1], dtype=x.dtype)

    @classmethod
    def from_spec(cls, spec, resolve_dof, n_dofs):
        raise NotImplementedError


def test_tangent_field_matches_central_differences_of_the_vector_field():
    """Connection elements (rank-one path, with velocity-dependent laws) and another element
    (Jacobian path), on a non-diagonal mass: rows of ``tangents @ (dg/dz)'``."""
    base = three_dof_model()
    elements = [*base.elements, DryFriction(3, [0, 2], 0.6, 0.5), NonlinearDamper(3, [1], 0.9, 2.0),
                _PairCoupling(3, [0, 2])]
    model = StructuralModel(base.mass, base.stiffness, elements)
    z = torch.tensor([0.3, -0.2, 0.5, 1.0, 0.4, -0.7], dtype=F64)
    tangents = torch.randn(7, 6, dtype=F64, generator=torch.Generator().manual_seed(3))
    step = 1e-6
    expected = torch.stack([(model.vector_field(z + step * t) - model.vector_field(z - step * t))
                            / (2 * step) for t in tangents])
    torch.testing.assert_close(model.tangent_field(z, tangents), expected, rtol=1e-8, atol=1e-9)
    torch.testing.assert_close(model.tangent_field(z, tangents), tangents @ model.tangent_operator(z).T,
                               rtol=1e-13, atol=1e-13)


def test_cubic_spring_force_is_gradient_of_its_potential():
    """Force = d(potential)/dx by central differences; law k3 d^3 to ground and across DOFs."""
    spring = CubicSpring(3, [2, 0], -1.3)
    x = torch.tensor([0.4, -0.1, 0.9], dtype=F64)
    d = 0.9 - 0.4
    np.testing.assert_allclose(spring.force(x, torch.zeros(3, dtype=F64)).numpy(),
                               [1.3 * d**3, 0.0, -1.3 * d**3], rtol=1e-14)
    assert spring.potential(x).item() == pytest.approx(-1.3 * d**4 / 4, rel=1e-14)
    step = 1e-6
    for i in range(3):
        e = torch.zeros(3, dtype=F64)
        e[i] = step
        derivative = (spring.potential(x + e) - spring.potential(x - e)) / (2 * step)
        assert derivative.item() == pytest.approx(spring.force(x, x)[i].item(), abs=1e-9)


def test_cubic_spring_is_registered_for_model_files():
    assert ELEMENT_TYPES["cubic_spring"] is CubicSpring


def test_linear_modes_of_the_seed_example():
    model = StructuralModel(torch.eye(2, dtype=F64),
                            torch.tensor([[2.0, -1.0], [-1.0, 2.0]], dtype=F64))
    modes = model.linear_modes()
    np.testing.assert_allclose(modes.omega, [1.0, math.sqrt(3.0)], rtol=1e-14)
    np.testing.assert_allclose(modes.freq_hz, [1 / (2 * math.pi), math.sqrt(3) / (2 * math.pi)],
                               rtol=1e-14)
    np.testing.assert_allclose(modes.shapes.T @ modes.shapes, np.eye(2), atol=1e-14)
    np.testing.assert_allclose(np.abs(modes.shapes[:, 0]), [2**-0.5, 2**-0.5], rtol=1e-14)


def test_buffers_are_float64_and_minv_k_is_consistent():
    model = three_dof_model()
    for buffer in (model.mass, model.stiffness, model.mass_inverse, model.minv_stiffness):
        assert buffer.dtype == F64
    torch.testing.assert_close(model.mass @ model.minv_stiffness, model.stiffness, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(model.mass @ model.mass_inverse, torch.eye(3, dtype=F64),
                               rtol=1e-13, atol=1e-13)


def test_dof_index_unknown_label_lists_labels():
    model = three_dof_model()
    assert model.dof_index("c") == 2
    with pytest.raises(KeyError, match="unknown DOF label 'z'"):
        model.dof_index("z")


@pytest.mark.parametrize(
    ("mass", "stiffness", "match"),
    [
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], np.eye(2), "mass must be a square"),
        (np.eye(2), np.eye(3), "stiffness must be 2x2"),
        (np.eye(2), [[2.0, -1.0], [-0.5, 2.0]], "stiffness must be symmetric"),
        ([[1.0, 2.0], [2.0, 1.0]], np.eye(2), "mass must be positive definite"),
        ([[1.0, float("nan")], [float("nan"), 1.0]], np.eye(2), "mass contains NaN"),
    ],
)
def test_invalid_matrices_raise_model_error(mass, stiffness, match):
    with pytest.raises(ModelError, match=match):
        StructuralModel(np.asarray(mass), np.asarray(stiffness))


def test_element_dof_count_must_match_model():
    with pytest.raises(ModelError, match="built for 3 DOFs"):
        StructuralModel(np.eye(2), np.eye(2), [CubicSpring(3, [0], 1.0)])

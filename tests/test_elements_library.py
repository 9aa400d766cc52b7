"""The nonlinear element library: laws against closed forms, forces against potentials, files."""
from __future__ import annotations

import textwrap

import pytest
import torch

from torchnnm.elements import (
    ELEMENT_TYPES,
    ClearanceSpring,
    DryFriction,
    ElementSpecError,
    NonlinearDamper,
    PolynomialSpring,
)
from torchnnm.io import ModelFileError, load_model
from torchnnm.model import StructuralModel

D = torch.linspace(-0.3, 0.3, 61, dtype=torch.float64)


def _relative(element_cls, *args):
    return element_cls(3, [2, 0], *args)


def test_type_names_are_registered():
    for name in ("cubic_spring", "polynomial_spring", "clearance_spring", "dry_friction", "nonlinear_damper"):
        assert name in ELEMENT_TYPES


def test_polynomial_spring_law_and_potential():
    element = _relative(PolynomialSpring, [2, 3, 5], [10.0, -40.0, 7.0])
    expected = 10.0 * D**2 - 40.0 * D**3 + 7.0 * D**5
    torch.testing.assert_close(element.law(D, D), expected, rtol=1e-14, atol=1e-14)
    potential = 10.0 * D**3 / 3 - 10.0 * D**4 + 7.0 * D**6 / 6
    torch.testing.assert_close(element.law_potential(D), potential, rtol=1e-14, atol=1e-14)
    with pytest.raises(ElementSpecError, match="powers"):
        _relative(PolynomialSpring, [1, 3], [1.0, 2.0])


def test_clearance_spring_tends_to_the_piecewise_linear_law():
    gap, stiffness, eps = 0.1, -500.0, 1e-4
    element = _relative(ClearanceSpring, gap, stiffness, eps)
    exact = stiffness * torch.sign(D) * torch.clamp(D.abs() - gap, min=0.0)
    # |r(u) - max(u, 0)| <= eps / 2 for each of the two ramps.
    assert (element.law(D, D) - exact).abs().max() <= abs(stiffness) * eps
    assert element.law(torch.tensor(0.0, dtype=torch.float64), torch.tensor(0.0)).item() == 0.0
    # Softening: the secant stiffness of the connection falls beyond the gap.
    assert element.law(torch.tensor(0.3, dtype=torch.float64), None).item() == pytest.approx(-100.0, rel=1e-6)
    with pytest.raises(ElementSpecError, match="regularisation"):
        _relative(ClearanceSpring, gap, stiffness, 0.0)


@pytest.mark.parametrize(
    "element",
    [
        _relative(PolynomialSpring, [2, 3], [3.0, -20.0]),
        _relative(ClearanceSpring, 0.05, 800.0, 0.01),
    ],
)
def test_conservative_force_is_the_gradient_of_the_potential(element):
    x = torch.tensor([0.13, -0.4, -0.07], dtype=torch.float64, requires_grad=True)
    v = torch.zeros(3, dtype=torch.float64)
    (gradient,) = torch.autograd.grad(element.potential(x), x)
    torch.testing.assert_close(element.force(x, v), gradient, rtol=1e-12, atol=1e-12)
    # The potential itself against a central difference of the force along one DOF.
    h = 1e-6
    e = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    with torch.no_grad():
        difference = (element.potential(x + h * e) - element.potential(x - h * e)) / (2 * h)
    assert difference.item() == pytest.approx(element.force(x, v)[2].item(), rel=1e-7)


def test_dissipative_elements_have_closed_form_laws_and_dissipate():
    friction = _relative(DryFriction, 2.0, 1e-3)
    damper = _relative(NonlinearDamper, 5.0, 2.0)
    assert not friction.conservative and not damper.conservative
    torch.testing.assert_close(friction.law(D, D), 2.0 * torch.tanh(D / 1e-3))
    assert friction.law(D, torch.tensor(0.5, dtype=torch.float64)).item() == pytest.approx(2.0, rel=1e-12)
    torch.testing.assert_close(damper.law(D, D), 5.0 * D.abs() * D, rtol=1e-14, atol=1e-14)
    x = torch.randn(8, 3, dtype=torch.float64)
    v = torch.randn(8, 3, dtype=torch.float64)
    for element in (friction, damper):
        assert torch.all((element.force(x, v) * v).sum(-1) >= 0)  # power absorbed
        assert torch.all(element.potential(x) == 0)


def test_jacobians_match_finite_differences_and_enter_the_tangent_operator():
    x = torch.tensor([0.02, 0.0, 0.11], dtype=torch.float64)
    v = torch.tensor([0.001, 0.0, -0.0004], dtype=torch.float64)
    elements = [
        _relative(PolynomialSpring, [2, 3], [3.0, -20.0]),
        _relative(ClearanceSpring, 0.05, 800.0, 0.01),
        _relative(DryFriction, 2.0, 1e-3),
        _relative(NonlinearDamper, 5.0, 2.0),
    ]
    h = 1e-7
    for element in elements:
        stiffness, damping = element.jacobian(x, v)
        for j in range(3):
            e = torch.zeros(3, dtype=torch.float64)
            e[j] = h
            fd_x = (element.force(x + e, v) - element.force(x - e, v)) / (2 * h)
            fd_v = (element.force(x, v + e) - element.force(x, v - e)) / (2 * h)
            torch.testing.assert_close(stiffness[:, j], fd_x, rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(damping[:, j], fd_v, rtol=1e-6, atol=1e-6)
    model = StructuralModel(torch.eye(3), 2 * torch.eye(3), [elements[2]])
    tangent = model.tangent_operator(torch.zeros(6, dtype=torch.float64))
    # d(F tanh(d'/vs))/dd' = F / vs = 2000 at rest, on the (2, 0) pair.
    assert tangent[5, 5].item() == pytest.approx(-2000.0) and tangent[5, 3].item() == pytest.approx(2000.0)


def _write(tmp_path, body: str):
    path = tmp_path / "m.toml"
    header = """
    [model]
    mass = [[1.0, 0.0], [0.0, 1.0]]
    stiffness = [[2.0, -1.0], [-1.0, 2.0]]
    dofs = ["1:3", "2:3"]
    """
    path.write_text(textwrap.dedent(header) + textwrap.dedent(body))
    return path


def test_model_file_builds_each_new_type(tmp_path):
    path = _write(
        tmp_path,
        """
        [[nonlinearity]]
        type = "polynomial_spring"
        dofs = ["1:3", "2:3"]
        powers = [2, 3]
        coefficients = [1.0, -3.0]
        [[nonlinearity]]
        type = "clearance_spring"
        dofs = ["2:3"]
        gap = 0.01
        stiffness = -1.5
        regularisation = 1e-4
        [[nonlinearity]]
        type = "dry_friction"
        dofs = ["1:3"]
        force = 0.2
        velocity_scale = 1e-3
        [[nonlinearity]]
        type = "nonlinear_damper"
        dofs = ["1:3", "2:3"]
        c = 0.05
        """,
    )
    model = load_model(path)
    kinds = [type(e) for e in model.elements]
    assert kinds == [PolynomialSpring, ClearanceSpring, DryFriction, NonlinearDamper]
    assert model.elements[3].exponent == 2.0 and model.elements[1].regularisation == 1e-4
    assert model.elements[0].dofs == (0, 1)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('type = "polynomial_spring"\ndofs = ["1:3"]\npowers = [3]\n', "coefficients"),
        ('type = "clearance_spring"\ndofs = ["1:3"]\nstiffness = 1.0\n', "'gap'"),
        ('type = "dry_friction"\ndofs = ["1:3"]\nforce = 1.0\nvelocity_scale = -1.0\n', "velocity_scale"),
        ('type = "nonlinear_damper"\ndofs = ["1:3"]\nc = 1.0\nexponent = 0.5\n', "exponent"),
        ('type = "dry_friction"\ndofs = ["1:3"]\nforce = 1.0\nvelocity_scale = 1.0\nmu = 2\n', "mu"),
    ],
)
def test_model_file_errors_name_the_key(tmp_path, body, message):
    path = _write(tmp_path, "[[nonlinearity]]\n" + body)
    with pytest.raises(ModelFileError, match=message) as info:
        load_model(path)
    assert "nonlinearity[0]" in str(info.value)

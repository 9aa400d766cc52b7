"""The Duffing oscillator ``m x'' + k x + k3 x^3 = 0`` in closed form (Jacobi elliptic functions,
mpmath), the reference of the NNM derivative tests: nothing of torchnnm is used but the model
builder."""
from __future__ import annotations

from collections.abc import Callable

import mpmath
import pytest
import torch

from torchnnm.elements import ELEMENT_TYPES
from torchnnm.model import StructuralModel

F64 = torch.float64


def duffing(k: float, k3: float, m: float = 1.0) -> StructuralModel:
    return StructuralModel(m * torch.eye(1, dtype=F64), k * torch.eye(1, dtype=F64),
                           [ELEMENT_TYPES["cubic_spring"](1, [0], k3)])


def _orbit(k3: mpmath.mpf, k: mpmath.mpf, m: mpmath.mpf, big_x: mpmath.mpf) -> tuple[mpmath.mpf, mpmath.mpf]:
    """``x = X cn(w t | p)``: ``w^2 = (k + k3 X^2) / m``, ``p = k3 X^2 / (2 (k + k3 X^2))``, and the
    period ``4 K(p) / w`` [s]; returns ``(w, p)``."""
    return mpmath.sqrt((k + k3 * big_x**2) / m), k3 * big_x**2 / (2 * (k + k3 * big_x**2))


def frequency_at_energy(k3: float, k: float, m: float, energy: float) -> mpmath.mpf:
    """Frequency [Hz] of the orbit of energy ``E = k X^2 / 2 + k3 X^4 / 4``."""
    k3, k, m, energy = (mpmath.mpf(v) for v in (k3, k, m, energy))
    big_x = mpmath.sqrt((-k + mpmath.sqrt(k * k + 4 * k3 * energy)) / k3)
    w, p = _orbit(k3, k, m, big_x)
    return w / (4 * mpmath.ellipk(p))


def first_harmonic(k3: mpmath.mpf, k: mpmath.mpf, m: mpmath.mpf, big_x: mpmath.mpf) -> mpmath.mpf:
    """First-harmonic amplitude [m] of ``x = X cn(w t | p)`` from the Fourier series of ``cn``
    (Abramowitz & Stegun 16.23.2): ``a1 = X 2 pi / K(p) sqrt(q / p) / (1 + q)``, ``q`` the nome of
    ``p``; ``p < 0`` (softening) gives ``q < 0``, and ``q / p > 0``."""
    _, p = _orbit(k3, k, m, big_x)
    q = mpmath.qfrom(m=p)
    return big_x * 2 * mpmath.pi / mpmath.ellipk(p) * mpmath.sqrt(q / p) / (1 + q)


def first_harmonic_by_quadrature(k3: mpmath.mpf, k: mpmath.mpf, m: mpmath.mpf, big_x: mpmath.mpf) -> mpmath.mpf:
    """The same amplitude as ``(8 / T) int_0^{T/4} x cos(2 pi t / T) dt``: the check of the series."""
    w, p = _orbit(k3, k, m, big_x)
    period = 4 * mpmath.ellipk(p) / w
    return 8 / period * mpmath.quad(
        lambda t: big_x * mpmath.re(mpmath.ellipfun("cn", w * t, m=p)) * mpmath.cos(2 * mpmath.pi * t / period),
        [0, period / 4])


def frequency_at_amplitude(k3: float, k: float, m: float, a1: float) -> mpmath.mpf:
    """Frequency [Hz] of the orbit whose first-harmonic amplitude is ``a1`` [m] (root-finding on ``X``)."""
    k3, k, m, a1 = (mpmath.mpf(v) for v in (k3, k, m, a1))
    big_x = mpmath.findroot(lambda x: first_harmonic(k3, k, m, x) - a1, a1)
    w, p = _orbit(k3, k, m, big_x)
    return w / (4 * mpmath.ellipk(p))


def parameter_derivatives(exact: Callable[..., mpmath.mpf], k3: float, k: float, m: float, at: float
                          ) -> list[mpmath.mpf]:
    """``d f / d k3``, ``d f / d k``, ``d f / d m`` of ``exact(k3, k, m, at)`` by mpmath."""
    return [mpmath.diff(lambda q: exact(q, k, m, at), k3), mpmath.diff(lambda q: exact(k3, q, m, at), k),
            mpmath.diff(lambda q: exact(k3, k, q, at), m)]


def assert_matches_closed_form(freq_hz: torch.Tensor, model: StructuralModel, exact: Callable[..., mpmath.mpf],
                               k3: float, k: float, m: float, at: float, *, rel_freq: float, rel_derivative: float,
                               digits: int = 25) -> None:
    """``freq_hz`` (0-d, with a graph to ``model``'s ``k3``, ``stiffness``, ``mass``) and its three
    derivatives against ``exact`` and :func:`parameter_derivatives` at ``digits`` digits."""
    params = dict(model.named_parameters())
    got = torch.autograd.grad(freq_hz, [params["nonlinearity.0.k3"], params["stiffness"], params["mass"]])
    mpmath.mp.dps = digits
    assert float(freq_hz.detach()) == pytest.approx(float(exact(k3, k, m, at)), rel=rel_freq)
    for value, reference in zip(got, parameter_derivatives(exact, k3, k, m, at)):
        assert float(value) == pytest.approx(float(reference), rel=rel_derivative)

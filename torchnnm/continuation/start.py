"""Starting guess of an NNM branch: a linear normal mode at low energy."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import torch

from ..elements import ConnectionElement
from ..model import DTYPE, StructuralModel

#: Default start: the nonlinear forces are this fraction of the linear ones on the mode shape.
NONLINEARITY_RATIO = 1e-4


@dataclass(frozen=True)
class StartGuess:
    """Initial guess on mode ``mode`` (1-based): ``z0 = [a phi; 0]``, ``period = 2 pi / omega``.

    phase_dof : the DOF with the largest modal amplitude, used by the velocity phase condition
    """

    mode: int
    z0: torch.Tensor
    period: float
    energy: float
    phase_dof: int


def linear_mode_start(
    model: StructuralModel, mode: int, *, energy: float | None = None
) -> StartGuess:
    """Start on linear mode ``mode`` (1-based, ascending frequency).

    With ``energy=None`` the amplitude is chosen so that the nonlinear forces are
    ``NONLINEARITY_RATIO`` of the linear ones on the mode shape, which does not depend on units;
    a model without nonlinear elements starts at energy 1 J.
    """
    modes = model.linear_modes()
    n = model.n_dofs
    eigenvalues = scipy.linalg.eigvalsh(model.stiffness.detach().numpy(), model.mass.detach().numpy())  # omega^2 [1/s^2]
    lowest = float(eigenvalues[0])
    if lowest < -1e-8 * float(np.abs(eigenvalues).max()):
        raise ValueError(f"model '{model.name}': the stiffness matrix is not positive semi-definite (lowest "
                         f"eigenvalue of M^-1 K: {lowest:.3g} 1/s^2): the linear structure is unstable, it has "
                         "no vibration modes; check the sign and the entries of 'stiffness'")
    if not 1 <= mode <= n:
        raise ValueError(f"mode must be between 1 and {n} (1-based, ascending frequency), got {mode}")
    omega = float(modes.omega[mode - 1])
    if omega <= 1e-8 * float(modes.omega.max()):
        raise ValueError(f"mode {mode} is a rigid-body mode (frequency {omega / 2 / math.pi:.3g} Hz)")
    shape = torch.as_tensor(modes.shapes[:, mode - 1], dtype=DTYPE)
    phase_dof = int(np.argmax(np.abs(modes.shapes[:, mode - 1])))
    if energy is None:
        _check_touched(model, shape, mode, omega)
        amplitude = _amplitude_for_ratio(model, shape, NONLINEARITY_RATIO)
        energy = 0.5 * (amplitude * omega) ** 2
    else:
        if not energy > 0:
            raise ValueError(f"start energy must be positive, got {energy}")
        amplitude = math.sqrt(2.0 * energy) / omega
    if shape[phase_dof] < 0:
        shape = -shape
    z0 = torch.cat([amplitude * shape, torch.zeros(n, dtype=DTYPE)])
    return StartGuess(mode, z0, 2.0 * math.pi / omega, float(energy), phase_dof)


UNTOUCHED = 1e-8
"""A connection deformation below this fraction of the mode shape's largest entry is round-off: the
mode does not deform the element (a symmetric mode across a spring on the symmetry plane)."""


def _check_touched(model: StructuralModel, shape: torch.Tensor, mode: int, omega: float) -> None:
    """Refuse a default start on a mode that deforms none of the connection elements: the energy
    where the nonlinear force reaches a share of the linear one would be set by round-off
    (5.5e44 J was seen), and the NNM is the linear mode at every energy."""
    connections = [e for e in model.elements if isinstance(e, ConnectionElement)]
    if not connections or len(connections) != len(model.elements):
        return
    largest = max(abs(float(e.localisation @ shape)) for e in connections)
    if largest < UNTOUCHED * float(shape.abs().max()):
        raise ValueError(f"mode {mode} ({omega / 2 / math.pi:.6g} Hz) does not deform any nonlinear element "
                         f"(largest deformation {largest:.2g} of the shape's {float(shape.abs().max()):.2g}): its "
                         "NNM is the linear mode at every energy, so there is nothing to continue; pick another "
                         "mode, or give --energy-start to continue it anyway")


def _amplitude_for_ratio(model: StructuralModel, shape: torch.Tensor, ratio: float) -> float:
    """Modal amplitude where ``|f_nl(a phi) - a f_nl'(0) phi| = ratio * |K a phi|`` (bisection in log a).

    The elements' stiffness at rest ``f_nl'(0) phi`` is taken out: a smoothed law (a clearance's
    regularised ramp) can hold a small linear part there, which is no nonlinearity and would put
    the ratio above ``ratio`` at every amplitude (a start at round-off amplitudes).
    """
    zero = torch.zeros_like(shape)
    linear = (model.stiffness @ shape).norm()
    with torch.enable_grad():
        t = torch.zeros((), dtype=shape.dtype, requires_grad=True)
        force = model.nonlinear_force(t * shape.detach(), zero)
        rest_rows = [torch.autograd.grad(f, t, retain_graph=True, allow_unused=True)[0] if f.requires_grad else None
                     for f in force]
    at_rest = torch.stack([torch.zeros((), dtype=shape.dtype) if r is None else r.detach() for r in rest_rows])

    def force_ratio(amplitude: float) -> float:
        with torch.no_grad():
            nonlinear = (model.nonlinear_force(amplitude * shape, zero) - amplitude * at_rest).norm()
        return float(nonlinear / (amplitude * linear))

    if not len(model.elements) or force_ratio(1.0) == 0.0:
        return math.sqrt(2.0) / float(torch.sqrt(shape @ model.stiffness @ shape))
    # The crossing is looked for from the top: at tiny amplitudes a law evaluated as a difference of
    # two large terms (a regularised ramp) is round-off, and its ratio climbs again going down.
    decades = list(range(-30, 31))
    below = [force_ratio(10.0**k) < ratio for k in decades]
    crossings = [k for k, now, above in zip(decades, below, below[1:]) if now and not above]
    low, high = (float(crossings[-1]), crossings[-1] + 1.0) if crossings else (-30.0, 30.0)
    for _ in range(200):
        middle = 0.5 * (low + high)
        if force_ratio(10.0**middle) < ratio:
            low = middle
        else:
            high = middle
        if high - low < 1e-12:
            break
    return 10.0 ** (0.5 * (low + high))

"""Independent hidden-effect test bed for ``torchnnm diagnose``: a benchmark generator.

It shares no code with torchnnm (it never imports it). Each case is a folder laid out like
``/work/shared/data/hidden_effect_practice``: ``nominal.toml`` (the analyst's linear model),
``campaign.toml`` (the runs), binary UFF58 files and ``truth.json`` (never to be shown to the tool).

The "true" structure is the nominal one plus one hidden effect at one connection (or one mode), in
element laws of other forms than the tool's library:

==========================  =====================================================================
type                        truth law (``d = x_i - x_j`` at the connection, ``v = d'``)
==========================  =====================================================================
cubic_stiffness             ``k3 d^3 + k5 d^5`` (hardening or softening; ``k5 = 0`` on some seeds)
clearance                   smooth power-law contact ``kc s(|d| - g)^1.5 sign(d)``,
                            ``s(x) = (x + sqrt(x^2 + eps^2)) / 2``
friction                    Bouc-Wen / Jenkins element: slider force ``Fs zeta``, elastic slip
                            ``zeta' = v/z_y (1 - zeta^2 (1 + sign(v zeta))/2)``, ``z_y = Fs/kt``;
                            the nominal model holds the stuck stiffness ``kt`` in ``K``
nonlinear_damping           ``c |v|^e sign(v)``, ``e = 1.5`` (``e = 2`` on some seeds)
quadratic_stiffness         ``k2 d^2 + k3 d^3`` with a small cubic part
linear_stiffness_error      the nominal stiffness of one connection is off by 8-20 %
linear_damping_error        the truth has extra modal damping ``dzeta`` on one in-band mode
none                        nothing
==========================  =====================================================================

Time histories: ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-8; Radau where DOP853 stops on a
stiff stretch) of the full nonlinear equations ``M x'' + C x' + K x + b f(d, v, z) = e F(t)`` under
a linear swept sine with cosine ramps, plus a tail of zero force; accelerations are evaluated from
the equations of motion at the sample times.
Stepped-sine FRFs: a multi-harmonic balance (5 harmonics, alternating frequency/time, the linear
structure condensed onto the connection's deflection), natural continuation stepping up in
frequency, first-harmonic accelerance ``-w^2 X_1 / F``.

CLI::

    python benchmarks/hidden_effects.py --out DIR [--structures chain,grid,twin_tank] [--types a,b] [--seeds 5] [--jobs 2]
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyuff
import scipy.linalg
import scipy.optimize
import scipy.signal
from scipy.integrate import solve_ivp

GENERATOR_VERSION = "1.0"
TYPES = ("cubic_stiffness", "clearance", "friction", "nonlinear_damping", "quadratic_stiffness",
         "linear_stiffness_error", "linear_damping_error", "none")
RTOL = 1e-8
NOISE_RELATIVE = 0.01
N_HARMONICS = 5
AFT_SAMPLES = 128


# ---------------------------------------------------------------------------------------------
# Structures
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Structure:
    """A lumped-mass structure: diagonal masses [kg], springs ``(i, j, k)`` [N/m] (``j = -1``: to ground).

    ``band`` [Hz] is the sweep band (it covers only some of the modes); ``levels`` [N] the five
    swept-sine force amplitudes; ``sweep_seconds`` [s] the sweep's duration; ``labels`` the DOF
    labels ``"node:direction"``.
    """

    name: str
    labels: tuple[str, ...]
    masses: tuple[float, ...]
    springs: tuple[tuple[int, int, float], ...]
    band: tuple[float, float]
    levels: tuple[float, ...] = (0.5, 1.0, 2.5, 5.0, 10.0)
    sweep_seconds: float = 20.0

    @property
    def n_dofs(self) -> int:
        return len(self.labels)

    def stiffness(self, spring_values: np.ndarray | None = None) -> np.ndarray:
        """Assembled ``K`` [N/m], with ``spring_values`` replacing the springs' own stiffnesses."""
        values = np.array([s[2] for s in self.springs]) if spring_values is None else spring_values
        stiffness = np.zeros((self.n_dofs, self.n_dofs))
        for (i, j, _), k in zip(self.springs, values):
            b = connection_vector(self.n_dofs, i, j)
            stiffness += k * np.outer(b, b)
        return stiffness

    def connection_labels(self, spring: int) -> list[str]:
        i, j, _ = self.springs[spring]
        return [self.labels[i]] if j < 0 else [self.labels[i], self.labels[j]]


def connection_vector(n: int, i: int, j: int) -> np.ndarray:
    """``b`` with ``d = b . x = x_i - x_j`` (``x_i`` alone for a spring to ground, ``j = -1``)."""
    b = np.zeros(n)
    b[i] = 1.0
    if j >= 0:
        b[j] = -1.0
    return b


def _chain() -> Structure:
    # 10 masses in a chain, grounded at the root and near the middle, with two 2-mass side branches.
    main = [2.0, 1.5, 1.5, 1.2, 1.0, 1.0, 1.2, 0.8, 0.8, 0.6]
    links = [6e4, 5e4, 4e4, 4e4, 3e4, 3e4, 2.5e4, 2e4, 1.5e4]
    springs = [(i, i + 1, k) for i, k in enumerate(links)]
    springs += [(0, -1, 8e4), (5, -1, 1e4), (3, 10, 8e3), (10, 11, 6e3), (7, 12, 5e3), (12, 13, 1.2e4)]
    labels = [f"{101 + i}:1" for i in range(10)] + ["201:1", "202:1", "301:1", "302:1"]
    return Structure("chain-14", tuple(labels), tuple(main + [0.7, 0.5, 0.4, 0.3]), tuple(springs), (12.0, 38.0))


def _grid() -> Structure:
    # 4 x 4 masses (plate-like), out-of-plane DOFs, springs to the four neighbours, corners grounded.
    masses = [1.39, 1.09, 0.97, 1.27, 0.53, 1.21, 0.87, 0.59, 1.16, 1.43, 0.71, 1.13, 0.8, 1.24, 1.22, 0.72]
    values = [17100, 20900, 35000, 29600, 17400, 25800, 27000, 19000, 33400, 17800, 24800, 27900, 25800, 29700,
              33400, 38900, 22100, 31200, 32400, 22300, 15000, 39300, 22500, 22800]
    springs, position = [], iter(values)
    for r in range(4):
        for c in range(4):
            if c < 3:
                springs.append((4 * r + c, 4 * r + c + 1, float(next(position))))
            if r < 3:
                springs.append((4 * r + c, 4 * (r + 1) + c, float(next(position))))
    springs += [(0, -1, 3e4), (3, -1, 2e4), (12, -1, 2.5e4), (15, -1, 3.5e4)]
    labels = [f"{10 * (r + 1) + c + 1}:3" for r in range(4) for c in range(4)]
    return Structure("grid-16", tuple(labels), tuple(masses), tuple(springs), (20.0, 50.0))


def _twin_tank() -> Structure:
    # An airframe of the practice campaigns' kind, with values of its own: a grounded fuselage
    # node, two 4-node wings and a 2-node tip body under each wing, hung on a front and a rear
    # connection; the right body is heavier, so no two modes coincide. Swept 10-38 Hz in 30 s.
    masses = [4.5, 2.2, 1.6, 1.1, 0.7, 2.2, 1.6, 1.1, 0.7, 0.45, 0.5, 0.5, 0.55]
    springs = [(0, -1, 1500.0)]
    for root, body in ((1, 9), (5, 11)):
        springs += [(0, root, 38000.0), (root, root + 1, 28000.0), (root + 1, root + 2, 11000.0),
                    (root + 2, root + 3, 2500.0), (root + 2, body, 13000.0), (root + 3, body + 1, 5500.0),
                    (body, body + 1, 75000.0)]
    labels = ["1:3", "11:3", "12:3", "13:3", "14:3", "21:3", "22:3", "23:3", "24:3", "31:3", "32:3", "41:3", "42:3"]
    return Structure("twin-tank-13", tuple(labels), tuple(masses), tuple(springs), (10.0, 38.0), sweep_seconds=30.0)


STRUCTURES = {"chain": _chain(), "grid": _grid(), "twin_tank": _twin_tank()}


def rayleigh_coefficients(band: tuple[float, float], zeta: float = 0.012) -> tuple[float, float]:
    """``(alpha, beta)`` of ``C = alpha M + beta K`` with damping ratio ``zeta`` at both band edges."""
    w0, w1 = 2 * np.pi * band[0], 2 * np.pi * band[1]
    beta = 2 * zeta / (w0 + w1)
    return float(beta * w0 * w1), float(beta)


def modes(mass: np.ndarray, stiffness: np.ndarray, damping: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undamped modes: angular frequencies [rad/s], mass-normalised shapes (columns), damping ratios."""
    eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass)
    omega = np.sqrt(eigenvalues)
    zeta = np.einsum("im,ij,jm->m", shapes, damping, shapes) / (2 * omega)
    return omega, shapes, zeta


# ---------------------------------------------------------------------------------------------
# Element laws of the truth
# ---------------------------------------------------------------------------------------------

class Law:
    """A connection law ``f(d, v, z)`` [N]; ``n_states`` internal states with rates ``state_rate``."""

    n_states = 0
    name = "law"

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201 - numpy arrays or floats
        raise NotImplementedError

    def state_rate(self, d, v, z):  # noqa: ANN001, ANN201
        return np.zeros(0)

    def periodic_force(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Force on one steady-state period sampled at ``d``, ``v`` (AFT); stateless laws by default."""
        return self.force(d, v)

    def parameters(self) -> dict[str, float]:
        return {}


@dataclass
class CubicQuintic(Law):
    k3: float
    k5: float
    name = "cubic_quintic_spring"

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201
        return self.k3 * d**3 + self.k5 * d**5

    def parameters(self) -> dict[str, float]:
        return {"k3": self.k3, "k5": self.k5}


@dataclass
class PowerContact(Law):
    kc: float
    gap: float
    eps: float
    name = "power_law_contact"

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201
        x = np.abs(d) - self.gap
        penetration = 0.5 * (x + np.sqrt(x * x + self.eps * self.eps))
        return self.kc * penetration**1.5 * np.sign(d)

    def parameters(self) -> dict[str, float]:
        return {"kc": self.kc, "gap": self.gap, "exponent": 1.5, "smoothing": self.eps}


@dataclass
class PowerDamper(Law):
    c: float
    exponent: float
    name = "power_law_damper"

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201
        return self.c * np.abs(v) ** self.exponent * np.sign(v)

    def parameters(self) -> dict[str, float]:
        return {"c": self.c, "exponent": self.exponent}


@dataclass
class QuadraticCubic(Law):
    """``k2 d^2 + k3 d^3 (+ k4 d^4)``: an asymmetric joint; the quartic term (variant ``"quartic"``)
    makes the law differ from any polynomial a tool may fit up to the cubic."""

    k2: float
    k3: float
    k4: float = 0.0

    @property
    def name(self) -> str:  # noqa: D401
        return "quadratic_cubic_quartic_spring" if self.k4 else "quadratic_cubic_spring"

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201
        return self.k2 * d * d + self.k3 * d**3 + self.k4 * d**4

    def parameters(self) -> dict[str, float]:
        return {"k2": self.k2, "k3": self.k3, **({"k4": self.k4} if self.k4 else {})}


@dataclass
class BoucWenJenkins(Law):
    """Jenkins element (spring ``kt`` in series with a Coulomb slider ``Fs``), Bouc-Wen regularised (n = 2).

    The state ``zeta = z / z_y`` in (-1, 1) is the normalised spring elongation, force ``Fs zeta``.
    Loading (``v zeta > 0``) follows ``dzeta/dd = (1 - zeta^2)/z_y``; unloading is elastic. The rate is
    continuous in ``v`` and ``zeta`` (no switching event needed). Dissipation ``Fs zeta^3 v / z_y >= 0``.
    """

    kt: float
    fs: float
    name = "bouc_wen_jenkins"
    n_states = 1

    @property
    def z_yield(self) -> float:
        return self.fs / self.kt

    def force(self, d, v, z=None):  # noqa: ANN001, ANN201
        return self.fs * z

    def state_rate(self, d, v, z):  # noqa: ANN001, ANN201
        loading = 1.0 if v * z > 0 else 0.0
        return v / self.z_yield * (1.0 - z * z * loading)

    def periodic_force(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.fs * jenkins_steady_loop(np.asarray(d) / self.z_yield)

    def parameters(self) -> dict[str, float]:
        return {"kt": self.kt, "Fs": self.fs, "z_yield": self.z_yield, "bouc_wen_n": 2.0}


def _jenkins_step(zeta: float, increment: float) -> float:
    """Exact update of the normalised Bouc-Wen (n = 2) state over a deflection increment [z_y]."""
    if zeta * increment >= 0.0:
        return math.tanh(math.atanh(zeta) + increment)
    if abs(increment) <= abs(zeta):
        return zeta + increment
    return math.tanh(zeta + increment)


def jenkins_steady_loop(d: np.ndarray) -> np.ndarray:
    """Normalised state on a closed loop for one period of normalised deflection samples ``d``.

    Starts at the maximum with the tip of the symmetric loop of the same half range, then runs two
    periods (the loop closes after the first full reversal) and returns the second.
    """
    start = int(np.argmax(d))
    rolled = np.roll(d, -start)
    half_range = 0.5 * (rolled.max() - rolled.min())
    if half_range < 1e-12:
        return np.zeros_like(d)
    tip = scipy.optimize.brentq(lambda zt: zt - math.tanh(2 * half_range - zt), 0.0, 1.0 - 1e-15)
    zeta, previous, out = tip, rolled[0], np.empty_like(rolled)
    for sweep in range(2):
        for m in range(rolled.size):
            zeta = _jenkins_step(zeta, rolled[m] - previous)
            previous = rolled[m]
            if sweep == 1:
                out[m] = zeta
    return np.roll(out, start)


def describing_function(law: Law, amplitude: float, omega: float, samples: int = 512) -> complex:
    """First-harmonic equivalent stiffness ``(f_1 / a)`` [N/m] of ``law`` under ``d = a cos(w t)``."""
    theta = 2 * np.pi * np.arange(samples) / samples
    d = amplitude * np.cos(theta)
    v = -amplitude * omega * np.sin(theta)
    f = law.periodic_force(d, v)
    coefficient = 2.0 / samples * np.sum(f * np.exp(-1j * theta))
    return complex(coefficient / amplitude)


# ---------------------------------------------------------------------------------------------
# The true system and its simulation
# ---------------------------------------------------------------------------------------------

@dataclass
class TrueSystem:
    """``M x'' + C x' + K x + b f(b.x, b.x', z) = e F(t)`` with ``law`` (or none)."""

    mass: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    excitation: int
    law: Law | None = None
    b: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    def receptance(self, omega: float) -> np.ndarray:
        """``(K - w^2 M + i w C)^-1`` (time factor ``exp(+i w t)``)."""
        return np.linalg.inv(self.stiffness - omega**2 * self.mass + 1j * omega * self.damping)


@dataclass(frozen=True)
class SweptSine:
    """Linear swept sine ``F w(t) sin(2 pi (f0 t + r t^2 / 2))`` on ``[0, T]``, cosine ramps, zero tail."""

    amplitude: float
    f0: float
    f1: float
    duration: float = 20.0
    tail: float = 2.0
    ramp_in: float = 0.5
    ramp_out: float = 0.3

    @property
    def length(self) -> float:
        return self.duration + self.tail

    def at(self, t: float) -> float:
        """The force [N] at one time ``t`` [s] (the integrator's fast path; same law as ``__call__``)."""
        if t <= 0.0 or t >= self.duration:
            return 0.0
        window = 1.0
        if t < self.ramp_in:
            window = 0.5 * (1 - math.cos(math.pi * t / self.ramp_in))
        elif t > self.duration - self.ramp_out:
            window = 0.5 * (1 + math.cos(math.pi * (t - self.duration + self.ramp_out) / self.ramp_out))
        rate = (self.f1 - self.f0) / self.duration
        return self.amplitude * window * math.sin(2 * math.pi * (self.f0 * t + 0.5 * rate * t * t))

    def __call__(self, t):  # noqa: ANN001, ANN204
        t = np.asarray(t, dtype=float)
        rate = (self.f1 - self.f0) / self.duration
        phase = 2 * np.pi * (self.f0 * t + 0.5 * rate * t * t)
        window = np.ones_like(t)
        rising = t < self.ramp_in
        window[rising] = 0.5 * (1 - np.cos(np.pi * t[rising] / self.ramp_in))
        falling = t > self.duration - self.ramp_out
        window[falling] = 0.5 * (1 + np.cos(np.pi * np.clip(t[falling] - self.duration + self.ramp_out, 0,
                                                            self.ramp_out) / self.ramp_out))
        window[t >= self.duration] = 0.0
        return self.amplitude * window * np.sin(phase)


@dataclass
class Simulation:
    """Sampled states and accelerations; energies [J] integrated alongside the motion."""

    time: np.ndarray
    displacement: np.ndarray   # (n, samples)
    velocity: np.ndarray
    acceleration: np.ndarray
    force: np.ndarray
    internal: np.ndarray       # (n_states, samples)
    nfev: int
    energy: dict[str, float]
    status: int
    message: str


class SimulationFailed(RuntimeError):
    """The true system's response could not be integrated over the record (seen: a response that
    escaped past a softening law's largest restoring force)."""


def simulate(system: TrueSystem, force, times: np.ndarray, *, scale_x: np.ndarray | None = None,  # noqa: ANN001
             scale_v: np.ndarray | None = None, initial: np.ndarray | None = None, rtol: float = RTOL) -> Simulation:
    """Integrate from rest (or ``initial`` = ``[x, v, z]``) and sample at ``times`` [s].

    ``scale_x``/``scale_v`` set the absolute tolerances ``rtol * scale`` per state (the peak of the
    linear response at that level); the energy input, viscous dissipation and work into the element
    are three more states, so the balance ``W_in = E_end - E_0 + W_damp + W_element`` is checked to rtol.
    """
    n = system.n
    law, b = system.law, system.b
    n_int = law.n_states if law is not None else 0
    inverse = np.linalg.inv(system.mass)
    mk, mc = inverse @ system.stiffness, inverse @ system.damping
    me = inverse[:, system.excitation]
    mb = inverse @ b if b is not None else None
    exc, c_matrix = system.excitation, system.damping

    # First-order form y' = A y + g F(t) - h f_element, with three energy integrals appended; one
    # matrix product gives A y, the connection's d and d', and C v (for the dissipated power).
    size = 2 * n + n_int + 3
    rows = np.zeros((3 * n + 2, 2 * n))
    rows[:n, n:] = np.eye(n)
    rows[n:2 * n, :n], rows[n:2 * n, n:] = -mk, -mc
    if b is not None:
        rows[2 * n, :n], rows[2 * n + 1, n:] = b, b
    rows[2 * n + 2:, n:] = c_matrix
    g = np.concatenate([np.zeros(n), me])
    h = np.concatenate([np.zeros(n), mb]) if b is not None else None
    scalar = force.at if hasattr(force, "at") else (lambda t: float(force(np.array([t]))[0]))
    i_in = 2 * n + n_int

    def rhs(t, y):  # noqa: ANN001, ANN202
        f_ext = scalar(t)
        w = rows @ y[:2 * n]
        rates = np.empty(size)
        power_element = 0.0
        if law is None:
            rates[:2 * n] = w[:2 * n] + f_ext * g
        else:
            d, dv = float(w[2 * n]), float(w[2 * n + 1])
            z = float(y[2 * n]) if n_int else None
            f_el = float(law.force(d, dv, z))
            rates[:2 * n] = w[:2 * n] + f_ext * g - f_el * h
            if n_int:
                rates[2 * n] = law.state_rate(d, dv, z)
            power_element = f_el * dv
        v = y[n:2 * n]
        rates[i_in] = f_ext * v[exc]
        rates[i_in + 1] = v @ w[2 * n + 2:]
        rates[i_in + 2] = power_element
        return rates

    y0 = np.zeros(2 * n + n_int + 3)
    if initial is not None:
        y0[: initial.size] = initial
    scale_x = np.full(n, 1e-3) if scale_x is None else scale_x
    scale_v = np.full(n, 1e-1) if scale_v is None else scale_v
    energy_scale = float(np.max(np.abs(force(times)))) * float(np.max(scale_v)) * (times[-1] - times[0]) + 1e-30
    atol = np.concatenate([scale_x, scale_v, np.ones(n_int), np.full(3, energy_scale)]) * rtol
    solution = solve_ivp(rhs, (times[0], times[-1]), y0, method="DOP853", t_eval=times, rtol=rtol, atol=atol)
    if not solution.success:  # a stiff stretch (a stuck joint, a hard contact): the implicit method
        solution = solve_ivp(rhs, (times[0], times[-1]), y0, method="Radau", t_eval=times, rtol=rtol, atol=atol)
    if not solution.success:
        raise SimulationFailed(f"solve_ivp (DOP853, then Radau) stopped at t = {solution.t[-1]:.4g} s of "
                               f"{times[-1]:.4g} s: {solution.message}")
    y = solution.y
    x, v = y[:n], y[n:2 * n]
    z = y[2 * n:2 * n + n_int]
    f_ext = force(times)
    acc = np.outer(me, f_ext) - mk @ x - mc @ v
    if law is not None:
        acc -= np.outer(mb, law.force(b @ x, b @ v, z[0] if n_int else None))
    mechanical = lambda k: 0.5 * v[:, k] @ system.mass @ v[:, k] + 0.5 * x[:, k] @ system.stiffness @ x[:, k]  # noqa: E731
    energy = {"W_in": float(y[2 * n + n_int, -1]), "W_damp": float(y[2 * n + n_int + 1, -1]),
              "W_element": float(y[2 * n + n_int + 2, -1]), "E_end": float(mechanical(-1)),
              "E_0": float(mechanical(0))}
    if law is not None and n_int:
        energy["U_element_end"] = float(0.5 * law.fs * law.z_yield * z[0, -1] ** 2)
    energy["residual_rel"] = float((energy["W_in"] - energy["E_end"] + energy["E_0"] - energy["W_damp"]
                                    - energy["W_element"]) / max(abs(energy["W_in"]), 1e-300))
    return Simulation(times, x, v, acc, f_ext, z, int(solution.nfev), energy, int(solution.status),
                      str(solution.message))


def linear_response_fft(system: TrueSystem, force_samples: np.ndarray, fs: float, pad: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Linear displacement and velocity (n, samples) to sampled force, by FFT with zero padding [s]."""
    n_samples = force_samples.size
    total = int(2 ** math.ceil(math.log2(n_samples + pad * fs)))
    spectrum = np.fft.rfft(force_samples, total)
    omega = 2 * np.pi * np.fft.rfftfreq(total, 1 / fs)
    dynamic = (system.stiffness[None] - omega[:, None, None] ** 2 * system.mass[None]
               + 1j * omega[:, None, None] * system.damping[None])
    column = np.linalg.solve(dynamic, np.broadcast_to(np.eye(system.n)[system.excitation], (omega.size, system.n))[..., None])[..., 0]
    x = np.fft.irfft(column.T * spectrum, total)[:, :n_samples]
    v = np.fft.irfft(column.T * spectrum * 1j * omega, total)[:, :n_samples]
    return x, v


# ---------------------------------------------------------------------------------------------
# Multi-harmonic balance (stepped sine)
# ---------------------------------------------------------------------------------------------

@dataclass
class HarmonicSolution:
    frequency_hz: np.ndarray
    first_harmonic: np.ndarray   # (n, lines) complex displacement X_1 [m]
    deflection: np.ndarray       # (lines, H + 1) complex connection harmonics d_k [m]
    converged: np.ndarray        # (lines,) bool
    residual: np.ndarray


def harmonic_balance(system: TrueSystem, amplitude: float, frequencies_hz: np.ndarray,
                     n_harmonics: int = N_HARMONICS, samples: int = AFT_SAMPLES) -> HarmonicSolution:
    """Periodic response to ``F cos(w t)`` at each line, stepping up in frequency (natural continuation).

    The linear structure is condensed onto the connection deflection: ``d_k = delta_k1 b'H(w) e F -
    b'H(kw) b f_k(d)``; the unknowns are the 2H + 1 real harmonic coefficients of ``d``, the force
    harmonics ``f_k`` come from the law on ``samples`` time points (alternating frequency/time).
    A line whose corrector fails is retried from the linear solution (the jump of a real stepped sine).
    """
    n, law, b = system.n, system.law, system.b
    e = np.eye(n)[system.excitation]
    lines = frequencies_hz.size
    first = np.zeros((n, lines), complex)
    deflection = np.zeros((lines, n_harmonics + 1), complex)
    converged = np.ones(lines, bool)
    residuals = np.zeros(lines)
    harmonics = np.arange(n_harmonics + 1)
    previous = None
    for line, f_hz in enumerate(frequencies_hz):
        omega = 2 * np.pi * f_hz
        receptances = [system.receptance(k * omega) for k in harmonics]
        g1 = b @ receptances[1] @ e * amplitude if b is not None else 0.0
        if law is None:
            first[:, line] = receptances[1] @ e * amplitude
            continue
        h = np.array([b @ r @ b for r in receptances])
        scale = abs(g1) + 1e-300

        def unpack(u):  # noqa: ANN001, ANN202
            coefficients = np.zeros(n_harmonics + 1, complex)
            coefficients[0] = u[0]
            coefficients[1:] = u[1::2] + 1j * u[2::2]
            return coefficients * scale

        def pack(coefficients):  # noqa: ANN001, ANN202
            c = coefficients / scale
            return np.concatenate([[c[0].real], np.column_stack([c[1:].real, c[1:].imag]).ravel()])

        def force_harmonics(coefficients):  # noqa: ANN001, ANN202
            spectrum = np.zeros(samples // 2 + 1, complex)
            spectrum[: n_harmonics + 1] = coefficients * samples / 2
            spectrum[0] = coefficients[0].real * samples
            d = np.fft.irfft(spectrum, samples)
            v = np.fft.irfft(spectrum * 1j * omega * np.arange(samples // 2 + 1), samples)
            f = np.fft.rfft(law.periodic_force(d, v))[: n_harmonics + 1] * 2 / samples
            f[0] = f[0].real / 2
            return f

        def residual(u):  # noqa: ANN001, ANN202
            coefficients = unpack(u)
            target = -h * force_harmonics(coefficients)
            target[1] += g1
            return pack(coefficients - target)

        linear_guess = np.zeros(n_harmonics + 1, complex)
        linear_guess[1] = g1
        guesses = [previous, linear_guess] if previous is not None else [linear_guess]
        best = None
        for guess in guesses:
            result = scipy.optimize.root(residual, pack(guess), method="hybr", options={"xtol": 1e-11})
            norm = float(np.max(np.abs(residual(result.x))))
            if best is None or norm < best[1]:
                best = (result.x, norm)
            if norm < 1e-8:
                break
        coefficients = unpack(best[0])
        residuals[line] = best[1]
        converged[line] = best[1] < 1e-8
        previous = coefficients
        deflection[line] = coefficients
        f1 = force_harmonics(coefficients)[1]
        first[:, line] = receptances[1] @ (e * amplitude - b * f1)
    return HarmonicSolution(frequencies_hz, first, deflection, converged, residuals)


def stepped_sine_grid(band: tuple[float, float], in_band: list[tuple[float, float]], lines: int = 90) -> np.ndarray:
    """Uniform lines over ``band`` [Hz] plus refinement at +-3 half-power bandwidths of each (f, zeta)."""
    grid = list(np.linspace(band[0], band[1], lines))
    for f, zeta in in_band:
        width = 2 * zeta * f
        grid += list(np.linspace(f - 3 * width, f + 3 * width, 25))
    grid = np.unique(np.round(np.clip(grid, band[0], band[1]), 6))
    return grid


# ---------------------------------------------------------------------------------------------
# Case specification (deterministic per structure, type and seed)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CaseSpec:
    """Everything that defines one campaign; :func:`draw_spec` fills it from ``(structure, type, seed)``.

    ``kind``: ``"swept"`` (5 sweeps), ``"stepped"`` (5 stepped-sine FRF runs) or ``"mixed"``.
    ``noise``: ``"white"`` or ``"filtered"`` (2nd-order Butterworth low-pass white noise, with a
    component common to every response channel). ``n_unmeasured``: DOFs without a sensor (never at
    the hidden connection or the excitation). ``variant``: for cubic ``hardening``/``softening`` plus
    ``_quintic`` or ``_pure``; damper exponent ``"e1.5"``/``"e2"``; quadratic ``"quartic"`` (set by hand:
    :func:`draw_spec` never draws it). ``levels``: swept-sine force
    levels [N] replacing the structure's five (uses alternate, estimation at both ends).
    """

    structure: str
    type: str
    seed: int
    kind: str = "swept"
    fs: float = 400.0
    sweep_seconds: float = 20.0
    tail_seconds: float = 2.0
    linear_errors: float = 0.0
    n_unmeasured: int = 0
    noise: str = "white"
    variant: str = ""
    levels: tuple[float, ...] | None = None

    def rng(self, stream: str) -> np.random.Generator:
        digest = hashlib.sha256(f"{self.structure}/{self.type}/{self.seed}/{stream}".encode()).digest()
        return np.random.default_rng(int.from_bytes(digest[:8], "little"))

    @property
    def folder_name(self) -> str:
        return f"{self.structure}-{self.type}-{self.seed}"


def draw_spec(structure: str, effect: str, seed: int) -> CaseSpec:
    """The deterministic case of ``seed``: the pattern over ``seed % 5`` covers every campaign variant."""
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {sorted(STRUCTURES)}, got {structure!r}")
    if effect not in TYPES:
        raise ValueError(f"type must be one of {TYPES}, got {effect!r}")
    pattern = seed % 5
    kind = {3: "stepped", 4: "mixed"}.get(pattern, "swept")
    variant = ""
    if effect == "cubic_stiffness":
        variant = ("hardening" if seed % 2 == 0 else "softening") + ("_quintic" if (seed // 2) % 2 == 0 else "_pure")
    elif effect == "nonlinear_damping":
        variant = "e2" if seed % 3 == 2 else "e1.5"
    return CaseSpec(structure, effect, seed, kind=kind, fs=400.0 if seed % 2 == 0 else 500.0,
                    sweep_seconds=STRUCTURES[structure].sweep_seconds,
                    linear_errors=0.02 if pattern in (1, 4) else 0.0, n_unmeasured=3 if pattern in (2, 3) else 0,
                    noise="filtered" if pattern in (1, 2) else "white", variant=variant)


# ---------------------------------------------------------------------------------------------
# Building the case: location, sizing, nominal model
# ---------------------------------------------------------------------------------------------

@dataclass
class Case:
    spec: CaseSpec
    structure: Structure
    nominal_stiffness: np.ndarray
    rayleigh: tuple[float, float]
    system: TrueSystem
    truth: dict[str, Any]
    measured: list[int]
    sweeps: list[SweptSine] = field(default_factory=list)
    stepped_levels: list[float] = field(default_factory=list)


def _strain_fractions(structure: Structure, values: np.ndarray, shapes: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``kappa[s, m] = k_s (b_s' phi_m)^2 / w_m^2``: share of mode m's strain energy in spring s."""
    out = np.zeros((len(structure.springs), omega.size))
    for s, (i, j, _) in enumerate(structure.springs):
        b = connection_vector(structure.n_dofs, i, j)
        out[s] = values[s] * (b @ shapes) ** 2 / omega**2
    return out


def build_case(spec: CaseSpec, *, hardening_cubic: bool = False) -> Case:
    """Draw the location, excitation and sensors, size the effect and assemble truth and nominal model.

    ``hardening_cubic`` : a quadratic joint's cubic part is hardening whatever sign was drawn (see
    :func:`generate`)."""
    structure = STRUCTURES[spec.structure]
    n = structure.n_dofs
    rng = spec.rng("case")
    mass = np.diag(structure.masses)
    values = np.array([s[2] for s in structure.springs])
    alpha, beta = rayleigh_coefficients(structure.band)
    omega, shapes, zeta = modes(mass, structure.stiffness(values), alpha * mass + beta * structure.stiffness(values))
    f_hz = omega / (2 * np.pi)
    band = structure.band
    in_band = [m for m in range(n) if band[0] + 1.0 < f_hz[m] < band[1] - 1.0]
    kappa = _strain_fractions(structure, values, shapes, omega)

    spring, target = None, int(rng.choice(in_band))
    if spec.type not in ("none", "linear_damping_error"):
        visible = [s for s in range(len(values)) if kappa[s, in_band].max() > 0.08]
        spring = int(rng.choice(visible))
        target = in_band[int(np.argmax(kappa[spring, in_band]))]
    shape = np.abs(shapes[:, target])
    exciters = [i for i in range(n) if shape[i] >= 0.5 * shape.max()]
    excitation = int(rng.choice(exciters))
    at_connection = set() if spring is None else {structure.springs[spring][0], structure.springs[spring][1]}
    free = [i for i in range(n) if i != excitation and i not in at_connection]
    unmeasured = sorted(int(i) for i in rng.choice(free, size=spec.n_unmeasured, replace=False)) if spec.n_unmeasured else []
    measured = [i for i in range(n) if i not in unmeasured]

    errors = np.ones(values.size)
    if spec.linear_errors:
        errors = 1.0 + spec.linear_errors * spec.rng("linear_errors").standard_normal(values.size)
    nominal_values = values * errors
    true_values = values.copy()
    stiffness_true = structure.stiffness(true_values)
    damping_true = alpha * mass + beta * stiffness_true
    truth: dict[str, Any] = {"type": spec.type, "dofs": [], "parameters": {}, "comparable": {}}
    law, b = None, None
    levels = spec.levels or structure.levels
    sweeps = [SweptSine(level, band[0], band[1], spec.sweep_seconds, spec.tail_seconds) for level in levels]

    # Amplitude of the connection (or modal) response at the top level, from the linear response.
    probe = TrueSystem(mass, stiffness_true, damping_true, excitation)
    times = np.arange(int(round(sweeps[-1].length * spec.fs))) / spec.fs
    if spring is not None:
        i, j, k_conn = structure.springs[spring]
        b = connection_vector(n, i, j)
        x_lin, v_lin = linear_response_fft(probe, sweeps[-1](times), spec.fs)
        rate = (band[1] - band[0]) / spec.sweep_seconds
        passing = (f_hz[target] - band[0]) / rate
        window = (times > passing - 1.0) & (times < passing + 2.0)
        a_top = float(np.max(np.abs(b @ x_lin[:, window])))
        delta_phi2 = float((b @ shapes[:, target]) ** 2)
        w_t = omega[target]
        truth["dofs"] = structure.connection_labels(spring)
        truth["connection"] = {"spring": spring, "k_structure": float(k_conn)}
        sizing: dict[str, Any] = {"target_mode": target + 1, "target_mode_hz": float(f_hz[target]),
                                  "target_kappa": float(kappa[spring, target]), "target_zeta": float(zeta[target]),
                                  "top_level_deflection_linear": a_top}

        def relative_shift(candidate: Law) -> complex:
            n_eq = describing_function(candidate, a_top, w_t)
            return complex(delta_phi2 * n_eq.real / (2 * w_t**2), delta_phi2 * n_eq.imag / (2 * w_t**2))

        if spec.type == "cubic_stiffness":
            hardening = spec.variant.startswith("hardening")
            quintic = spec.variant.endswith("quintic")
            shift = rng.uniform(0.01, 0.03) if hardening else -rng.uniform(0.01, 0.02)
            share = rng.uniform(0.3, 0.6) if quintic else 0.0
            if not hardening and quintic:
                share = -rng.uniform(0.2, 0.35)  # a softening cubic that re-stiffens at large deflection
            k_eq = shift * 2 * w_t**2 / delta_phi2
            while True:
                k3 = (k_eq / (1 + share)) / (0.75 * a_top**2)
                k5 = share * (k_eq / (1 + share)) / (0.625 * a_top**4)
                d = np.linspace(0, 1.5 * a_top, 200)
                if np.min(k_conn + 3 * k3 * d**2 + 5 * k5 * d**4) >= 0.35 * k_conn:
                    break
                k_eq *= 0.8
            law = CubicQuintic(float(k3), float(k5))
            truth["variant"] = spec.variant
            if not quintic:
                truth["comparable"] = {"k3": float(k3)}
        elif spec.type == "clearance":
            gap = rng.uniform(0.3, 0.55) * a_top
            shift = rng.uniform(0.015, 0.04)
            unit = PowerContact(1.0, gap, 0.02 * gap)
            law = PowerContact(float(shift / relative_shift(unit).real), float(gap), float(0.02 * gap))
        elif spec.type == "nonlinear_damping":
            exponent = 2.0 if spec.variant == "e2" else 1.5
            increase = rng.uniform(0.3, 1.0)
            unit = PowerDamper(1.0, exponent)
            law = PowerDamper(float(increase * zeta[target] / relative_shift(unit).imag), exponent)
            sizing["damping_increase_target"] = float(increase)
            if exponent == 2.0:
                truth["comparable"] = {"c": law.c}
        elif spec.type == "quadratic_stiffness":
            ratio = rng.uniform(0.15, 0.25) * rng.choice([-1.0, 1.0])
            k2 = ratio * k_conn / a_top
            k3 = 0.05 * k_conn / (0.75 * a_top**2) * rng.choice([-1.0, 1.0])
            if hardening_cubic:
                k3 = abs(k3)
                sizing["cubic_made_hardening"] = True
            # quartic variant: an even term of the same sign with 40 % of the quadratic's force at the top level
            k4 = 0.4 * k2 / a_top**2 if spec.variant == "quartic" else 0.0
            law = QuadraticCubic(float(k2), float(k3), float(k4))
            sizing["k2_top_force_over_linear"] = float(ratio)
        elif spec.type == "friction":
            slip_ratio = rng.uniform(2.0, 4.0)     # kt a_top / Fs: well into slip at the top level
            increase = rng.uniform(0.4, 1.0)
            unit = BoucWenJenkins(1.0, a_top / slip_ratio)
            kt = min(increase * zeta[target] / relative_shift(unit).imag, 0.6 * k_conn)
            law = BoucWenJenkins(float(kt), float(kt * a_top / slip_ratio))
            # The analyst's model holds the stuck joint: the truth's linear spring is k - kt.
            true_values[spring] = k_conn - kt
            sizing["slip_ratio_top"] = float(slip_ratio)
            sizing["damping_increase_target"] = float(increase)
        elif spec.type == "linear_stiffness_error":
            error = rng.uniform(0.08, 0.20) * rng.choice([-1.0, 1.0])
            nominal_values[spring] = k_conn * (1 + error)
            truth["parameters"] = {"k_true": float(k_conn), "k_nominal": float(nominal_values[spring]),
                                   "relative_error": float(error)}
            truth["comparable"] = {"k": float(k_conn - nominal_values[spring])}
        if law is not None:
            truth["law"] = law.name
            truth["parameters"] = law.parameters()
            predicted = relative_shift(law)
            if spec.type == "friction":  # the nominal model already holds the stuck stiffness kt
                predicted -= delta_phi2 * law.kt / (2 * w_t**2)
            sizing["predicted_frequency_shift_top"] = float(predicted.real)
            sizing["predicted_damping_ratio_increase_top"] = float(predicted.imag / zeta[target])
        truth["sizing"] = sizing
    stiffness_true = structure.stiffness(true_values)
    if spec.type == "linear_damping_error":
        increase = rng.uniform(0.3, 0.6)
        dzeta = float(increase * zeta[target])
        left = mass @ shapes[:, target]
        damping_true = damping_true + 2 * dzeta * omega[target] * np.outer(left, left)
        truth["mode"] = target + 1
        truth["parameters"] = {"dzeta": dzeta, "relative_increase": float(increase), "mode_hz": float(f_hz[target])}
        if not spec.linear_errors:
            truth["comparable"] = {"dzeta": dzeta}
    system = TrueSystem(mass, stiffness_true, damping_true, excitation, law, b)
    nominal_stiffness = structure.stiffness(nominal_values)
    # For friction the linear reference is the stuck joint (what the low levels see).
    linear_reference = structure.stiffness(values) if spec.type == "friction" else stiffness_true
    true_omega, _, true_zeta = modes(mass, linear_reference, damping_true)
    nominal_omega, _, _ = modes(mass, nominal_stiffness, alpha * mass + beta * nominal_stiffness)
    truth.update({
        "linear_errors": spec.linear_errors,
        "unmeasured_dofs": [structure.labels[i] for i in unmeasured],
        "excitation_dof": structure.labels[excitation],
        "true_linear_frequencies_hz": (true_omega / (2 * np.pi)).tolist(),
        "true_linear_damping_ratios": true_zeta.tolist(),
        "nominal_frequencies_hz": (nominal_omega / (2 * np.pi)).tolist(),
        "in_band_modes": [m + 1 for m in in_band],
    })
    stepped_levels = []
    if spec.kind != "swept":
        in_band_lines = [(f_hz[m], zeta[m]) for m in in_band]
        grid = np.linspace(band[0], band[1], 2000)
        column = np.array([probe.receptance(2 * np.pi * f)[:, excitation] for f in grid])
        probe_vector = b if b is not None else shapes[:, target]
        steady = float(np.max(np.abs(column @ probe_vector))) * levels[-1]
        x_lin, _ = linear_response_fft(probe, sweeps[-1](times), spec.fs)
        swept = float(np.max(np.abs(probe_vector @ x_lin)))
        ratio = swept / steady
        stepped_levels = [float(f"{level * ratio:.3g}") for level in levels]
        truth["stepped_sine_grid_modes"] = in_band_lines
    return Case(spec, structure, nominal_stiffness, (alpha, beta), system, truth, measured, sweeps, stepped_levels)


# ---------------------------------------------------------------------------------------------
# Noise and files
# ---------------------------------------------------------------------------------------------

def add_noise(rows: np.ndarray, rng: np.random.Generator, kind: str, fs: float, band: tuple[float, float],
              force_row: int | None) -> tuple[np.ndarray, dict[str, Any]]:
    """Noise of std 1 % of each row's RMS; ``filtered``: low-pass Butterworth noise, 40 % shared by responses."""
    rms = np.sqrt(np.mean(rows**2, axis=1))
    white = rng.standard_normal(rows.shape)
    info: dict[str, Any] = {"kind": kind, "std_relative_to_channel_rms": NOISE_RELATIVE, "channels": "all incl. force"}
    if kind == "filtered":
        cutoff = float(rng.uniform(0.8, 1.5) * band[1])
        sos = scipy.signal.butter(2, cutoff, fs=fs, output="sos")
        common = rng.standard_normal(rows.shape[1])
        mixed = np.sqrt(0.6) * white + np.sqrt(0.4) * common[None]
        if force_row is not None:
            mixed[force_row] = white[force_row]
        white = scipy.signal.sosfilt(sos, mixed, axis=1)
        white /= np.std(white, axis=1, keepdims=True)
        info.update({"filter": "butterworth order 2 low-pass", "cutoff_hz": cutoff, "common_share_of_variance": 0.4})
    noisy = rows + NOISE_RELATIVE * rms[:, None] * white
    info["std"] = (NOISE_RELATIVE * rms).tolist()
    return noisy, info


def _node_dir(label: str) -> tuple[int, int]:
    node, direction = label.split(":")
    return int(node), int(direction)


def write_time_uff(path: Path, fs: float, labels: list[str], quantities: list[str], rows: np.ndarray,
                   reference: str, title: str) -> None:
    """One function-type-1 dataset per channel, binary 58b; force ordinate type 13, acceleration 12."""
    ref_node, ref_dir = _node_dir(reference)
    sets = []
    x = np.arange(rows.shape[1]) / fs
    for label, quantity, row in zip(labels, quantities, rows):
        node, direction = _node_dir(label)
        sets.append(pyuff.prepare_58(
            binary=1, id1=f"{title} {quantity} {label}", func_type=1, rsp_node=node, rsp_dir=direction,
            ref_node=ref_node, ref_dir=ref_dir, data=np.asarray(row, float), x=x, abscissa_spacing=1,
            abscissa_spec_data_type=17, abscissa_axis_units_lab="s",
            ordinate_spec_data_type=13 if quantity == "force" else 12, orddenom_spec_data_type=0,
            ordinate_axis_units_lab="N" if quantity == "force" else "m/s^2"))
    if path.exists():
        path.unlink()
    pyuff.UFF(str(path)).write_sets(sets, mode="add")


def write_frf_uff(path: Path, frequency: np.ndarray, labels: list[str], values: np.ndarray, reference: str,
                  title: str) -> None:
    """Accelerance FRFs ``response / force`` as function type 4, abscissa [Hz] stored line by line."""
    ref_node, ref_dir = _node_dir(reference)
    sets = []
    for label, row in zip(labels, values):
        node, direction = _node_dir(label)
        sets.append(pyuff.prepare_58(
            binary=1, id1=f"{title} accelerance {label}/{reference}", func_type=4, rsp_node=node,
            rsp_dir=direction, ref_node=ref_node, ref_dir=ref_dir, data=np.asarray(row, complex), x=frequency,
            abscissa_spacing=0, abscissa_spec_data_type=18, abscissa_axis_units_lab="Hz",
            ordinate_spec_data_type=12, orddenom_spec_data_type=13, ordinate_axis_units_lab="m/s^2/N"))
    if path.exists():
        path.unlink()
    pyuff.UFF(str(path)).write_sets(sets, mode="add")


def _toml_matrix(matrix: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in matrix) + "]"


def write_nominal(path: Path, case: Case) -> None:
    s = case.structure
    lines = ["[model]", f'name = "{s.name}"', f"mass = {_toml_matrix(np.diag(s.masses))}",
             f"stiffness = {_toml_matrix(case.nominal_stiffness)}",
             "dofs = [" + ", ".join(f'"{label}"' for label in s.labels) + "]",
             "[damping]", f"rayleigh = [{case.rayleigh[0]!r}, {case.rayleigh[1]!r}]"]
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# Generating a campaign
# ---------------------------------------------------------------------------------------------

CAMPAIGN_FILES = ("nominal.toml", "campaign.toml", "truth.json")


def _runs_of(spec: CaseSpec) -> list[tuple[str, int, str]]:
    """``(kind, level index, use)`` of every run: estimation on odd levels (1, 3, 5), validation on even."""
    count = len(spec.levels) if spec.levels else 5
    uses = ["estimation" if k % 2 == 0 else "validation" for k in range(count)]
    if spec.kind in ("swept", "stepped"):
        return [(spec.kind, k, uses[k]) for k in range(count)]
    if count != 5:
        raise ValueError(f"a mixed campaign needs 5 levels, got {spec.levels}")
    return [("swept", 0, "estimation"), ("swept", 2, "validation"), ("swept", 4, "estimation"),
            ("stepped", 1, "estimation"), ("stepped", 3, "validation")]


def is_complete(folder: Path) -> bool:
    """A campaign folder is complete when truth.json (written last) lists files that all exist."""
    truth = folder / "truth.json"
    if not truth.is_file():
        return False
    try:
        files = [run["file"] for run in json.loads(truth.read_text())["runs"]]
    except (ValueError, KeyError):
        return False
    return all((folder / name).is_file() for name in list(CAMPAIGN_FILES) + files)


def generate(spec: CaseSpec, out: Path, *, overwrite: bool = False) -> Path:
    """Write the campaign of ``spec`` into ``out / spec.folder_name`` (skipped when already complete).

    A quadratic joint whose drawn cubic part is softening can let the top level escape over the
    restoring force's barrier, where another mode moves the connection more than the target mode
    it was sized on; that case is drawn again with the cubic part hardening, so only campaigns that
    cannot be integrated change. Raises :class:`SimulationFailed` when a campaign still cannot be.
    """
    folder = Path(out) / spec.folder_name
    if is_complete(folder) and not overwrite:
        return folder
    began = time.process_time()
    case = build_case(spec)
    try:
        return _write_campaign(spec, case, folder, began)
    except SimulationFailed:
        if spec.type != "quadratic_stiffness" or case.truth["parameters"]["k3"] > 0:
            raise
    return _write_campaign(spec, build_case(spec, hardening_cubic=True), folder, began)


def _write_campaign(spec: CaseSpec, case: Case, folder: Path, began: float) -> Path:
    """Simulate every run of ``case`` and write the campaign into ``folder`` (staged, then renamed);
    ``began`` is the process time the generation started at."""
    structure, system = case.structure, case.system
    staging = folder.with_name(folder.name + ".partial")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    rng = spec.rng("noise")
    labels = [structure.labels[i] for i in case.measured]
    reference = structure.labels[system.excitation]
    name = "hidden-" + hashlib.sha256(spec.folder_name.encode()).hexdigest()[:10]
    manifest = ["[campaign]", f'name = "{name}"']
    runs_truth = []
    times = np.arange(int(round(case.sweeps[0].length * spec.fs))) / spec.fs
    energy_check = None
    for kind, level, use in _runs_of(spec):
        record: dict[str, Any] = {"level_index": level + 1, "use": use}
        if kind == "swept":
            sweep = case.sweeps[level]
            probe = TrueSystem(system.mass, system.stiffness, system.damping, system.excitation)
            x_lin, v_lin = linear_response_fft(probe, sweep(times), spec.fs)
            sim = simulate(system, sweep, times, scale_x=np.abs(x_lin).max(axis=1), scale_v=np.abs(v_lin).max(axis=1))
            if not np.all(np.isfinite(sim.acceleration)):  # a solver that stops raises in simulate
                raise SimulationFailed(f"{spec.folder_name}: non-finite accelerations at level {level + 1}")
            rows = np.vstack([sim.force[None], sim.acceleration[case.measured]])
            noisy, noise = add_noise(rows, rng, spec.noise, spec.fs, structure.band, force_row=0)
            file = f"sweep_L{level + 1}.uff"
            write_time_uff(staging / file, spec.fs, [reference] + labels, ["force"] + ["acceleration"] * len(labels),
                           noisy, reference, f"{name} sweep L{level + 1}")
            manifest += ["", "[[run]]", f'file = "{file}"', 'kind = "swept_sine"', f'level = "{sweep.amplitude} N"',
                         f'use = "{use}"']
            record.update({"file": file, "kind": "swept_sine", "level_N": sweep.amplitude, "nfev": sim.nfev,
                           "energy": sim.energy, "noise": {k: v for k, v in noise.items() if k != "std"}})
            if system.b is not None:
                d = system.b @ sim.displacement
                record["max_connection_deflection"] = float(np.max(np.abs(d)))
                record["max_connection_velocity"] = float(np.max(np.abs(system.b @ sim.velocity)))
            energy_check = sim.energy
        else:
            amplitude = case.stepped_levels[level]
            grid = stepped_sine_grid(structure.band, case.truth["stepped_sine_grid_modes"])
            solution = harmonic_balance(system, amplitude, grid)
            omega = 2 * np.pi * grid
            accelerance = -(omega**2) * solution.first_harmonic[case.measured] / amplitude
            complex_noise = rng.standard_normal(accelerance.shape) + 1j * rng.standard_normal(accelerance.shape)
            accelerance = accelerance * (1 + NOISE_RELATIVE * complex_noise / np.sqrt(2))
            file = f"stepped_L{level + 1}.uff"
            write_frf_uff(staging / file, grid, labels, accelerance, reference, f"{name} stepped L{level + 1}")
            manifest += ["", "[[run]]", f'file = "{file}"', 'kind = "stepped_sine"', f'level = "{amplitude} N"',
                         f"force_amplitude = {amplitude!r}", f'use = "{use}"']
            record.update({"file": file, "kind": "stepped_sine", "force_amplitude_N": amplitude, "lines": int(grid.size),
                           "harmonics": N_HARMONICS, "unconverged_lines": int((~solution.converged).sum()),
                           "max_residual": float(solution.residual.max()),
                           "noise": "complex Gaussian, 1 % of each FRF value"})
            if system.b is not None:
                record["max_connection_first_harmonic"] = float(np.abs(solution.deflection[:, 1]).max())
        runs_truth.append(record)
    (staging / "campaign.toml").write_text("\n".join(manifest) + "\n")
    write_nominal(staging / "nominal.toml", case)
    truth = {"PRIVATE": "never give this file to the tool under test", "generator": "benchmarks/hidden_effects.py",
             "generator_version": GENERATOR_VERSION, "structure": spec.structure, "seed": spec.seed,
             "campaign_name": name, "spec": dataclasses.asdict(spec), **case.truth,
             "rayleigh": list(case.rayleigh), "band_hz": list(structure.band), "runs": runs_truth,
             "last_sweep_energy_balance": energy_check, "cpu_seconds": time.process_time() - began}
    (staging / "truth.json").write_text(json.dumps(truth, indent=1, default=float))
    shutil.rmtree(folder, ignore_errors=True)
    staging.rename(folder)
    return folder


def specs(structures: list[str], types: list[str], seeds: int) -> list[CaseSpec]:
    return [draw_spec(s, t, seed) for s in structures for t in types for seed in range(seeds)]


def _generate_one(arguments: tuple[CaseSpec, Path]) -> tuple[str, float, str | None]:
    """Generate one campaign: its folder name, seconds, and why it could not be made (or ``None``)."""
    spec, out = arguments
    began = time.perf_counter()
    try:
        generate(spec, out)
    except SimulationFailed as err:
        return spec.folder_name, time.perf_counter() - began, str(err)
    return spec.folder_name, time.perf_counter() - began, None


def generate_campaigns(todo: list[CaseSpec], out: Path, jobs: int = 1) -> dict[str, str]:
    """Generate (or reuse) the campaigns ``todo`` in ``out`` with ``jobs`` worker processes, printing
    each as it finishes; returns those that could not be made, by folder name, with the reason."""
    arguments = [(spec, out) for spec in todo]
    failed: dict[str, str] = {}

    def report(outcomes: Iterable[tuple[str, float, str | None]]) -> None:
        for name, seconds, reason in outcomes:
            print(f"{name}: {seconds:.1f} s" + ("" if reason is None else f", not generated: {reason}"), flush=True)
            if reason is not None:
                failed[name] = reason

    if jobs > 1:
        with multiprocessing.get_context("spawn").Pool(jobs) as pool:
            report(pool.imap_unordered(_generate_one, arguments))
    else:
        report(map(_generate_one, arguments))
    return failed


def generate_all(out: Path, structures: list[str], types: list[str], seeds: int, jobs: int = 1) -> list[Path]:
    """Generate (or reuse) every campaign; ``jobs`` worker processes. The folders of those made."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = specs(structures, types, seeds)
    failed = generate_campaigns(todo, out, jobs)
    return [out / spec.folder_name for spec in todo if spec.folder_name not in failed]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--structures", default="chain,grid")
    parser.add_argument("--types", default=",".join(TYPES))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    began = time.perf_counter()
    folders = generate_all(args.out, args.structures.split(","), args.types.split(","), args.seeds, args.jobs)
    print(f"{len(folders)} campaigns in {args.out} ({time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()

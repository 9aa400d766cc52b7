"""Forced response of a linear structure with localised connection nonlinearities, in the frequency domain.

The structure is ``M x'' + C x' + K x + B g(B' x, B' x') = f(t)``: a linear part and ``k`` connection
elements (:class:`~torchnnm.elements.ConnectionElement`) whose forces act through the localisation
matrix ``B`` (n, k). From rest, the response is the linear response to ``f - B g``, a causal
convolution. So the unknown is the connection-force history ``u(t) = g(d(t), d'(t))`` (T, k), with

    d = d_lin - D * u,     d' = v_lin - V * u,

where ``d_lin``, ``v_lin`` are the connection deformations of the linear structure under ``f`` and
``D``, ``V`` the convolutions with its connection-to-connection receptance and mobility. Newton's
method solves ``u - g(d, d') = 0`` for the whole record at once; each Jacobian product is two FFTs,
solved by GMRES preconditioned with the convolution of the time-averaged linearisation (exact in
the frequency domain). The linear transfer functions are evaluated on a zero-padded grid in modal
coordinates, as in :mod:`torchnnm.diagnose.feedback` (a linear convolution, the tail covering the
decay of the modes), so the response is that of the continuous system to the band-limited
interpolation of the sampled signals. This exploits the structure the brief asks for: a modal
linear operator and a low-rank nonlinearity, at the cost of ``O(T log T)`` per Newton product,
instead of a time-stepping loop of ``T x substeps`` steps.

Linear hypotheses (:class:`~torchnnm.diagnose.candidates.LinearSpring`,
:class:`~torchnnm.diagnose.candidates.ModalDampingChange`) are folded into ``K`` and ``C``.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.linalg
import scipy.sparse.linalg
import torch

from ..elements import AbstractElement, ConnectionElement
from ..model import StructuralModel
from .candidates import LinearSpring, ModalDampingChange
from .feedback import DECAY, MAX_PADDING
from .measurements import MeasuredRun, band_limit

_DERIVATIVE = {"displacement": 0, "velocity": 1, "acceleration": 2}
NEWTON_TOLERANCE = 1e-9  # relative norm of u - g(d, d')
STALL_WINDOW, STALL_FACTOR = 3, 0.5  # give up when 3 iterations do not halve the residual
HISTORY_OVERSAMPLING = 8
"""A hysteretic law runs on the motion interpolated to 8x the samples: at 7 samples per period (a
30 Hz mode at 200 Hz) the sampled peaks miss the true ones by up to 10 %; at 8x, by 0.15 %."""
MAX_NEWTON = 15  # beyond this the caller is better served by time stepping (stick-slip at high slopes)
INNER_MAX = 0.1
"""Loosest relative tolerance of a Newton step's GMRES solve. The forcing term follows Eisenstat and
Walker's second choice, ``0.9 (|r_k| / |r_k-1|)^2``, and is never tighter than the step that reaches
``NEWTON_TOLERANCE`` needs: far from the solution an exact step is wasted work."""


class NotConverged(RuntimeError):
    """Newton's method on the connection-force history did not converge (message says where)."""


def supported(model: StructuralModel, elements: Sequence[AbstractElement]) -> bool:
    """Whether every element (the model's and ``elements``) is a connection element or a linear change."""
    return all(isinstance(e, (ConnectionElement, ModalDampingChange)) for e in list(model.elements) + list(elements))


def _linear_part(model: StructuralModel, elements: Sequence[AbstractElement]) -> tuple[np.ndarray, np.ndarray]:
    """``K`` and ``C`` (n, n) with the linear changes among ``elements`` folded in."""
    stiffness = model.stiffness.detach().numpy().copy()
    damping = model.damping.numpy().copy()
    for element in elements:
        if isinstance(element, LinearSpring):
            b = element.localisation.numpy()
            stiffness += float(element.k) * np.outer(b, b)
        elif isinstance(element, ModalDampingChange):
            coefficient = np.array([2.0 * float(r) * float(w) for r, w in zip(element.ratios, element.omega)])
            left = element.left.numpy()
            damping += (left * coefficient) @ left.T
    return stiffness, damping


@dataclass(frozen=True)
class _Transfer:
    """Transfer functions of one linear part on one record layout (``n_fft`` padded lines)."""

    n_fft: int
    omega: np.ndarray  # (F,) [rad/s]
    inverse_dynamic: np.ndarray  # (F, m, m): modal receptance Dyn(w)^-1, the static compliance at w = 0
    shapes: np.ndarray  # (n, m) mass-normalised
    omega_modes: np.ndarray  # (m,) [rad/s]
    modal_damping: np.ndarray  # (m, m) Phi' C Phi [1/s]


def _transfer(mass: np.ndarray, stiffness: np.ndarray, damping: np.ndarray, n_samples: int, sample_rate: float,
              band: tuple[float, float]) -> _Transfer:
    """The transfer functions, padded to cover the decay of the modes in and near ``band`` [Hz] (the
    excited band: the modes the force drives)."""
    eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass)
    omega_modes = np.sqrt(np.clip(eigenvalues, 0.0, None))
    modal_damping = shapes.T @ damping @ shapes
    freq = omega_modes / (2.0 * np.pi)
    near = (freq >= 0.95 * band[0]) & (freq <= 1.05 * band[1]) & (omega_modes > 0)
    rates = np.diag(modal_damping)[near] / 2.0 if near.any() else np.zeros(0)
    tail = DECAY / rates.min() if rates.size and rates.min() > 0 else np.inf
    n_fft = int(n_samples + min(np.ceil(tail * sample_rate), MAX_PADDING * n_samples))
    n_fft = scipy.fft.next_fast_len(n_fft, real=True)
    omega = 2.0 * np.pi * np.fft.rfftfreq(n_fft, 1.0 / sample_rate)
    m = len(omega_modes)
    dynamic = (np.diag(omega_modes**2)[None] - (omega**2)[:, None, None] * np.eye(m)[None]
               + 1j * omega[:, None, None] * modal_damping[None])
    dynamic[0] = np.eye(m)
    inverse_dynamic = np.linalg.inv(dynamic)
    # The static line is the static compliance: an even law (k2 d^2) has a mean force, and the offset
    # it makes changes the force. Rigid-body modes get none (a mean force would drift them away).
    flexible = omega_modes > 0
    inverse_dynamic[0] = np.diag(np.where(flexible, 1.0 / np.where(flexible, omega_modes, 1.0) ** 2, 0.0))
    return _Transfer(n_fft, omega, inverse_dynamic, shapes, omega_modes, modal_damping)


class LocalisedSimulator:
    """Band-limited channel responses of measured runs, simulated from rest with the recorded force.

    model : linear part ``M, C, K`` and its own connection elements
    runs : the runs to simulate (their ``excitation`` drives the model; ``channels`` are read out)
    band : analysis band [Hz] the channels are limited to, like the measurement
    padding_band : the excited band [Hz] whose modes' decay sets the padding (default ``band``)
    """

    def __init__(self, model: StructuralModel, runs: Sequence[MeasuredRun], band: tuple[float, float],
                 initial_states: Sequence[np.ndarray] | None = None, *,
                 padding_band: tuple[float, float] | None = None) -> None:
        self.model, self.runs, self.band = model, list(runs), band
        self.padding_band = band if padding_band is None else padding_band
        self.initial_states = None if initial_states is None else [np.asarray(z) for z in initial_states]
        self._cache: dict[tuple, _Transfer] = {}
        self._prepared: dict[tuple, _PreparedRun] = {}
        # The last converged motion (T, 2) [m, m/s] of each connection, per run: the Newton start of
        # every later solve with a law there (a fit's next evaluation, another candidate, another band).
        self._motions: dict[tuple[int, tuple], np.ndarray] = {}

    def _get_transfer(self, stiffness: np.ndarray, damping: np.ndarray, run: MeasuredRun) -> tuple[tuple, _Transfer]:
        key = (stiffness.tobytes(), damping.tobytes(), run.n_samples, run.sample_rate)
        if key not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
                self._prepared.clear()
            self._cache[key] = _transfer(self.model.mass.detach().numpy(), stiffness, damping, run.n_samples,
                                         run.sample_rate, self.padding_band)
        return key, self._cache[key]

    def _get_prepared(self, key: tuple, index: int, transfer: _Transfer, localisation: np.ndarray | None
                      ) -> _PreparedRun:
        """The linear part's response of run ``index`` (cached: a fit changes only the laws' parameters)."""
        full_key = (key, index, None if localisation is None else localisation.tobytes())
        if full_key not in self._prepared:
            if len(self._prepared) > 4 * max(1, len(self.runs)):
                self._prepared.clear()
            z0 = None if self.initial_states is None else self.initial_states[index]
            self._prepared[full_key] = _prepare_run(transfer, self.runs[index], self.model, localisation, z0)
        return self._prepared[full_key]

    def simulate(self, elements: Sequence[AbstractElement] = ()) -> list[np.ndarray]:
        """Band-limited responses ``(n_channels, T)`` per run, with ``elements`` added to the model.

        Raises :class:`NotConverged` when Newton's method fails (the caller may fall back to time
        stepping) and ``TypeError`` for an element that is neither a connection element nor a
        linear change.
        """
        if not supported(self.model, elements):
            raise TypeError("the localised simulator takes connection elements and linear changes only")
        stiffness, damping = _linear_part(self.model, elements)
        nonlinear = [e for e in list(self.model.elements) + list(elements)
                     if isinstance(e, ConnectionElement) and not isinstance(e, LinearSpring)]
        localisation = np.stack([e.localisation.numpy() for e in nonlinear], axis=1) if nonlinear else None
        out = []
        for index, run in enumerate(self.runs):
            key, transfer = self._get_transfer(stiffness, damping, run)
            prepared = self._get_prepared(key, index, transfer, localisation)
            start = self._start(index, nonlinear, run.n_samples)
            signal, motion = _simulate_prepared(prepared, nonlinear, transfer.n_fft, run, self.band, start)
            if motion is not None:
                k = len(nonlinear)
                for j, element in enumerate(nonlinear):
                    self._motions[(index, tuple(element.dofs))] = motion[:, [j, k + j]]
            out.append(signal)
        return out

    def _start(self, index: int, elements: Sequence[ConnectionElement], n_samples: int) -> np.ndarray | None:
        """Newton start (T, 2k) from the connections' last motions; ``None`` where one has none yet."""
        known = [self._motions.get((index, tuple(e.dofs))) for e in elements]
        if not known or any(m is None or m.shape[0] != n_samples for m in known):
            return None
        return np.concatenate([np.stack([m[:, 0] for m in known], axis=1),
                               np.stack([m[:, 1] for m in known], axis=1)], axis=1)

    def share_motions(self, other: LocalisedSimulator) -> None:
        """Start from (and update) ``other``'s connection motions, where both simulate the same runs
        (the same records on another analysis band: the motion does not depend on the band)."""
        if [(r.name, r.n_samples) for r in self.runs] == [(r.name, r.n_samples) for r in other.runs]:
            self._motions = other._motions


def _readout(transfer: _Transfer, model: StructuralModel, run: MeasuredRun) -> np.ndarray:
    """(F, C, m): channel response per unit modal force."""
    rows = np.stack([transfer.shapes[model.dof_index(c.label)] for c in run.channels])  # (C, m)
    factor = np.stack([(1j * transfer.omega) ** _DERIVATIVE[c.quantity] for c in run.channels], axis=1)  # (F, C)
    return (rows[None] @ transfer.inverse_dynamic) * factor[..., None]


@dataclass(frozen=True)
class _Linearisation:
    """The connection laws' forces along one motion and their linearisation about it.

    force : (T, k) [N]; slope_d, slope_v : (T, k) pointwise ``du/dd``, ``du/dd'`` of the memoryless
    laws (zero in the columns of hysteretic ones); tangents : column -> ``w -> du`` along the history
    of a hysteretic law (:meth:`~torchnnm.elements.JenkinsFriction.history_tangent`); mean_slopes :
    (k, 2k) time-averaged ``[du/dd, du/dd']`` for the preconditioner.
    """

    force: np.ndarray
    slope_d: np.ndarray
    slope_v: np.ndarray
    tangents: dict[int, Callable[[np.ndarray], np.ndarray]]
    mean_slopes: np.ndarray

    def apply(self, w_d: np.ndarray, w_v: np.ndarray) -> np.ndarray:
        """Force perturbation (T, k) for motion perturbations ``w_d``, ``w_v`` (T, k)."""
        out = self.slope_d * w_d + self.slope_v * w_v
        for column, tangent in self.tangents.items():
            out[:, column] = tangent(w_d[:, column])
        return out


def _law(elements: Sequence[ConnectionElement], d: np.ndarray, v: np.ndarray) -> _Linearisation:
    """Forces of the connection laws along the motion ``d``, ``d'`` (T, k) and their linearisation."""
    T, k = d.shape
    forces, slope_d, slope_v = np.zeros((T, k)), np.zeros((T, k)), np.zeros((T, k))
    tangents, mean_d = {}, np.zeros(k)
    memoryless = [i for i, e in enumerate(elements) if not e.has_memory]
    if memoryless:
        with torch.enable_grad():
            d_t = torch.as_tensor(d[:, memoryless]).clone().requires_grad_(True)
            v_t = torch.as_tensor(v[:, memoryless]).clone().requires_grad_(True)
            values = torch.stack([elements[i].law(d_t[:, j], v_t[:, j]) for j, i in enumerate(memoryless)], dim=1)
            gd, gv = torch.autograd.grad(values.sum(), (d_t, v_t), allow_unused=True)
        forces[:, memoryless] = values.detach().numpy()
        if gd is not None:
            slope_d[:, memoryless] = gd.numpy()
        if gv is not None:
            slope_v[:, memoryless] = gv.numpy()
        mean_d = slope_d.mean(axis=0)
    for i, element in enumerate(elements):
        if element.has_memory:
            forces[:, i], tangents[i], slipping = element.history_tangent(d[:, i], HISTORY_OVERSAMPLING)
            # Slipping samples carry the whole slope -k_t; stuck ones none.
            mean_d[i] = -float(element.stiffness) * float(slipping)
    mean_slopes = np.concatenate([np.diag(mean_d), np.diag(slope_v.mean(axis=0))], axis=1)
    return _Linearisation(forces, slope_d, slope_v, tangents, mean_slopes)


@dataclass(frozen=True)
class _PreparedRun:
    """What the linear part gives for one run and one set of connections, whatever their laws.

    linear_channels : (C, F) spectra of the channels' linear response from rest to the recorded force
    free_signal : (C, T) the channels' free response from the initial state, ``None`` from rest
    readout_b : (F, C, k) channel response per unit connection force; ``None`` without connections
    gd, gv : (F, k, k) connection receptance and mobility
    d_lin, v_lin : (T, k) connection deformation and rate of the linear structure (free response included)
    """

    linear_channels: np.ndarray
    free_signal: np.ndarray | None
    readout_b: np.ndarray | None = None
    gd: np.ndarray | None = None
    gv: np.ndarray | None = None
    d_lin: np.ndarray | None = None
    v_lin: np.ndarray | None = None


def _prepare_run(transfer: _Transfer, run: MeasuredRun, model: StructuralModel, b: np.ndarray | None,
                 z0: np.ndarray | None) -> _PreparedRun:
    """The linear part's response of ``run`` and, for the connections ``b`` (n, k), their transfer.

    z0 : (2n,) initial state ``[x0; v0]`` [m, m/s]; its free response (exact, modal) is added to the
    linear response from rest, which the convolutions give.
    """
    n_fft, T = transfer.n_fft, run.n_samples
    free = None if z0 is None else _free_response(transfer, model, z0, T, run.sample_rate)
    readout = _readout(transfer, model, run)  # (F, C, m)
    modal_force = np.fft.rfft(run.excitation @ transfer.shapes, n=n_fft, axis=0)  # (F, m)
    channels = (readout @ modal_force[..., None])[..., 0].T  # (C, F)
    free_signal = None
    if free is not None:
        rows = np.stack([transfer.shapes[model.dof_index(c.label)] for c in run.channels])  # (C, m)
        free_signal = np.stack([rows[i] @ free[_DERIVATIVE[c.quantity]].T for i, c in enumerate(run.channels)])
    if b is None:
        return _PreparedRun(channels, free_signal)
    modal_b = transfer.shapes.T @ b  # (m, k)
    receptance = transfer.inverse_dynamic @ modal_b  # (F, m, k)
    gd = modal_b.T[None] @ receptance  # (F, k, k) connection receptance
    gv = 1j * transfer.omega[:, None, None] * gd
    lin = (modal_b.T[None] @ (transfer.inverse_dynamic @ modal_force[..., None]))[..., 0]  # (F, k)
    d_lin = np.fft.irfft(lin, n=n_fft, axis=0)[:T]
    v_lin = np.fft.irfft(1j * transfer.omega[:, None] * lin, n=n_fft, axis=0)[:T]
    if free is not None:
        d_lin, v_lin = d_lin + free[0] @ modal_b, v_lin + free[1] @ modal_b
    return _PreparedRun(channels, free_signal, readout @ modal_b[None], gd, gv, d_lin, v_lin)


def _simulate_prepared(prepared: _PreparedRun, elements: Sequence[ConnectionElement], n_fft: int, run: MeasuredRun,
                       band: tuple[float, float], start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Band-limited channels (C, T) and the connection motion (T, 2k) (``None`` without elements)."""
    channels, motion = prepared.linear_channels, None
    if elements:
        u, motion = _solve_with_homotopy(elements, prepared.d_lin, prepared.v_lin, prepared.gd, prepared.gv, n_fft,
                                         run.name, start)
        u_spectrum = np.fft.rfft(u, n=n_fft, axis=0)  # (F, k)
        channels = channels - (prepared.readout_b @ u_spectrum[..., None])[..., 0].T
    signal = np.fft.irfft(channels, n=n_fft, axis=-1)[:, :run.n_samples]
    if prepared.free_signal is not None:
        signal = signal + prepared.free_signal
    return band_limit(signal, run.sample_rate, band), motion


def _free_response(transfer: _Transfer, model: StructuralModel, z0: np.ndarray, n_samples: int,
                   sample_rate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Modal displacement, velocity and acceleration (T, m) of the unforced linear part from ``z0`` (2n,)."""
    n, m = model.n_dofs, transfer.shapes.shape[1]
    left = transfer.shapes.T @ model.mass.detach().numpy()
    initial = np.concatenate([left @ z0[:n], left @ z0[n:]])
    system = np.block([[np.zeros((m, m)), np.eye(m)], [-np.diag(transfer.omega_modes**2), -transfer.modal_damping]])
    rates, vectors = np.linalg.eig(system)
    weights = np.linalg.solve(vectors, initial.astype(complex))
    t = np.arange(n_samples) / sample_rate
    state = (vectors @ (weights[:, None] * np.exp(rates[:, None] * t[None]))).real.T  # (T, 2m)
    q, q_dot = state[:, :m], state[:, m:]
    q_ddot = -q * transfer.omega_modes**2 - q_dot @ transfer.modal_damping.T
    return q, q_dot, q_ddot


def _convolve(kernel: np.ndarray, u: np.ndarray, n_fft: int) -> np.ndarray:
    """Causal convolution of (T, k) histories with a (F, k, k) transfer, truncated to T."""
    spectrum = np.fft.rfft(u, n=n_fft, axis=0)
    return np.fft.irfft((kernel @ spectrum[..., None])[..., 0], n=n_fft, axis=0)[: u.shape[0]]


HOMOTOPY_STEPS = (0.25, 0.5, 0.75, 1.0)


def _solve_with_homotopy(elements: Sequence[ConnectionElement], d_lin: np.ndarray, v_lin: np.ndarray, gd: np.ndarray,
                         gv: np.ndarray, n_fft: int, name: str, start: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_solve_forces`, and where Newton fails from ``start`` or the linear motion, the same with
    the element forces scaled by ``HOMOTOPY_STEPS`` in turn, each solution starting the next (a strong
    element moves the motion far from the linear one)."""
    try:
        return _solve_forces(elements, d_lin, v_lin, gd, gv, n_fft, name, start)
    except NotConverged:
        motion = None
        for factor in HOMOTOPY_STEPS:
            force, motion = _solve_forces(elements, d_lin, v_lin, factor * gd, factor * gv, n_fft, name, motion)
        return force, motion


def _solve_forces(elements: Sequence[ConnectionElement], d_lin: np.ndarray, v_lin: np.ndarray, gd: np.ndarray,
                  gv: np.ndarray, n_fft: int, name: str, start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Connection forces ``u`` (T, k) and motion ``[d, d']`` (T, 2k) of the module docstring's equation.

    Newton-GMRES on the connection motion ``y = [d, d']``: ``y - y_lin + [D; V] * g(y) = 0``. The motion,
    not the force, is the unknown because stiff laws (a regularised Coulomb slider, a contact beyond
    its gap) make the force a steep function of the motion: Newton then converges from the linear
    motion or from ``start`` (the motion of a previous, nearby solution), where on the force it stalled.
    """
    T, k = d_lin.shape
    kernel = np.concatenate([gd, gv], axis=1)  # (F, 2k, k)
    linear = np.concatenate([d_lin, v_lin], axis=1)
    y = linear.copy() if start is None or start.shape != linear.shape else start.copy()
    eye = np.eye(2 * k)[None]

    def residual_of(y: np.ndarray) -> tuple[np.ndarray, _Linearisation]:
        laws = _law(elements, y[:, :k], y[:, k:])
        return y - linear + _convolve(kernel, laws.force, n_fft), laws

    residual, laws = residual_of(y)
    scale = max(float(np.linalg.norm(linear)), 1e-300)
    target = NEWTON_TOLERANCE * scale
    history: list[float] = []
    for iteration in range(MAX_NEWTON):
        norm = float(np.linalg.norm(residual))
        history.append(norm)
        if len(history) > STALL_WINDOW and norm > STALL_FACTOR * history[-1 - STALL_WINDOW]:
            raise NotConverged(f"{name}: Newton stalls (residual {norm / scale:.2e} relative after {iteration} "
                               "iterations)")
        if not np.isfinite(norm):
            raise NotConverged(f"{name}: the connection motion is not finite at Newton iteration {iteration}")
        if norm <= target:
            return laws.force, y
        forcing = INNER_MAX if len(history) == 1 else min(INNER_MAX, 0.9 * (norm / history[-2]) ** 2)
        forcing = min(INNER_MAX, max(forcing, 0.5 * target / norm))
        inverse = np.linalg.inv(eye + kernel @ laws.mean_slopes[None])

        def jacobian(w: np.ndarray, laws: _Linearisation = laws) -> np.ndarray:
            w = w.reshape(T, 2 * k)
            return (w + _convolve(kernel, laws.apply(w[:, :k], w[:, k:]), n_fft)).reshape(-1)

        def precondition(r: np.ndarray, inverse: np.ndarray = inverse) -> np.ndarray:
            return _convolve(inverse, r.reshape(T, 2 * k), n_fft).reshape(-1)

        size = T * 2 * k
        operator = scipy.sparse.linalg.LinearOperator((size, size), matvec=jacobian, dtype=float)
        preconditioner = scipy.sparse.linalg.LinearOperator((size, size), matvec=precondition, dtype=float)
        step, _ = scipy.sparse.linalg.gmres(operator, -residual.reshape(-1), M=preconditioner, rtol=forcing,
                                            restart=40, maxiter=2)
        step = step.reshape(T, 2 * k)
        for _ in range(16):  # backtracking on the residual norm
            trial = y + step
            trial_residual, trial_laws = residual_of(trial)
            trial_norm = float(np.linalg.norm(trial_residual))
            if np.isfinite(trial_norm) and trial_norm < norm:
                break
            step *= 0.5
        else:
            raise NotConverged(f"{name}: no Newton step lowers the connection-motion residual "
                               f"({norm / scale:.2e} relative) at iteration {iteration}")
        y, residual, laws = trial, trial_residual, trial_laws
    raise NotConverged(f"{name}: Newton did not converge in {MAX_NEWTON} iterations "
                       f"(residual {float(np.linalg.norm(residual)) / scale:.2e} relative)")

"""First-harmonic (describing-function) response of a damped structure with connection elements to a
force-controlled stepped sine.

With the force ``F cos(w t)`` at DOF ``e`` and displacement first harmonics ``x(t) ~ Re(X e^{i w t})``
(the convention of :class:`~torchnnm.gvt.virtual_test.SteppedSineResult`), harmonic balance of
``M x'' + C x' + K x + sum_c u_c s_c(u_c' x, u_c' x') = F cos(w t) e`` reads

    D(w) X + sum_c u_c S_c(q_c) = F e,     D(w) = K - w^2 M + i w C,     q_c = u_c' X,

where ``S_c(q)`` is the first harmonic of the law ``s_c`` along ``d(t) = Re(q e^{i w t})``, computed
by the alternating frequency-time scheme (Cameron & Griffin 1989): sample one period, evaluate the
law, project on ``e^{-i w t}``. For an autonomous law ``S(q) = N(|q|, w) q`` with the describing
function ``N`` (Gelb & Vander Velde 1968). A *column* ``c`` is a connection element (``u`` its
localisation vector ``b``) or one mode of a :class:`~torchnnm.diagnose.candidates.ModalDampingChange`
(``u = M phi``, law ``2 dzeta w_j d'``). The linear part is solved exactly, so only the ``m``
column deformations are unknowns (the condensed balance, ``H = D^-1``):

    q = F u' H e - (u' H u) S(q)                                               (m complex)

solved by damped Newton on the ``2 m`` real and imaginary parts at each frequency line, continued
from line to line in sweep order (a stepped-sine test steps up, so ``"up"`` is the default): each
line starts from the previous line's solution; where that fails (past a fold, the branch has
ended) the line restarts from the tangent-linear solution, i.e. the response jumps.

Why tabulated describing functions: Newton and the sweep run over thousands of problems at once
(the screening batches every candidate and parameter value), and a law evaluated through torch per
iteration would dominate. Each column's ``N`` is therefore tabulated once, by the AFT with
:data:`TABLE_SAMPLES` samples per period, with its exact derivative (autograd of the law), on the
log-amplitude grid :data:`GRID` relative to the column's amplitude scale, and interpolated by cubic
Hermite polynomials (relative error ~ ``GRID_STEP^4 / 384 |d^4 N / d(ln a)^4| / |N|``, 1.1e-7 for a
cubic spring; tests measure it). A law that depends on ``d`` only needs one table row, one that depends on ``d'``
only one row rescaled per line (``N(a, w) = (w / w_ref) N(a w / w_ref, w_ref)``), any other law one
row per line. Outside the grid ``N`` is held at its end values: below, that is the
small-amplitude (tangent) value; amplitudes above ``1e3`` times the column's linear response do not
occur in a physical steady state, only in rejected Newton trials.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..elements import AbstractElement, ConnectionElement
from ..model import StructuralModel
from .candidates import ModalDampingChange

DTYPE = torch.float64
GRID_STEP = 0.04
GRID = np.arange(-14.0, 7.0 + GRID_STEP / 2, GRID_STEP)
"""``ln(a / scale)`` of the describing-function tables: ``1e-6`` to ``1e3`` times the column's scale."""
TABLE_SAMPLES = 128
"""AFT samples per period of the tables (harmonics up to 63 are exact, fewer alias for kinked laws)."""
NEWTON_TOLERANCE = 1e-11
"""Converged when ``||R|| <= tol (||F u' H e|| + ||q||)`` on a line."""
MAX_NEWTON = 15
MAX_HALVINGS = 8
SWEEPS = ("up", "down")
QUANTITY_ORDER = {"displacement": 0, "velocity": 1, "acceleration": 2}
"""Power of ``i w`` that turns a displacement first harmonic into the quantity."""

Law = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def readout(displacement: np.ndarray, frequency_hz: np.ndarray, quantity: str) -> np.ndarray:
    """Displacement first harmonics ``(..., k)`` [m] as ``quantity``: ``X``, ``i w X`` or ``-w^2 X``."""
    if quantity not in QUANTITY_ORDER:
        raise ValueError(f"quantity must be one of {list(QUANTITY_ORDER)}, got {quantity!r}")
    return displacement * (2j * math.pi * np.asarray(frequency_hz, dtype=float)) ** QUANTITY_ORDER[quantity]


def _law_samples(law: Law, d: np.ndarray, d_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Law values and its partial derivatives ``ds/dd``, ``ds/dd'`` at the samples (autograd)."""
    with torch.enable_grad():
        d_t = torch.as_tensor(d, dtype=DTYPE).requires_grad_(True)
        v_t = torch.as_tensor(d_dot, dtype=DTYPE).requires_grad_(True)
        s = torch.broadcast_to(law(d_t, v_t), d_t.shape)
        grads = (torch.autograd.grad(s.sum(), (d_t, v_t), allow_unused=True) if s.requires_grad
                 else (None, None))
    zero = np.zeros(d.shape)
    s_d, s_v = (zero if g is None else g.detach().numpy() for g in grads)
    return s.detach().numpy(), s_d, s_v


def _aft(
    law: Law, amplitude: np.ndarray, omega: np.ndarray, n_samples: int
) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """First harmonic ``T(a) = N a`` and ``dT/da`` of ``law`` along ``d = a cos(wt)``, ``d' = -a w sin(wt)``.

    Returns ``T``, ``dT/da`` (broadcast shape of ``amplitude`` and ``omega``, complex) and whether
    the law depends on ``d`` and on ``d'`` at these samples.
    """
    a, w = np.broadcast_arrays(np.asarray(amplitude, dtype=float), np.asarray(omega, dtype=float))
    phase = 2.0 * math.pi * np.arange(n_samples) / n_samples
    cos, sin = np.cos(phase), np.sin(phase)
    kernel = np.exp(-1j * phase) * (2.0 / n_samples)
    if getattr(law, "memory", False):
        return _aft_with_memory(law, a, w, cos, sin, kernel)
    s, s_d, s_v = _law_samples(law, a[..., None] * cos, -(a * w)[..., None] * sin)
    first = s @ kernel
    slope = (s_d * cos - s_v * w[..., None] * sin) @ kernel
    return first, slope, bool(np.any(s_d != 0.0)), bool(np.any(s_v != 0.0))


MEMORY_STEP = 1e-6
"""Relative amplitude step of the central difference that gives ``dT/da`` of a hysteretic law."""


def _aft_with_memory(law: Law, a: np.ndarray, w: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                     kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """:func:`_aft` for a rate-independent law with memory (a steady loop along the period's samples).

    Its force at a sample depends on the whole period, so ``dT/da`` is not a sum of pointwise
    slopes: it is the central difference of ``T`` in ``a``. Rate independence makes ``T`` a function
    of ``a`` alone (``uses_d`` only). An element that gives its first harmonic along a cosine in
    closed form (``cosine_first_harmonic``, e.g. the Jenkins joint) is asked for it instead.
    """
    closed_form = getattr(getattr(law, "__self__", None), "cosine_first_harmonic", None)
    if callable(closed_form):
        first, slope = closed_form(a)
        return first, slope, True, False
    def first(amplitude: np.ndarray) -> np.ndarray:
        d = amplitude[..., None] * cos
        s = law(torch.as_tensor(d, dtype=DTYPE), torch.as_tensor(-(amplitude * w)[..., None] * sin, dtype=DTYPE))
        return np.asarray(s, dtype=float) @ kernel

    step = MEMORY_STEP * np.where(a > 0, a, 1.0)
    slope = (first(a + step) - first(np.maximum(a - step, 0.0))) / (a + step - np.maximum(a - step, 0.0))
    return first(a), slope, True, False


def first_harmonic(
    law: Law, amplitude: np.ndarray | float, omega: np.ndarray | float, n_samples: int = 64
) -> np.ndarray:
    """First-harmonic coefficient ``T`` [N] of a scalar law along ``d = a cos(wt)``, ``d' = -a w sin(wt)``:
    the law's first harmonic is ``Re(T e^{i w t})``; AFT with ``n_samples`` per period.

    amplitude : ``a >= 0`` [m], any shape; omega : [rad/s], broadcast with it
    """
    return _checked_aft(law, amplitude, omega, n_samples)[0]


def _checked_aft(
    law: Law, amplitude: np.ndarray | float, omega: np.ndarray | float, n_samples: int
) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    if n_samples < 4:
        raise ValueError(f"n_samples must be >= 4, got {n_samples}")
    a = np.asarray(amplitude, dtype=float)
    if np.any(a < 0) or not np.all(np.isfinite(a)):
        raise ValueError("amplitude must be finite and >= 0 [m]")
    return _aft(law, a, np.asarray(omega, dtype=float), n_samples)


def describing_function(
    element: ConnectionElement, amplitude: np.ndarray | float, omega: np.ndarray | float, n_samples: int = 64
) -> np.ndarray:
    """Describing function ``N(a, w) = T / a`` [N/m] of a connection element's law, complex.

    The first harmonic of ``law(a cos(wt), -a w sin(wt))`` is ``Re(N a e^{i w t})``; ``N`` is computed
    by the AFT with ``n_samples`` per period (exact for laws whose harmonics stay below
    ``n_samples / 2``). Its real part is the equivalent stiffness, ``Im(N) / w`` the equivalent
    viscous damping [N s/m]. At ``a = 0`` it is the tangent ``dlaw/dd + i w dlaw/dd'``.

    amplitude : deformation amplitudes ``a >= 0`` [m], any shape; omega : [rad/s], broadcast with it
    """
    first, slope, _, _ = _checked_aft(element.harmonic_law, amplitude, omega, n_samples)
    a = np.broadcast_to(np.asarray(amplitude, dtype=float), first.shape)
    return np.where(a > 0, first / np.where(a > 0, a, 1.0), slope)


class DescribingTables:
    """Tabulated describing functions of several laws on a set of frequency lines.

    omega : (L,) the lines [rad/s]; :meth:`add` tabulates one law and returns its table id.
    """

    def __init__(self, omega: np.ndarray) -> None:
        self.omega = np.asarray(omega, dtype=float)
        if self.omega.ndim != 1 or not np.all(self.omega > 0):
            raise ValueError("omega must be a (L,) array of positive frequencies [rad/s]")
        self.reference = float(np.sqrt(self.omega.min() * self.omega.max()))
        self._rows: list[np.ndarray] = []
        self._slopes: list[np.ndarray] = []
        self._row_of: list[np.ndarray] = []
        self._offset: list[np.ndarray] = []
        self._factor: list[np.ndarray] = []
        self._stacked: tuple[np.ndarray, ...] | None = None

    def add(self, law: Law, scale: float) -> int:
        """Tabulate ``law`` for amplitudes around ``scale`` [m] (the column's typical amplitude)."""
        scale = float(scale) if np.isfinite(scale) and scale > 0 else 1.0
        amplitude = scale * np.exp(GRID)
        lines = self.omega.size
        first, slope, uses_d, uses_v = _aft(law, amplitude, np.asarray(self.reference), TABLE_SAMPLES)
        offset, factor = np.full(lines, -math.log(scale)), np.ones(lines)
        if uses_d and uses_v:
            first, slope, _, _ = _aft(law, amplitude[None, :], self.omega[:, None], TABLE_SAMPLES)
            rows = len(self._rows) + np.arange(lines)
        else:
            first, slope = first[None, :], slope[None, :]
            rows = np.full(lines, len(self._rows))
            if uses_v:
                ratio = self.omega / self.reference
                offset, factor = offset + np.log(ratio), ratio
        value = first / amplitude
        self._rows.extend(value)
        self._slopes.extend(slope - value)  # dN/d(ln a) = dT/da - N
        self._row_of.append(rows)
        self._offset.append(offset)
        self._factor.append(factor)
        self._stacked = None
        return len(self._row_of) - 1

    def evaluate(
        self, table: np.ndarray, line: int | np.ndarray, amplitude: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``N`` and ``dN/d(ln a)`` of tables ``table`` (int array) at lines ``line`` (broadcast with it)
        and deformation amplitudes ``amplitude`` [m]."""
        if self._stacked is None:
            rows, slopes = np.array(self._rows), np.array(self._slopes) * GRID_STEP
            v0, v1, m0, m1 = rows[:, :-1], rows[:, 1:], slopes[:, :-1], slopes[:, 1:]
            # Cubic Hermite segment s in [0, 1] as c0 + c1 s + c2 s^2 + c3 s^3.
            segments = np.stack([v0, m0, 3 * (v1 - v0) - 2 * m0 - m1, 2 * (v0 - v1) + m0 + m1], axis=-1)
            self._stacked = (segments, np.array(self._row_of), np.array(self._offset), np.array(self._factor))
        segments, row_of, offset, factor = self._stacked
        x = (np.log(np.maximum(amplitude, 1e-300)) + offset[table, line] - GRID[0]) / GRID_STEP
        x = np.clip(x, 0.0, GRID.size - 1.0)
        i = np.minimum(x.astype(int), GRID.size - 2)
        s = x - i
        c = segments[row_of[table, line], i]
        c0, c1, c2, c3 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
        scale = factor[table, line]
        value = c0 + s * (c1 + s * (c2 + s * c3))
        rate = c1 + s * (2 * c2 + 3 * s * c3)
        return value * scale, rate * (scale / GRID_STEP)


def modal_law(coefficient: float | torch.Tensor) -> Law:
    """The law ``coefficient * d'`` [N] of one mode of a modal damping change on its modal coordinate
    (``coefficient = 2 dzeta w_j``)."""
    return lambda d, d_dot: coefficient * d_dot


def element_columns(model: StructuralModel, elements: Sequence[AbstractElement]) -> tuple[np.ndarray, list[Law]]:
    """Columns of ``elements``: vectors ``u`` (n, c) and scalar laws, one per connection or damped mode.

    Raises ``TypeError`` for elements that are neither :class:`ConnectionElement` nor
    :class:`ModalDampingChange` (their force is not a sum of scalar laws along fixed vectors).
    """
    vectors, laws = [], []
    for element in elements:
        if isinstance(element, ConnectionElement):
            vectors.append(element.localisation.numpy())
            laws.append(element.harmonic_law)
        elif isinstance(element, ModalDampingChange):
            for j in range(len(element.modes)):
                vectors.append(element.left[:, j].numpy())
                laws.append(modal_law(2.0 * element.ratios[j] * float(element.omega[j])))
        else:
            raise TypeError(f"the first-harmonic balance handles ConnectionElement and ModalDampingChange "
                            f"elements, got {type(element).__name__}")
    return np.array(vectors).reshape(-1, model.n_dofs).T, laws


class LinearSystem:
    """The linear part condensed on columns, per unit force, on frequency lines.

    For each line ``w``: ``q_linear = u' H e`` (L, c), ``coupling = u' H u`` (L, c, c),
    ``x_linear = H[outputs, e]`` (L, n_out) and ``x_columns = H[outputs] u`` (L, n_out, c), with
    ``H = (K - w^2 M + i w C)^-1``; so ``X[outputs] = F x_linear - x_columns S(q)``.
    """

    def __init__(
        self, model: StructuralModel, omega: np.ndarray, excitation: int, outputs: Sequence[int], vectors: np.ndarray
    ) -> None:
        omega = np.asarray(omega, dtype=float)
        mass, stiffness, damping = (t.numpy() for t in (model.mass, model.stiffness, model.damping))
        dynamic = stiffness[None] - omega[:, None, None] ** 2 * mass[None] + 1j * omega[:, None, None] * damping[None]
        force = np.zeros((model.n_dofs, 1))
        force[excitation] = 1.0
        solved = np.linalg.solve(dynamic, np.concatenate([force, vectors], axis=1)[None])
        outputs = list(outputs)
        self.q_linear = np.einsum("nc,ln->lc", vectors, solved[:, :, 0])
        self.coupling = np.einsum("nc,lnk->lck", vectors, solved[:, :, 1:])
        self.x_linear = solved[:, outputs, 0]
        self.x_columns = solved[:, outputs, 1:]


@dataclass(frozen=True)
class ColumnBatch:
    """Independent problems solved together: problem ``b`` belongs to system ``system[b]`` (B,), has the
    columns ``columns[b]`` (indices into that :class:`LinearSystem`), their laws ``tables[b]`` (ids in
    :class:`DescribingTables`) scaled by ``gains[b]``; the last three are (B, m)."""

    system: np.ndarray
    columns: np.ndarray
    tables: np.ndarray
    gains: np.ndarray


@dataclass(frozen=True)
class SweepResult:
    """Solutions of a sweep, lines in each system's (ascending) order, padded to the longest system.

    deformation : (B, L, m) column deformations ``q`` [m]; force : (B, L, m) ``gain * S(q)`` [N]
    converged : (B, L) whether Newton met :data:`NEWTON_TOLERANCE`; jumped : (B, L) whether the
    line restarted from the tangent-linear solution (the branch ended: a fold, or a line too far
    from the previous one for Newton); newton_iterations : (B, L)
    """

    deformation: np.ndarray
    force: np.ndarray
    converged: np.ndarray
    jumped: np.ndarray
    newton_iterations: np.ndarray


def _real_linear_solve(a: np.ndarray, b: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Complex ``z`` (B, m) with ``a Re(z) + b Im(z) = rhs``; ``a``, ``b`` (B, m, m) complex.

    One connection (m = 1) is solved in closed form: batched LAPACK on thousands of 2 x 2 systems
    was measured 20 times slower. A singular system (a fold exactly on a line) is solved in the
    least-squares sense.
    """
    m = rhs.shape[1]
    if m == 1:
        a, b, rhs = a[:, 0, 0], b[:, 0, 0], rhs[:, 0]
        det = a.real * b.imag - b.real * a.imag
        det = np.where(det != 0, det, 1e-300)
        real = (b.imag * rhs.real - b.real * rhs.imag) / det
        imag = (a.real * rhs.imag - a.imag * rhs.real) / det
        return (real + 1j * imag)[:, None]
    jacobian = np.concatenate([np.concatenate([a.real, b.real], axis=2), np.concatenate([a.imag, b.imag], axis=2)],
                              axis=1)
    vector = np.concatenate([rhs.real, rhs.imag], axis=1)[..., None]
    try:
        step = np.linalg.solve(jacobian, vector)[..., 0]
    except np.linalg.LinAlgError:
        step = np.stack([np.linalg.lstsq(j, v, rcond=None)[0][:, 0] for j, v in zip(jacobian, vector)])
    return step[:, :m] + 1j * step[:, m:]


def _newton(
    q: np.ndarray, target: np.ndarray, coupling: np.ndarray, gains: np.ndarray, tables: DescribingTables,
    table: np.ndarray, line: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Damped Newton on ``R(q) = q - target + coupling (gains N(|q|) q)`` for a batch (B, m) at table
    lines ``line`` (B, 1).

    Returns ``q``, ``N(|q|)`` (B, m), converged (B,) and iterations (B,). A step is halved until
    ``||R||`` decreases; a problem whose step cannot decrease it stops there, unconverged.
    """
    batch, m = q.shape
    eye = np.eye(m)

    def residual(trial: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        value, rate = tables.evaluate(table[at], line[at], np.abs(trial))
        force = gains[at] * value * trial
        return trial - target[at] + np.einsum("bij,bj->bi", coupling[at], force), value, rate

    everyone = np.arange(batch)
    q = q.copy()
    r, value, rate = residual(q, everyone)
    norm = np.linalg.norm(r, axis=1)
    reference = np.linalg.norm(target, axis=1)
    done = norm <= NEWTON_TOLERANCE * (reference + np.linalg.norm(q, axis=1))
    failed = np.zeros(batch, dtype=bool)
    iterations = np.zeros(batch, dtype=int)
    for _ in range(MAX_NEWTON):
        at = np.flatnonzero(~(done | failed))
        if at.size == 0:
            break
        qa, ra, va, rta, na = q[at], r[at], value[at], rate[at], norm[at]
        ga, ca = gains[at], coupling[at]
        amplitude = np.abs(qa)
        direction = np.where(amplitude > 0, qa / np.where(amplitude > 0, amplitude, 1.0), 1.0)
        # dS = N dq + dN/dlna e Re(conj(e) dq): real-linear in (Re dq, Im dq).
        a = eye + ca * (ga * (va + rta * direction * direction.real))[:, None, :]
        b = 1j * eye + ca * (ga * (1j * va + rta * direction * direction.imag))[:, None, :]
        dq = _real_linear_solve(a, b, -ra)
        length = 1.0
        pending = np.ones(at.size, dtype=bool)
        for _ in range(MAX_HALVINGS):
            sub = np.flatnonzero(pending)
            trial = qa[sub] + length * dq[sub]
            r_trial, value_trial, rate_trial = residual(trial, at[sub])
            norm_trial = np.linalg.norm(r_trial, axis=1)
            better = norm_trial < na[sub]
            good = sub[better]
            qa[good], ra[good], va[good], rta[good] = trial[better], r_trial[better], value_trial[better], \
                rate_trial[better]
            na[good] = norm_trial[better]
            pending[good] = False
            if not pending.any():
                break
            length *= 0.5
        q[at], r[at], value[at], rate[at], norm[at] = qa, ra, va, rta, na
        iterations[at] += 1
        failed[at[pending]] = True
        moved = at[~pending]
        done[moved] = norm[moved] <= NEWTON_TOLERANCE * (reference[moved] + np.linalg.norm(q[moved], axis=1))
    return q, value, done, iterations


def sweep_lines(
    systems: Sequence[LinearSystem],
    tables: DescribingTables,
    batch: ColumnBatch,
    force_amplitudes: Sequence[float],
    table_lines: Sequence[np.ndarray],
    sweep: str = "up",
    *,
    give_up: int | None = None,
) -> SweepResult:
    """Continue the condensed balance over the lines of each system in ``sweep`` order (module docstring).

    The lines of every system must ascend in frequency; the systems are stepped together, line ``j``
    of each at once, the shorter ones repeating their last line. Each line starts from the secant
    predictor through the two previous lines; where Newton fails from there, from the previous
    line's solution; where that fails too, from the tangent-linear solution (a jump).

    force_amplitudes : (S,) force of each system [N]; table_lines : per system, the line of
    ``tables`` of each of its lines; give_up : a problem unconverged on more lines than this is
    abandoned (its remaining lines are not solved, its forces are NaN and every line unconverged)
    """
    if sweep not in SWEEPS:
        raise ValueError(f"sweep must be one of {SWEEPS}, got {sweep!r}")
    system, columns, table, gains = batch.system, batch.columns, batch.tables, batch.gains
    n_batch, m = columns.shape
    lengths = [s.q_linear.shape[0] for s in systems]
    lines = max(lengths)
    result = SweepResult(np.zeros((n_batch, lines, m), dtype=complex), np.zeros((n_batch, lines, m), dtype=complex),
                         np.ones((n_batch, lines), dtype=bool), np.zeros((n_batch, lines), dtype=bool),
                         np.zeros((n_batch, lines), dtype=int))
    if m == 0:
        return result
    pad = [np.minimum(np.arange(lines), n - 1) for n in lengths]
    q_linear = np.stack([s.q_linear[p] * f for s, p, f in zip(systems, pad, force_amplitudes)])
    coupling = np.stack([s.coupling[p] for s, p in zip(systems, pad)])
    at_table = np.stack([np.asarray(t)[p] for t, p in zip(table_lines, pad)])
    eye = np.eye(m)
    history: list[tuple[np.ndarray, np.ndarray]] = []
    alive = np.ones(n_batch, dtype=bool)
    failures = np.zeros(n_batch, dtype=int)
    previous: list[tuple[np.ndarray, np.ndarray]] = []  # (omega (B, 1), q (B, m)) of the last two lines
    for line in range(lines) if sweep == "up" else range(lines - 1, -1, -1):
        live = np.flatnonzero(alive)
        sub_system, sub_columns, sub_table, sub_gains = system[live], columns[live], table[live], gains[live]
        at = at_table[sub_system, line][:, None]
        omega = tables.omega[at]
        matrix = coupling[sub_system[:, None, None], line, sub_columns[:, :, None], sub_columns[:, None, :]]
        target = q_linear[sub_system[:, None], line, sub_columns]
        history = [(w[live], q[live]) for w, q in previous]

        def linear() -> np.ndarray:
            tangent, _ = tables.evaluate(sub_table, at, np.zeros(sub_columns.shape))
            return np.linalg.solve(eye + matrix * (sub_gains * tangent)[:, None, :], target[..., None])[..., 0]

        def secant() -> np.ndarray:
            (omega_0, q_0), (omega_1, q_1) = history
            step = omega_1 - omega_0
            return q_1 + (q_1 - q_0) * np.where(step != 0, (omega - omega_1) / np.where(step != 0, step, 1.0), 0.0)

        starts = {0: [linear], 1: [lambda: history[-1][1], linear], 2: [secant, lambda: history[-1][1], linear]}
        starts = starts[len(history)]
        q = np.zeros((live.size, m), dtype=complex)
        value = np.zeros_like(q)
        ok = np.zeros(live.size, dtype=bool)
        count = np.zeros(live.size, dtype=int)
        for attempt, start in enumerate(starts):
            todo = slice(None) if attempt == 0 else np.flatnonzero(~ok)
            if attempt > 0 and attempt == len(starts) - 1:
                result.jumped[live[todo], line] = True
            q_new, value_new, ok_new, count_new = _newton(start()[todo], target[todo], matrix[todo],
                                                          sub_gains[todo], tables, sub_table[todo], at[todo])
            q[todo], value[todo], ok[todo] = q_new, value_new, ok_new
            count[todo] += count_new
            if ok.all():
                break
        result.deformation[live, line], result.force[live, line] = q, sub_gains * value * q
        result.converged[live, line], result.newton_iterations[live, line] = ok, count
        full = np.zeros((n_batch, m), dtype=complex)
        full[live] = q
        full_omega = np.zeros((n_batch, 1))
        full_omega[live] = omega
        previous = (previous + [(full_omega, full)])[-2:]
        if give_up is not None:
            failures[live] += ~ok
            dropped = live[failures[live] > give_up]
            if dropped.size:
                alive[dropped] = False
                result.converged[dropped, :] = False
                result.force[dropped, :] = np.nan
    return result


def column_scales(system: LinearSystem, force_amplitude: float) -> np.ndarray:
    """(c,) largest linear deformation amplitude of each column over the lines [m] (table scales)."""
    return force_amplitude * np.abs(system.q_linear).max(axis=0)


@dataclass(frozen=True)
class HarmonicResponse:
    """First-harmonic response of a stepped sine, lines in the order given.

    frequency : (k,) [Hz]; displacement : (n_out, k) complex first harmonics at the output DOFs [m]
    deformation : (m, k) complex deformations of the columns (connections, damped modes) [m]
    converged : (k,) whether Newton converged on each line; jumped : (k,) lines where the sweep
    restarted from the tangent-linear solution (past a fold); newton_iterations : (k,)
    status : ``"converged"`` or ``"not_converged"``; message : what happened
    """

    frequency: np.ndarray
    displacement: np.ndarray
    deformation: np.ndarray
    converged: np.ndarray
    jumped: np.ndarray
    newton_iterations: np.ndarray
    status: str
    message: str

    def quantity(self, name: str) -> np.ndarray:
        """(n_out, k) first harmonics as displacement, velocity or acceleration [SI]."""
        return readout(self.displacement, self.frequency, name)


def _dof(model: StructuralModel, dof: int | str, name: str) -> int:
    if isinstance(dof, str):
        return model.dof_index(dof)
    if not 0 <= int(dof) < model.n_dofs:
        raise ValueError(f"{name} index {dof} is outside 0..{model.n_dofs - 1}")
    return int(dof)


def first_harmonic_response(
    model: StructuralModel,
    elements: Sequence[AbstractElement],
    frequency_hz: np.ndarray | Sequence[float],
    force_amplitude: float,
    excitation_dof: int | str,
    dofs_out: Sequence[int | str],
    *,
    sweep: str = "up",
) -> HarmonicResponse:
    """Displacement first harmonics of ``M x'' + C x' + K x + sum_e f_e = F cos(w t) e_exc``.

    elements : added to the model's own elements (connection elements or modal damping changes)
    frequency_hz : (k,) lines [Hz]; force_amplitude : ``F`` [N]; excitation_dof, dofs_out : indices
    or labels; sweep : ``"up"`` or ``"down"``, the order the lines are stepped through
    """
    frequency = np.asarray(frequency_hz, dtype=float).reshape(-1)
    if frequency.size == 0 or not np.all(frequency > 0):
        raise ValueError(f"frequency_hz must be positive [Hz], got {frequency_hz!r}")
    if not force_amplitude > 0:
        raise ValueError(f"force_amplitude must be > 0 [N], got {force_amplitude!r}")
    excitation = _dof(model, excitation_dof, "excitation_dof")
    outputs = [_dof(model, dof, "dofs_out") for dof in dofs_out]
    vectors, laws = element_columns(model, list(model.elements) + list(elements))
    order = np.argsort(frequency, kind="stable")
    omega = 2.0 * math.pi * frequency[order]
    system = LinearSystem(model, omega, excitation, outputs, vectors)
    tables = DescribingTables(omega)
    ids = [tables.add(law, scale) for law, scale in zip(laws, column_scales(system, force_amplitude))]
    m = len(laws)
    batch = ColumnBatch(np.zeros(1, dtype=int), np.arange(m)[None], np.array(ids, dtype=int).reshape(1, m),
                        np.ones((1, m)))
    result = sweep_lines([system], tables, batch, [force_amplitude], [np.arange(omega.size)], sweep)
    unsort = np.argsort(order)
    displacement = force_amplitude * system.x_linear.T - np.einsum("loc,lc->ol", system.x_columns, result.force[0])
    displacement = displacement[:, unsort]
    result = SweepResult(*(field[:, unsort] for field in (result.deformation, result.force, result.converged,
                                                          result.jumped, result.newton_iterations)))
    converged = result.converged[0]
    if converged.all():
        status, message = "converged", f"all {frequency.size} lines converged"
    else:
        status = "not_converged"
        message = (f"Newton did not converge on {int((~converged).sum())} of {frequency.size} lines "
                   f"(first at {frequency[~converged][0]:g} Hz); refine the frequency grid near it")
    return HarmonicResponse(frequency, displacement, result.deformation[0].T, converged, result.jumped[0],
                            result.newton_iterations[0], status, message)

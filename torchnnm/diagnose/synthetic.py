"""Hidden-effect cases: a truth model = nominal model + one hidden effect, and its simulated campaign.

The structure is a 4-DOF spring-mass chain with springs to ground at both ends (five candidate
connections). A seeded draw picks the effect type, the connection and the size, scaled to the
deformation the connection sees at the top level so every effect matters without destroying the
structure. The campaign is a swept sine (up, followed by a quiet tail so records end at rest) at
five force levels, accelerations at every DOF with seeded Gaussian noise; levels 1, 3, 5 are
marked ``use = "estimation"`` and 2, 4 ``use = "validation"``. Only the nominal model file (which
may carry small linear errors of its own) and the campaign are written for the diagnosis; the
truth is returned to the caller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..elements import ELEMENT_TYPES
from ..gvt.integrate import integrate_sampled
from ..gvt.records import Channel, TimeHistory
from ..io.campaign import Campaign, Run, write_campaign
from ..model import StructuralModel
from .candidates import LINEAR_DAMPING, LINEAR_STIFFNESS, NONE
from .update import _table

LABELS = ("1:1", "2:1", "3:1", "4:1")
MASSES = (1.0, 1.5, 1.0, 0.8)  # kg
SPRINGS = ((("1:1",), 900.0), (("1:1", "2:1"), 600.0), (("2:1", "3:1"), 700.0),
           (("3:1", "4:1"), 500.0), (("4:1",), 800.0))  # N/m
DAMPING_RATIO = 0.02
SAMPLE_RATE = 64.0  # Hz
SUBSTEPS = 2
SWEEP = (0.8, 9.0, 0.9)  # start, end [Hz], rate [Hz/s]
TAIL = 3.0  # s of rest after the sweep
LEVELS = (1.0, 2.0, 3.0, 4.0, 5.0)  # N
USES = ("estimation", "validation", "estimation", "validation", "estimation")
HIDDEN_TYPES = ("cubic_stiffness", "clearance", "friction", "nonlinear_damping", "quadratic_stiffness",
                LINEAR_STIFFNESS, LINEAR_DAMPING, NONE)


@dataclass(frozen=True)
class HiddenEffect:
    """The truth: ``type``, ``dofs`` (or ``mode`` for a damping error), spec ``parameters``."""

    type: str
    dofs: tuple[str, ...] = ()
    parameters: dict[str, Any] = field(default_factory=dict)
    mode: int | None = None


@dataclass(frozen=True)
class Case:
    """Files of one case and its truth."""

    model_path: Path
    campaign_path: Path
    truth: HiddenEffect
    linear_errors: tuple[float, ...]


def stiffness_matrix(springs) -> np.ndarray:
    """Assemble ``K`` [N/m] from ``(labels, k)`` springs."""
    stiffness = np.zeros((len(LABELS), len(LABELS)))
    for labels, k in springs:
        b = np.zeros(len(LABELS))
        b[LABELS.index(labels[0])] = 1.0
        if len(labels) == 2:
            b[LABELS.index(labels[1])] = -1.0
        stiffness += k * np.outer(b, b)
    return stiffness


def _modal_damping(mass: np.ndarray, stiffness: np.ndarray, ratios: np.ndarray) -> np.ndarray:
    import scipy.linalg

    eigenvalues, shapes = scipy.linalg.eigh(stiffness, mass)
    left = mass @ shapes
    damping = (left * (2.0 * ratios * np.sqrt(eigenvalues))) @ left.T
    return 0.5 * (damping + damping.T)


def sweep_signal(t: torch.Tensor, sweep: tuple[float, float, float] = SWEEP) -> torch.Tensor:
    """Unit linear up-sweep ``sin(2 pi (f0 t + rate t^2 / 2))`` of ``sweep = (f0, f1, rate)`` [Hz, Hz, Hz/s].

    A raised-cosine fade-out over the last second stops it smoothly at ``f1``; zero afterwards.
    """
    f0, f1, rate = sweep
    duration = (f1 - f0) / rate
    signal = torch.sin(2.0 * math.pi * (f0 * t + 0.5 * rate * t * t))
    fade = torch.clamp((duration - t) / 1.0, 0.0, 1.0)
    return signal * (0.5 - 0.5 * torch.cos(math.pi * fade))


def simulate_sweep(
    model: StructuralModel, levels: Sequence[float], *, excitation: int = 0,
    sweep: tuple[float, float, float] = SWEEP, tail: float = TAIL, sample_rate: float = SAMPLE_RATE,
    substeps: int = SUBSTEPS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Swept-sine runs from rest, one per force level [N] at DOF index ``excitation`` (no noise).

    Returns the force at ``excitation`` and the accelerations of every DOF, ``(n_levels, 1 + n, T)``
    [N, m/s^2], and the states ``(T, n_levels, 2n)`` [m, m/s]; ``T`` covers the sweep and ``tail`` [s].
    """
    n = model.n_dofs
    duration = (sweep[1] - sweep[0]) / sweep[2] + tail
    n_samples = int(round(duration * sample_rate)) + 1
    amplitudes = torch.as_tensor(levels, dtype=torch.float64)
    pattern = torch.zeros(n, dtype=torch.float64)
    pattern[excitation] = 1.0

    def force(t: torch.Tensor) -> torch.Tensor:
        return torch.outer(sweep_signal(t, sweep), amplitudes).unsqueeze(-1) * pattern

    with torch.no_grad():
        z0 = torch.zeros(len(levels), 2 * n, dtype=torch.float64)
        states = integrate_sampled(model, force, z0, n_samples=n_samples, sample_rate=sample_rate, substeps=substeps)
        forces = force(torch.arange(n_samples, dtype=torch.float64) / sample_rate)
        accel = model.forced_vector_field(states, forces)[..., n:]
    return torch.cat([forces[..., excitation:excitation + 1], accel], dim=-1).permute(1, 2, 0), states


def write_sweep_campaign(
    path: Path, name: str, data: np.ndarray, labels: Sequence[str], excitation: int, levels: Sequence[float],
    uses: Sequence[str], *, sample_rate: float = SAMPLE_RATE, noise: float = 0.01, seed: int = 0,
) -> Path:
    """Write ``data`` ``(n_levels, 1 + n, T)`` of :func:`simulate_sweep` as a campaign with UFF runs.

    Seeded Gaussian noise of ``noise`` times each channel's RMS is added; ``uses`` gives each
    level's ``use``; ``excitation`` is the index in ``labels`` of the force channel.
    """
    rng = np.random.default_rng(seed)
    rms = np.sqrt(np.mean(data**2, axis=-1, keepdims=True))
    data = data + noise * rms * rng.standard_normal(data.shape)
    channels = (Channel(labels[excitation], "force"),) + tuple(Channel(label, "acceleration") for label in labels)
    runs = tuple(
        Run(f"sweep_level{i + 1}.uff", "swept_sine", f"{level:.4g} N", TimeHistory(sample_rate, channels, data[i]),
            use=use)
        for i, (level, use) in enumerate(zip(levels, uses))
    )
    write_campaign(path, Campaign(name, runs))
    return path


def _element(model: StructuralModel, type_name: str, table: dict[str, Any]):
    index = {label: i for i, label in enumerate(LABELS)}
    return ELEMENT_TYPES[type_name].from_spec(table, lambda label, key: index[label], model.n_dofs)


def draw_case(
    folder: str | Path, seed: int, *, effect: str | None = None, linear_error: float = 0.0, noise: float = 0.01,
) -> Case:
    """Write ``model.toml`` (nominal) and ``campaign.toml`` + UFF runs into ``folder``; return the case.

    effect : a type of :data:`HIDDEN_TYPES`, default drawn from the seed
    linear_error : relative RMS of random spring-stiffness errors of the nominal model
    noise : measurement noise, relative to each channel's RMS
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    kind = effect or HIDDEN_TYPES[rng.integers(len(HIDDEN_TYPES))]
    if kind not in HIDDEN_TYPES:
        raise ValueError(f"effect must be one of {HIDDEN_TYPES}, got {effect!r}")
    mass = np.diag(MASSES)
    springs = [(labels, k) for labels, k in SPRINGS]
    stiffness = stiffness_matrix(springs)
    ratios = np.full(len(LABELS), DAMPING_RATIO)
    connection = int(rng.integers(len(SPRINGS)))
    labels, k_loc = SPRINGS[connection]
    truth = HiddenEffect(NONE)
    true_stiffness, true_ratios, elements = stiffness, ratios.copy(), []
    linear = StructuralModel(mass, stiffness, dof_labels=LABELS, damping=_modal_damping(mass, stiffness, ratios))
    if kind == LINEAR_STIFFNESS:
        change = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.2)) * k_loc
        true_stiffness = stiffness_matrix(springs + [(labels, change)])
        truth = HiddenEffect(kind, labels, {"k": change})
    elif kind == LINEAR_DAMPING:
        mode = int(rng.integers(len(LABELS)))
        true_ratios[mode] += float(rng.uniform(0.015, 0.03))
        truth = HiddenEffect(kind, (), {"dzeta": true_ratios[mode] - DAMPING_RATIO}, mode=mode)
    elif kind != NONE:
        _, states = simulate_sweep(linear, [LEVELS[-1]])
        b = np.zeros(len(LABELS))
        b[LABELS.index(labels[0])] = 1.0
        if len(labels) == 2:
            b[LABELS.index(labels[1])] = -1.0
        d = states[:, 0, : len(LABELS)].numpy() @ b
        v = states[:, 0, len(LABELS):].numpy() @ b
        d_max, v_max = float(np.abs(d).max()), float(np.abs(v).max())
        sign = float(rng.choice([-1.0, 1.0]))
        if kind == "cubic_stiffness":
            size = rng.uniform(0.5, 1.0) if sign > 0 else rng.uniform(0.2, 0.35)
            type_name, table = "cubic_spring", {"k3": sign * size * k_loc / d_max**2}
        elif kind == "quadratic_stiffness":
            type_name, table = "polynomial_spring", {"powers": [2], "coefficients": [sign * rng.uniform(0.3, 0.5) * k_loc / d_max]}
        elif kind == "clearance":
            gap = rng.uniform(0.25, 0.5) * d_max
            type_name, table = "clearance_spring", {"gap": gap, "stiffness": sign * rng.uniform(0.3, 0.6) * k_loc,
                                                    "regularisation": 2e-3 * d_max}
        elif kind == "friction":
            type_name, table = "dry_friction", {"force": rng.uniform(0.02, 0.04) * k_loc * d_max,
                                                "velocity_scale": 0.01 * v_max}
        else:
            type_name, table = "nonlinear_damper", {"c": rng.uniform(1.0, 3.0) * 2 * DAMPING_RATIO * k_loc * d_max / v_max**2,
                                                    "exponent": 2.0}
        table = {"type": type_name, "dofs": list(labels), **{k: (float(v) if isinstance(v, (float, np.floating)) else v)
                                                             for k, v in table.items()}}
        elements = [_element(linear, type_name, table)]
        truth = HiddenEffect(kind, labels, table)
    truth_model = StructuralModel(mass, true_stiffness, elements, dof_labels=LABELS,
                                  damping=_modal_damping(mass, true_stiffness, true_ratios))
    data, _ = simulate_sweep(truth_model, list(LEVELS))
    campaign_path = write_sweep_campaign(folder / "campaign.toml", f"hidden-effect-seed{seed}", data.numpy(), LABELS, 0,
                                         LEVELS, USES, noise=noise, seed=10_000 + seed)
    errors = tuple(float(e) for e in rng.normal(0.0, linear_error, len(SPRINGS))) if linear_error else (0.0,) * len(SPRINGS)
    nominal = stiffness_matrix([(labels, k * (1.0 + e)) for (labels, k), e in zip(SPRINGS, errors)])
    lines = _table("[model]", {"name": "chain4", "mass": mass.tolist(), "stiffness": nominal.tolist(),
                               "dofs": list(LABELS)})
    lines += [""] + _table("[damping]", {"modal": DAMPING_RATIO})
    model_path = folder / "model.toml"
    model_path.write_text("\n".join(lines) + "\n")
    return Case(model_path, campaign_path, truth, errors)

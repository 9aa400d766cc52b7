"""The relative motion across a connection, with level, against closed-form receptances.

The measured FRFs are written here with numpy alone: a free-free chain of three masses and a payload
on a joint whose stiffness falls with the force level (the equivalent stiffness of a softening or
slipping joint), with 0.5 % complex noise. The nominal model is the chain with the stuck joint.
"""
from __future__ import annotations

import numpy as np
import pytest

from torchnnm.diagnose.find import find_relative_motion
from torchnnm.diagnose.frf_runs import FrfRun
from torchnnm.diagnose.relative_motion import receptance_ratio, strongest_trend
from torchnnm.gvt.records import Channel
from torchnnm.model import StructuralModel

LABELS = ["1:3", "2:3", "3:3", "4:3"]  # 4:3 is the payload on the joint to 3:3
MASS = np.diag([30.0, 20.0, 20.0, 8.0])  # kg
SPRINGS = {(None, 0): 4e5, (0, 1): 6e5, (1, 2): 5e5}  # N/m; the ground spring carries the chain
JOINT = (2, 3)
JOINT_STUCK = 2e5  # N/m
FORCES = (1.0, 4.0, 10.0, 20.0)  # N
SOFTENING = 0.35  # the joint's stiffness falls to 65 % at the top level
ZETA = 0.01


def _stiffness(joint: float) -> np.ndarray:
    k = np.zeros((4, 4))
    for (i, j), value in {**SPRINGS, JOINT: joint}.items():
        if i is None:
            k[j, j] += value
            continue
        k[np.ix_([i, j], [i, j])] += value * np.array([[1.0, -1.0], [-1.0, 1.0]])
    return k


def _damping(stiffness: np.ndarray) -> np.ndarray:
    """Proportional to the stuck structure's stiffness: 1 % at the joint mode, alike at every level."""
    w2, _ = np.linalg.eigh(np.linalg.solve(np.sqrt(MASS), np.linalg.solve(np.sqrt(MASS), stiffness).T))
    return 2 * ZETA / np.sqrt(w2.max()) * stiffness


def _receptance(stiffness: np.ndarray, damping: np.ndarray, freq: np.ndarray) -> np.ndarray:
    """(4, k) displacement FRFs of every DOF to a force at DOF 1."""
    omega = 2 * np.pi * freq
    return np.stack([np.linalg.solve(stiffness - w * w * MASS + 1j * w * damping, np.eye(4)[:, 0]) for w in omega],
                    axis=1)


def _campaign(freq: np.ndarray, softening: float = SOFTENING) -> list[FrfRun]:
    rng = np.random.default_rng(11)
    damping = _damping(_stiffness(JOINT_STUCK))
    runs = []
    for force in FORCES:
        joint = JOINT_STUCK * (1 - softening * force / FORCES[-1])
        values = _receptance(_stiffness(joint), damping, freq)
        noise = 0.005 * np.abs(values).max(axis=1, keepdims=True) * (rng.standard_normal(values.shape)
                                                                     + 1j * rng.standard_normal(values.shape))
        runs.append(FrfRun(f"level_{force:g}.uff", f"{force:g} N", force, "estimation", 0, freq,
                           tuple(Channel(label, "displacement") for label in LABELS), values + noise))
    return runs


def _trends(softening: float):
    stiffness = _stiffness(JOINT_STUCK)
    model = StructuralModel(MASS, stiffness, dof_labels=LABELS, damping=_damping(stiffness))
    modes = model.linear_modes().freq_hz
    freq = np.linspace(0.6 * modes[1], 1.3 * modes[-1], 1500)
    runs = _campaign(freq, softening)
    predicted = [_receptance(stiffness, _damping(stiffness), freq) for _ in runs]
    pairs = [("1:3", "2:3"), ("2:3", "3:3"), ("3:3", "4:3"), ("2:3",)]
    trends = find_relative_motion(model, pairs, (float(freq[0]), float(freq[-1])), frf_runs=runs,
                                  frf_predicted=predicted)
    return model, freq, trends


@pytest.fixture(scope="module")
def setting():
    return _trends(SOFTENING)


def test_a_linear_campaign_shows_no_trend_beyond_the_noise():
    _, _, trends = _trends(0.0)
    assert trends and not any(t.significant for t in trends)
    assert strongest_trend(trends) is None


def test_the_joint_whose_sides_part_with_the_level_is_the_strongest_trend(setting):
    model, freq, trends = setting
    assert {t.dofs for t in trends} == {("1:3", "2:3"), ("2:3", "3:3"), ("3:3", "4:3")}  # no ground pair
    strongest = strongest_trend(trends)
    assert strongest is not None and strongest.dofs == ("3:3", "4:3")
    assert all(abs(t.growth_model - 1) < 0.05 for t in trends)  # the linear model keeps its ratios


def test_the_measured_relative_motion_follows_the_closed_form_at_each_level(setting):
    """At the peak of the closed-form, noise-free FRF of each level the relative motion across the
    joint is known; the half-power median of the noisy data must sit within 5 % of it."""
    model, freq, trends = setting
    damping = _damping(_stiffness(JOINT_STUCK))
    joint_trends = [t for t in trends if t.dofs == ("3:3", "4:3") and t.significant]
    assert joint_trends
    for trend in joint_trends:
        assert trend.amplitude.size >= 3
        for force, peak_hz, measured in zip(trend.amplitude, trend.freq_hz, trend.measured):
            h = _receptance(_stiffness(JOINT_STUCK * (1 - SOFTENING * force / FORCES[-1])), damping,
                            np.array([peak_hz]))[:, 0]
            exact = abs(h[2] - h[3]) / max(abs(h[2]), abs(h[3]))
            assert measured == pytest.approx(exact, rel=0.05)


def test_receptance_ratio_is_that_of_a_spring_across_the_pair():
    """Two free masses joined by one spring: far below the elastic mode the relative receptance
    across the spring is its compliance ``1 / k``, against the rigid-body ``1 / (m w^2)`` at a side."""
    k, m = 1e6, 10.0
    model = StructuralModel(np.diag([m, m]), k * np.array([[1.0, -1.0], [-1.0, 1.0]]), dof_labels=["1:1", "2:1"])
    omega = 2 * np.pi * 1.0  # far below sqrt(2 k / m) / 2 pi = 71 Hz
    rigid = 1 / (2 * m * omega**2)  # the pair moves as one body of mass 2 m
    assert receptance_ratio(model, ("1:1", "2:1"), 1.0) == pytest.approx((1 / k) / rigid, rel=1e-3)


def test_a_run_without_one_of_the_pair_s_channels_is_left_out_of_that_pair(setting):
    model, freq, trends = setting
    runs = _campaign(freq)
    keep = [0, 1, 2]  # the 10 N run loses the payload channel
    runs[2] = FrfRun(runs[2].name, runs[2].level, runs[2].amplitude, runs[2].use, 0, freq,
                     tuple(runs[2].channels[i] for i in keep), runs[2].values[keep])
    stiffness = _stiffness(JOINT_STUCK)
    predicted = [_receptance(stiffness, _damping(stiffness), freq)[[0, 1, 2] if r is runs[2] else slice(None)]
                 for r in runs]
    partial = find_relative_motion(model, [("2:3", "3:3"), ("3:3", "4:3")], (float(freq[0]), float(freq[-1])),
                                   frf_runs=runs, frf_predicted=predicted)
    joint = [t for t in partial if t.dofs == ("3:3", "4:3")]
    assert joint and all(runs[2].name not in t.runs for t in joint)
    assert any(runs[2].name in t.runs for t in partial if t.dofs == ("2:3", "3:3"))


"""Components of the model-discrepancy workflow (torchnnm.diagnose) against independent references.

The workflow itself is judged on campaigns it did not make: the independent test bed
(tests/test_diagnose_testbed.py, benchmarks/hidden_effects.py) and the practice campaigns of an
independent simulator (tests/test_diagnose_practice.py). Here: the frequency-domain simulator of
localised nonlinearities against scipy's DOP853, the excitation and noise-floor analysis against
signals with a known spectrum, the sandwich covariance against the spread of repeated fits, and the
input checks.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
import torch

from torchnnm.diagnose import EFFECT_TYPES, DiagnoseConfig, candidate_specs, diagnose
from torchnnm.diagnose.candidates import Location, build_elements
from torchnnm.diagnose.command import parse_location
from torchnnm.diagnose.excitation import excited_band, noise_gaps
from torchnnm.diagnose.fit import FitStatus, fit_parameters, sandwich_sigma
from torchnnm.diagnose.localised import LocalisedSimulator
from torchnnm.diagnose.measurements import MeasuredRun, band_limit, split_uses
from torchnnm.elements import ELEMENT_TYPES, CubicSpring, NonlinearDamper, PolynomialSpring, register_element
from torchnnm.gvt.records import Channel
from torchnnm.model import StructuralModel

MASSES = np.array([1.0, 0.8, 1.2])
LABELS = ["1:1", "2:1", "3:1"]
STIFFNESS = np.array([[2.0e4, -1.0e4, 0.0], [-1.0e4, 2.0e4, -1.0e4], [0.0, -1.0e4, 1.5e4]])
DAMPING = 2e-4 * STIFFNESS + 0.5 * np.diag(MASSES)


def _sweep(t: np.ndarray, amplitude: float, f0: float = 3.0, f1: float = 30.0, duration: float = 12.0) -> np.ndarray:
    """Linear swept sine with cosine ramps [N]."""
    phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t**2)
    ramp = np.clip(np.minimum(t / 0.5, (duration - t) / 0.5), 0.0, 1.0)
    return amplitude * np.sin(phase) * np.sin(0.5 * np.pi * ramp) ** 2 * (t < duration)


def _scipy_response(k3: float, c2: float, amplitude: float, fs: float, n: int,
                    initial: np.ndarray | None = None, k2: float = 0.0) -> np.ndarray:
    """Accelerations (3, n) of the chain with a spring ``k2 d^2 + k3 d^3`` 1-2 and a quadratic damper
    3-ground, DOP853, from rest or from ``initial`` ``[x; v]`` (6,)."""
    minv = 1.0 / MASSES

    def rhs(t, z):
        x, v = z[:3], z[3:]
        f = np.zeros(3)
        f[0] = _sweep(np.array([t]), amplitude)[0]
        d = x[0] - x[1]
        spring = k2 * d**2 + k3 * d**3
        nl = np.array([spring, -spring, c2 * v[2] * abs(v[2])])
        return np.concatenate([v, minv * (f - STIFFNESS @ x - DAMPING @ v - nl)])

    t = np.arange(n) / fs
    solution = scipy.integrate.solve_ivp(rhs, (0.0, t[-1]), np.zeros(6) if initial is None else initial,
                                         method="DOP853", t_eval=t, rtol=1e-10,
                                         atol=1e-13, max_step=1.0 / fs)
    z = solution.y
    accelerations = np.stack([rhs(ti, z[:, i])[3:] for i, ti in enumerate(t)], axis=1)
    return accelerations


def _run(accelerations: np.ndarray, force: np.ndarray, fs: float, band: tuple[float, float]) -> MeasuredRun:
    excitation = np.zeros((force.size, 3))
    excitation[:, 0] = force
    channels = tuple(Channel(label, "acceleration") for label in LABELS)
    return MeasuredRun("run.uff", "1 N", 1.0, "estimation", fs, excitation, band_limit(excitation.T, fs, band).T,
                       channels, band_limit(accelerations, fs, band), None, accelerations)


def test_localised_simulator_matches_scipy_dop853_with_a_cubic_spring_and_a_quadratic_damper():
    """Band-limited accelerations of the frequency-domain Newton solver against DOP853 at rtol 1e-10.

    The solver treats the sampled force as band-limited; the sweep (3-30 Hz) and the cubic's third
    harmonic (< 90 Hz) stay below the 100 Hz Nyquist frequency, so the difference is the aliasing of
    the damper's higher harmonics and the record-end of the sweep, far below the 1 % noise of a test.
    """
    fs, n, band = 200.0, 3000, (3.0, 30.0)
    k3, c2 = 2.0e7, 10.0
    force = _sweep(np.arange(n) / fs, 20.0)
    reference = _scipy_response(k3, c2, 20.0, fs, n)
    linear_reference = _scipy_response(0.0, 0.0, 20.0, fs, n)
    model = StructuralModel(np.diag(MASSES), STIFFNESS, dof_labels=LABELS, damping=DAMPING)
    run = _run(reference, force, fs, band)
    elements = [CubicSpring(3, [0, 1], k3), NonlinearDamper(3, [2], c2, 2.0)]
    simulated = LocalisedSimulator(model, [run], band).simulate(elements)[0]
    measured = band_limit(reference, fs, band)
    effect = np.linalg.norm(band_limit(reference - linear_reference, fs, band)) / np.linalg.norm(measured)
    error = np.linalg.norm(simulated - measured) / np.linalg.norm(measured)
    assert effect > 0.2  # the nonlinearity changes the response by more than 20 %
    assert error < 1e-3  # ten times below the 1 % noise of a campaign


def test_localised_simulator_keeps_the_static_offset_of_an_even_law():
    """A quadratic spring (an even law) has a mean force; the joint's static offset changes the force
    it makes, so the solver's static line must be the static compliance, not zero (which left 2.2e-2,
    twice a campaign's noise, on this record). Against DOP853 at rtol 1e-10."""
    fs, n, band = 200.0, 3000, (3.0, 30.0)
    k2 = 3.0e5  # k2 d^2 reaches a third of the 1-2 spring's linear force
    force = _sweep(np.arange(n) / fs, 20.0)
    reference = _scipy_response(0.0, 0.0, 20.0, fs, n, k2=k2)
    linear_reference = _scipy_response(0.0, 0.0, 20.0, fs, n)
    model = StructuralModel(np.diag(MASSES), STIFFNESS, dof_labels=LABELS, damping=DAMPING)
    run = _run(reference, force, fs, band)
    simulated = LocalisedSimulator(model, [run], band).simulate([PolynomialSpring(3, [0, 1], [2], [k2])])[0]
    measured = band_limit(reference, fs, band)
    effect = np.linalg.norm(band_limit(reference - linear_reference, fs, band)) / np.linalg.norm(measured)
    error = np.linalg.norm(simulated - measured) / np.linalg.norm(measured)
    assert effect > 0.1
    assert error < 1e-3  # ten times below the 1 % noise of a campaign


def test_a_fitted_initial_state_recovers_a_record_cut_from_a_moving_structure():
    """A linear record from a state that is not rest (DOP853): simulated from rest the start is
    wrong; with ``initial_state="fitted"`` the near-band modes' free response is fitted and the
    response matches to the band-limiting error."""
    from torchnnm.diagnose.simulate import SimulationConfig, Simulator, gap

    fs, n, band = 256.0, 2048, (3.0, 40.0)
    initial = np.array([2e-4, -1e-4, 3e-4, 0.02, 0.01, -0.03])  # [m, m/s]
    accelerations = _scipy_response(0.0, 0.0, 1.0, fs, n, initial)
    force = _sweep(np.arange(n) / fs, 1.0)
    run = _run(accelerations, force, fs, band)
    model = StructuralModel(torch.as_tensor(np.diag(MASSES)), torch.as_tensor(STIFFNESS), [], dof_labels=LABELS,
                            damping=torch.as_tensor(DAMPING))
    assert np.all((model.linear_modes().freq_hz > band[0]) & (model.linear_modes().freq_hz < band[1]))
    gaps = {}
    for state in ("rest", "fitted"):
        config = SimulationConfig(band, initial_state=state)
        gaps[state] = gap(Simulator(model, [run], config, fallback=False)(), [run], config)
    assert gaps["rest"] > 0.1  # the free response is a large part of the record
    assert gaps["fitted"] < 1e-4


def test_excited_band_and_noise_floor_of_a_known_signal():
    """A 10-38 Hz sweep with 1 % white noise: the excited band is the sweep's, the noise floor its level."""
    fs, n = 500.0, 16000
    rng = np.random.default_rng(0)
    t = np.arange(n) / fs
    force = _sweep(t, 1.0, 10.0, 38.0, 30.0)
    excitation = np.zeros((n, 3))
    excitation[:, 0] = force + 0.01 * np.std(force) * rng.standard_normal(n)
    clean = band_limit(np.tile(force, (3, 1)), fs, (10.0, 38.0))
    sigma = 0.01 * np.std(clean)
    raw = clean + sigma * rng.standard_normal(clean.shape)
    run = MeasuredRun("r", "1", 1.0, "estimation", fs, excitation, excitation,
                      tuple(Channel(label, "acceleration") for label in LABELS), raw, None, raw)
    low, high = excited_band(run)
    assert 9.0 < low < 10.5 and 37.5 < high < 39.5
    (floor,) = noise_gaps([run], [raw], (10.0, 38.0), [(low, high)])
    # Expected: the white noise's share of the in-band energy.
    expected = math.sqrt(sigma**2 * n * (28.0 / 250.0) / np.mean(np.sum(band_limit(raw, fs, (10.0, 38.0))**2, axis=1)))
    assert floor == pytest.approx(expected, rel=0.1)


def test_sandwich_sigma_covers_the_spread_of_fits_to_correlated_noise():
    """Fits of a line's slope to band-limited (correlated) noise: the sandwich sigma matches the spread of
    the estimates over many draws (within 25 %), where s^2 (J'J)^-1 is several times too small."""
    rng = np.random.default_rng(1)
    x = np.linspace(0.0, 1.0, 2000)
    b, a = scipy.signal.butter(2, 0.02)
    estimates, sigmas, naive = [], [], []
    for _ in range(200):
        noise = scipy.signal.lfilter(b, a, rng.standard_normal(x.size)) * 5.0
        y = 2.0 * x + noise
        fit = fit_parameters(lambda p: p[0] * x - y, [1.0], n_pairs=1, segments=np.arange(x.size) // 100)
        assert fit.status == FitStatus.CONVERGED
        estimates.append(fit.values[0])
        sigmas.append(fit.sigma[0])
        naive.append(math.sqrt(fit.cost / (x.size - 1) / (x @ x)))
    spread = float(np.std(estimates))
    assert float(np.median(sigmas)) == pytest.approx(spread, rel=0.25)
    assert float(np.median(naive)) < 0.5 * spread



def test_sandwich_sigma_does_not_depend_on_the_parameters_units():
    """A stiffness [N/m] and a distance [m] fitted together: the sigma of each, in its own unit, is that
    of the same fit in rescaled units (here 1e6 and 1e-6), divided by the scale. Unscaled, J'J has a
    condition number of ~1e24 and a pseudo-inverse drops one direction (sigma ~ 0)."""
    rng = np.random.default_rng(2)
    jacobian = rng.normal(size=(2000, 2)) @ np.array([[1.0, 0.3], [0.0, 1.0]])
    residual = rng.normal(size=2000)
    segments = np.arange(2000) // 20
    scales = np.array([1e6, 1e-6])
    reference = sandwich_sigma(jacobian, residual, segments)
    assert np.allclose(sandwich_sigma(jacobian / scales, residual, segments), reference * scales, rtol=1e-8)
    assert np.all(reference > 0)
def test_a_fit_whose_start_has_no_response_is_a_result_not_an_exception():
    fit = fit_parameters(lambda p: np.full(3, np.nan), [1.0], n_pairs=1, segments=np.zeros(3, dtype=int))
    assert fit.status == FitStatus.DIVERGED and math.isnan(fit.sigma[0])


def test_band_limited_integration_of_a_sine_is_exact():
    fs, n = 50.0, 500
    t = np.arange(n) / fs
    omega = 2 * math.pi * 3.0  # whole periods in the record
    accel = -omega**2 * np.sin(omega * t)
    assert np.allclose(band_limit(accel, fs, (1.0, 10.0), -2), np.sin(omega * t), atol=1e-12)
    assert np.allclose(band_limit(np.sin(omega * t), fs, (1.0, 10.0), 1), omega * np.cos(omega * t), atol=1e-9)


def test_a_newly_registered_element_type_becomes_a_candidate():
    class QuinticSpring(CubicSpring):
        type_name = "quintic_spring_test"
        diagnose_candidate = {"effect": "quintic_stiffness", "element_type": "quintic_spring_test",
                              "amplitude": "k3", "attributes": {"k3": "k3"}}

        def law(self, d, d_dot):
            return self.k3 * d**5

    register_element(QuinticSpring)
    try:
        assert "quintic_stiffness" in [spec.effect for spec in candidate_specs()]
    finally:
        del ELEMENT_TYPES["quintic_spring_test"]
    assert "quintic_stiffness" not in [spec.effect for spec in candidate_specs()]
    assert {spec.effect for spec in candidate_specs()} == set(EFFECT_TYPES[:5])


def test_split_and_bad_input_give_clear_errors(tmp_path):
    from torchnnm.io.campaign import Campaign, Run
    from torchnnm.gvt.records import TimeHistory

    record = TimeHistory(100.0, (Channel("1:1", "force"), Channel("2:1", "acceleration")), np.zeros((2, 8)))
    runs = tuple(Run(f"r{i}.uff", "swept_sine", f"{i} N", record) for i in range(4))
    uses, why = split_uses(Campaign("c", runs))
    assert uses == ["estimation", "validation", "estimation", "validation"] and "interleaved" in why
    mixed = Campaign("c", (Run("a.uff", "swept_sine", "1 N", record, use="estimation"),) + runs[1:])
    with pytest.raises(ValueError, match="every \\[\\[run\\]\\] or none gives 'use'"):
        split_uses(mixed)
    with pytest.raises(ValueError, match="min_improvement"):
        DiagnoseConfig(min_improvement=-1.0)
    with pytest.raises(ValueError, match="band"):
        DiagnoseConfig(band=(5.0, 1.0))
    with pytest.raises(ValueError, match="one or two DOF labels"):
        DiagnoseConfig(locations=(("1:1", "2:1", "3:1"),))
    with pytest.raises(ValueError, match="each connection once"):
        DiagnoseConfig(locations=((("1:1", "2:1"), ("1:1", "2:1")),))
    with pytest.raises(ValueError, match="shortlist"):
        DiagnoseConfig(shortlist_iterations=0)


def test_an_existing_report_is_never_overwritten(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("{}")
    with pytest.raises(ValueError, match="holds a diagnosis already"):
        diagnose(tmp_path / "model.toml", tmp_path / "campaign.toml", out, progress=False)
    assert (out / "report.json").read_text() == "{}"


def test_a_group_location_shares_one_parameter_over_its_connections():
    """A group of two connections builds one element per connection, all holding the same parameter."""
    group = Location.parse([("1:1", "2:1"), ("3:1", "4:1")])
    assert [m.labels for m in group.members] == [("1:1", "2:1"), ("3:1", "4:1")] and group.name == "1:1-2:1+3:1-4:1"
    assert Location.parse(("2:1",)).members == (Location(("2:1",)),)
    assert Location.parse(parse_location("1:1,2:1; 3:1,4:1")) == group
    assert parse_location("4:1") == ("4:1",)
    model = StructuralModel(np.eye(4), np.diag([1.0, 2.0, 3.0, 4.0]), dof_labels=["1:1", "2:1", "3:1", "4:1"])
    spec = next(s for s in candidate_specs() if s.effect == "cubic_stiffness")
    k3 = torch.tensor(2.0e5, dtype=torch.float64)
    elements = build_elements(model, spec, group, {"k3": k3}, {})
    assert [e.dofs for e in elements] == [(0, 1), (2, 3)] and all(e.k3 is k3 for e in elements)


def test_calibrated_model_scales_connection_stiffness_and_mode_damping_exactly():
    """The spring 1-2 (1e4 N/m) and the ground spring of DOF 3 (5e3 N/m, row sum) scaled by their factors,
    nothing else in K; the damping ratio of modes 1 and 3 scaled by theirs, the others unchanged."""
    from torchnnm.diagnose.calibrate import calibrated_model, stiffness_terms
    from torchnnm.diagnose.update import modal_damping_ratios

    model = StructuralModel(np.diag(MASSES), STIFFNESS, dof_labels=LABELS, damping=DAMPING)
    terms = {t.name: t for t in stiffness_terms(model, [])}
    assert sorted(terms) == ["1:1", "1:1-2:1", "2:1-3:1", "3:1"]  # 2:1 has no spring to ground
    calibrated = calibrated_model(model, [terms["1:1-2:1"], terms["3:1"]], [1.1, 0.9], [], [])
    expected = STIFFNESS + 0.1 * 1.0e4 * np.array([[1, -1, 0], [-1, 1, 0], [0, 0, 0]]) \
        - 0.1 * 5.0e3 * np.diag([0, 0, 1.0])
    assert np.allclose(calibrated.stiffness.detach().numpy(), expected, rtol=0, atol=1e-9)
    damped = calibrated_model(model, [], [], [0, 2], [1.5, 0.8])
    assert modal_damping_ratios(damped) / modal_damping_ratios(model) == pytest.approx([1.5, 1.0, 0.8], rel=1e-10)


def test_level_dependence_is_judged_between_runs_of_one_kind():
    """chain-linear_damping_error-4 of the test bed (a mode's damping 41 % too low in the model, three
    swept-sine levels and two stepped-sine FRF levels): calibrated on the lowest sweep, every sweep
    is at 0.0050-0.0054 and every FRF at 0.0101-0.0102 (another measure, with another floor). That is
    level-independent; comparing the FRFs with the sweep made it look level-dependent. A gap that
    grows with the level within one kind is level-dependent."""
    from torchnnm.diagnose.calibrate import _level_dependent

    levels = [(0.5, "time", 0), (2.5, "time", 1), (10.0, "time", 2), (0.763, "frf", 0), (3.82, "frf", 1)]
    nominal = [0.2859, 0.2861, 0.2859, 0.2816, 0.2816]
    floors = [0.0037, 0.0037, 0.0037, None, None]
    linear = [0.0050, 0.0052, 0.0054, 0.0102, 0.0101]
    assert not _level_dependent(levels, linear, nominal, floors, none_factor=2.0)
    growing_frf = [0.0050, 0.0052, 0.0054, 0.0102, 0.0250]
    assert _level_dependent(levels, growing_frf, nominal, floors, none_factor=2.0)
    growing_time = [0.0050, 0.0052, 0.0160, 0.0102, 0.0101]
    assert _level_dependent(levels, growing_time, nominal, floors, none_factor=2.0)
    spread_nominal = [0.2859, 0.2861, 0.3300, 0.2816, 0.2816]  # the nominal gap grows by 15 % with level
    assert _level_dependent(levels, linear, spread_nominal, floors, none_factor=2.0)


def test_the_calibration_is_refused_only_where_the_lowest_level_is_missed_most():
    """Nominal estimation gaps at the lowest, middle and top level, measured: practice friction-7 (a
    Coulomb joint, strongest at the lowest level: a calibration there absorbs it); test-bed
    chain-cubic_stiffness-6 (2 % spring errors, a hardening cubic that offsets them at mid level:
    the top level is missed most, the lowest is the most linear, and the calibration there named the
    cubic at its connection, k3 within 1 %, where without it a clearance fit left the validation gap
    at 0.188 of 0.190); practice stiffness_error-7 (level-independent)."""
    from torchnnm.diagnose.calibrate import lowest_missed_most

    assert lowest_missed_most(0.3333, [0.3333, 0.3211, 0.2101])
    assert not lowest_missed_most(0.2164, [0.2164, 0.1816, 0.3178])
    assert not lowest_missed_most(0.7597, [0.7597, 0.7596, 0.7597])

"""Characterisation tools: distortion, restoring force surface, acceleration integration, plots."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchnnm.elements import ClearanceSpring, DryFriction
from torchnnm.gvt import Channel, GvtConfig, SweptSine, swept_sine
from torchnnm.gvt.distortion import harmonic_amplitudes, harmonic_distortion
from torchnnm.gvt.frf import ModalEstimate
from torchnnm.gvt.hilbert import Backbone
from torchnnm.gvt.plots import (
    plot_backbone,
    plot_frf_overlay,
    plot_harmonic_distortion,
    plot_modal_parameters,
    plot_restoring_force_surface,
)
from torchnnm.gvt.records import FrequencyResponse, TimeHistory
from torchnnm.gvt.restoring_force import integrate_acceleration, restoring_force_surface
from torchnnm.model import StructuralModel


def test_harmonic_distortion_of_a_known_signal():
    rate, f = 256.0, 4.0
    t = np.arange(512) / rate
    x = 2.0 * np.cos(2 * np.pi * f * t + 0.3) + 0.1 * np.cos(6 * np.pi * f * t) + 0.05 * np.sin(10 * np.pi * f * t)
    amplitudes = harmonic_amplitudes(x, rate, f, 5)
    np.testing.assert_allclose(amplitudes[[0, 2, 4]], [2.0 * np.exp(0.3j), 0.1, -0.05j], atol=1e-12)
    record = TimeHistory(rate, (Channel("1:3", "acceleration"),), x[None, :])
    thd = harmonic_distortion(record, f)
    assert thd["acceleration@1:3"] == pytest.approx(math.hypot(0.1, 0.05) / 2.0, rel=1e-10)
    with pytest.raises(ValueError, match="whole periods"):
        harmonic_amplitudes(x[:50], 100.0 / 3.0, 7.0, 3)


def test_acceleration_integration_recovers_a_band_limited_motion():
    rate = 200.0
    t = np.arange(4000) / rate
    x = 1e-3 * np.sin(2 * np.pi * 5.0 * t) + 3e-4 * np.cos(2 * np.pi * 8.0 * t)  # periodic on the record
    a = -(2 * np.pi * 5.0) ** 2 * 1e-3 * np.sin(2 * np.pi * 5.0 * t) - (2 * np.pi * 8.0) ** 2 * 3e-4 * np.cos(2 * np.pi * 8.0 * t)
    velocity, displacement = integrate_acceleration(a, rate, (2.0, 20.0))
    np.testing.assert_allclose(displacement, x, atol=1e-12)
    v = 2 * np.pi * 5.0 * 1e-3 * np.cos(2 * np.pi * 5.0 * t) - 2 * np.pi * 8.0 * 3e-4 * np.sin(2 * np.pi * 8.0 * t)
    np.testing.assert_allclose(velocity, v, atol=1e-12)


def test_restoring_force_surface_of_a_virtual_clearance_connection():
    # Payload (DOF 2:3, 1 kg) on a wing DOF (1:3) through k = 1e4 N/m that softens to 4e3 N/m
    # beyond a 1 mm clearance (the seed's Fig. 8 shape), plus light dry friction.
    mass = np.diag([5.0, 1.0])
    k = 1e4
    stiffness = np.array([[k + 5e4, -k], [-k, k]])
    elements = [ClearanceSpring(2, [1, 0], 1e-3, -6e3, 1e-5), DryFriction(2, [1, 0], 0.5, 1e-3)]
    model = StructuralModel(mass, stiffness, elements, dof_labels=["1:3", "2:3"], damping=1e-4 * stiffness)
    setup = GvtConfig(("1:3",), (Channel("1:3", "acceleration"), Channel("2:3", "acceleration")), sample_rate=400.0, substeps=2)
    record = swept_sine(model, setup, SweptSine(12.0, 20.0, rate=2.0), [8.0]).time_histories()[0]
    wing, payload = record.channel("1:3", "acceleration"), record.channel("2:3", "acceleration")
    surface = restoring_force_surface(payload, wing, record.sample_rate, band=(3.0, 60.0), taper=0.1)
    reach = np.abs(surface.displacement).max()
    assert reach > 2e-3  # the sweep opens the clearance
    # Inside the clearance the section follows k / m, outside it (k - 6e3) / m.
    inner, outer = surface.section_stiffness(inner_fraction=0.8e-3 / reach, velocity_tolerance=0.05)
    assert inner == pytest.approx(1e4, rel=0.1)
    assert outer == pytest.approx(4e3, rel=0.15)


def test_plots_build_figures():
    frequency = np.linspace(1, 10, 50)
    frfs = [FrequencyResponse(frequency, 1 / (30 - frequency**2 + 1j * level), Channel("2:3", "acceleration"), Channel("1:3", "force")) for level in (1, 2)]
    figures = [
        plot_frf_overlay(frfs, ["1 N", "2 N"]),
        plot_modal_parameters([1.0, 2.0], [ModalEstimate(7.3, 0.01, 0.0), ModalEstimate(7.1, 0.02, 0.0)]),
        plot_backbone(Backbone(frequency, frequency, frequency, frequency / 100)),
        plot_harmonic_distortion(frequency, {"acceleration@2:3": frequency / 100}),
    ]
    from torchnnm.gvt.restoring_force import RestoringForceSurface

    rng = np.random.default_rng(0)
    figures.append(plot_restoring_force_surface(RestoringForceSurface(*rng.standard_normal((3, 200)))))
    for figure in figures:
        assert figure.axes
    import matplotlib.pyplot as plt

    plt.close("all")

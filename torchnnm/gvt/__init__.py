"""Virtual ground vibration testing and the characterisation of measured or simulated responses.

- :mod:`~torchnnm.gvt.records`: channels, time histories, FRFs (shared with the UFF I/O);
- :mod:`~torchnnm.gvt.signals`, :mod:`~torchnnm.gvt.integrate`, :mod:`~torchnnm.gvt.virtual_test`:
  excitation waveforms, batched fixed-step RK4 of the damped forced model, the virtual tests;
- :mod:`~torchnnm.gvt.frf`, :mod:`~torchnnm.gvt.hilbert`, :mod:`~torchnnm.gvt.restoring_force`,
  :mod:`~torchnnm.gvt.distortion`, :mod:`~torchnnm.gvt.plots`: characterisation and its figures.
"""
from .distortion import harmonic_distortion
from .frf import ModalEstimate, fit_mode, h1_frf, homogeneity_deviation, modal_parameters_per_level
from .hilbert import Backbone, hilbert_backbone
from .records import Channel, FrequencyResponse, TimeHistory
from .restoring_force import RestoringForceSurface, restoring_force_surface
from .signals import Multisine, SweptSine
from .virtual_test import (
    GvtConfig,
    Noise,
    SteppedSineResult,
    VirtualRecording,
    free_decay,
    multisine,
    stepped_sine,
    swept_sine,
)

__all__ = [
    "Backbone",
    "Channel",
    "FrequencyResponse",
    "GvtConfig",
    "ModalEstimate",
    "Multisine",
    "Noise",
    "RestoringForceSurface",
    "SteppedSineResult",
    "SweptSine",
    "TimeHistory",
    "VirtualRecording",
    "fit_mode",
    "free_decay",
    "h1_frf",
    "harmonic_distortion",
    "hilbert_backbone",
    "homogeneity_deviation",
    "modal_parameters_per_level",
    "multisine",
    "restoring_force_surface",
    "stepped_sine",
    "swept_sine",
]

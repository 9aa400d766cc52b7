"""Frozen, validated settings of the continuation controller."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..events import DetectionConfig
from ..floquet import FloquetConfig
from ..newton import NewtonConfig


@dataclass(frozen=True)
class StepSizeConfig:
    """Adaptive step-size rule.

    Steps are relative: the predictor moves ``ds * |y|`` along the unit tangent, ``y`` being the
    scaled unknowns ``(z0, T)``. ``ds = 0.05`` changes the orbit by about 5 % per step, which spaces
    points evenly on the logarithmic energy axis of a frequency-energy plot.

    ds : first step;  ds_min, ds_max : bounds
    growth : factor after an easy step (at most ``easy_iterations`` corrections)
    shrink : factor after a failed or rejected step (retried from the same point)
    hard_shrink : factor after a step that needed more than ``hard_iterations`` corrections
    """

    ds: float = 0.05
    ds_min: float = 1e-5
    ds_max: float = 0.25
    growth: float = 1.5
    shrink: float = 0.5
    hard_shrink: float = 0.7
    easy_iterations: int = 2
    hard_iterations: int = 4

    def __post_init__(self) -> None:
        if not 0 < self.ds_min <= self.ds <= self.ds_max:
            raise ValueError(
                "step sizes must satisfy 0 < ds_min <= ds <= ds_max; you passed "
                f"ds_min={self.ds_min}, ds={self.ds}, ds_max={self.ds_max}"
            )
        if not (self.growth >= 1 and 0 < self.shrink < 1 and 0 < self.hard_shrink <= 1):
            raise ValueError(
                f"need growth >= 1 and 0 < shrink < 1, 0 < hard_shrink <= 1; you passed "
                f"growth={self.growth}, shrink={self.shrink}, hard_shrink={self.hard_shrink}"
            )


@dataclass(frozen=True)
class StopConfig:
    """When a branch ends: after the first point beyond a bound, or after ``max_points`` points.

    saddle_proximity : end the branch at an orbit that passes this close to an equilibrium of the
        potential other than rest: at one of its sampled instants both the kinetic energy (as a
        share of the total) and the restoring force ``|K x + f_nl(x)|`` (as a share of ``|K x|``)
        are below it. Such an orbit lingers near a saddle; its period grows without bound as the
        family nears a homoclinic orbit, where shooting cannot follow (the steps shrink until they
        stall). ``0`` disables the check.
    tongue_folds, tongue_band : end a branch held on an internal-resonance tongue: its energy turned
        back ``tongue_folds`` times while its frequency stayed within ``tongue_band`` (relative), an
        orbit there dominated by another mode at an integer multiple of the frequency
        (:mod:`torchnnm.tongue_lock`; applied by :func:`torchnnm.nnm.compute_branch`). ``0``
        folds disables it.
    """

    energy_max: float = math.inf
    energy_min: float = 0.0
    freq_min_hz: float = 0.0
    freq_max_hz: float = math.inf
    max_points: int = 500
    saddle_proximity: float = 1e-3
    tongue_folds: int = 3
    tongue_band: float = 5e-3

    def __post_init__(self) -> None:
        if not 0 <= self.energy_min < self.energy_max:
            raise ValueError(
                f"need 0 <= energy_min < energy_max; you passed {self.energy_min}, {self.energy_max}"
            )
        if not 0 <= self.freq_min_hz < self.freq_max_hz:
            raise ValueError(
                f"need 0 <= freq_min_hz < freq_max_hz; you passed {self.freq_min_hz}, {self.freq_max_hz}"
            )
        if self.max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {self.max_points}")
        if not 0 <= self.saddle_proximity < 1:
            raise ValueError(f"saddle_proximity must be in [0, 1), got {self.saddle_proximity}")
        if self.tongue_folds < 0:
            raise ValueError(f"tongue_folds must be >= 0, got {self.tongue_folds}")
        if not 0 < self.tongue_band < 1:
            raise ValueError(f"tongue_band must be in (0, 1), got {self.tongue_band}")


@dataclass(frozen=True)
class ContinuationConfig:
    """Everything the controller needs besides the problem itself.

    floquet : multiplier classification tolerances;  detection : event detection / localisation
    max_turn_deg : branch-jumping guard [deg]: largest angle between consecutive tangents; the
        chord between the points may deviate from either tangent by half of it
    max_harmonic : largest ``k`` tested when looking for a minimal period ``T / k``
    harmonic_tol : relative distance ``|z(T/k) - z0| / |z0|`` below which ``T / k`` is a period
    """

    newton: NewtonConfig = field(default_factory=NewtonConfig)
    step: StepSizeConfig = field(default_factory=StepSizeConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    floquet: FloquetConfig = field(default_factory=FloquetConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    max_turn_deg: float = 30.0
    max_harmonic: int = 10
    harmonic_tol: float = 1e-4

    def __post_init__(self) -> None:
        if not 0 < self.max_turn_deg <= 180:
            raise ValueError(f"max_turn_deg must be in (0, 180], got {self.max_turn_deg}")
        if self.max_harmonic < 1:
            raise ValueError(f"max_harmonic must be >= 1, got {self.max_harmonic}")

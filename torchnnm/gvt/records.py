"""What a vibration test records, simulated or measured: channels, time histories, FRFs.

These plain records are shared by the virtual tests (:mod:`torchnnm.gvt.virtual_test`), the UFF
reader/writer (:mod:`torchnnm.io.uff`) and the characterisation tools, so simulated and measured
campaigns are interchangeable.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

QUANTITIES = ("force", "displacement", "velocity", "acceleration")
UNITS = {"force": "N", "displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}


@dataclass(frozen=True)
class Channel:
    """One transducer: the model DOF label ``"node:component"`` it sits on and what it measures."""

    label: str
    quantity: str

    def __post_init__(self) -> None:
        if self.quantity not in QUANTITIES:
            raise ValueError(f"channel quantity must be one of {QUANTITIES}, got {self.quantity!r}")
        node, sep, component = self.label.partition(":")
        if not sep or not node.isdigit() or not component.isdigit():
            raise ValueError(f"channel label must be 'node:component' with integers, got {self.label!r}")

    @property
    def node(self) -> int:
        return int(self.label.partition(":")[0])

    @property
    def direction(self) -> int:
        return int(self.label.partition(":")[2])

    def __str__(self) -> str:
        return f"{self.quantity}@{self.label}"


@dataclass(frozen=True, eq=False)
class TimeHistory:
    """Uniformly sampled channels of one run.

    Attributes
    ----------
    sample_rate : samples per second [Hz]
    channels : one :class:`Channel` per row of ``data``
    data : (n_channels, n_samples) values in SI units (N, m, m/s, m/s^2)
    start_time : time of the first sample [s]
    """

    sample_rate: float
    channels: tuple[Channel, ...]
    data: np.ndarray
    start_time: float = 0.0

    def __post_init__(self) -> None:
        if self.data.ndim != 2 or self.data.shape[0] != len(self.channels):
            raise ValueError(
                f"data must be (n_channels={len(self.channels)}, n_samples), got {self.data.shape}"
            )
        if not self.sample_rate > 0:
            raise ValueError(f"sample_rate must be positive, got {self.sample_rate}")

    @property
    def time(self) -> np.ndarray:
        """(n_samples,) sample times [s]."""
        return self.start_time + np.arange(self.data.shape[1]) / self.sample_rate

    def channel(self, label: str, quantity: str) -> np.ndarray:
        """(n_samples,) the row measuring ``quantity`` at ``label``; ``KeyError`` lists the channels."""
        for channel, row in zip(self.channels, self.data):
            if channel.label == label and channel.quantity == quantity:
                return row
        raise KeyError(f"no {quantity} channel at {label!r}; channels: {[str(c) for c in self.channels]}")

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, TimeHistory)
            and self.sample_rate == other.sample_rate
            and self.channels == other.channels
            and self.start_time == other.start_time
            and np.array_equal(self.data, other.data)
        )


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """A frequency response function ``response / reference`` on a frequency grid.

    Attributes
    ----------
    frequency : (k,) abscissa [Hz]
    values : (k,) complex FRF in SI units (e.g. (m/s^2)/N for an inertance)
    response : the output channel; reference : the force channel
    """

    frequency: np.ndarray
    values: np.ndarray
    response: Channel
    reference: Channel

    def __post_init__(self) -> None:
        if self.frequency.shape != self.values.shape or self.frequency.ndim != 1:
            raise ValueError(
                f"frequency and values must be (k,) alike, got {self.frequency.shape}, {self.values.shape}"
            )

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, FrequencyResponse)
            and self.response == other.response
            and self.reference == other.reference
            and np.array_equal(self.frequency, other.frequency)
            and np.array_equal(self.values, other.values)
        )

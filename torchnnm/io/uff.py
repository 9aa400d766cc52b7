"""Universal File Format dataset 58 / 58b (through ``pyuff``): time histories, FRFs, spectra.

Mapping used here (the field's conventions):

- a channel is identified by node and direction: response ``rsp_node``/``rsp_dir`` map onto the
  model DOF label ``"node:direction"``; a negative direction flips the sign of the data;
- function type 1 (time response), one dataset per channel; ordinate specific data type 13 for
  force [N], 8 displacement [m], 11 velocity [m/s], 12 acceleration [m/s^2]; the reference
  node/direction of every channel is the force channel's (the excitation point);
- function type 4 (FRF): ``response / reference``, abscissa in Hz, ordinate numerator type from the
  response quantity and denominator type 13 (force);
- function type 12 (spectrum): read only (pyuff 2.5 writes none); a first-harmonic spectrum
  measured at a controlled force level becomes an FRF once divided by that level (the manifest's
  ``force_amplitude``).

Binary (58b) files hold the data as IEEE doubles, so write-then-read is identical; ASCII files hold
12 significant digits. The sampling rate also travels exactly in ``id4``
(``"torchnnm sample_rate=<repr>"``), because the header's abscissa increment has only 6 digits.
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyuff

from ..gvt.records import Channel, FrequencyResponse, TimeHistory

ORDINATE_TYPES = {"force": 13, "displacement": 8, "velocity": 11, "acceleration": 12}
_QUANTITY_OF_TYPE = {code: quantity for quantity, code in ORDINATE_TYPES.items()}
_RATE_TAG = re.compile(r"torchnnm sample_rate=(\S+)")


class UffError(ValueError):
    """A UFF file is unusable; the message starts with ``FILE: CHANNEL:`` and says why."""

    def __init__(self, path: Path | str, channel: str, message: str) -> None:
        super().__init__(f"{path}: {channel}: {message}")
        self.path = str(path)
        self.channel = channel


def _base(record_type: int, channel: Channel, reference: Channel, x: np.ndarray, data: np.ndarray, binary: bool) -> dict[str, Any]:
    return pyuff.prepare_58(
        binary=int(binary),
        func_type=record_type,
        rsp_node=channel.node,
        rsp_dir=channel.direction,
        ref_node=reference.node,
        ref_dir=reference.direction,
        data=data,
        x=x,
        abscissa_spacing=int(record_type == 1 or not binary),
        ordinate_spec_data_type=ORDINATE_TYPES[channel.quantity],
        orddenom_spec_data_type=13 if record_type == 4 else 0,
        abscissa_spec_data_type=18 if record_type == 4 else 17,
        id1=f"{channel}",
        rsp_ent_name="torchnnm",
        ref_ent_name="torchnnm",
    )


def _check_finite(path: str | Path, channel: Channel, values: np.ndarray) -> None:
    if not np.all(np.isfinite(values)):
        raise UffError(path, f"channel {channel}", "contains NaN or infinite values; UFF cannot hold them")


def write_time_history(path: str | Path, record: TimeHistory, *, binary: bool = True) -> None:
    """Write ``record`` as one function-type-1 dataset per channel (overwrites ``path``)."""
    for channel, row in zip(record.channels, record.data):
        _check_finite(path, channel, row)
    forces = [c for c in record.channels if c.quantity == "force"]
    reference = forces[0] if forces else record.channels[0]
    sets = []
    for channel, row in zip(record.channels, record.data):
        dataset = _base(1, channel, reference, record.time, np.asarray(row, dtype=float), binary)
        dataset["id4"] = f"torchnnm sample_rate={float(record.sample_rate)!r}"
        dataset["abscissa_axis_units_lab"] = "s"
        sets.append(dataset)
    _write(path, sets)


def write_frfs(path: str | Path, frfs: Sequence[FrequencyResponse], *, binary: bool = True) -> None:
    """Write FRFs as function-type-4 datasets, abscissa in Hz (overwrites ``path``).

    Binary files store every abscissa value (uneven spacing, doubles: exact); ASCII files use an
    even abscissa, so their frequency grid must be uniform.
    """
    sets = []
    for frf in frfs:
        _check_finite(path, frf.response, frf.values)
        steps = np.diff(frf.frequency)
        if frf.frequency.size < 2 or (not binary and np.ptp(steps) > 1e-9 * abs(steps[0])):
            raise UffError(path, str(frf.response), "an ASCII FRF needs a uniform frequency grid of >= 2 lines")
        dataset = _base(4, frf.response, frf.reference, frf.frequency, np.asarray(frf.values, dtype=complex), binary)
        dataset["id4"] = f"torchnnm df={float(steps[0])!r} f0={float(frf.frequency[0])!r}"
        dataset["abscissa_axis_units_lab"] = "Hz"
        sets.append(dataset)
    _write(path, sets)


def _write(path: str | Path, sets: list[dict[str, Any]]) -> None:
    path = Path(path)
    if path.exists():
        path.unlink()
    pyuff.UFF(str(path)).write_sets(sets, mode="add")


def _read_sets(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise UffError(path, "(file)", "file not found")
    content = path.read_bytes()
    # Every UFF dataset opens and closes with a "    -1" line; pyuff silently drops an unclosed last one.
    first = content.lstrip()[:6]
    if not first.startswith(b"-1") or first[2:3] not in (b"\n", b"\r", b" ", b""):
        head = content.lstrip()[:24]
        if not head:
            raise UffError(path, "(file)", "is empty")
        shown = (repr(head.decode("ascii").splitlines()[0]) if all(32 <= b < 127 or b in (9, 10, 13) for b in head)
                 else "binary data")
        raise UffError(path, "(file)", "is not a UFF file: it does not begin with the '-1' line that opens a "
                                       f"dataset (it begins with {shown})")
    tail = content.rstrip()[-6:]
    if tail.strip() != b"-1":
        raise UffError(path, "(file)", "ends inside a dataset (no closing '-1' line): the file is truncated")
    try:
        uff = pyuff.UFF(str(path))
        types = list(uff.get_set_types())
        indices = [i for i, t in enumerate(types) if int(t) == 58]
        sets = [uff.read_sets(i) for i in indices]
    except Exception as err:  # pyuff raises bare Exceptions for every parse failure
        raise UffError(path, "(file)", f"cannot parse as UFF (truncated or corrupt?): {err}") from None
    if not sets:
        raise UffError(path, "(file)", f"holds no dataset 58; dataset types found: {sorted(set(types))}")
    return sets


def _channel(path: Path, dataset: dict[str, Any], node_key: str, dir_key: str, quantity: str | None, where: str) -> tuple[Channel, float]:
    node, direction = int(dataset[node_key]), int(dataset[dir_key])
    if quantity is None:
        code = int(dataset.get("ordinate_spec_data_type", -1))
        if code not in _QUANTITY_OF_TYPE:
            raise UffError(
                path, where, f"ordinate data type {code} is not one of {ORDINATE_TYPES} (force/displacement/velocity/acceleration)"
            )
        quantity = _QUANTITY_OF_TYPE[code]
    if direction == 0 or abs(direction) > 6 or node < 0:
        raise UffError(path, where, f"node {node} / direction {direction} is not a valid DOF (direction 1..6)")
    return Channel(f"{node}:{abs(direction)}", quantity), float(np.sign(direction))


def _check_data(path: Path, dataset: dict[str, Any], where: str) -> np.ndarray:
    data = np.asarray(dataset["data"])
    expected = int(dataset.get("num_pts", data.size))
    if data.size != expected:
        raise UffError(path, where, f"holds {data.size} values but its header announces {expected} (truncated file?)")
    if not np.all(np.isfinite(data)):
        first = int(np.flatnonzero(~np.isfinite(data))[0])
        raise UffError(path, where, f"contains NaN or infinite values (first at sample {first})")
    return data


def _check_labels(path: Path, channel: Channel, where: str, dof_labels: Sequence[str] | None) -> None:
    if dof_labels is not None and channel.label not in dof_labels:
        raise UffError(
            path, where, f"node/direction {channel.label!r} matches no model DOF; model DOFs: {list(dof_labels)[:20]}"
        )


def read_time_history(path: str | Path, *, dof_labels: Sequence[str] | None = None) -> TimeHistory:
    """Read the function-type-1 datasets of a UFF file as one :class:`TimeHistory`.

    ``dof_labels`` (the model's) makes a channel whose node/direction matches no DOF an error.
    Every channel must share the sampling rate, start time and length.
    """
    path = Path(path)
    channels, rows, rate, start, first = [], [], None, None, None
    for dataset in _read_sets(path):
        where = f"channel {dataset.get('rsp_node')}:{dataset.get('rsp_dir')} ({dataset.get('id1', '').strip()})"
        if int(dataset["func_type"]) != 1:
            raise UffError(path, where, f"function type {dataset['func_type']} is not a time response (1)")
        channel, sign = _channel(path, dataset, "rsp_node", "rsp_dir", None, where)
        where = f"channel {channel}"
        _check_labels(path, channel, where, dof_labels)
        data = _check_data(path, dataset, where)
        if not int(dataset.get("abscissa_spacing", 1)):
            raise UffError(path, where, "time abscissa must be evenly spaced")
        increment = float(dataset["abscissa_inc"])
        if not increment > 0:
            raise UffError(path, where, f"time increment must be positive, got {increment}")
        tagged = _RATE_TAG.search(str(dataset.get("id4", "")))
        this_rate = float(tagged.group(1)) if tagged and abs(float(tagged.group(1)) * increment - 1) < 1e-5 else 1.0 / increment
        if rate is None:
            rate, start, first = this_rate, float(dataset["abscissa_min"]), channel
        elif abs(this_rate - rate) > 1e-9 * rate:
            raise UffError(path, where, f"sampling rate {this_rate:.6g} Hz differs from {rate:.6g} Hz of channel {first}")
        if rows and data.size != rows[0].size:
            raise UffError(path, where, f"has {data.size} samples, channel {first} has {rows[0].size}")
        if channel in channels:
            raise UffError(path, where, "appears twice")
        channels.append(channel)
        rows.append(sign * np.asarray(data, dtype=float))
    return TimeHistory(rate, tuple(channels), np.stack(rows), start_time=start)


def read_frfs(
    path: str | Path, *, dof_labels: Sequence[str] | None = None, force_amplitude: float | None = None
) -> list[FrequencyResponse]:
    """Read FRFs (function type 4) and spectra (type 12) of a UFF file.

    Spectra are divided by ``force_amplitude`` [N] (required when the file holds any), their
    reference being the dataset's reference node/direction as a force channel.
    """
    path = Path(path)
    out = []
    for dataset in _read_sets(path):
        where = f"channel {dataset.get('rsp_node')}:{dataset.get('rsp_dir')} ({dataset.get('id1', '').strip()})"
        kind = int(dataset["func_type"])
        if kind not in (4, 12):
            raise UffError(path, where, f"function type {kind} is neither an FRF (4) nor a spectrum (12)")
        response, sign = _channel(path, dataset, "rsp_node", "rsp_dir", None, where)
        reference, ref_sign = _channel(path, dataset, "ref_node", "ref_dir", "force", where)
        where = f"channel {response}"
        _check_labels(path, response, where, dof_labels)
        _check_labels(path, reference, f"reference of {where}", dof_labels)
        values = _check_data(path, dataset, where).astype(complex) * sign * ref_sign
        if kind == 12:
            if force_amplitude is None or not force_amplitude > 0:
                raise UffError(path, where, "a spectrum (function type 12) needs the run's force_amplitude [N] to become an FRF")
            values = values / force_amplitude
        frequency = np.asarray(dataset["x"], dtype=float)
        tagged = re.search(r"torchnnm df=(\S+) f0=(\S+)", str(dataset.get("id4", "")))
        if tagged and int(dataset.get("abscissa_spacing", 0)):
            frequency = float(tagged.group(2)) + np.arange(values.size) * float(tagged.group(1))
        out.append(FrequencyResponse(frequency, values, response, reference))
    return out

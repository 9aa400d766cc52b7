"""The F-16 ground vibration benchmark (Noel & Schoukens 2017): ``.mat`` reader and converter.

Each file holds ``Force`` (1, N) [N] and ``Voltage`` (1, N) [V] at the shaker, ``Acceleration``
(3, N) [m/s^2] and ``Fs`` [Hz] (400). Channels are labelled as DOFs ``"node:3"`` (vertical):
``1:3`` force and acceleration at the excitation point, ``2:3`` the wing next to the payload
interface, ``3:3`` the payload next to the interface. The reference voltage is not kept.

The data folder is ``folder`` when given, else the environment variable ``TORCHNNM_F16_DATA``,
else ``../shared/data/f16_gvt`` next to the repository. Elsewhere, get the files from the
benchmark's public site (the ``nonlinear-benchmarks`` package downloads them); never commit them.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from ..gvt.records import Channel, TimeHistory
from .campaign import Campaign, Run, write_campaign

ENV_VAR = "TORCHNNM_F16_DATA"
CHANNELS = (
    Channel("1:3", "force"),
    Channel("1:3", "acceleration"),
    Channel("2:3", "acceleration"),
    Channel("3:3", "acceleration"),
)
# Benchmark description, Sec. 2: sine-sweep force amplitudes and multisine force RMS [N].
SINE_SWEEP_AMPLITUDE = {1: 4.8, 2: 19.2, 3: 28.8, 4: 57.6, 5: 67.0, 6: 86.0, 7: 95.6}
MULTISINE_RMS = {1: 12.4, 2: 24.6, 3: 36.8, 4: 61.4, 5: 73.6, 6: 85.7, 7: 97.8}
_NAME = re.compile(r"F16Data_(SineSw|FullMSine)_Level(\d)(_Validation)?\.mat$")


class F16DataError(ValueError):
    """The F-16 data folder or a file in it is unusable; the message names the path and the fix."""


@dataclass(frozen=True)
class F16File:
    """One benchmark file: ``kind`` ``"swept_sine"`` or ``"multisine"``, level 1..7, its use."""

    path: Path
    kind: str
    level_number: int
    use: str

    @property
    def level(self) -> str:
        """Free-text level as in the benchmark description (``"95.6 N"``, ``"97.8 N RMS"``)."""
        if self.kind == "swept_sine":
            return f"{SINE_SWEEP_AMPLITUDE[self.level_number]} N"
        return f"{MULTISINE_RMS[self.level_number]} N RMS"


def data_folder(folder: str | Path | None = None) -> Path:
    """The F-16 data folder (argument, then ``$TORCHNNM_F16_DATA``, then the default)."""
    if folder is None:
        folder = os.environ.get(ENV_VAR) or Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "f16_gvt"
    path = Path(folder).resolve()
    if not path.is_dir():
        raise F16DataError(
            f"{path}: F-16 data folder not found; pass it explicitly or set {ENV_VAR} (the files come "
            "from the benchmark's public site, e.g. via the nonlinear-benchmarks package)"
        )
    return path


def list_files(folder: str | Path | None = None) -> list[F16File]:
    """The sine-sweep and full-grid multisine files of the folder, by kind then level."""
    files = []
    for path in sorted(data_folder(folder).glob("F16Data_*.mat")):
        match = _NAME.match(path.name)
        if match:
            kind = "swept_sine" if match.group(1) == "SineSw" else "multisine"
            use = "validation" if match.group(3) else "estimation"
            files.append(F16File(path, kind, int(match.group(2)), use))
    return sorted(files, key=lambda f: (f.kind, f.level_number))


def find_file(kind: str, level_number: int, folder: str | Path | None = None) -> F16File:
    """The file of one ``kind`` (``"swept_sine"`` / ``"multisine"``) and level (1..7)."""
    for file in list_files(folder):
        if file.kind == kind and file.level_number == level_number:
            return file
    raise F16DataError(f"{data_folder(folder)}: no {kind} file for level {level_number}")


def read_f16(path: str | Path) -> TimeHistory:
    """Read one benchmark ``.mat`` file as a :class:`TimeHistory` with :data:`CHANNELS`."""
    path = Path(path)
    if not path.is_file():
        raise F16DataError(f"{path}: file not found")
    try:
        content = scipy.io.loadmat(str(path))
    except (ValueError, OSError, TypeError) as err:
        raise F16DataError(f"{path}: not a readable MATLAB file ({err})") from None
    for key in ("Force", "Acceleration", "Fs"):
        if key not in content:
            raise F16DataError(f"{path}: variable {key!r} missing; expected Force, Acceleration, Fs")
    force = np.asarray(content["Force"], dtype=float).reshape(1, -1)
    acceleration = np.asarray(content["Acceleration"], dtype=float)
    if acceleration.shape != (3, force.shape[1]):
        raise F16DataError(f"{path}: Acceleration must be (3, {force.shape[1]}), got {acceleration.shape}")
    data = np.vstack([force, acceleration])
    for channel, row in zip(CHANNELS, data):
        if not np.all(np.isfinite(row)):
            raise F16DataError(f"{path}: channel {channel} contains NaN or infinite values")
    return TimeHistory(float(np.asarray(content["Fs"]).squeeze()), CHANNELS, data)


def convert_to_campaign(
    manifest: str | Path, folder: str | Path | None = None, *, kinds: tuple[str, ...] = ("swept_sine", "multisine")
) -> Campaign:
    """Write the benchmark as a campaign (manifest + one 58b file per run) at ``manifest``.

    The UFF files go next to the manifest (outside the repository: they are data).
    """
    runs = []
    for file in list_files(folder):
        if file.kind in kinds:
            runs.append(Run(f"{file.path.stem}.uff", file.kind, file.level, read_f16(file.path), use=file.use))
    if not runs:
        raise F16DataError(f"{data_folder(folder)}: no benchmark file of kinds {kinds}")
    campaign = Campaign("f16-gvt-2014", tuple(runs))
    write_campaign(manifest, campaign)
    return campaign

"""Live progress lines, one per branch, on a terminal; silent in CI logs and pipes.

A line reads ``mode1_k3=0.5  E 3.21e+01/1e+02 J  f 0.21349 Hz  ds 0.12  pts 34  63%  ETA 12 s``.
The fraction done is measured against the stop criterion: the larger of the distance covered in
``log(energy)`` towards ``energy_max`` and the share of ``max_points`` used. The ETA extrapolates
the time spent so far over the remaining fraction.

:class:`ProgressBoard` draws the lines; :class:`CsvWatcher` feeds it from the ``branch.csv`` files
of branches computed elsewhere (worker processes, other machines), the store being the truth.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from .branch import read_branch
from .continuation import BranchPoint, StopConfig


def progress_enabled(stream: TextIO) -> bool:
    """Live lines only on a terminal, and never when ``CI`` is set to true."""
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        return False
    return bool(getattr(stream, "isatty", lambda: False)())


@dataclass(frozen=True)
class BranchStatus:
    """Where a branch stands: last ``energy`` [J], ``freq_hz`` [Hz], ``step_size``, ``points``."""

    energy: float
    freq_hz: float
    step_size: float
    points: int
    first_energy: float
    seconds: float
    done: bool = False


def fraction_done(status: BranchStatus, stop: StopConfig) -> float:
    """Share of the way to the stop criterion, in ``[0, 1]``."""
    by_points = status.points / stop.max_points
    by_energy = 0.0
    if math.isfinite(stop.energy_max) and status.first_energy > 0 and status.energy > 0:
        span = math.log(stop.energy_max / status.first_energy)
        if span > 0:
            by_energy = math.log(status.energy / status.first_energy) / span
    return 1.0 if status.done else min(1.0, max(by_points, by_energy, 0.0))


def format_line(name: str, status: BranchStatus, stop: StopConfig) -> str:
    """One progress line (no newline)."""
    fraction = fraction_done(status, stop)
    target = f"/{stop.energy_max:.3g}" if math.isfinite(stop.energy_max) else ""
    if status.done:
        eta = "done"
    elif fraction > 0:
        eta = f"ETA {status.seconds * (1.0 - fraction) / fraction:.0f} s"
    else:
        eta = "ETA ?"
    return (f"{name}  E {status.energy:.3g}{target} J  f {status.freq_hz:.6g} Hz  "
            f"ds {status.step_size:.3g}  pts {status.points}  {100 * fraction:3.0f}%  {eta}")


class ProgressBoard:
    """One live line per branch, redrawn in place; does nothing when disabled.

    Parameters
    ----------
    names : branch names, in display order
    stop : the stop criterion the branches run to
    stream : where to draw (default stderr, so stdout stays a clean log)
    enabled : force on/off; default :func:`progress_enabled` of ``stream``
    """

    def __init__(self, names: list[str], stop: StopConfig, *, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.names = list(names)
        self.stop = stop
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = progress_enabled(self.stream) if enabled is None else enabled
        self._status: dict[str, BranchStatus] = {}
        self._drawn = 0
        self._lock = threading.Lock()

    def update(self, name: str, status: BranchStatus) -> None:
        with self._lock:
            self._status[name] = status
            self._draw()

    def point_callback(self, name: str) -> PointCallback:
        """An ``on_point`` hook that updates the line of ``name`` from each accepted point."""
        return PointCallback(self, name)

    def close(self) -> None:
        with self._lock:
            self._draw()
            if self.enabled and self._drawn:
                self.stream.write("\n")
                self.stream.flush()
            self._drawn = 0

    def _draw(self) -> None:
        if not self.enabled:
            return
        lines = [format_line(name, self._status[name], self.stop)
                 for name in self.names if name in self._status]
        if not lines:
            return
        if self._drawn > 1:
            self.stream.write(f"\x1b[{self._drawn - 1}F")
        else:
            self.stream.write("\r")
        self.stream.write("\n".join(f"{line}\x1b[K" for line in lines))
        self.stream.flush()
        self._drawn = len(lines)


class PointCallback:
    """Feeds one branch's points to a :class:`ProgressBoard` (picklable, no closure)."""

    def __init__(self, board: ProgressBoard, name: str) -> None:
        self.board = board
        self.name = name
        self._began = time.perf_counter()
        self._first_energy: float | None = None

    def __call__(self, point: BranchPoint) -> None:
        if self._first_energy is None:
            self._first_energy = point.energy
        self.board.update(self.name, BranchStatus(
            point.energy, point.freq_hz, point.step_size, point.index + 1, self._first_energy,
            time.perf_counter() - self._began))


class CsvWatcher:
    """Background thread that polls branch folders and updates a board from their ``branch.csv``.

    directories : branch name -> branch folder;  interval : seconds between polls
    """

    def __init__(self, board: ProgressBoard, directories: Mapping[str, Path], *, interval: float = 1.0) -> None:
        self.board = board
        self.directories = dict(directories)
        self.interval = interval
        self._stop = threading.Event()
        self._began = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="torchnnm-progress", daemon=True)

    def __enter__(self) -> CsvWatcher:
        if self.board.enabled:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.board.enabled:
            self.poll()
        self.board.close()

    def poll(self) -> None:
        """Read every branch folder once and update its line."""
        for name, directory in self.directories.items():
            if not (directory / "branch.csv").is_file():
                continue
            try:
                branch = read_branch(directory)
            except (OSError, ValueError, KeyError):
                continue  # a file being replaced right now; the next poll reads it
            if len(branch) == 0:
                continue
            self.board.update(name, BranchStatus(
                float(branch.energy[-1]), float(branch.freq_hz[-1]),
                float(branch.table["step_size"][-1]), len(branch), float(branch.energy[0]),
                time.perf_counter() - self._began, bool(branch.meta.get("complete", False))))

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.poll()

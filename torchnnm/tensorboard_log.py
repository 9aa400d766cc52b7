"""TensorBoard logging of a branch, one run directory per branch so TensorBoard overlays them.

Per continuation step (``global_step`` = point index) the scalars

    branch/energy [J], branch/log10_energy, branch/freq_hz [Hz], branch/period [s],
    branch/step_size, branch/newton_iters, branch/residual, branch/rhs_evals,
    stability/max_abs_multiplier, stability/trivial_drift     (when the point carries Floquet data)

the frequency-energy plot so far as the image ``fep`` every ``fep_every`` points (and at the end),
and every event (fold, bp, pd, ns) as text under ``events``. Events are flushed after each point,
so a killed run loses nothing that its ``branch.csv`` holds; the CSV/npz store stays the source of
truth and :meth:`BranchLogger.resume` makes the log agree with it after a restart.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .branch import Branch
from .continuation import BranchPoint
from .plotting import FepCurve, plot_fep

SCALAR_TAGS = (
    "branch/energy",
    "branch/log10_energy",
    "branch/freq_hz",
    "branch/period",
    "branch/step_size",
    "branch/newton_iters",
    "branch/residual",
    "branch/rhs_evals",
)
STABILITY_TAGS = ("stability/max_abs_multiplier", "stability/trivial_drift")


class BranchLogger:
    """Callable ``on_point`` hook that writes one branch's TensorBoard events to ``logdir``.

    Parameters
    ----------
    logdir : the branch's run directory (created)
    label : curve label and image title
    fep_every : log the FEP image every this many points
    """

    def __init__(self, logdir: str | Path, *, label: str, fep_every: int = 5, purge_step: int = 0) -> None:
        if fep_every < 1:
            raise ValueError(f"fep_every must be >= 1, got {fep_every}")
        self.logdir = Path(logdir)
        self.label = label
        self.fep_every = fep_every
        self._energy: list[float] = []
        self._freq_hz: list[float] = []
        self._last_step = purge_step - 1
        self._fep_step = -1
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise ImportError("TensorBoard logging needs the 'tensorboard' package: pip install tensorboard "
                              "(or turn it off: output.tensorboard = false / no --logdir)") from None
        # TensorBoard hides every earlier event at step >= purge_step (0: a fresh branch starts clean).
        self._writer = SummaryWriter(str(self.logdir), purge_step=purge_step)

    @classmethod
    def resume(cls, logdir: str | Path, stored: Branch, *, label: str, fep_every: int = 5) -> BranchLogger:
        """Continue the log of a branch whose first ``len(stored)`` points are already stored.

        The last stored point is logged again from the CSV and TensorBoard is told to hide any
        event at or after its step, so every step appears exactly once whether or not the killed
        run had flushed it (its multiplier scalars are logged only if the CSV has them).
        """
        count = len(stored)
        last = int(stored.table["point"][count - 1])
        logger = cls(logdir, label=label, fep_every=fep_every, purge_step=last)
        logger._energy = [float(e) for e in stored.energy[: count - 1]]
        logger._freq_hz = [float(f) for f in stored.freq_hz[: count - 1]]
        table = {key: float(values[count - 1]) for key, values in stored.table.items()
                 if values.dtype != object}
        logger._log_scalars(last, table, float(stored.period[count - 1]))
        if not math.isnan(table.get("max_abs_multiplier", math.nan)):
            logger._writer.add_scalar(STABILITY_TAGS[0], table["max_abs_multiplier"], last)
            logger._writer.add_scalar(STABILITY_TAGS[1], table["trivial_drift"], last)
        logger._finish_step(last, float(stored.energy[count - 1]), float(stored.freq_hz[count - 1]))
        return logger

    def __call__(self, point: BranchPoint) -> None:
        table = {"energy": point.energy, "freq_hz": point.freq_hz, "step_size": point.step_size,
                 "newton_iters": point.newton_iters, "residual": point.residual,
                 "rhs_evals": point.n_rhs_evals}
        self._log_scalars(point.index, table, point.period)
        floquet = getattr(point, "floquet", None)
        if floquet is not None:
            self._writer.add_scalar(STABILITY_TAGS[0], floquet.max_modulus, point.index)
            self._writer.add_scalar(STABILITY_TAGS[1], floquet.trivial_drift, point.index)
        for event in getattr(point, "events", ()):
            self._writer.add_text(
                "events",
                f"**{event.type}** ({event.status}) after point {event.after_point}: {event.detail}; "
                f"energy {event.energy:.6g} J, frequency {event.freq_hz:.6g} Hz",
                point.index,
            )
        self._finish_step(point.index, point.energy, point.freq_hz)

    def close(self, stop_reason: str | None = None) -> None:
        """Log the final FEP and the stop reason, and close the event file."""
        if self._energy and self._fep_step != self._last_step:
            self._log_fep(self._last_step)
        if stop_reason is not None:
            self._writer.add_text("stop_reason", stop_reason, max(self._last_step, 0))
        self._writer.close()

    def _log_scalars(self, step: int, table: dict[str, float], period: float) -> None:
        add = self._writer.add_scalar
        add("branch/energy", table["energy"], step)
        add("branch/log10_energy", math.log10(table["energy"]) if table["energy"] > 0 else math.nan, step)
        add("branch/freq_hz", table["freq_hz"], step)
        add("branch/period", period, step)
        add("branch/step_size", table["step_size"], step)
        add("branch/newton_iters", table["newton_iters"], step)
        add("branch/residual", table["residual"], step)
        add("branch/rhs_evals", table["rhs_evals"], step)

    def _finish_step(self, step: int, energy: float, freq_hz: float) -> None:
        self._energy.append(energy)
        self._freq_hz.append(freq_hz)
        self._last_step = step
        if len(self._energy) % self.fep_every == 0:
            self._log_fep(step)
        self._writer.flush()

    def _log_fep(self, step: int) -> None:
        from matplotlib.image import imread  # matplotlib only when a plot is logged

        path = plot_fep([FepCurve(self.label, np.array(self._energy), np.array(self._freq_hz))],
                        self.logdir / "fep_so_far.png", title=self.label)
        image = imread(path)[..., :3]
        self._writer.add_image("fep", image, step, dataformats="HWC")
        self._fep_step = step

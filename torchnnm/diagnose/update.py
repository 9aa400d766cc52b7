"""Write the updated model file: the original model plus the added effect and linear corrections."""
from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..io.model_file import read_toml
from ..model import StructuralModel


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, np.floating, np.integer)):
        return repr(float(value)) if isinstance(value, (float, np.floating)) else str(int(value))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _table(header: str, table: Mapping[str, Any]) -> list[str]:
    return [header] + [f"{key} = {_value(value)}" for key, value in table.items()]


def modal_damping_ratios(model: StructuralModel) -> np.ndarray:
    """``zeta_j = phi_j' C phi_j / (2 w_j)`` of the mass-normalised linear modes."""
    modes = model.linear_modes()
    modal = modes.shapes.T @ model.damping.numpy() @ modes.shapes
    return np.diag(modal) / (2.0 * np.clip(modes.omega, 1e-300, None))


def write_updated_model(
    source: Path,
    target: Path,
    model: StructuralModel,
    *,
    elements: Sequence[Mapping[str, Any]] = (),
    stiffness_changes: Sequence[tuple[Sequence[str], float]] = (),
    damping_changes: Sequence[float] | None = None,
    comment: str = "",
    calibrated: bool = False,
) -> None:
    """Write ``target``: ``source`` re-emitted with the changes.

    elements : ``[[nonlinearity]]`` tables to add (``type``, ``dofs``, parameters)
    stiffness_changes : ``(labels, k)`` linear springs [N/m] folded into the stiffness matrix
    damping_changes : per-mode damping ratio changes (ascending modes), written as ``[damping].modal``
    calibrated : ``model``'s linear part differs from ``source``'s (a linear calibration): its stiffness
        matrix and modal damping ratios are written
    """
    document = read_toml(source)
    model_table = dict(document["model"])
    for key in ("mass", "stiffness"):
        if isinstance(model_table.get(key), str):
            original = (source.parent / model_table[key]).resolve()
            model_table[key] = os.path.relpath(original, target.parent.resolve())
    if stiffness_changes or calibrated:
        stiffness = model.stiffness.detach().numpy().copy()
        for labels, k in stiffness_changes:
            b = np.zeros(model.n_dofs)
            b[model.dof_index(labels[0])] = 1.0
            if len(labels) == 2:
                b[model.dof_index(labels[1])] = -1.0
            stiffness += k * np.outer(b, b)
        model_table["stiffness"] = stiffness.tolist()
    lines = [f"# {line}" for line in comment.splitlines()] + _table("[model]", model_table)
    damping = document.get("damping")
    if calibrated or (damping_changes is not None and np.any(np.asarray(damping_changes) != 0)):
        ratios = modal_damping_ratios(model) + (0.0 if damping_changes is None else np.asarray(damping_changes))
        damping = {"modal": [float(r) for r in np.clip(ratios, 0.0, None)]}
    if damping is not None:
        lines += [""] + _table("[damping]", damping)
    for table in list(document.get("nonlinearity", [])) + [dict(element) for element in elements]:
        lines += [""] + _table("[[nonlinearity]]", table)
    target.write_text("\n".join(lines) + "\n")

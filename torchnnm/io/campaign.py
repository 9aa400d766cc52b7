"""Campaign manifests: a TOML list of test runs, each a UFF 58 file, simulated or measured alike.

Format (key names shared with other tools)::

    [campaign]
    name = "gvt-2026"
    [[run]]
    file = "sweep_level3.uff"   # path relative to the manifest
    kind = "swept_sine"         # swept_sine | stepped_sine | multisine | free_decay | random | frf
    level = "28.8 N"            # free text; runs with the same kind form a level series
    force_amplitude = 28.8      # N; required for kind = "stepped_sine" / "frf"
    use = "estimation"          # optional: "estimation" | "validation"

``stepped_sine`` and ``frf`` runs hold FRFs (function types 4, or 12 spectra divided by
``force_amplitude``); every other kind holds time histories (function type 1).
"""
from __future__ import annotations

import json
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..gvt.records import FrequencyResponse, TimeHistory
from .uff import read_frfs, read_time_history, write_frfs, write_time_history

KINDS = ("swept_sine", "stepped_sine", "multisine", "free_decay", "random", "frf")
FRF_KINDS = ("stepped_sine", "frf")
USES = ("estimation", "validation")
_RUN_KEYS = {"file", "kind", "level", "force_amplitude", "use"}


class CampaignError(ValueError):
    """A manifest is invalid; the message starts with ``FILE: KEY:`` and says what is expected."""

    def __init__(self, path: Path | str, key: str, message: str) -> None:
        super().__init__(f"{path}: {key}: {message}")
        self.path = str(path)
        self.key = key


@dataclass(frozen=True)
class Run:
    """One test run of a campaign.

    Attributes
    ----------
    file : UFF file, relative to the manifest
    kind : one of :data:`KINDS`
    level : free-text level (``"28.8 N"``)
    data : a :class:`TimeHistory`, or a tuple of FRFs for ``stepped_sine`` / ``frf`` runs
    force_amplitude : controlled force amplitude [N] (required for ``stepped_sine`` / ``frf``)
    use : ``"estimation"``, ``"validation"`` or ``None``
    """

    file: str
    kind: str
    level: str
    data: TimeHistory | tuple[FrequencyResponse, ...]
    force_amplitude: float | None = None
    use: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind in FRF_KINDS and self.force_amplitude is None:
            raise ValueError(f"a {self.kind} run needs force_amplitude [N]")
        if self.use is not None and self.use not in USES:
            raise ValueError(f"use must be one of {USES} or None, got {self.use!r}")
        if (self.kind in FRF_KINDS) == isinstance(self.data, TimeHistory):
            raise ValueError(f"a {self.kind} run holds {'FRFs' if self.kind in FRF_KINDS else 'a TimeHistory'}")


@dataclass(frozen=True)
class Campaign:
    """A named list of runs."""

    name: str
    runs: tuple[Run, ...]

    def level_series(self, kind: str) -> list[Run]:
        """The runs of one ``kind``, in manifest order (a level series)."""
        return [run for run in self.runs if run.kind == kind]


def _string(path: Path, where: str, table: dict[str, Any], key: str, required: bool = True) -> str | None:
    if key not in table:
        if required:
            raise CampaignError(path, f"{where}.{key}", "missing required key (a string)")
        return None
    if not isinstance(table[key], str):
        raise CampaignError(path, f"{where}.{key}", f"must be a string, got {table[key]!r}")
    return table[key]


def read_campaign(path: str | Path, *, dof_labels: Sequence[str] | None = None) -> Campaign:
    """Read a manifest and every run's UFF file (channels checked against ``dof_labels``)."""
    path = Path(path)
    if not path.is_file():
        raise CampaignError(path, "(file)", "manifest not found")
    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise CampaignError(path, "(syntax)", f"not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise CampaignError(path, "(file)", f"not a UTF-8 text file (byte {err.start}: {err.reason}); a campaign "
                                            "manifest is TOML text") from None
    header = document.get("campaign", {})
    if not isinstance(header, dict):
        raise CampaignError(path, "[campaign]", "must be a table with 'name'")
    name = _string(path, "[campaign]", header, "name", required=False) or path.stem
    tables = document.get("run")
    if not isinstance(tables, list) or not tables:
        raise CampaignError(path, "[[run]]", "the manifest must list at least one [[run]] table")
    runs = []
    for number, table in enumerate(tables):
        where = f"run[{number}]"
        if not isinstance(table, dict):
            raise CampaignError(path, where, f"must be a [[run]] table with 'file' and 'kind', got {table!r}")
        unknown = sorted(set(table) - _RUN_KEYS)
        if unknown:
            raise CampaignError(path, f"{where}.{unknown[0]}", f"unknown key; allowed: {sorted(_RUN_KEYS)}")
        file = _string(path, where, table, "file")
        kind = _string(path, where, table, "kind")
        if kind not in KINDS:
            raise CampaignError(path, f"{where}.kind", f"must be one of {list(KINDS)}, got {kind!r}")
        level = _string(path, where, table, "level")
        use = _string(path, where, table, "use", required=False)
        if use is not None and use not in USES:
            raise CampaignError(path, f"{where}.use", f"must be one of {list(USES)}, got {use!r}")
        amplitude = table.get("force_amplitude")
        if amplitude is not None and (
            isinstance(amplitude, bool) or not isinstance(amplitude, (int, float)) or not amplitude > 0
        ):
            raise CampaignError(path, f"{where}.force_amplitude", f"must be a positive number [N], got {amplitude!r}")
        if kind in FRF_KINDS and amplitude is None:
            raise CampaignError(path, f"{where}.force_amplitude", f"required for kind = {kind!r} (the controlled force [N])")
        data_path = path.parent / file
        if not data_path.is_file():
            raise CampaignError(path, f"{where}.file", f"data file {str(data_path)!r} not found")
        if kind in FRF_KINDS:
            data: TimeHistory | tuple[FrequencyResponse, ...] = tuple(
                read_frfs(data_path, dof_labels=dof_labels, force_amplitude=amplitude)
            )
        else:
            data = read_time_history(data_path, dof_labels=dof_labels)
        runs.append(Run(file, kind, level, data, None if amplitude is None else float(amplitude), use))
    return Campaign(name, tuple(runs))


def write_campaign(path: str | Path, campaign: Campaign, *, binary: bool = True) -> None:
    """Write the manifest at ``path`` and each run's UFF file next to it (58b when ``binary``)."""
    path = Path(path)
    lines = ["[campaign]", f"name = {json.dumps(campaign.name)}"]
    for run in campaign.runs:
        target = path.parent / run.file
        target.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(run.data, TimeHistory):
            write_time_history(target, run.data, binary=binary)
        else:
            write_frfs(target, run.data, binary=binary)
        lines += ["", "[[run]]", f"file = {json.dumps(run.file)}", f"kind = {json.dumps(run.kind)}",
                  f"level = {json.dumps(run.level)}"]
        if run.force_amplitude is not None:
            lines.append(f"force_amplitude = {float(run.force_amplitude)!r}")
        if run.use is not None:
            lines.append(f"use = {json.dumps(run.use)}")
    path.write_text("\n".join(lines) + "\n")

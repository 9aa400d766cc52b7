"""Experiment configs: one TOML file names the model, the modes, a parameter sweep, the settings.

Example (``experiments/twodof_fep.toml``)::

    [experiment]
    name = "twodof_fep"
    model = "twodof"            # model TOML, relative to this file, or a built-in example name
    modes = [1, 2]
    phase = "velocity"          # or "orthogonal"
    shooting = "whole"          # or "brake": half-period shooting of orbits that start at rest
    seed = 0

    [continuation]              # step-size rule and controller settings (ds, ds_min, ds_max, ...)
    ds = 0.05
    [newton]                    # corrector: tol, max_iterations, divergence_factor
    tol = 1e-9
    [stop]                      # energy_max, energy_min, freq_min_hz, freq_max_hz, max_points
    energy_max = 100.0
    [integrator]                # name from the registry, then that integrator's options
    name = "fixed_dopri8"         # or "torchdiffeq" (method = "dopri8", ...), "modal_splitting"
    rtol = 1e-11
    [sweep]                     # optional: one branch per mode and value
    parameter = "nonlinearity[0].k3"    # or "stiffness_scale" (factor on the linear K)
    values = [0.25, 0.5, 1.0]
    [output]
    dir = "runs/twodof_fep"     # relative to the working directory
    tensorboard = true          # event files in DIR/tensorboard/<branch>/
    fep_every = 5               # FEP-so-far image every this many points
    [batch]
    workers = 2                 # local Dask worker processes; 0 runs the branches one by one here
    threads = 1                 # torch threads per branch
    scheduler = ""              # address of a running Dask scheduler ("" = local cluster)

The tables ``[continuation]``, ``[newton]`` and ``[stop]`` take exactly the fields of
:class:`~torchnnm.continuation.ContinuationConfig` (with its ``step`` fields in ``[continuation]``),
and any further settings dataclass the controller gains gets its own table under its field name,
so new options are configurable without touching this module. Every problem (unknown key, wrong
type, missing model file, invalid value, sweep parameter the model lacks) raises one
:class:`ExperimentConfigError` naming the file and the key, before any computation starts.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import platform
import random
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from .continuation import ContinuationConfig, StepSizeConfig
from .elements import ELEMENT_TYPES, ElementSpecError
from .examples import example_path, list_examples
from .integrators import DEFAULT_INTEGRATOR, INTEGRATORS, AbstractIntegrator, make_integrator
from .io import ModelFileError, load_model
from .io.model_file import read_toml
from .model import StructuralModel

_SWEEP_PATTERN = re.compile(r"^nonlinearity\[(\d+)\]\.(\w+)$")


class ExperimentConfigError(ValueError):
    """An experiment config is invalid; the message reads ``FILE: KEY: what is expected``."""

    def __init__(self, path: Path | str, key: str, message: str) -> None:
        super().__init__(f"{path}: {key}: {message}")
        self.path = str(path)
        self.key = key


@dataclass(frozen=True)
class SweepConfig:
    """One branch per value of ``parameter`` (``"stiffness_scale"`` or ``"nonlinearity[i].KEY"``)."""

    parameter: str
    values: tuple[float, ...]

    @property
    def label(self) -> str:
        """Short name used in branch names, e.g. ``k3`` for ``nonlinearity[0].k3``."""
        return self.parameter.rsplit(".", 1)[-1]


@dataclass(frozen=True)
class OutputConfig:
    """Where results go. ``dir`` is relative to the working directory; ``fep_every`` in points."""

    dir: Path
    tensorboard: bool = True
    fep_every: int = 5


@dataclass(frozen=True)
class BatchConfig:
    """How branches run: ``workers`` local processes (0: serially in this process), ``threads``
    torch threads per branch, ``scheduler`` address of a running Dask scheduler ("" = local)."""

    workers: int = 2
    threads: int = 1
    scheduler: str = ""


@dataclass(frozen=True)
class BranchSpec:
    """One branch of an experiment: a mode (1-based) and, with a sweep, a parameter value."""

    name: str
    mode: int
    value: float | None


@dataclass(frozen=True)
class ExperimentConfig:
    """A validated experiment; build it with :func:`load_experiment`.

    source : the config file;  model_path : the model TOML;  modes : 1-based mode numbers
    phase, shooting : phase condition and shooting residual (:func:`~torchnnm.nnm.compute_branch`)
    energy_start : energy of each branch's first point [J] (``None``: the automatic start)
    overrides : the ``--set`` assignments (``"TABLE.KEY=VALUE"``) applied, in order
    """

    source: Path
    name: str
    model_path: Path
    modes: tuple[int, ...]
    phase: Literal["velocity", "orthogonal"]
    shooting: Literal["whole", "brake"]
    energy_start: float | None
    seed: int
    continuation: ContinuationConfig
    integrator_name: str
    integrator_options: tuple[tuple[str, Any], ...]
    sweep: SweepConfig | None
    output: OutputConfig
    batch: BatchConfig
    overrides: tuple[str, ...] = ()

    def branches(self) -> list[BranchSpec]:
        """Modes x sweep values, in that nesting order."""
        if self.sweep is None:
            return [BranchSpec(f"mode{mode}", mode, None) for mode in self.modes]
        return [BranchSpec(f"mode{mode}_{self.sweep.label}={value:g}", mode, value)
                for mode in self.modes for value in self.sweep.values]

    def make_integrator(self) -> AbstractIntegrator:
        return make_integrator(self.integrator_name, **dict(self.integrator_options))

    def build_model(self, value: float | None = None) -> StructuralModel:
        """The model of one branch: the model file with the sweep parameter set to ``value``."""
        model = load_model(self.model_path)
        if self.sweep is None or value is None:
            return model
        return apply_parameter(model, self.model_path, self.sweep.parameter, value)

    def resolved(self) -> dict[str, Any]:
        """Every setting, defaults included, as plain JSON-ready tables (saved next to results)."""
        continuation = self.continuation
        tables: dict[str, Any] = {
            "experiment": {"name": self.name, "model": str(self.model_path), "modes": list(self.modes),
                           "phase": self.phase, "shooting": self.shooting, "energy_start": self.energy_start, "seed": self.seed},
            "continuation": {**_as_plain(continuation.step), **{
                f.name: _as_plain(getattr(continuation, f.name))
                for f in dataclasses.fields(continuation) if f.name not in _nested_fields()}},
        }
        for name in _nested_fields():
            if name != "step":
                tables[name] = _as_plain(getattr(continuation, name))
        tables["integrator"] = {"name": self.integrator_name, **dict(self.integrator_options)}
        if self.sweep is not None:
            tables["sweep"] = {"parameter": self.sweep.parameter, "values": list(self.sweep.values)}
        tables["output"] = {"dir": str(self.output.dir), "tensorboard": self.output.tensorboard,
                            "fep_every": self.output.fep_every}
        tables["batch"] = _as_plain(self.batch)
        return tables


def versions() -> dict[str, str]:
    """Versions of torchnnm and of what decides its numbers, stored with every run."""
    try:
        own = importlib.metadata.version("torchnnm")
    except importlib.metadata.PackageNotFoundError:
        own = "unknown (not installed)"
    return {"torchnnm": own, "torch": torch.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's generators (the continuation itself uses none)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def parameter_target(model_path: Path, parameter: str) -> tuple[int, dict[str, Any]] | None:
    """``None`` for ``"stiffness_scale"``, else the element index and a copy of its model-file table.

    Raises ``ValueError`` when the model file has no such element or key.
    """
    if parameter == "stiffness_scale":
        return None
    match = _SWEEP_PATTERN.match(parameter)
    if match is None:
        raise ValueError(f"sweep parameter must be 'stiffness_scale' or 'nonlinearity[i].KEY', got {parameter!r}")
    index, key = int(match.group(1)), match.group(2)
    tables = read_toml(model_path).get("nonlinearity", [])
    if not index < len(tables):
        raise ValueError(f"{parameter}: the model file has {len(tables)} [[nonlinearity]] table(s)")
    spec = dict(tables[index])
    if key not in spec or key in ("type", "dofs"):
        raise ValueError(f"{parameter}: [[nonlinearity]] {index} ({spec.get('type')}) has no numeric key "
                         f"{key!r}; its keys: {sorted(set(spec) - {'type', 'dofs'})}")
    return index, spec


def apply_parameter(
    model: StructuralModel, model_path: Path, parameter: str, value: float
) -> StructuralModel:
    """Copy of ``model`` with one parameter changed.

    ``"stiffness_scale"`` multiplies the linear stiffness matrix by ``value``;
    ``"nonlinearity[i].KEY"`` rebuilds the ``i``-th ``[[nonlinearity]]`` element of the model file
    with ``KEY = value`` (validated by the element's own ``from_spec``).
    """
    target = parameter_target(model_path, parameter)
    if target is None:
        if not value > 0:
            raise ValueError(f"stiffness_scale must be positive, got {value}")
        return StructuralModel(model.mass, value * model.stiffness, list(model.elements),
                               dof_labels=model.dof_labels, name=model.name)
    index, spec = target
    spec[parameter.rsplit(".", 1)[1]] = value

    def resolve_dof(label: str, _key: str) -> int:
        return model.dof_index(label)

    try:
        element = ELEMENT_TYPES[spec["type"]].from_spec(spec, resolve_dof, model.n_dofs)
    except ElementSpecError as err:
        raise ValueError(f"{parameter} = {value}: {err}") from None
    elements = list(model.elements)
    elements[index] = element
    return StructuralModel(model.mass, model.stiffness, elements,
                           dof_labels=model.dof_labels, name=model.name)


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Read, override (``"table.key=value"``, value in TOML syntax or a bare string) and validate.

    Everything is checked here, the model file loaded and every sweep variant built once, so a
    bad config fails before any branch is computed.
    """
    path = Path(path)
    try:
        with path.open("rb") as handle:
            document = tomllib.load(handle)
    except FileNotFoundError:
        raise ExperimentConfigError(path, "(file)", "experiment config not found") from None
    except tomllib.TOMLDecodeError as err:
        raise ExperimentConfigError(path, "(syntax)", f"not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise ExperimentConfigError(path, "(file)", f"not a UTF-8 text file (byte {err.start}: {err.reason}); an "
                                                    "experiment config is TOML text") from None
    except IsADirectoryError:
        raise ExperimentConfigError(path, "(file)", "is a folder, not an experiment config") from None
    schema = _schema()
    unknown = sorted(set(document) - set(schema))
    if unknown:
        raise ExperimentConfigError(path, f"[{unknown[0]}]", f"unknown table; allowed: {sorted(schema)}")
    origins: dict[str, str] = {}
    for assignment in overrides:
        key, value = _parse_override(path, assignment, schema)
        table, name = key.split(".", 1)
        document.setdefault(table, {})[name] = value
        origins[key] = f"{key} (from --set)"
    reader = _Reader(path, origins)
    for table, content in document.items():
        if not isinstance(content, dict):
            raise ExperimentConfigError(path, table, "must be a table ([" + table + "])")
        if table != "integrator":
            allowed = schema[table]
            for key in content:
                if key not in allowed:
                    raise ExperimentConfigError(
                        path, reader.where(table, key), f"unknown key; allowed: {sorted(allowed)}")
    config = dataclasses.replace(_build(reader, document), overrides=tuple(overrides))
    _check_model(reader, config)
    return config


def _schema() -> dict[str, dict[str, Any]]:
    """Table -> key -> type hint, for every table but ``[integrator]`` (checked per integrator)."""
    continuation_hints = typing.get_type_hints(ContinuationConfig)
    schema: dict[str, dict[str, Any]] = {
        "experiment": {"name": str, "model": str, "modes": tuple[int, ...],
                       "phase": Literal["velocity", "orthogonal"], "shooting": Literal["whole", "brake"],
                       "energy_start": float, "seed": int},
        "continuation": {**typing.get_type_hints(StepSizeConfig), **{
            name: hint for name, hint in continuation_hints.items() if name not in _nested_fields()}},
        "sweep": {"parameter": str, "values": tuple[float, ...]},
        "output": {"dir": str, "tensorboard": bool, "fep_every": int},
        "batch": typing.get_type_hints(BatchConfig),
        "integrator": {"name": str},
    }
    for name in _nested_fields():
        if name != "step":
            schema[name] = typing.get_type_hints(continuation_hints[name])
    return schema


def _nested_fields() -> tuple[str, ...]:
    """Fields of ContinuationConfig that are settings dataclasses themselves (step, newton, ...)."""
    hints = typing.get_type_hints(ContinuationConfig)
    return tuple(name for name, hint in hints.items() if dataclasses.is_dataclass(hint))


class _Reader:
    """Reads typed values out of the document, naming the file and key in every error."""

    def __init__(self, path: Path, origins: Mapping[str, str]) -> None:
        self.path = path
        self.origins = origins

    def where(self, table: str, key: str) -> str:
        return self.origins.get(f"{table}.{key}", f"{table}.{key}")

    def fail(self, table: str, key: str, message: str) -> ExperimentConfigError:
        return ExperimentConfigError(self.path, self.where(table, key), message)

    def value(self, document: Mapping[str, Any], table: str, key: str, hint: Any, default: Any) -> Any:
        content = document.get(table, {})
        if key not in content:
            if default is dataclasses.MISSING:
                raise self.fail(table, key, f"missing; give {_describe(hint)}")
            return default
        try:
            return _coerce(content[key], hint)
        except TypeError:
            raise self.fail(table, key, f"must be {_describe(hint)}, got {content[key]!r}") from None

    def dataclass(self, document: Mapping[str, Any], table: str, cls: type, **extra: Any) -> Any:
        hints = typing.get_type_hints(cls)
        content = document.get(table, {})
        values = {}
        for f in dataclasses.fields(cls):
            if f.name in extra or (f.name not in content and f.default_factory is not dataclasses.MISSING):
                continue
            values[f.name] = self.value(document, table, f.name, hints[f.name], f.default)
        try:
            return cls(**values, **extra)
        except ValueError as err:
            key = next((k for k in document.get(table, {}) if k in str(err)), "(values)")
            raise self.fail(table, key, str(err)) from None


def _build(reader: _Reader, document: Mapping[str, Any]) -> ExperimentConfig:
    path = reader.path
    schema = _schema()
    experiment = {key: reader.value(document, "experiment", key, hint, default)
                  for key, hint, default in [
                      ("name", str, path.stem), ("model", str, dataclasses.MISSING),
                      ("modes", schema["experiment"]["modes"], dataclasses.MISSING),
                      ("phase", schema["experiment"]["phase"], "velocity"),
                      ("shooting", schema["experiment"]["shooting"], "whole"),
                      ("energy_start", float, None), ("seed", int, 0)]}
    if not experiment["modes"] or any(m < 1 for m in experiment["modes"]):
        raise reader.fail("experiment", "modes", f"must be a non-empty list of mode numbers >= 1, got "
                                                 f"{list(experiment['modes'])}")
    if experiment["energy_start"] is not None and not experiment["energy_start"] > 0:
        raise reader.fail("experiment", "energy_start", f"must be positive [J], got {experiment['energy_start']}")
    nested = {name: reader.dataclass(document, name, typing.get_type_hints(ContinuationConfig)[name])
              for name in _nested_fields() if name != "step"}
    step = reader.dataclass(document, "continuation", StepSizeConfig)
    continuation_table = {k: v for k, v in document.get("continuation", {}).items()
                          if k not in typing.get_type_hints(StepSizeConfig)}
    continuation = reader.dataclass({"continuation": continuation_table}, "continuation",
                                    ContinuationConfig, step=step, **nested)
    integrator_name, integrator_options = _integrator(reader, document.get("integrator", {}))
    sweep = None
    if "sweep" in document:
        sweep = reader.dataclass(document, "sweep", SweepConfig)
        if not sweep.values:
            raise reader.fail("sweep", "values", "must hold at least one value")
    output = OutputConfig(
        dir=Path(reader.value(document, "output", "dir", str, f"runs/{experiment['name']}")),
        tensorboard=reader.value(document, "output", "tensorboard", bool, True),
        fep_every=reader.value(document, "output", "fep_every", int, 5),
    )
    if output.fep_every < 1:
        raise reader.fail("output", "fep_every", f"must be >= 1, got {output.fep_every}")
    batch = reader.dataclass(document, "batch", BatchConfig)
    if batch.workers < 0 or batch.threads < 1:
        key = "workers" if batch.workers < 0 else "threads"
        raise reader.fail("batch", key, f"need workers >= 0 and threads >= 1, got {getattr(batch, key)}")
    return ExperimentConfig(
        source=path, name=experiment["name"], model_path=_model_path(reader, experiment["model"]),
        modes=experiment["modes"], phase=experiment["phase"], shooting=experiment["shooting"], energy_start=experiment["energy_start"],
        seed=experiment["seed"], continuation=continuation, integrator_name=integrator_name,
        integrator_options=integrator_options, sweep=sweep, output=output, batch=batch,
    )


def _unnamed_integrator(table: Mapping[str, Any]) -> str:
    """The integrator of a table without ``name``: the default, or torchdiffeq when an option is one
    that only torchdiffeq has (``method``, ``atol``: files written when torchdiffeq was the default)."""
    def options_of(name: str) -> set[str]:
        return {f.name for f in dataclasses.fields(INTEGRATORS[name]) if f.init}

    if set(table) & (options_of("torchdiffeq") - options_of(DEFAULT_INTEGRATOR)):
        return "torchdiffeq"
    return DEFAULT_INTEGRATOR


def _integrator(reader: _Reader, table: Mapping[str, Any]) -> tuple[str, tuple[tuple[str, Any], ...]]:
    name = reader.value({"integrator": table}, "integrator", "name", str, _unnamed_integrator(table))
    if name not in INTEGRATORS:
        raise reader.fail("integrator", "name", f"unknown integrator {name!r}; available: {sorted(INTEGRATORS)}")
    cls = INTEGRATORS[name]
    options = {k: v for k, v in table.items() if k != "name"}
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls)
        allowed = {f.name for f in dataclasses.fields(cls) if f.init}
        for key, value in options.items():
            if key not in allowed:
                raise reader.fail("integrator", key, f"unknown option of integrator {name!r}; allowed: "
                                                     f"{sorted(allowed | {'name'})}")
            try:
                options[key] = _coerce(value, hints[key])
            except TypeError:
                raise reader.fail("integrator", key, f"must be {_describe(hints[key])}, got {value!r}") from None
    try:
        make_integrator(name, **options)
    except ValueError as err:
        key = next((k for k in options if k in str(err)), "name")
        raise reader.fail("integrator", key, str(err)) from None
    return name, tuple(sorted(options.items()))


def _model_path(reader: _Reader, text: str) -> Path:
    candidate = Path(text)
    if not candidate.is_absolute():
        candidate = reader.path.parent / candidate
    if candidate.is_file():
        return candidate.resolve()
    if text in list_examples():
        return example_path(text)
    raise reader.fail("experiment", "model", f"model file {str(candidate)!r} not found (paths are relative "
                                             f"to the config file; built-in examples: {list_examples()})")


def _check_model(reader: _Reader, config: ExperimentConfig) -> None:
    """Load the model and every sweep variant; check the modes exist."""
    try:
        model = load_model(config.model_path)
    except ModelFileError as err:
        raise reader.fail("experiment", "model", str(err)) from None
    for mode in config.modes:
        if mode > model.n_dofs:
            raise reader.fail("experiment", "modes", f"mode {mode} does not exist: the model has "
                                                     f"{model.n_dofs} DOFs")
    if config.sweep is not None:
        try:
            parameter_target(config.model_path, config.sweep.parameter)
        except ValueError as err:
            raise reader.fail("sweep", "parameter", str(err)) from None
        for value in config.sweep.values:
            try:
                apply_parameter(model, config.model_path, config.sweep.parameter, value)
            except (ValueError, KeyError) as err:
                raise reader.fail("sweep", "values", str(err)) from None


def _parse_override(path: Path, assignment: str, schema: Mapping[str, Mapping[str, Any]]) -> tuple[str, Any]:
    key, sep, text = assignment.partition("=")
    key = key.strip()
    if not sep or key.count(".") != 1:
        raise ExperimentConfigError(path, f"--set {assignment}", "expected TABLE.KEY=VALUE, "
                                                                 "e.g. continuation.ds_max=0.1")
    table, name = key.split(".")
    if table not in schema:
        raise ExperimentConfigError(path, f"--set {key}", f"unknown table {table!r}; allowed: {sorted(schema)}")
    if table != "integrator" and name not in schema[table]:
        raise ExperimentConfigError(path, f"--set {key}",
                                    f"unknown key {name!r} of [{table}]; allowed: {sorted(schema[table])}")
    try:
        value = tomllib.loads(f"value = {text.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


def _coerce(value: Any, hint: Any) -> Any:
    """``value`` as the type ``hint`` says (int -> float allowed), or ``TypeError``."""
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError
        return float(value)
    if hint in (int, bool, str):
        if type(value) is not hint:
            raise TypeError
        return value
    if hint is Path:
        if not isinstance(value, str):
            raise TypeError
        return Path(value)
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise TypeError
        return value
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(hint):
            if option is type(None):
                continue
            try:
                return _coerce(value, option)
            except TypeError:
                continue
        raise TypeError
    if origin is tuple:
        if not isinstance(value, list):
            raise TypeError
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(item, args[0]) for item in value)
        if len(args) != len(value):
            raise TypeError
        return tuple(_coerce(item, arg) for item, arg in zip(value, args))
    return value


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is bool:
        return "true or false"
    if hint in (str, Path):
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(hint) if a is not type(None))
    if origin is tuple:
        args = typing.get_args(hint)
        return f"a list of {_describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
    return str(hint)


def _as_plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _as_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_as_plain(v) for v in value]
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value

"""Experiment configs: parsing, --set overrides, sweep variants, and one clear error per bad config."""
from __future__ import annotations

import importlib.metadata
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import chain_matrices, model_toml, write_model
from torchnnm.batch import prepare_run_dir
from torchnnm.experiment import ExperimentConfigError, load_experiment, seed_everything

BASE = """\
[experiment]
name = "small"
model = "model.toml"
modes = [1, 2]
[continuation]
ds = 0.1
[stop]
max_points = 3
[integrator]
rtol = 1e-8
atol = 1e-8
[sweep]
parameter = "nonlinearity[0].k3"
values = [0.5, 2]
[output]
dir = "{out}"
[batch]
workers = 0
"""


@pytest.fixture
def config_path(tmp_path, twodof_text):
    write_model(tmp_path, twodof_text)
    path = tmp_path / "experiment.toml"
    path.write_text(BASE.format(out=tmp_path / "run"))
    return path


def test_config_is_resolved_with_defaults(config_path):
    config = load_experiment(config_path)
    assert config.model_path == (config_path.parent / "model.toml").resolve()
    assert config.modes == (1, 2) and config.phase == "velocity" and config.seed == 0
    assert config.shooting == "whole" and load_experiment(config_path, ["experiment.shooting=brake"]).shooting == "brake"
    assert config.continuation.step.ds == 0.1 and config.continuation.step.ds_max == 0.25
    assert config.continuation.stop.max_points == 3 and math.isinf(config.continuation.stop.energy_max)
    assert [b.name for b in config.branches()] == ["mode1_k3=0.5", "mode1_k3=2", "mode2_k3=0.5", "mode2_k3=2"]
    assert config.sweep.values == (0.5, 2.0) and isinstance(config.sweep.values[1], float)
    integrator = config.make_integrator()
    assert (integrator.rtol, integrator.atol, integrator.method) == (1e-8, 1e-8, "dopri8")


def test_overrides_are_typed(config_path):
    config = load_experiment(config_path, ["continuation.ds_max=0.1", "stop.max_points=7",
                                           "sweep.values=[1, 3]", "experiment.phase=orthogonal",
                                           "integrator.method=dopri5"])
    assert config.continuation.step.ds_max == 0.1 and config.continuation.stop.max_points == 7
    assert config.sweep.values == (1.0, 3.0) and config.phase == "orthogonal"
    assert config.make_integrator().method == "dopri5"
    assert config.overrides == ("continuation.ds_max=0.1", "stop.max_points=7", "sweep.values=[1, 3]",
                                "experiment.phase=orthogonal", "integrator.method=dopri5")


def test_sweep_variants_change_only_the_swept_parameter(config_path):
    config = load_experiment(config_path)
    model = config.build_model(2.0)
    x = torch.tensor([0.3, -0.2], dtype=torch.float64)
    force = model.nonlinear_force(x, torch.zeros(2, dtype=torch.float64))
    np.testing.assert_allclose(force.numpy(), [2.0 * 0.3**3, 0.0], rtol=1e-15)  # k3 d^3 on DOF 1
    scaled = load_experiment(config_path, ["sweep.parameter=stiffness_scale"]).build_model(2.0)
    # K -> 2 K scales every linear frequency by sqrt(2) (closed form: 1 and sqrt(3) rad/s)
    np.testing.assert_allclose(scaled.linear_modes().omega, np.sqrt(2.0) * np.array([1.0, math.sqrt(3.0)]),
                               rtol=1e-12)
    np.testing.assert_allclose(scaled.nonlinear_force(x, 0 * x).numpy(), [0.5 * 0.3**3, 0.0], rtol=1e-15)


@pytest.mark.parametrize("edit, overrides, key, words", [
    (("[stop]", "[stop]\nenergy_maxx = 3.0"), [], "stop.energy_maxx", "unknown key"),
    (("[batch]", "[outputs]\ndir = 'x'\n[batch]"), [], "[outputs]", "unknown table"),
    (("max_points = 3", "max_points = 'many'"), [], "stop.max_points", "must be an integer"),
    (("ds = 0.1", "ds = true"), [], "continuation.ds", "must be a number"),
    (('model = "model.toml"', 'model = "missing.toml"'), [], "experiment.model", "not found"),
    (("modes = [1, 2]", "modes = [1, 5]"), [], "experiment.modes", "mode 5 does not exist"),
    (("ds = 0.1", "ds = 0.5"), [], "continuation.ds", "ds_min <= ds <= ds_max"),
    (('parameter = "nonlinearity[0].k3"', 'parameter = "nonlinearity[0].k5"'), [], "sweep.parameter", "no numeric key"),
    ((), ["continuation.ds_max=fast"], "continuation.ds_max (from --set)", "must be a number"),
    ((), ["continuation.dsmax=0.1"], "--set continuation.dsmax", "unknown key"),
    ((), ["integrator.order=5"], "integrator.order (from --set)", "unknown option"),
    ((), ["experiment.shooting=half"], "experiment.shooting (from --set)", "one of 'whole', 'brake'"),
    ((), ["ds_max=0.1"], "--set ds_max=0.1", "TABLE.KEY=VALUE"),
])
def test_bad_config_names_file_and_key(config_path, edit, overrides, key, words):
    if edit:
        config_path.write_text(config_path.read_text().replace(*edit, 1))
    with pytest.raises(ExperimentConfigError) as caught:
        load_experiment(config_path, overrides)
    message = str(caught.value)
    assert message.startswith(f"{config_path}: {key}: ") and words in message
    assert caught.value.key == key


def test_model_file_errors_are_reported_with_the_experiment_key(config_path):
    (config_path.parent / "model.toml").write_text("[model]\nmass = [[1.0]]\n")
    with pytest.raises(ExperimentConfigError, match=r"experiment\.model: .*model\.toml: \[model\]\.stiffness"):
        load_experiment(config_path)


def test_seed_everything_makes_random_streams_repeat():
    seed_everything(3)
    first = (torch.rand(3), np.random.rand(3))
    seed_everything(3)
    again = (torch.rand(3), np.random.rand(3))
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1])


def test_run_folder_records_config_and_versions(config_path, tmp_path):
    config = load_experiment(config_path, ["continuation.ds_max=0.2"])
    prepare_run_dir(config, tmp_path / "run", resume=False)
    record = json.loads((tmp_path / "run" / "experiment.json").read_text())
    assert record["versions"]["torchnnm"] == importlib.metadata.version("torchnnm")
    assert record["versions"]["torch"] == torch.__version__
    assert record["overrides"] == ["continuation.ds_max=0.2"]
    assert record["config"]["continuation"]["ds_max"] == 0.2 and record["config"]["stop"]["energy_max"] == "inf"
    assert record["branches"] == [b.name for b in config.branches()]
    with pytest.raises(ValueError, match="already holds a run; pass --resume"):
        prepare_run_dir(config, tmp_path / "run", resume=False)
    prepare_run_dir(load_experiment(config_path, ["continuation.ds_max=0.2", "batch.workers=3"]),
                    tmp_path / "run", resume=True)  # execution settings may change
    with pytest.raises(ValueError, match=r"continuation\.ds_max: stored 0\.2, now 0\.25"):
        prepare_run_dir(load_experiment(config_path), tmp_path / "run", resume=True)


@pytest.mark.parametrize("name", ["twodof_fep", "twodof_k3_sweep", "aircraft_backbones"])
def test_shipped_experiment_configs_validate(name, tmp_path):
    """Every config under experiments/ has known keys of the right types. The aircraft one needs
    runs/aircraft (built by experiments/aircraft_build.py): its model is swapped for a 24-DOF chain
    with one cubic spring, which has the modes it names."""
    path = Path(__file__).parents[1] / "experiments" / f"{name}.toml"
    overrides = [f'output.dir="{tmp_path / "run"}"']
    if name == "aircraft_backbones":
        mass, stiffness = chain_matrices(24)
        model = write_model(tmp_path, model_toml(mass.tolist(), stiffness.tolist(), [(["3"], -2.0)]))
        overrides.append(f'experiment.model="{model}"')
    config = load_experiment(path, overrides)
    assert config.branches() and config.make_integrator() is not None
    if name == "aircraft_backbones":
        assert config.modes == (10, 15, 18, 20) and config.make_integrator().name == "modal_splitting"

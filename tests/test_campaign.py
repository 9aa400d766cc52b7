"""Campaign manifests: virtual campaigns written and read back, the issue's manifest, bad input."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

from torchnnm.elements import CubicSpring
from torchnnm.gvt import Channel, GvtConfig, SweptSine, stepped_sine, swept_sine
from torchnnm.gvt.records import TimeHistory
from torchnnm.io.campaign import Campaign, CampaignError, Run, read_campaign, write_campaign
from torchnnm.io.uff import UffError, write_time_history
from torchnnm.model import StructuralModel

LABELS = ["1:3", "2:3"]


def _model() -> StructuralModel:
    mass, stiffness = np.diag([1.0, 0.5]), np.array([[60.0, -20.0], [-20.0, 20.0]])
    return StructuralModel(
        mass, stiffness, [CubicSpring(2, [1, 0], 800.0)], dof_labels=LABELS, damping=0.02 * stiffness + 0.1 * mass
    )


def _virtual_campaign() -> Campaign:
    model = _model()
    setup = GvtConfig(("1:3",), (Channel("1:3", "acceleration"), Channel("2:3", "acceleration")), sample_rate=50.0)
    sweep = swept_sine(model, setup, SweptSine(3.0, 0.5, rate=1.0), [0.5, 2.0]).time_histories()
    stepped = stepped_sine(
        model, excitation_dof="1:3", sensors=setup.sensors, frequencies=[0.6, 0.7, 0.8], levels=[0.195],
        settle_periods=5, measure_periods=1, steps_per_period=16, n_harmonics=3,
    )
    runs = (
        Run("sweep_level1.uff", "swept_sine", "0.5 N", sweep[0], use="estimation"),
        Run("sweeps/sweep_level2.uff", "swept_sine", "2 N", sweep[1], use="validation"),
        Run("stepped.uff", "stepped_sine", "0.195 N", tuple(stepped.frfs(0)), force_amplitude=0.195),
    )
    return Campaign("virtual-gvt", runs)


def test_virtual_campaign_written_and_read_back_is_identical(tmp_path):
    campaign = _virtual_campaign()
    write_campaign(tmp_path / "campaign.toml", campaign)
    back = read_campaign(tmp_path / "campaign.toml", dof_labels=LABELS)
    assert back == campaign
    assert [run.level for run in back.level_series("swept_sine")] == ["0.5 N", "2 N"]
    assert (tmp_path / "sweeps" / "sweep_level2.uff").is_file()


def test_the_issue_manifest_is_read(tmp_path):
    record = TimeHistory(400.0, (Channel("1:3", "force"), Channel("2:3", "acceleration")), np.ones((2, 8)))
    write_time_history(tmp_path / "sweep_level3.uff", record)
    (tmp_path / "m.toml").write_text(
        textwrap.dedent(
            """
            [campaign]
            name = "gvt-2026"
            [[run]]
            file = "sweep_level3.uff"   # path relative to the manifest
            kind = "swept_sine"         # swept_sine | stepped_sine | multisine | free_decay | random | frf
            level = "28.8 N"            # free text; runs with the same kind form a level series
            # force_amplitude = 28.8    # N; required for kind = "stepped_sine" / "frf" runs at a controlled force level
            """
        )
    )
    campaign = read_campaign(tmp_path / "m.toml")
    assert campaign.name == "gvt-2026"
    (run,) = campaign.runs
    assert (run.kind, run.level, run.force_amplitude, run.use) == ("swept_sine", "28.8 N", None, None)
    assert run.data == record


def _manifest(tmp_path, run_body: str):
    (tmp_path / "m.toml").write_text('[campaign]\nname = "x"\n[[run]]\n' + textwrap.dedent(run_body))
    return tmp_path / "m.toml"


@pytest.mark.parametrize(
    ("body", "key", "message"),
    [
        ('file = "missing.uff"\nkind = "multisine"\nlevel = "1 N"\n', "run[0].file", "missing.uff' not found"),
        ('file = "a.uff"\nkind = "chirp"\nlevel = "1 N"\n', "run[0].kind", "must be one of"),
        ('file = "a.uff"\nkind = "stepped_sine"\nlevel = "1 N"\n', "run[0].force_amplitude", "required"),
        ('file = "a.uff"\nkind = "frf"\nlevel = "1 N"\nforce_amplitude = -2\n', "run[0].force_amplitude", "positive"),
        ('file = "a.uff"\nkind = "random"\nlevel = "1 N"\nuse = "training"\n', "run[0].use", "estimation"),
        ('file = "a.uff"\nkind = "random"\n', "run[0].level", "missing"),
        ('file = "a.uff"\nkind = "random"\nlevel = "1 N"\nlevels = 2\n', "run[0].levels", "unknown key"),
    ],
)
def test_bad_manifests_name_file_and_key(tmp_path, body, key, message):
    path = _manifest(tmp_path, body)
    with pytest.raises(CampaignError, match=message) as info:
        read_campaign(path)
    assert str(info.value).startswith(f"{path}: {key}:")


def test_run_data_errors_name_the_uff_file_and_channel(tmp_path):
    write_campaign(tmp_path / "campaign.toml", _virtual_campaign())
    with pytest.raises(UffError) as info:
        read_campaign(tmp_path / "campaign.toml", dof_labels=["1:3"])
    assert "sweep_level1.uff" in str(info.value) and "acceleration@2:3" in str(info.value)

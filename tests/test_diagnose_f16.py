"""The diagnose workflow on the F-16 ground vibration test data (experiments/f16_diagnose.py)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from torchnnm.diagnose.find import find_relative_motion
from torchnnm.diagnose.frf_runs import predicted_frfs, prepare_frf_runs
from torchnnm.diagnose.relative_motion import strongest_trend
from torchnnm.io.campaign import read_campaign
from torchnnm.io.f16 import F16DataError, data_folder
from torchnnm.io.model_file import load_model

pytestmark = pytest.mark.f16
SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "f16_diagnose.py"


@pytest.fixture(scope="module")
def folder() -> Path:
    try:
        return data_folder()
    except F16DataError as err:
        pytest.skip(f"F-16 benchmark data not available: {err}")


@pytest.fixture(scope="module")
def experiment():
    spec = importlib.util.spec_from_file_location("f16_diagnose", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_linear_model_from_level_1_fits_level_1_within_the_goal(folder, experiment, tmp_path):
    """Issue 14's goal for the F-16: a linear model with a level-1 gap <= 0.15."""
    windows = tmp_path / "campaign" / "campaign.toml"
    experiment.campaign(folder, windows)
    modes = experiment.linear_model(folder, windows, tmp_path / "linear.toml")
    # The wing-torsion mode of level 1 (4.8 N sweep): 7.314 Hz, 0.47 % from the H1 FRF (notes/issue-4.md).
    assert modes["frequency_hz"][2] == pytest.approx(7.314, abs=0.01)
    assert modes["damping_ratio"][2] == pytest.approx(0.0047, abs=0.001)
    assert modes["gap_level_1"] <= 0.15
    model = load_model(tmp_path / "linear.toml")
    assert np.allclose(model.linear_modes().freq_hz, modes["frequency_hz"], rtol=1e-9)


def test_the_payload_interface_parts_with_the_level_on_the_measured_frfs(folder, experiment, tmp_path):
    """The benchmark's nonlinearity sits in the right wing-to-payload interface, between the
    accelerometers 2:3 (wing) and 3:3 (payload): of the three sensor pairs, the relative motion
    across that one must be the one that grows with the level at the wing torsion (mode 3), while
    the linear model of level 1 keeps it."""
    windows = tmp_path / "campaign" / "campaign.toml"
    experiment.campaign(folder, windows)
    experiment.linear_model(folder, windows, tmp_path / "linear.toml")
    frfs = tmp_path / "frf_campaign" / "campaign.toml"
    experiment.frf_campaign(folder, frfs)
    model = load_model(tmp_path / "linear.toml")
    campaign = read_campaign(frfs, dof_labels=model.dof_labels)
    runs = prepare_frf_runs(model, campaign.runs, [r.use for r in campaign.runs])
    trends = find_relative_motion(model, [loc for loc in experiment.LOCATIONS if len(loc) == 2], experiment.BAND,
                                  frf_runs=runs, frf_predicted=[predicted_frfs(model, [], r) for r in runs])
    torsion = {t.dofs: t for t in trends if t.mode == 3}
    assert set(torsion) == {("1:3", "2:3"), ("1:3", "3:3"), ("2:3", "3:3")}
    assert torsion[("2:3", "3:3")].significant and torsion[("2:3", "3:3")].excess_change > 0
    assert not any(torsion[pair].significant for pair in (("1:3", "2:3"), ("1:3", "3:3")))
    strongest = strongest_trend(trends)
    assert strongest is not None and (strongest.dofs, strongest.mode) == (("2:3", "3:3"), 3)


@pytest.mark.slow
def test_f16_diagnosis_halves_the_validation_gap_and_the_benchmark_rms_error(folder, experiment, tmp_path,
                                                                             monkeypatch):
    monkeypatch.setattr("sys.argv", ["f16_diagnose.py", "--out", str(tmp_path), "--data", str(folder)])
    experiment.main()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["effect"]["type"] != "none"
    assert report["validation"]["gap_after"] < 0.5 * report["validation"]["gap_before"]
    assert report["relative_motion_strongest"]["dofs"] == ["2:3", "3:3"]  # the payload interface
    rms = report["f16"]["e_rms_validation_m_s2"]
    assert all(rms["frf_route"][level] < rms["linear"][level] for level in rms["linear"])


@pytest.mark.parametrize("case", ["missing_data", "used_out"])
def test_the_experiment_refuses_a_missing_data_folder_and_a_used_out_folder(experiment, tmp_path, monkeypatch,
                                                                            capsys, case):
    """No traceback and nothing written: a clear refusal naming the argument (needs no data)."""
    out = tmp_path / "out"
    if case == "used_out":
        out.mkdir()
        (out / "report.json").write_text("{}\n")
    data = tmp_path / "no-such-folder" if case == "missing_data" else tmp_path
    monkeypatch.setattr("sys.argv", ["f16_diagnose.py", "--out", str(out), "--data", str(data)])
    with pytest.raises(SystemExit) as stop:
        experiment.main()
    assert stop.value.code == 2
    message = capsys.readouterr().err
    assert ("--data" in message and "not found" in message) if case == "missing_data" else \
        ("--out" in message and "not an empty folder" in message)
    assert (out / "report.json").read_text() == "{}\n" if case == "used_out" else not out.exists()

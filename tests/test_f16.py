"""The F-16 benchmark data: reader, converter, and the published nonlinear observations.

Needs the benchmark folder (``$TORCHNNM_F16_DATA`` or ``../shared/data/f16_gvt``); skipped without it.
"""
from __future__ import annotations

import numpy as np
import pytest

from torchnnm.gvt.frf import fit_mode, h1_frf
from torchnnm.gvt.restoring_force import RestoringForceSurface, restoring_force_surface
from torchnnm.io.campaign import read_campaign
from torchnnm.io.f16 import (
    CHANNELS,
    MULTISINE_RMS,
    F16DataError,
    convert_to_campaign,
    data_folder,
    find_file,
    list_files,
    read_f16,
)

try:
    FOLDER = data_folder()
except F16DataError as err:
    FOLDER = None
    REASON = f"F-16 benchmark data not available: {err}"
else:
    REASON = ""



def test_missing_folder_names_the_environment_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHNNM_F16_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(F16DataError, match="TORCHNNM_F16_DATA"):
        data_folder()


@pytest.mark.f16
@pytest.mark.skipif(FOLDER is None, reason=REASON)
def test_reader_channels_and_published_multisine_levels():
    files = list_files()
    assert len([f for f in files if f.kind == "swept_sine"]) == 7
    sweep = read_f16(find_file("swept_sine", 1).path)
    assert sweep.channels == CHANNELS and sweep.sample_rate == 400.0 and sweep.data.shape == (4, 108477)
    for level, rms in MULTISINE_RMS.items():
        record = read_f16(find_file("multisine", level).path)
        force = record.channel("1:3", "force")[8192:]  # the first period holds transients
        assert np.sqrt(np.mean(force**2)) == pytest.approx(rms, rel=0.01)


def _torsion_mode(level: int):
    record = read_f16(find_file("swept_sine", level).path)
    frfs = h1_frf(record, segment_length=16384, band=(5.5, 9.0))
    return fit_mode(next(f for f in frfs if f.response.label == "2:3"), (6.8, 7.8))


@pytest.mark.f16
@pytest.mark.skipif(FOLDER is None, reason=REASON)
def test_wing_torsion_mode_softens_and_gains_damping_with_level():
    modes = [_torsion_mode(level) for level in (1, 3, 5, 7)]
    frequencies = [m.frequency for m in modes]
    damping = [m.damping_ratio for m in modes]
    assert frequencies[0] == pytest.approx(7.3, abs=0.05)  # "the wing torsion mode located around 7.3 Hz"
    assert all(np.diff(frequencies) < -0.03) and frequencies[-1] < 7.0
    assert all(np.diff(damping) > 0) and damping[-1] > 4 * damping[0]


def _surface(level: int) -> RestoringForceSurface:
    record = read_f16(find_file("swept_sine", level).path)
    wing, payload = record.channel("2:3", "acceleration"), record.channel("3:3", "acceleration")
    surface = restoring_force_surface(wing, payload, record.sample_rate, band=(5.0, 10.0))  # seed Eq. 14 at the wing side
    peak = int(np.argmax(np.abs(payload)))  # the sweep crossing the torsion resonance
    window = slice(max(0, peak - 4000), peak + 4000)
    return RestoringForceSurface(surface.displacement[window], surface.velocity[window], surface.restoring[window])


@pytest.mark.f16
@pytest.mark.skipif(FOLDER is None, reason=REASON)
def test_restoring_force_surface_across_sensors_2_3_shows_softening():
    inner_1, outer_1 = _surface(1).section_stiffness()
    inner_7, outer_7 = _surface(7).section_stiffness()
    assert inner_1 > 0 and abs(outer_1 / inner_1 - 1.0) < 0.06  # level 1: a straight stiffness section
    assert 0 < outer_7 < 0.8 * inner_7  # level 7: softer beyond the inner range (piecewise-linear softening)
    assert outer_7 < 0.2 * outer_1


@pytest.mark.f16
@pytest.mark.skipif(FOLDER is None, reason=REASON)
def test_converted_campaign_reads_back_identical(tmp_path):
    campaign = convert_to_campaign(tmp_path / "f16.toml", kinds=("multisine",))
    back = read_campaign(tmp_path / "f16.toml", dof_labels=["1:3", "2:3", "3:3"])
    assert back == campaign and len(back.runs) == 7
    assert [r.use for r in back.runs] == ["estimation", "validation"] * 3 + ["estimation"]
    assert back.runs[6].level == "97.8 N RMS"
    assert back.runs[0].data == read_f16(find_file("multisine", 1).path)

"""UFF 58 / 58b I/O: round trips, files written by pyuff directly, and bad input."""
from __future__ import annotations

import numpy as np
import pytest
import pyuff

from torchnnm.gvt.records import Channel, FrequencyResponse, TimeHistory
from torchnnm.io.uff import UffError, read_frfs, read_time_history, write_frfs, write_time_history

RNG = np.random.default_rng(0)
CHANNELS = (Channel("1:3", "force"), Channel("1:3", "acceleration"), Channel("2:3", "velocity"), Channel("3:3", "displacement"))


def _history(rate=400.0, n=257):
    return TimeHistory(rate, CHANNELS, RNG.standard_normal((len(CHANNELS), n)))


@pytest.mark.parametrize("rate", [400.0, 1000.0 / 3.0])
def test_binary_time_history_round_trip_is_identical(tmp_path, rate):
    record = _history(rate)
    write_time_history(tmp_path / "t.uff", record, binary=True)
    assert read_time_history(tmp_path / "t.uff") == record


def test_ascii_time_history_round_trip_keeps_twelve_digits(tmp_path):
    record = _history()
    write_time_history(tmp_path / "t.uff", record, binary=False)
    back = read_time_history(tmp_path / "t.uff")
    assert back.channels == record.channels and back.sample_rate == 400.0
    np.testing.assert_allclose(back.data, record.data, rtol=1e-11, atol=1e-11)


def test_frf_round_trip_binary_identical_and_ascii_close(tmp_path):
    frequency = np.fft.rfftfreq(64, 1 / 32.0)[3:20]
    frfs = [
        FrequencyResponse(frequency, RNG.standard_normal(17) + 1j * RNG.standard_normal(17), Channel(label, "acceleration"), Channel("1:3", "force"))
        for label in ("1:3", "2:3")
    ]
    write_frfs(tmp_path / "f.uff", frfs, binary=True)
    assert read_frfs(tmp_path / "f.uff") == frfs
    write_frfs(tmp_path / "a.uff", frfs, binary=False)
    back = read_frfs(tmp_path / "a.uff")
    np.testing.assert_allclose(back[1].values, frfs[1].values, rtol=1e-10)
    np.testing.assert_allclose(back[1].frequency, frequency, rtol=1e-14)


def _pyuff_time_dataset(node, direction, spec_type, data, dt=0.0025, binary=0):
    return pyuff.prepare_58(
        binary=binary, func_type=1, rsp_node=node, rsp_dir=direction, ref_node=1, ref_dir=3,
        data=data, x=np.arange(data.size) * dt, abscissa_spacing=1, ordinate_spec_data_type=spec_type,
        orddenom_spec_data_type=0, id1="written by pyuff",
    )


def test_time_history_written_by_pyuff_directly(tmp_path):
    force, accel = RNG.standard_normal(100), RNG.standard_normal(100)
    path = tmp_path / "lab.uff"
    pyuff.UFF(str(path)).write_sets(
        [_pyuff_time_dataset(1, 3, 13, force), _pyuff_time_dataset(7, -3, 12, accel)], mode="add"
    )
    record = read_time_history(path, dof_labels=["1:3", "7:3"])
    assert record.channels == (Channel("1:3", "force"), Channel("7:3", "acceleration"))
    assert record.sample_rate == pytest.approx(400.0, rel=1e-12)
    np.testing.assert_allclose(record.channel("1:3", "force"), force, rtol=1e-11)
    np.testing.assert_allclose(record.channel("7:3", "acceleration"), -accel, rtol=1e-11)  # -3: sign flip


def _pyuff_frf(path, func_type_override=None):
    frequency = np.linspace(2.0, 15.0, 27)
    values = 1.0 / (40.0 - (2 * np.pi * frequency) ** 2 / 100 + 0.3j)
    dataset = pyuff.prepare_58(
        binary=0, func_type=4, rsp_node=2, rsp_dir=3, ref_node=1, ref_dir=3, data=values, x=frequency,
        abscissa_spacing=1, ordinate_spec_data_type=12, orddenom_spec_data_type=13, abscissa_spec_data_type=18,
    )
    pyuff.UFF(str(path)).write_sets([dataset], mode="add")
    if func_type_override is not None:  # pyuff writes no type 12: patch record 6 as a test system would write it
        lines = path.read_text().splitlines(keepends=True)
        lines[7] = f"{func_type_override:5d}" + lines[7][5:]
        path.write_text("".join(lines))
    return frequency, values


def test_frf_and_spectrum_written_by_pyuff_directly(tmp_path):
    frequency, values = _pyuff_frf(tmp_path / "frf.uff")
    (frf,) = read_frfs(tmp_path / "frf.uff", dof_labels=["1:3", "2:3", "3:3"])
    assert frf.response == Channel("2:3", "acceleration") and frf.reference == Channel("1:3", "force")
    np.testing.assert_allclose(frf.frequency, frequency, rtol=1e-5)
    np.testing.assert_allclose(frf.values, values, rtol=1e-10)
    _pyuff_frf(tmp_path / "spectrum.uff", func_type_override=12)
    (spectrum,) = read_frfs(tmp_path / "spectrum.uff", force_amplitude=0.195)
    np.testing.assert_allclose(spectrum.values, values / 0.195, rtol=1e-10)
    with pytest.raises(UffError, match="force_amplitude"):
        read_frfs(tmp_path / "spectrum.uff")


def test_channel_matching_no_model_dof_names_file_and_channel(tmp_path):
    write_time_history(tmp_path / "t.uff", _history())
    with pytest.raises(UffError) as info:
        read_time_history(tmp_path / "t.uff", dof_labels=["1:3", "2:3"])
    assert str(tmp_path / "t.uff") in str(info.value) and "displacement@3:3" in str(info.value)
    assert "matches no model DOF" in str(info.value)


def test_mismatched_sampling_rates_in_one_run(tmp_path):
    path = tmp_path / "rates.uff"
    data = RNG.standard_normal(50)
    pyuff.UFF(str(path)).write_sets(
        [_pyuff_time_dataset(1, 3, 13, data), _pyuff_time_dataset(2, 3, 12, data, dt=0.005)], mode="add"
    )
    with pytest.raises(UffError, match=r"acceleration@2:3: sampling rate 200 Hz differs from 400 Hz") as info:
        read_time_history(path)
    assert str(path) in str(info.value)


def test_nan_values_name_the_channel(tmp_path):
    record = _history()
    write_time_history(tmp_path / "nan.uff", record, binary=False)
    # A lab file with a NaN sample: the 17th value (index 16) of the third dataset.
    text = (tmp_path / "nan.uff").read_text()
    needle = "%20.11e" % record.data[2, 16]
    assert text.count(needle) == 1
    (tmp_path / "nan.uff").write_text(text.replace(needle, "%20s" % "NaN"))
    with pytest.raises(UffError, match=r"velocity@2:3: contains NaN or infinite values \(first at sample 16\)") as info:
        read_time_history(tmp_path / "nan.uff")
    assert str(tmp_path / "nan.uff") in str(info.value)
    record.data[2, 17] = np.nan
    with pytest.raises(UffError, match="velocity@2:3"):
        write_time_history(tmp_path / "bad.uff", record)


@pytest.mark.parametrize("binary", [True, False])
def test_truncated_file_is_a_clear_error(tmp_path, binary):
    path = tmp_path / "cut.uff"
    write_time_history(path, _history(), binary=binary)
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * 0.6)])
    with pytest.raises(UffError) as info:
        read_time_history(path)
    assert str(path) in str(info.value)
    assert "truncated" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(UffError, match="file not found"):
        read_time_history(tmp_path / "absent.uff")

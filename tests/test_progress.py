"""Progress lines: fraction of the stop criterion, ETA, and silence off a terminal or in CI."""
from __future__ import annotations

import io

import numpy as np
import pytest

from test_compare import _write_branch
from torchnnm.continuation import StopConfig
from torchnnm.progress import BranchStatus, CsvWatcher, ProgressBoard, format_line, fraction_done, progress_enabled


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_fraction_is_the_larger_of_log_energy_and_points():
    stop = StopConfig(energy_max=1e3, max_points=100)
    halfway = BranchStatus(energy=1.0, freq_hz=0.2, step_size=0.1, points=10, first_energy=1e-3, seconds=8.0)
    assert fraction_done(halfway, stop) == pytest.approx(0.5, rel=1e-12)  # 1e-3 -> 1 of 1e-3 -> 1e3
    many = BranchStatus(energy=1e-2, freq_hz=0.2, step_size=0.1, points=75, first_energy=1e-3, seconds=8.0)
    assert fraction_done(many, stop) == pytest.approx(0.75)
    line = format_line("mode1", halfway, stop)
    assert line == "mode1  E 1/1e+03 J  f 0.2 Hz  ds 0.1  pts 10   50%  ETA 8 s"
    assert fraction_done(BranchStatus(1.0, 0.2, 0.1, 1, 1.0, 1.0, done=True), stop) == 1.0
    by_points = BranchStatus(1.0, 0.2, 0.1, points=3, first_energy=1.0, seconds=1.0)
    assert format_line("m", by_points, StopConfig(max_points=6)).endswith(" 50%  ETA 1 s")


def test_quiet_off_a_terminal_and_in_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    assert not progress_enabled(io.StringIO()) and progress_enabled(FakeTerminal())
    monkeypatch.setenv("CI", "true")
    assert not progress_enabled(FakeTerminal())
    board = ProgressBoard(["a"], StopConfig(), stream=FakeTerminal())
    board.update("a", BranchStatus(1.0, 0.2, 0.1, 1, 1.0, 1.0))
    board.close()
    assert board.stream.getvalue() == ""


def test_board_redraws_one_line_per_branch_in_place(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    stream = FakeTerminal()
    board = ProgressBoard(["a", "b"], StopConfig(max_points=10), stream=stream)
    board.update("a", BranchStatus(1.0, 0.2, 0.1, 1, 1.0, 1.0))
    board.update("b", BranchStatus(2.0, 0.3, 0.1, 5, 1.0, 1.0))
    board.update("a", BranchStatus(3.0, 0.4, 0.1, 2, 1.0, 1.0))
    board.close()
    text = stream.getvalue()
    assert text.count("\x1b[1F") == 2  # the third draw and the final one move up over two lines
    last = text.rsplit("\x1b[1F", 1)[1]
    assert last.startswith("a  E 3 J") and "\nb  E 2 J" in last and last.endswith("\n")


def test_watcher_reads_progress_from_the_branch_files(tmp_path, monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    energy = np.geomspace(0.01, 1.0, 3)
    _write_branch(tmp_path / "b1", energy, 1.0 + energy)
    board = ProgressBoard(["b1", "b2"], StopConfig(energy_max=100.0), stream=FakeTerminal())
    watcher = CsvWatcher(board, {"b1": tmp_path / "b1", "b2": tmp_path / "missing"})
    watcher.poll()
    text = board.stream.getvalue()
    assert "b1  E 1/100 J  f 2 Hz  ds 0.1  pts 3   50%" in text and "b2" not in text

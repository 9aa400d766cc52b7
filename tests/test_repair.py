"""`torchnnm repair` (issue 15): a damaged store is rebuilt from its intact file, the damaged files are
kept, and `--resume` then continues to the branch of an uninterrupted run, bit for bit."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from torchnnm.branch import read_branch, store_problems
from torchnnm.cli import ExitCode, main

QUICK = ["--mode", "1", "--energy-max", "0.001", "--quiet", "--no-detection", "--rtol", "1e-7"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "branch"
    assert main(["backbone", "twodof", "--out", str(out), *QUICK]) == ExitCode.OK
    return out


@pytest.fixture(scope="module")
def partial(tmp_path_factory) -> Path:
    """The same branch stopped after 4 points."""
    out = tmp_path_factory.mktemp("partial") / "branch"
    assert main(["backbone", "twodof", "--out", str(out), *QUICK, "--max-points", "4"]) == ExitCode.OK
    return out


def _copy(source: Path, target: Path) -> Path:
    target.mkdir(parents=True)
    for item in source.iterdir():
        if item.is_file():
            (target / item.name).write_bytes(item.read_bytes())
    return target


def _csv_lost(out: Path) -> None:
    (out / "branch.csv").unlink()


def _cell_garbled(out: Path) -> None:
    lines = (out / "branch.csv").read_text().splitlines(keepends=True)
    lines[2] = "abc" + lines[2][lines[2].index(","):]  # the second point's index
    (out / "branch.csv").write_text("".join(lines))


def _header_only(out: Path) -> None:
    (out / "branch.csv").write_text((out / "branch.csv").read_text().splitlines(keepends=True)[0])


@pytest.mark.parametrize("damage", [_csv_lost, _cell_garbled, _header_only])
def test_a_repaired_store_resumes_to_the_uninterrupted_branch(tmp_path, capsys, reference, partial, damage):
    out = _copy(partial, tmp_path / "b")
    original = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
    damage(out)
    damaged = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.iterdir()}
    assert store_problems(out)
    assert main(["repair", str(out)]) == ExitCode.OK
    message = capsys.readouterr().out
    assert "repaired" in message and "4 points kept" in message and "--resume" in message
    assert not store_problems(out)
    backup = next(out.glob("damaged-*"))
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in backup.iterdir()} == \
        {k: v for k, v in damaged.items() if k in ("branch.csv", "branch.npz", "run.json")}
    assert original["branch.npz"] == damaged["branch.npz"]  # the intact file was not rewritten
    assert main(["backbone", "twodof", "--out", str(out), *QUICK, "--resume"]) == ExitCode.OK
    resumed, uninterrupted = read_branch(out), read_branch(reference)
    assert len(resumed) == len(uninterrupted) > 4
    assert np.array_equal(resumed.energy, uninterrupted.energy)
    assert np.array_equal(resumed.z0, uninterrupted.z0)


def test_an_intact_store_needs_no_repair_and_a_lost_npz_cannot_be_repaired(tmp_path, capsys, partial):
    out = _copy(partial, tmp_path / "b")
    assert main(["repair", str(out)]) == ExitCode.OK
    assert "intact" in capsys.readouterr().out
    (out / "branch.npz").unlink()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["repair", str(out)]) == ExitCode.FAILED
    message = capsys.readouterr().out
    assert "cannot be repaired" in message and "branch.npz" in message and "--overwrite" in message
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing changed, no backup folder


def test_a_folder_without_a_store_is_named(tmp_path, capsys):
    assert main(["repair", str(tmp_path)]) == ExitCode.BAD_INPUT
    assert "holds no branch store" in capsys.readouterr().err

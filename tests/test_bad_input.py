"""Bad input and faults against the command line (issue 15): each ends with a clear message that names
the file or flag, a meaningful exit code, and no stored file changed (hashes before and after)."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchnnm.cli import ExitCode, main
from torchnnm.examples import example_path
from torchnnm.integrators import IntegrationError, TorchdiffeqIntegrator
from torchnnm.model import StructuralModel
from torchnnm.elements import CubicSpring
from torchnnm.newton import NewtonConfig, UnknownScaling, correct
from torchnnm.flow import Flow
from torchnnm.shooting import ShootingProblem, VelocityPhase

LINEAR_1DOF = '[model]\nname = "one"\nmass = [[1.0]]\nstiffness = [[1.0]]\ndofs = ["1:1"]\n'
QUICK = ["--mode", "1", "--energy-max", "0.001", "--quiet", "--no-detection", "--rtol", "1e-7"]


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """A finished twodof branch (the store the resume cases damage copies of)."""
    out = tmp_path_factory.mktemp("stored") / "branch"
    assert main(["backbone", "twodof", "--out", str(out), *QUICK]) == ExitCode.OK
    return out


def _copy(source: Path, target: Path) -> Path:
    target.mkdir(parents=True)
    for item in source.iterdir():
        (target / item.name).write_bytes(item.read_bytes())
    return target


def _model_file(tmp_path: Path, text: str, name: str = "model.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _expect(argv: list[str], code: ExitCode, needles: list[str], capsys, watched: Path | None = None) -> str:
    before = _hashes(watched) if watched is not None else None
    assert main(argv) == code
    message = capsys.readouterr().err
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    assert "Traceback" not in message
    if watched is not None:
        assert _hashes(watched) == before
    return message


@pytest.mark.parametrize("text, needles", [
    (None, ["model.toml", "UTF-8"]),  # binary garbage
    ('nonlinearity = [1, 2]\n' + LINEAR_1DOF, ["model.toml", "nonlinearity[0]", "table"]),
    (LINEAR_1DOF + '[[nonlinearity]]\ntype = "cubic_spring"\ndofs = ["1:1"]\nk3 = "abc"\n', ["model.toml", "k3"]),
    ('[model]\nname = "neg"\nmass = [[1.0, 0.0], [0.0, 1.0]]\nstiffness = [[-2.0, 1.0], [1.0, -2.0]]\n'
     'dofs = ["1:1", "2:1"]\n', ["positive semi-definite", "stiffness"]),
])
def test_a_bad_model_file_is_named_with_what_is_wrong(tmp_path, capsys, text, needles):
    path = tmp_path / "model.toml"
    if text is None:
        path.write_bytes(bytes(np.random.default_rng(0).integers(128, 256, 300, dtype=np.uint8)))
    else:
        path.write_text(text)
    _expect(["backbone", str(path), "--out", str(tmp_path / "out"), *QUICK], ExitCode.BAD_INPUT, needles, capsys)
    assert not (tmp_path / "out").exists()


def test_a_folder_as_model_is_refused_and_a_folder_named_like_an_example_does_not_shadow_it(tmp_path, capsys,
                                                                                          monkeypatch):
    (tmp_path / "models").mkdir()
    _expect(["backbone", str(tmp_path / "models"), "--out", str(tmp_path / "o"), *QUICK], ExitCode.BAD_INPUT,
            ["models", "is a folder"], capsys)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "twodof").mkdir()
    assert main(["backbone", "twodof", "--out", str(tmp_path / "o2"), *QUICK]) == ExitCode.OK
    assert str(example_path("twodof")) in capsys.readouterr().out


@pytest.mark.parametrize("where, code, needles", [
    ("file", ExitCode.BAD_INPUT, ["--out", "is a file"]),
    ("under_file", ExitCode.IO_ERROR, ["afile"]),
])
def test_out_that_is_not_a_folder(tmp_path, capsys, where, code, needles):
    blocker = tmp_path / "afile"
    blocker.write_text("keep me")
    out = blocker if where == "file" else blocker / "sub"
    _expect(["backbone", "twodof", "--out", str(out), *QUICK], code, needles, capsys, watched=tmp_path)


def test_logdir_that_is_a_file(tmp_path, capsys):
    blocker = tmp_path / "logs"
    blocker.write_text("keep me")
    _expect(["backbone", "twodof", "--out", str(tmp_path / "o"), "--logdir", str(blocker), *QUICK],
            ExitCode.IO_ERROR, ["logs"], capsys)
    assert blocker.read_text() == "keep me"


@pytest.mark.parametrize("flags, needle", [
    (["--threads", "0"], "--threads"),
    (["--ds-min", "0.5", "--ds-max", "0.1"], "ds_min"),
])
def test_bad_flags(tmp_path, capsys, flags, needle):
    argv = ["backbone", "twodof", "--out", str(tmp_path / "o"), *QUICK, *flags]
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse
        code = exit_.code
    assert code == ExitCode.BAD_INPUT
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_stored_branch_is_never_replaced_without_overwrite(tmp_path, capsys, stored):
    out = _copy(stored, tmp_path / "b")
    (out / "tongue_1").mkdir()
    (out / "tongue_1" / "branch.csv").write_text("stale")
    _expect(["backbone", "twodof", "--out", str(out), *QUICK], ExitCode.BAD_INPUT, ["--resume", "--overwrite"],
            capsys, watched=out)
    assert main(["backbone", "twodof", "--out", str(out), *QUICK, "--overwrite"]) == ExitCode.OK
    assert not (out / "tongue_1").exists()  # the stale tongue of the replaced run is gone


def _damage_npz(out: Path) -> None:
    (out / "branch.npz").unlink()


def _damage_cell(out: Path) -> None:
    lines = (out / "branch.csv").read_text().splitlines(keepends=True)
    lines[2] = "abc" + lines[2][lines[2].index(","):]
    (out / "branch.csv").write_text("".join(lines))


def _damage_header_only(out: Path) -> None:
    (out / "branch.csv").write_text((out / "branch.csv").read_text().splitlines(keepends=True)[0])


@pytest.mark.parametrize("damage, needle", [
    (_damage_npz, "branch.npz is missing"),
    (_damage_cell, "is not a number"),
    (_damage_header_only, "branch.csv holds 0 points"),
])
def test_a_damaged_store_is_not_resumed_and_not_touched(tmp_path, capsys, stored, damage, needle):
    out = _copy(stored, tmp_path / "b")
    damage(out)
    _expect(["backbone", "twodof", "--out", str(out), *QUICK, "--resume"], ExitCode.BAD_INPUT,
            [str(out), "damaged", needle], capsys, watched=out)


def test_resume_refuses_a_changed_model_and_names_what_changed(tmp_path, capsys, stored):
    out = _copy(stored, tmp_path / "b")
    changed = _model_file(tmp_path, example_path("twodof").read_text().replace("k3 = 0.5", "k3 = 0.6"))
    _expect(["backbone", str(changed), "--out", str(out), *QUICK, "--resume"], ExitCode.BAD_INPUT,
            ["nonlinear elements", "run.json"], capsys, watched=out)
    stiffer = _model_file(tmp_path, example_path("twodof").read_text().replace("[2.0, -1.0]", "[2.1, -1.0]"),
                          "stiffer.toml")
    _expect(["backbone", str(stiffer), "--out", str(out), *QUICK, "--resume"], ExitCode.BAD_INPUT,
            ["stiffness matrix"], capsys, watched=out)


def test_campaign_and_experiment_files_with_wrong_types(tmp_path, capsys):
    model = _model_file(tmp_path, LINEAR_1DOF)
    manifest = _model_file(tmp_path, '[campaign]\nname = "c"\n\nrun = [1, 2]\n', "campaign.toml")
    # TOML puts a key after a table header inside it; the manifest's top-level run is what is meant
    manifest.write_text('run = [1, 2]\n[campaign]\nname = "c"\n')
    _expect(["diagnose", str(model), str(manifest), "--out", str(tmp_path / "d")], ExitCode.BAD_INPUT,
            ["campaign.toml", "run[0]"], capsys)
    config = tmp_path / "experiment.toml"
    config.write_bytes(b"\xff\xfe\x00garbage")
    _expect(["run", str(config)], ExitCode.BAD_INPUT, ["experiment.toml", "UTF-8"], capsys)


def test_diagnose_out_that_is_a_file(tmp_path, capsys):
    blocker = tmp_path / "report"
    blocker.write_text("keep me")
    model = _model_file(tmp_path, LINEAR_1DOF)
    _expect(["diagnose", str(model), str(tmp_path / "campaign.toml"), "--out", str(blocker)], ExitCode.BAD_INPUT,
            ["--out", "is a file"], capsys, watched=tmp_path)


def test_a_scheduler_that_is_not_there_fails_fast_and_leaves_nothing(tmp_path, capsys):
    pytest.importorskip("distributed")
    config = tmp_path / "experiment.toml"
    config.write_text(f'[experiment]\nname = "e"\nmodel = "{example_path("twodof")}"\nmodes = [1]\n'
                      f'[stop]\nenergy_max = 0.02\n[output]\ndir = "{tmp_path / "run"}"\n')
    began = time.perf_counter()
    _expect(["run", str(config), "--scheduler", "tcp://127.0.0.1:9"], ExitCode.CONNECTION,
            ["tcp://127.0.0.1:9", "scheduler"], capsys)
    assert time.perf_counter() - began < 20.0  # 10 s connect timeout plus start-up
    assert not (tmp_path / "run").exists()


@pytest.mark.slow  # a background `make test` saw the child not stop on SIGINT once (notes/issue-15.md)
def test_ctrl_c_keeps_the_points_and_says_how_to_resume(tmp_path):
    out = tmp_path / "b"
    process = subprocess.Popen([sys.executable, "-m", "torchnnm.cli", "backbone", "twodof", "--mode", "1",
                                "--energy-max", "100", "--quiet", "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "PYTHONWARNINGS": "ignore"},
                               # as at a terminal: a test runner started in the background (`make test &`)
                               # ignores SIGINT, and a child inherits that
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 300
    while not ((out / "branch.csv").is_file() and len((out / "branch.csv").read_text().splitlines()) >= 3):
        if process.poll() is not None or time.time() > deadline:
            process.kill()
            _, err = process.communicate()
            pytest.fail(f"the run ended or stalled before its second point (code {process.returncode}): {err[-2000:]}")
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == ExitCode.INTERRUPTED, err[-2000:]
    assert "Traceback" not in err and "--resume" in err and str(out) in err, err[-2000:]
    assert len((out / "branch.csv").read_text().splitlines()) >= 3


def test_an_orbit_that_escapes_is_a_failed_guess_not_a_crash():
    """A softening Duffing oscillator above its separatrix (x0 = 1.6 > 1) runs off to infinity
    within the guessed period: the integrator says so and the corrector reports it."""
    model = StructuralModel(torch.eye(1, dtype=torch.float64), torch.eye(1, dtype=torch.float64),
                            [CubicSpring(1, [0], -1.0)], dof_labels=["1:1"])
    z0 = torch.tensor([1.6, 0.0], dtype=torch.float64)
    with pytest.raises(IntegrationError):
        TorchdiffeqIntegrator().propagate(model, z0, 2 * np.pi)
    phase = VelocityPhase(0, 1)
    problem = ShootingProblem(Flow(model, TorchdiffeqIntegrator()), phase)
    result = correct(problem, z0, 2 * np.pi, scaling=UnknownScaling(torch.ones(2, dtype=torch.float64), 2 * np.pi),
                     config=NewtonConfig())
    assert not result.converged and "could not be integrated" in result.message


def test_a_high_start_energy_that_lands_on_another_family_is_refused(tmp_path, capsys):
    """twodof mode 1 from 10 J converges onto an out-of-phase, harmonic-2 orbit (the issue's
    x0 = (0.764, -0.684)); it must not be stored as mode 1."""
    code = main(["backbone", "twodof", "--mode", "1", "--energy-start", "10", "--energy-max", "20", "--quiet",
                 "--no-detection", "--out", str(tmp_path / "b")])
    assert code == ExitCode.FAILED
    assert "another family" in capsys.readouterr().out
    assert not (tmp_path / "b" / "branch.npz").exists()


def test_a_full_disk_stops_the_run_with_the_points_before_it_kept_and_resumable(tmp_path, capsys, monkeypatch):
    """A failing write (ENOSPC at the third point) ends the run with exit 74 and the message; the
    two points before it stay a valid store that --resume continues."""
    import errno

    from torchnnm.branch import BranchWriter, read_branch, store_problems

    original = BranchWriter.append
    calls = [0]

    def failing(self, point, extra=None):  # noqa: ANN001
        calls[0] += 1
        if calls[0] == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.directory / "branch.npz"))
        return original(self, point, extra)

    out = tmp_path / "b"
    argv = ["backbone", "twodof", *QUICK, "--out", str(out)]
    monkeypatch.setattr(BranchWriter, "append", failing)
    assert main(argv) == ExitCode.IO_ERROR
    assert "No space left on device" in capsys.readouterr().err
    assert store_problems(out) == [] and len(read_branch(out)) == 2
    monkeypatch.setattr(BranchWriter, "append", original)
    assert main([*argv, "--resume"]) == ExitCode.OK
    assert len(read_branch(out)) > 2

"""A catalogue of bad input to every command (issue 15), one case per row.

Each case must end with the expected exit code, a message that names the file, key or flag (the
case's needles), no traceback, nothing created where nothing should be, and no stored file
changed (hashes of the working folder before and after). ``tests/test_bad_input.py`` holds the
cases that need a stored run, a signal or a full disk; this file holds the plain ones.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from torchnnm.cli import ExitCode, main
from torchnnm.examples import example_path

TWODOF = example_path("twodof").read_text()
LINEAR = '[model]\nname = "one"\nmass = [[1.0]]\nstiffness = [[1.0]]\ndofs = ["1:1"]\n'
CUBIC = LINEAR + '\n[[nonlinearity]]\ntype = "cubic_spring"\ndofs = ["1:1"]\nk3 = 0.5\n'
QUICK = ["--energy-max", "0.001", "--quiet", "--no-detection"]


@dataclass(frozen=True)
class Case:
    """argv : ``{model}``, ``{out}``, ``{dir}`` are replaced by the case's files;  files : name ->
    text written into the case's folder first;  code : expected exit code;  needles : must appear
    in the error output."""

    argv: tuple[str, ...]
    needles: tuple[str, ...]
    files: tuple[tuple[str, str | bytes], ...] = (("model.toml", CUBIC),)
    code: ExitCode = ExitCode.BAD_INPUT


def _backbone(*flags: str, needles: tuple[str, ...], files: tuple[tuple[str, str], ...] = (("model.toml", CUBIC),),
              code: ExitCode = ExitCode.BAD_INPUT, mode: str = "1") -> Case:
    return Case(("backbone", "{dir}/model.toml", "--out", "{out}", "--mode", mode, *QUICK, *flags), needles, files, code)


def _model(text: str, *needles: str) -> Case:
    return _backbone(needles=("model.toml", *needles), files=(("model.toml", text),))


EXPERIMENT = ('[experiment]\nname = "e"\nmodel = "{dir}/model.toml"\nmodes = [1]\n[stop]\nenergy_max = 0.001\n'
              '[output]\ndir = "{dir}/exp_out"\n')
CAMPAIGN = '[campaign]\nname = "c"\n\n[[run]]\nfile = "run1.uff"\nkind = "swept_sine"\nlevel = "1 N"\n'

CASES: dict[str, Case] = {
    # backbone: flags
    "mode 0": _backbone(needles=("--mode",), mode="0"),
    "mode negative": _backbone(needles=("--mode",), mode="-1"),
    "mode above the model's count": _backbone(needles=("mode", "1"), mode="2"),
    "mode not a number": _backbone(needles=("--mode",), mode="one"),
    "energy-max zero": _backbone("--energy-max", "0", needles=("--energy-max",)),
    "energy-max negative": _backbone("--energy-max", "-1", needles=("--energy-max",)),
    "energy-max nan": _backbone("--energy-max", "nan", needles=("--energy-max",)),
    "energy-max inf": _backbone("--energy-max", "inf", needles=("--energy-max",)),
    "energy-start zero": _backbone("--energy-start", "0", needles=("--energy-start",)),
    "energy-start above energy-max": _backbone("--energy-start", "1", needles=("energy",)),
    "energy-min negative": _backbone("--energy-min", "-1", needles=("--energy-min",)),
    "freq-min negative": _backbone("--freq-min", "-1", needles=("--freq-min",)),
    "freq-max zero": _backbone("--freq-max", "0", needles=("--freq-max",)),
    "freq-min above freq-max": _backbone("--freq-min", "2", "--freq-max", "1", needles=("freq",)),
    "max-points zero": _backbone("--max-points", "0", needles=("--max-points",)),
    "tol zero": _backbone("--tol", "0", needles=("--tol",)),
    "tol nan": _backbone("--tol", "nan", needles=("--tol",)),
    "max-iterations zero": _backbone("--max-iterations", "0", needles=("--max-iterations",)),
    "ds zero": _backbone("--ds", "0", needles=("--ds",)),
    "ds-min above ds-max": _backbone("--ds-min", "0.5", "--ds-max", "0.1", needles=("ds_min",)),
    "max-turn zero": _backbone("--max-turn", "0", needles=("--max-turn",)),
    "max-turn above 180": _backbone("--max-turn", "200", needles=("turn",)),
    "unknown phase": _backbone("--phase", "none", needles=("--phase",)),
    "unknown integrator": _backbone("--integrator", "euler", needles=("euler", "fixed_dopri8")),
    "unknown torchdiffeq method": _backbone("--integrator", "torchdiffeq", "--method", "nope",
                                           needles=("nope",)),
    "rtol zero": _backbone("--rtol", "0", needles=("--rtol",)),
    "rtol negative": _backbone("--rtol", "-1e-9", needles=("--rtol",)),
    "steps-per-period zero": _backbone("--integrator", "modal_splitting", "--steps-per-period", "0",
                                       needles=("--steps-per-period",)),
    "cutoff-hz negative": _backbone("--integrator", "modal_splitting", "--cutoff-hz", "-5",
                                    needles=("--cutoff-hz",)),
    "splitting order 3": _backbone("--integrator", "modal_splitting", "--splitting-order", "3",
                                   needles=("--splitting-order",)),
    "drift-tol negative": _backbone("--drift-tol", "-1", needles=("--drift-tol",)),
    "threads negative": _backbone("--threads", "-2", needles=("--threads",)),
    "tongue-points zero": _backbone("--follow-tongues", "--tongue-points", "0", needles=("--tongue-points",)),
    "resonance-max-ratio negative": _backbone("--resonance-max-ratio", "-2", needles=("--resonance-max-ratio",)),
    "sensitivity of an unknown parameter": _backbone("--sensitivities", "k5", needles=("k5", "k3")),
    "sensitivity of a matrix": _backbone("--sensitivities", "mass", needles=("mass", "matrix"),
                                         files=(("model.toml", TWODOF),)),
    "resume of an empty folder": _backbone("--resume", needles=("--resume",)),
    # backbone: the model file
    "model file missing": _backbone(needles=("model.toml", "not found"), files=()),
    "model file empty": _model("", "[model]"),
    "no [model] table": _model('name = "x"\n', "[model]"),
    "mass missing": _model('[model]\nname = "x"\nstiffness = [[1.0]]\ndofs = ["1:1"]\n', "mass"),
    "mass not square": _model('[model]\nname = "x"\nmass = [[1.0, 0.0]]\nstiffness = [[1.0]]\ndofs = ["1:1"]\n',
                              "mass"),
    "mass and stiffness of different sizes": _model(
        '[model]\nname = "x"\nmass = [[1.0]]\nstiffness = [[2.0, -1.0], [-1.0, 2.0]]\ndofs = ["1:1"]\n',
        "stiffness"),
    "dofs of the wrong count": _model('[model]\nname = "x"\nmass = [[1.0]]\nstiffness = [[1.0]]\n'
                                      'dofs = ["1:1", "2:1"]\n', "dofs"),
    "duplicate dof labels": _model(TWODOF.replace('"2:1"]', '"1:1"]'), "dofs", "1:1"),
    "stiffness not symmetric": _model(TWODOF.replace("[-1.0, 2.0]]", "[-0.5, 2.0]]"), "stiffness", "symmetric"),
    "mass not positive definite": _model(LINEAR.replace("mass = [[1.0]]", "mass = [[-1.0]]"), "mass"),
    "matrix with nan": _model(LINEAR.replace("stiffness = [[1.0]]", "stiffness = [[nan]]"), "stiffness"),
    "matrix file missing": _model(LINEAR.replace("stiffness = [[1.0]]", 'stiffness = "K.npy"'), "K.npy"),
    "unknown element type": _model(CUBIC.replace("cubic_spring", "quartic_spring"), "quartic_spring",
                                   "nonlinearity[0]"),
    "unknown element key": _model(CUBIC + "k5 = 1.0\n", "k5", "nonlinearity[0]"),
    "element dof not in the model": _model(CUBIC.replace('dofs = ["1:1"]\nk3', 'dofs = ["7:1"]\nk3'), "7:1"),
    "element without k3": _model(CUBIC.replace("k3 = 0.5\n", ""), "k3"),
    "unknown top-level key": _model(CUBIC.replace('name = "one"', 'name = "one"\ncolour = "red"'), "colour"),
    # run
    "experiment file missing": Case(("run", "{dir}/experiment.toml"), ("experiment.toml",), ()),
    "experiment without [experiment]": Case(("run", "{dir}/experiment.toml"), ("experiment.toml", "experiment"),
                                            (("experiment.toml", '[stop]\nenergy_max = 1.0\n'),)),
    "experiment with an unknown table": Case(("run", "{dir}/experiment.toml"), ("experiment.toml", "solver"),
                                             (("model.toml", CUBIC),
                                              ("experiment.toml", EXPERIMENT + "[solver]\nx = 1\n"))),
    "experiment with an unknown key": Case(("run", "{dir}/experiment.toml"), ("experiment.toml", "energy_maxx"),
                                           (("model.toml", CUBIC),
                                            ("experiment.toml", EXPERIMENT.replace("energy_max", "energy_maxx")))),
    "experiment with mode 0": Case(("run", "{dir}/experiment.toml"), ("experiment.toml", "modes"),
                                   (("model.toml", CUBIC),
                                    ("experiment.toml", EXPERIMENT.replace("modes = [1]", "modes = [0]")))),
    "experiment with a missing model": Case(("run", "{dir}/experiment.toml"), ("nope.toml",),
                                            (("experiment.toml",
                                              EXPERIMENT.replace("{dir}/model.toml", "{dir}/nope.toml")),)),
    "--set without '='": Case(("run", "{dir}/experiment.toml", "--set", "stop.energy_max"), ("--set",),
                              (("model.toml", CUBIC), ("experiment.toml", EXPERIMENT))),
    "--set of an unknown key": Case(("run", "{dir}/experiment.toml", "--set", "stop.energy_maxx=2"),
                                    ("energy_maxx",), (("model.toml", CUBIC), ("experiment.toml", EXPERIMENT))),
    "--set with a value of the wrong type": Case(("run", "{dir}/experiment.toml", "--set", "stop.energy_max=high"),
                                                 ("energy_max",),
                                                 (("model.toml", CUBIC), ("experiment.toml", EXPERIMENT))),
    "resume of a run that was never started": Case(("run", "{dir}/experiment.toml", "--resume"), ("--resume",),
                                                   (("model.toml", CUBIC), ("experiment.toml", EXPERIMENT))),
    # compare
    "compare a missing run": Case(("compare", "{dir}/a", "{dir}/b"), ("a",), ()),
    "compare a file": Case(("compare", "{dir}/model.toml", "{dir}/model.toml"), ("model.toml",)),
    "compare a folder without a branch": Case(("compare", "{dir}", "{dir}"), ("branch.csv",)),
    # repair
    "repair a missing folder": Case(("repair", "{dir}/nothing"), ("nothing",), ()),
    "repair a folder without a store": Case(("repair", "{dir}"), ("branch",)),
    # diagnose
    "diagnose with a missing model": Case(("diagnose", "{dir}/nope.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                          ("nope.toml",), (("campaign.toml", CAMPAIGN),)),
    "diagnose with a missing campaign": Case(("diagnose", "{dir}/model.toml", "{dir}/nope.toml", "--out", "{out}"),
                                             ("nope.toml",)),
    "campaign with a missing UFF file": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                             ("run1.uff",), (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN))),
    "campaign run without kind": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                      ("campaign.toml", "kind"),
                                      (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN.replace('kind = "swept_sine"\n', "")))),
    "campaign run of an unknown kind": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                            ("campaign.toml", "chirp"),
                                            (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN.replace("swept_sine", "chirp")))),
    "campaign without runs": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                  ("campaign.toml", "run"), (("model.toml", CUBIC), ("campaign.toml", '[campaign]\nname = "c"\n'))),
    "UFF file of random bytes": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                     ("run1.uff", "not a UFF file", "binary"),
                                     (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN),
                                      ("run1.uff", bytes(range(256)) * 8))),
    "UFF file of plain text": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                                   ("run1.uff", "not a UFF file", "hello"),
                                   (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN), ("run1.uff", "hello\nworld\n"))),
    "UFF file empty": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}"),
                           ("run1.uff", "empty"), (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN), ("run1.uff", ""))),
    "diagnose band reversed": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}",
                                    "--band", "30", "10"), ("--band",),
                                   (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN))),
    "diagnose band negative": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}",
                                    "--band", "-1", "10"), ("--band",),
                                   (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN))),
    "diagnose substeps zero": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out", "{out}",
                                    "--substeps", "0"), ("--substeps",),
                                   (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN))),
    "diagnose location not in the model": Case(("diagnose", "{dir}/model.toml", "{dir}/campaign.toml", "--out",
                                                "{out}", "--location", "9:1"), ("9:1",),
                                               (("model.toml", CUBIC), ("campaign.toml", CAMPAIGN))),
    # no command at all, an unknown one
    "no command": Case((), ("backbone",), ()),
    "unknown command": Case(("fit",), ("fit",), ()),
}


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_ends_with_a_clear_message_and_changes_nothing(name, tmp_path, capsys):
    case = CASES[name]
    for file_name, content in case.files:
        if isinstance(content, bytes):
            (tmp_path / file_name).write_bytes(content)
        else:
            (tmp_path / file_name).write_text(content.replace("{dir}", str(tmp_path)))
    argv = [a.replace("{dir}", str(tmp_path)).replace("{out}", str(tmp_path / "out")) for a in case.argv]
    before = _hashes(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    captured = capsys.readouterr()
    message = captured.err
    assert code == case.code, f"exit code {code}, expected {case.code}: {message!r}"
    assert "Traceback" not in message and "Traceback" not in captured.out
    for needle in case.needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    assert _hashes(tmp_path) == before, "a file of the case's folder changed or appeared"


def test_a_run_whose_force_is_all_zeros_is_named_as_not_excited(tmp_path, capsys):
    from torchnnm.gvt.records import Channel, TimeHistory
    from torchnnm.io.uff import write_time_history

    time = np.arange(2000) / 200.0
    write_time_history(tmp_path / "run1.uff", TimeHistory(200.0, (Channel("1:1", "force"), Channel("1:1", "acceleration")),
                                                          np.vstack([np.zeros_like(time), np.sin(time)])))
    (tmp_path / "model.toml").write_text(CUBIC)
    (tmp_path / "campaign.toml").write_text(CAMPAIGN)
    before = _hashes(tmp_path)
    code = main(["diagnose", str(tmp_path / "model.toml"), str(tmp_path / "campaign.toml"), "--out", str(tmp_path / "o")])
    message = capsys.readouterr().err
    assert code == ExitCode.BAD_INPUT
    assert "campaign.toml" in message and "run1.uff" in message and "force@1:1" in message and "only zeros" in message
    assert _hashes(tmp_path) == before

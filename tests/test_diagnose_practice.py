"""``diagnose`` on the seven practice campaigns of an independent simulator (../shared/data/hidden_effect_practice).

SciPy ``solve_ivp`` on a 13-DOF airframe-like structure with its own element laws, a 10-38 Hz sweep,
1 % noise, five levels; each folder's ``truth.json`` is read by the test only, and the campaign is
copied without it, as a user's folder would be. A campaign is right when the named type and the
set of DOFs equal the truth's and the gap is at least halved (not required for ``none``): the
goal of issue 14 for every one of them. Skipped when the data folder is absent.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from torchnnm.diagnose import diagnose

PRACTICE = Path(os.environ.get("TORCHNNM_PRACTICE_DATA",
                               Path(__file__).resolve().parents[2] / "shared" / "data" / "hidden_effect_practice"))
CASES = ["none-7", "quad_damping-7", "friction-7", "cubic_soft-7", "cubic_hard-7", "clearance-7", "stiffness_error-7"]
FAST = {"none-7"}  # in the default run; the others behind the slow marker (1-2 min each)


def _params():
    return [pytest.param(c, marks=() if c in FAST else pytest.mark.slow) for c in CASES]


@pytest.mark.parametrize("case", _params())
def test_practice_campaign_is_diagnosed_right(case: str, tmp_path: Path) -> None:
    source = PRACTICE / case
    if not source.is_dir():
        pytest.skip(f"practice data not found at {source} (set TORCHNNM_PRACTICE_DATA)")
    campaign = tmp_path / case
    campaign.mkdir()
    for item in source.iterdir():
        if item.name != "truth.json":
            shutil.copy(item, campaign / item.name)
    truth = json.loads((source / "truth.json").read_text())
    report = diagnose(campaign / "nominal.toml", campaign / "campaign.toml", tmp_path / "out", progress=False)
    assert report["effect"]["type"] == truth["type"]
    if truth["type"] != "none":
        assert set(report["effect"]["dofs"]) == set(truth["dofs"])
        assert report["gap_after"] < 0.5 * report["gap_before"]
        assert report["validation"]["gap_after"] < 0.5 * report["validation"]["gap_before"]
    # Only the excited band is analysed: the modes outside the 10-38 Hz sweep are reported as not observed.
    unobserved = [m["freq_hz"] for m in report["excitation"]["modes"] if not m["observed"]]
    assert all(f < 10.0 or f > 38.0 for f in unobserved) and any(f < 10.0 for f in unobserved)
    assert all(10.0 * 0.9 < d["freq_measured_hz"] < 38.0 * 1.1 for d in report["discrepancies"])

"""TensorBoard logging: the event files, read back with tensorboard's own reader, hold every step."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchnnm.branch import read_branch
from torchnnm.continuation import ContinuationConfig, StepSizeConfig, StopConfig
from torchnnm.events import Event
from torchnnm.examples import example_path
from torchnnm.integrators import TorchdiffeqIntegrator
from torchnnm.io import load_model
from torchnnm.nnm import compute_branch
from torchnnm.tensorboard_log import SCALAR_TAGS, STABILITY_TAGS, BranchLogger

INTEGRATOR = TorchdiffeqIntegrator(rtol=1e-8, atol=1e-8)


def _config(points: int) -> ContinuationConfig:
    return ContinuationConfig(step=StepSizeConfig(ds=0.2, ds_max=0.5), stop=StopConfig(max_points=points))


def _read(logdir) -> EventAccumulator:
    events = EventAccumulator(str(logdir), size_guidance={"scalars": 0, "images": 0, "tensors": 0})
    events.Reload()
    return events


def _scalars(events: EventAccumulator, tag: str) -> tuple[list[int], np.ndarray]:
    values = events.Scalars(tag)
    return [v.step for v in values], np.array([v.value for v in values])


@pytest.fixture(scope="module")
def logged_branch(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tb")
    model = load_model(example_path("twodof"))
    logger = BranchLogger(folder / "log", label="mode 1", fep_every=2)
    result = compute_branch(model, mode=1, config=_config(5), integrator=INTEGRATOR,
                            out=folder / "branch", on_point=logger)
    logger.close(result.stop_reason)
    return folder, result


def test_every_step_has_every_scalar(logged_branch):
    folder, result = logged_branch
    stored = read_branch(folder / "branch")
    events = _read(folder / "log")
    expected = {"branch/energy": stored.energy, "branch/freq_hz": stored.freq_hz,
                "branch/period": stored.period, "branch/log10_energy": np.log10(stored.energy),
                "branch/step_size": stored.table["step_size"], "branch/newton_iters": stored.table["newton_iters"],
                "branch/residual": stored.table["residual"], "branch/rhs_evals": stored.table["rhs_evals"]}
    assert set(expected) == set(SCALAR_TAGS)
    for tag, values in expected.items():
        steps, logged = _scalars(events, tag)
        assert steps == list(range(5)), tag
        np.testing.assert_allclose(logged, values, rtol=1e-6, atol=1e-30, err_msg=tag)  # float32 events


def test_multipliers_of_a_stable_conservative_backbone(logged_branch):
    """Low-energy S11+ is stable and Hamiltonian: every multiplier lies on the unit circle."""
    folder, _ = logged_branch
    events = _read(folder / "log")
    steps, modulus = _scalars(events, STABILITY_TAGS[0])
    assert steps == list(range(5))
    np.testing.assert_allclose(modulus, 1.0, atol=1e-5)
    _, drift = _scalars(events, STABILITY_TAGS[1])
    assert (drift >= 0).all() and (drift < 1e-6).all()


def test_fep_images_and_stop_reason(logged_branch):
    folder, result = logged_branch
    events = _read(folder / "log")
    images = events.Images("fep")
    assert [image.step for image in images] == [1, 3, 4]  # every 2 points, and the final plot
    assert all(image.width > 100 and image.height > 100 for image in images)
    texts = events.Tensors("stop_reason/text_summary")
    assert texts[-1].tensor_proto.string_val[0].decode() == result.stop_reason


def test_events_are_logged_as_text(logged_branch, tmp_path):
    _, result = logged_branch
    point = result.points[2]
    fold = Event(type="fold", status="located", detail="energy fold", after_point=1, energy=1.5,
                 freq_hz=0.2, period=5.0, arclength=0.3, multipliers_before=np.zeros(2),
                 multipliers_after=np.zeros(2), z0=point.z0, tangent=point.tangent)
    logger = BranchLogger(tmp_path, label="events")
    logger(replace(point, events=(fold,)))
    logger.close()
    (text,) = _read(tmp_path).Tensors("events/text_summary")
    assert text.step == 2
    message = text.tensor_proto.string_val[0].decode()
    assert "fold" in message and "after point 1" in message and "energy 1.5 J" in message


def test_resumed_log_has_each_step_once(tmp_path):
    model = load_model(example_path("twodof"))
    first = BranchLogger(tmp_path / "log", label="mode 2")
    result = compute_branch(model, mode=2, config=_config(3), integrator=INTEGRATOR,
                            out=tmp_path / "branch", on_point=first)
    first.close(result.stop_reason)
    again = BranchLogger.resume(tmp_path / "log", read_branch(tmp_path / "branch"), label="mode 2")
    result = compute_branch(model, mode=2, config=_config(5), integrator=INTEGRATOR,
                            out=tmp_path / "branch", on_point=again, resume=True)
    again.close(result.stop_reason)
    assert result.n_resumed == 3 and [p.index for p in result.points] == [3, 4]
    stored = read_branch(tmp_path / "branch")
    events = _read(tmp_path / "log")
    for tag in SCALAR_TAGS + STABILITY_TAGS:
        steps, _ = _scalars(events, tag)
        assert steps == list(range(5)), tag
    _, energy = _scalars(events, "branch/energy")
    np.testing.assert_allclose(energy, stored.energy, rtol=1e-6)
    assert torch.float64 == result.points[0].z0.dtype

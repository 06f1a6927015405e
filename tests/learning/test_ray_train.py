"""Data-parallel train-gru on Ray Train (``workers=2``, gloo on CPU): the loss curve of one
process, step by step; checkpoints in the one-process format; refusals before Ray starts."""

from __future__ import annotations

import json

import pytest
import torch

from optistate_env.learning import load_model
from optistate_env.learning.checkpoint import check_compatible, load_checkpoint
from tests.learning.configs import tiny_config
from trainers.train_gru import train

# every step logged; μ-only windows (unequal shares per worker) and clipping exercised
_OVER = {
    "logger.log_every": 1,
    "loss.mu_calibration": 0.2,
    "optim.grad_clip": 1.0,
}


def _curve(out) -> list[float]:
    lines = (out / "gru" / "scalars" / "train" / "loss.csv").read_text().splitlines()
    return [float(line.split(",")[1]) for line in lines]


def _max_rel(a: list[float], b: list[float]) -> float:
    assert len(a) == len(b)
    return max(abs(x - y) / abs(x) for x, y in zip(a, b, strict=True))


def test_batch_not_divisible_by_workers_is_refused_before_ray(tmp_path):
    # no dataset and no Ray needed: the settings are refused first
    cfg = tiny_config(tmp_path / "none", tmp_path, **{"workers": 2, "optim.batch_size": 33})
    with pytest.raises(ValueError, match=r"optim\.batch_size: expected a multiple of workers=2"):
        train(cfg)
    with pytest.raises(ValueError, match="workers"):
        train(tiny_config(tmp_path / "none", tmp_path, workers=0))
    assert not any(tmp_path.iterdir())


def test_an_unreachable_address_is_refused_naming_it(small_dataset, tmp_path):
    pytest.importorskip("ray.train")
    with pytest.raises(ValueError, match="is not a dataset"):  # before Ray starts
        train(tiny_config(tmp_path / "none", tmp_path / "out", workers=2))
    cfg = tiny_config(small_dataset, tmp_path / "out", workers=2, address="127.0.0.1:1")
    with pytest.raises(ValueError, match=r"address .127\.0\.0\.1:1."):
        train(cfg)
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.train")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("RAY_ADDRESS", raising=False)
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            yield
        finally:
            ray.shutdown()


def test_two_workers_reproduce_the_loss_curve_over_200_steps(local_ray, small_dataset, tmp_path):
    # the same global batch (32 windows), seed and data order; each worker takes 16 rows of it
    over = {**_OVER, "optim.steps": 200, "checkpoint.eval_every": 200}
    one = train(tiny_config(small_dataset, tmp_path / "one", **over))
    two = train(tiny_config(small_dataset, tmp_path / "two", **over, workers=2))
    a, b = _curve(tmp_path / "one"), _curve(tmp_path / "two")
    assert len(a) == len(b) == 200
    assert _max_rel(a, b) <= 1e-4
    # rank 0 wrote the one-process files: checkpoints a one-process run can load and resume
    assert two["steps"] == 200 and two["config"]["workers"] == 2
    assert json.loads((tmp_path / "two" / "metrics.json").read_text())["steps"] == 200
    m1, m2 = load_model(tmp_path / "one" / "last.pt"), load_model(tmp_path / "two" / "last.pt")
    check_compatible(load_checkpoint(tmp_path / "two" / "last.pt"), m1.cfg, m1.normaliser)
    for (k, w1), w2 in zip(m1.state_dict().items(), m2.state_dict().values(), strict=True):
        torch.testing.assert_close(w2, w1, rtol=1e-3, atol=1e-5, msg=k)
    assert abs(two["best_val_loss"] - one["best_val_loss"]) <= 1e-4 * one["best_val_loss"]


@pytest.mark.slow
def test_resume_on_two_workers_continues_a_one_process_run(local_ray, small_dataset, tmp_path):
    over = {**_OVER, "optim.steps": 20, "checkpoint.eval_every": 10}
    train(tiny_config(small_dataset, tmp_path / "a", **{**over, "optim.steps": 10}))
    resume = {"checkpoint.resume": str(tmp_path / "a" / "last.pt"), "workers": 2}
    r = train(tiny_config(small_dataset, tmp_path / "b", **over, **resume))
    assert r["steps"] == 20 and load_checkpoint(tmp_path / "b" / "last.pt")["step"] == 20
    # and one process continues the workers' checkpoint
    back = {"checkpoint.resume": str(tmp_path / "b" / "last.pt"), "optim.steps": 30}
    assert train(tiny_config(small_dataset, tmp_path / "d", **{**over, **back}))["steps"] == 30
    # a worker's refusal comes back as the ValueError it raised
    with pytest.raises(ValueError, match="another model config"):
        train(tiny_config(small_dataset, tmp_path / "c", **over, **resume, **{"model.hidden": 16}))


@pytest.mark.slow
def test_patience_stops_every_worker_at_the_step_one_process_stops(
    local_ray, small_dataset, tmp_path
):
    # lr 1.0: the validation loss stops falling within a few validations (deterministic)
    over = {**_OVER, "optim.steps": 200, "checkpoint.eval_every": 10, "optim.lr": 1.0,
            "checkpoint.patience": 2}  # fmt: skip
    one = train(tiny_config(small_dataset, tmp_path / "one", **over))
    two = train(tiny_config(small_dataset, tmp_path / "two", **over, workers=2))
    assert one["stopped_early"] and one["steps_run"] < 200
    assert two["steps_run"] == one["steps_run"] and two["stopped_early"]
    assert load_checkpoint(tmp_path / "two" / "last.pt")["step"] == one["steps_run"]

"""μ calibration (learning/calibration.py): the fit puts its fraction of errors within and finds
an error that follows the base filter's σ; the trainer stores it; the ``gru`` estimator, the
policy module and the held-out evaluation report the calibrated μ; bad calibrations are
refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr
from tensordict import TensorDict

from optistate_env import estimators
from optistate_env.data.dataset import open_dataset
from optistate_env.learning import GRUConfig, GRUEstimator, Normaliser, save_checkpoint
from optistate_env.learning.calibration import (
    calibrated_mu,
    check_mu_calibration,
    fit_mu_calibration,
)
from optistate_env.learning.checkpoint import load_checkpoint, update_checkpoint
from optistate_env.learning.gru import input_layout
from optistate_env.learning.policy import LearnedEstimator
from tests.learning.configs import tiny_config
from trainers.train_gru import train


def _draw(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """μ, variances and errors (n, 12): components 0–5 have errors of scale 2σ (μ says nothing
    about them), components 6–11 errors of scale μ (σ says nothing)."""
    rng = np.random.default_rng(seed)
    mu = np.exp(rng.uniform(-5, -2, (n, 12)))
    sigma = np.exp(rng.uniform(-5, -2, (n, 12)))
    z = np.abs(rng.normal(size=(n, 12)))
    err = np.where(np.arange(12) < 6, 2.0 * sigma * z, mu * z)
    return mu, sigma**2, err


def test_the_fit_puts_its_fraction_within_on_new_data_and_ranks_by_the_right_input():
    mu, var, err = _draw(4000, 0)
    cal = fit_mu_calibration(mu, var, err, within=0.6, fitted_on={"split": "validation"})
    np.testing.assert_allclose(cal["fitted_on"]["within_fitted"], 0.6, atol=2e-3)
    assert cal["fitted_on"]["split"] == "validation" and cal["fitted_on"]["n_windows"] == 4000
    a, b = np.array(cal["a"]), np.array(cal["b"])
    assert (b[:6] > 10 * a[:6]).all() and (a[6:] > 10 * b[6:]).all()
    mu2, var2, err2 = _draw(4000, 1)  # new windows of the same law
    out = calibrated_mu(cal, mu2, var2)
    within = np.mean(err2 <= out, axis=0)
    np.testing.assert_allclose(within, 0.6, atol=0.03)
    for j in range(12):  # the calibrated μ ranks the errors as the input that drives them
        driver = np.sqrt(var2[:, j]) if j < 6 else mu2[:, j]
        assert spearmanr(out[:, j], err2[:, j])[0] == pytest.approx(
            spearmanr(driver, err2[:, j])[0], abs=0.02
        )
    assert spearmanr(mu2[:, 0], err2[:, 0])[0] < 0.1  # the raw μ alone would not rank them


def test_bad_calibrations_and_inputs_are_refused(tmp_path):
    mu, var, err = _draw(10, 0)
    with pytest.raises(ValueError, match=r"within: expected a number in \(0, 1\)"):
        fit_mu_calibration(mu, var, err, within=1.0)
    with pytest.raises(ValueError, match="shape"):
        fit_mu_calibration(mu[:, :6], var, err)
    with pytest.raises(ValueError, match="fewer than 2 windows"):
        fit_mu_calibration(np.full_like(mu, np.nan), var, err)
    good = fit_mu_calibration(mu, var, err)
    with pytest.raises(ValueError, match="'a': expected 12 non-negative"):
        check_mu_calibration({**good, "a": [-1.0] * 12})
    with pytest.raises(ValueError, match="'b': expected 12 non-negative"):
        check_mu_calibration({**good, "b": [1.0] * 3})
    with pytest.raises(ValueError, match="expected a dict"):
        check_mu_calibration([1.0])
    path = _controlled(tmp_path, 0.05, {**good, "b": [math.nan] * 12})
    with pytest.raises(ValueError, match="mu_calibration: 'b'"):
        LearnedEstimator.load(path)


A, B = 2.0, 0.5


def _controlled(tmp_path, mu: float, cal: dict | None) -> str:
    """A checkpoint whose x̄ is the base's x̂ and whose network μ is ``mu`` everywhere."""
    cfg = GRUConfig(variant="no_vision", hidden=4, layers=1, residual="all")
    n_in = len(input_layout(cfg)[0])
    norm = Normaliser("minmax", torch.zeros(n_in), torch.ones(n_in), torch.zeros(12),
                      torch.ones(12), {"split": "train"})  # fmt: skip
    model = GRUEstimator(cfg, norm)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias[:12] = 0.0
        model.head.bias[12:] = math.log(math.expm1(mu))
    gate = {"score": "mu", "quantile": 0.99, "scale": [1.0] * 12, "threshold": 1.0,
            "fitted_on": {"split": "train"}}  # fmt: skip
    extra = {"gate": gate, **({} if cal is None else {"mu_calibration": cal})}
    return str(save_checkpoint(tmp_path / "controlled.pt", model, extra=extra))


def test_the_gru_estimator_and_the_policy_report_the_calibrated_mu(
    tmp_path, small_dataset, builtin_robot
):
    cal = {"a": [A] * 12, "b": [B] * 12, "within": 0.6, "fitted_on": {}}
    ckpt = _controlled(tmp_path, 0.05, cal)
    rec = open_dataset(small_dataset).recording(0)
    est = estimators.make("gru", builtin_robot, checkpoint=ckpt)
    gated = estimators.make("gru_gated", builtin_robot, checkpoint=ckpt)
    est.reset(rec["true_state"][0])
    gated.reset(rec["true_state"][0])
    policy = LearnedEstimator.load(ckpt).policy()
    assert "kf_cov" in policy.in_keys
    for k in range(15):
        est.step(*rec.inputs(k))
        gated.step(*rec.inputs(k))
        sigma = np.sqrt(np.diag(est.filter.cov))
        np.testing.assert_allclose(est.mu_raw, 0.05, rtol=1e-5)
        np.testing.assert_allclose(est.mu, A * 0.05 + B * sigma, rtol=1e-5)
        np.testing.assert_allclose(np.diag(est.cov), est.mu**2, rtol=1e-12)
        assert gated.last_score == pytest.approx(0.05, rel=1e-5)  # the gate reads the raw μ
        obs = {"sensor_window": torch.as_tensor(est.window.array()),
               "kf_cov": torch.tensor(np.diag(est.filter.cov), dtype=torch.float32)}  # fmt: skip
        td = policy(TensorDict(obs, []))
        np.testing.assert_allclose(td["mu"].numpy(), est.mu, rtol=1e-4)
    plain = _controlled(tmp_path / "plain", 0.05, None)  # no calibration: μ as the network's
    assert LearnedEstimator.load(plain).policy().in_keys == ["sensor_window"]
    est = estimators.make("gru", builtin_robot, checkpoint=plain)
    est.reset(rec["true_state"][0])
    est.step(*rec.inputs(0))
    np.testing.assert_array_equal(est.mu, est.mu_raw)


def test_the_trainer_stores_a_calibration_fitted_on_the_validation_split(tmp_path, small_dataset):
    result = train(tiny_config(small_dataset, tmp_path / "run"))
    for name in ("best.pt", "last.pt"):
        doc = load_checkpoint(tmp_path / "run" / name)
        cal = check_mu_calibration(doc["mu_calibration"])
        assert cal["fitted_on"]["split"] == "validation"
        assert cal["fitted_on"]["traj_ids"] == result["test_trajectories"]
        assert "state_dict" in doc and "gate" in doc  # the rest of the checkpoint is kept
        within = result["mu_calibration"][name]["within_calibrated"]
        assert within["mean"] == pytest.approx(0.6, abs=0.05)
    path = tmp_path / "run" / "best.pt"
    update_checkpoint(path, note="kept")
    doc = load_checkpoint(path)
    assert doc["note"] == "kept" and "mu_calibration" in doc

"""``gru_gated``: the base filter's estimate where the GRU's μ passes the gate's threshold."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from optistate_env import estimators
from optistate_env.data.dataset import open_dataset
from optistate_env.estimation.recording import replay
from optistate_env.learning import GRUConfig, GRUEstimator, Normaliser, save_checkpoint
from optistate_env.learning.checkpoint import load_checkpoint
from optistate_env.learning.gate import fit_gate, gate_score
from optistate_env.learning.gru import input_layout
from optistate_env.study.leaderboard import resolve_estimators
from tests.learning.configs import tiny_config
from trainers.train_gru import train

OFFSET = 0.01  # x̄ = x̂ + OFFSET on every component: tells the GRU's output from the filter's


def _controlled(tmp_path, mu: float, gate: dict | None = None) -> str:
    """A checkpoint whose x̄ is the base's x̂ + OFFSET and whose μ is ``mu`` on every component
    and tick: zero head weights, identity normaliser, the head's bias set."""
    cfg = GRUConfig(variant="no_vision", hidden=4, layers=1, residual="all")
    n_in = len(input_layout(cfg)[0])
    zeros, ones = torch.zeros(n_in), torch.ones(n_in)
    norm = Normaliser("minmax", zeros, ones, torch.zeros(12), torch.ones(12), {"split": "train"})
    model = GRUEstimator(cfg, norm)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias[:12] = OFFSET
        model.head.bias[12:] = math.log(math.expm1(mu))  # softplus⁻¹: μ = mu exactly enough
    extra = {} if gate is None else {"gate": gate}
    return str(save_checkpoint(tmp_path / f"mu_{mu}.pt", model, extra=extra))


def _gate(score: str, threshold: float) -> dict:
    return {"score": score, "quantile": 0.99, "scale": [1.0] * 12, "threshold": threshold,
            "fitted_on": {"split": "train"}}  # fmt: skip


def _steps(est, rec, n=20):
    est.reset(rec["true_state"][0])
    out = []
    for k in range(n):
        x = est.step(*rec.inputs(k))
        out.append((x.copy(), est.filter.state.copy(), est.gated_now, est.last_score))
    return out


def test_it_switches_to_the_base_when_mu_is_above_the_threshold_and_not_below(
    tmp_path, small_dataset, builtin_robot
):
    rec = open_dataset(small_dataset).recording(0)
    ckpt = _controlled(tmp_path, 0.05, _gate("mu", 0.04))
    above = estimators.make("gru_gated", builtin_robot, checkpoint=ckpt)
    assert above.threshold == 0.04 and above.score == "mu"
    for x, base, gated, s in _steps(above, rec):
        assert gated and s == pytest.approx(0.05, rel=1e-6)
        assert np.array_equal(x, base)  # the base filter's estimate, exactly
    assert above.gated == above.ticks == 20 and above.gated_fraction == 1.0
    np.testing.assert_array_equal(above.cov, above.filter.cov)
    below = estimators.make("gru_gated", builtin_robot, checkpoint=ckpt, threshold=0.06)
    for x, base, gated, _ in _steps(below, rec):
        assert not gated
        np.testing.assert_allclose(x, base + OFFSET, atol=1e-6)  # the GRU's x̄
    assert below.gated == 0 and below.ticks == 20
    np.testing.assert_allclose(np.diag(below.cov), 0.05**2, rtol=1e-5)  # diag(μ²)
    # the plain gru of the same checkpoint never gates
    plain = replay(rec, estimators.make("gru", builtin_robot, checkpoint=ckpt))
    below.reset(rec["true_state"][0])
    np.testing.assert_array_equal(plain[:20], np.array([x for x, *_ in _steps(below, rec)]))


def test_the_ratio_score_compares_mu_with_the_base_filters_sigma(
    tmp_path, small_dataset, builtin_robot
):
    rec = open_dataset(small_dataset).recording(1)
    ckpt = _controlled(tmp_path, 0.02)
    # the ratio μ / σ grows as the filter's covariance settles: a threshold in between
    probe = estimators.make("gru_gated", builtin_robot, checkpoint=ckpt, threshold=1e9,
                            score="ratio")  # fmt: skip
    scores = [s for *_, s in _steps(probe, rec, 40)]
    mid = float(np.median(scores))
    est = estimators.make("gru_gated", builtin_robot, checkpoint=ckpt, threshold=mid,
                          score="ratio")  # fmt: skip
    est.reset(rec["true_state"][0])
    n_gated = 0
    for k in range(40):
        est.step(*rec.inputs(k))
        sigma = np.sqrt(np.maximum(np.diag(est.filter.cov), 0.0))
        want = float(np.max(0.02 / np.maximum(sigma, 1e-6)))
        assert est.last_score == pytest.approx(want, rel=1e-5)
        assert est.gated_now == (want > mid)
        n_gated += est.gated_now
    assert est.gated == n_gated and 0 < n_gated < 40


def test_a_checkpoint_without_a_gate_needs_a_threshold(tmp_path, builtin_robot):
    ckpt = _controlled(tmp_path, 0.05)
    with pytest.raises(ValueError, match=r"records no gate.*give threshold="):
        estimators.make("gru_gated", builtin_robot, checkpoint=ckpt)
    with pytest.raises(ValueError, match="fitted for score 'mu', not 'ratio'"):
        estimators.make("gru_gated", builtin_robot, checkpoint=_controlled(tmp_path, 0.04,
                        _gate("mu", 1.0)), score="ratio")  # fmt: skip
    with pytest.raises(ValueError, match="option score: expected one of"):
        estimators.make("gru_gated", builtin_robot, checkpoint=ckpt, threshold=1, score="x")
    with pytest.raises(ValueError, match="expected the option checkpoint=PATH"):
        estimators.make("gru_gated", builtin_robot)


def test_fit_gate_takes_the_quantile_of_the_training_scores():
    rng = np.random.default_rng(0)
    mu = rng.lognormal(size=(4000, 12)) * np.logspace(-3, 0, 12)  # components of other scales
    var = rng.lognormal(size=(4000, 12)) * 1e-4
    g = fit_gate(mu, var, "ratio", 0.95, {"split": "train"})
    s = gate_score(mu, var, g["score"], g["scale"])
    assert np.mean(s > g["threshold"]) == pytest.approx(0.05, abs=0.002)
    assert g["fitted_on"]["gated_fraction"] == pytest.approx(0.05, abs=0.002)
    assert g["fitted_on"]["split"] == "train" and g["fitted_on"]["n_windows"] == 4000
    # the per-component medians: every component can gate, not only the one of largest units
    which = np.argmax(mu / np.sqrt(var) / g["scale"], axis=1)[s > g["threshold"]]
    assert len(np.unique(which)) == 12
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="quantile: expected a number in"):
            fit_gate(mu, var, "ratio", bad)
    with pytest.raises(ValueError, match="gate score: expected one of"):
        fit_gate(mu, var, "sigma")


def test_training_stores_a_gate_fitted_on_the_training_split(
    small_dataset, tmp_path, builtin_robot
):
    over = {"optim.steps": 20, "checkpoint.eval_every": 10, "gate.quantile": 0.9}
    result = train(tiny_config(small_dataset, tmp_path / "run", **over))
    gate = load_checkpoint(tmp_path / "run" / "last.pt")["gate"]
    assert gate == result["gate"]
    assert gate["score"] == "ratio" and gate["quantile"] == 0.9 and len(gate["scale"]) == 12
    assert gate["fitted_on"]["traj_ids"] == result["train_trajectories"]
    assert gate["fitted_on"]["gated_fraction"] == pytest.approx(0.1, abs=0.02)
    held = result["heldout_gated"]
    assert 0.0 <= held["gated_fraction"] <= 1.0 and set(held) >= {"rmse_gated", "rmse_base"}
    est = estimators.make("gru_gated", builtin_robot, checkpoint=str(tmp_path / "run/last.pt"))
    assert est.threshold == gate["threshold"]
    with pytest.raises(ValueError, match=r"gate\.quantile"):
        train(tiny_config(small_dataset, tmp_path / "bad", **{"gate.quantile": 1.0}))


def test_it_is_registered_and_resolved_like_gru(tmp_path):
    assert "gru_gated" in estimators.available()
    assert estimators.NEEDS_CHECKPOINT == ("gru", "gru_gated")
    names = [s.name for s in resolve_estimators("all")]
    assert "gru_gated" not in names and "gru" not in names  # no checkpoint: left out
    specs = {s.name: s for s in resolve_estimators("all", checkpoint="ck.pt")}
    assert specs["gru_gated"].options == {"checkpoint": "ck.pt"} == specs["gru"].options
    (spec,) = resolve_estimators("gru_gated:gated:threshold=2", checkpoint="ck.pt")
    assert (spec.label, spec.options) == ("gated", {"threshold": 2, "checkpoint": "ck.pt"})
    with pytest.raises(ValueError, match=r"'gru_gated' \(gru_gated\): expected checkpoint"):
        resolve_estimators("gru_gated")


def test_a_closed_loop_trial_records_the_gated_share(tmp_path):
    from optistate_env.study.trial import run_trial

    ckpt = _controlled(tmp_path, 0.05, _gate("mu", 0.04))  # μ above the threshold: always gated
    for threshold, share in ((None, 1.0), (1e9, 0.0)):
        opts = {"checkpoint": ckpt, **({"threshold": threshold} if threshold else {})}
        row = run_trial({"name": "gru_gated", "options": opts}, "flat", 0, 0.3)
        assert row["gated_fraction"] == share and not row["fell"]
    assert "gated_fraction" not in run_trial("optistate_kf", "flat", 0, 0.1)

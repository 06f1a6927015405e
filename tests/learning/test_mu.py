"""The uncertainty output μ: the losses (``loss.mu``) rank heteroscedastic errors, the μ head
and loss options round-trip through checkpoints, bad values are refused; the held-out metrics
(Spearman, fraction within μ) on known cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from optistate_env.conventions import FEATURE_NAMES
from optistate_env.data.metrics import heldout_metrics
from optistate_env.learning import GRUConfig, GRUEstimator, fit_normaliser, load_model
from optistate_env.learning.gru import targets
from tests.learning.configs import tiny_config
from trainers.train_gru import (
    MU_ONLY_KEY,
    gru_loss,
    train,
    with_mu_calibration,
)

N, F = 10, len(FEATURE_NAMES)
SCALE_COL = 12  # p_FL_x at the window's last tick sets the error scale in the synthetic data


@pytest.fixture
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _hetero(n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Windows (n, N, 58) and truth = x̂ + σ · Laplace noise, σ from one input (×55 range)."""
    f = torch.randn(n, N, F, generator=g)
    sigma = 0.02 * torch.exp(2.0 * torch.tanh(f[:, -1, SCALE_COL : SCALE_COL + 1]))
    u = torch.rand(n, 12, generator=g) - 0.5
    noise = -torch.sign(u) * torch.log1p(-2.0 * u.abs())  # Laplace(0, 1)
    return f, (f[:, -1, :12] + sigma * noise).double()


def _fit(mu_loss: str, mu_head: str = "shared", steps: int = 250) -> GRUEstimator:
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    cfg = GRUConfig(
        variant="no_vision",
        residual="all",
        normaliser="standard",
        hidden=32,
        layers=1,
        mu_head=mu_head,
    )
    f0, t0 = _hetero(4000, g)
    m = GRUEstimator(cfg, fit_normaliser(cfg, f0[:, -1], t0, fitted_on={"split": "train"}))
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for _ in range(steps):
        f, t = _hetero(256, g)
        loss, _ = gru_loss(m, f, t, None, 1.0, mu_loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m.eval()


@pytest.mark.parametrize("mu_loss", ["mse", "laplace"])
def test_mu_ranks_heteroscedastic_errors_and_a_constant_does_not(mu_loss, one_thread):
    m = _fit(mu_loss)
    f, t = _hetero(3000, torch.Generator().manual_seed(1))
    with torch.no_grad():
        xbar, mu = m(f, None)
    kf = f[:, -1, :12].double().numpy()
    rho = heldout_metrics(xbar.double().numpy(), mu.double().numpy(), kf, t.numpy())[
        "spearman_mu_abs_error"
    ]
    assert rho["mean"] > 0.5 and min(v for k, v in rho.items() if k != "mean") > 0.4
    const = np.full((len(t), 12), float(mu.mean()))
    flat = heldout_metrics(xbar.double().numpy(), const, kf, t.numpy())["spearman_mu_abs_error"]
    assert flat["mean"] == 0.0  # a constant ranks nothing
    # the scale of μ: E|e| of a Laplace error, so about 1 − 1/e of the errors lie within μ
    e = (xbar.double() - t).abs()
    assert 0.5 < float((e <= mu.double()).double().mean()) < 0.75


def test_laplace_nll_is_minimised_at_the_mean_absolute_error():
    """With x̄ fixed, the μ term's minimiser over a constant μ_n is mean |e| (as for MSE)."""
    cfg = GRUConfig(variant="no_vision", residual="all", normaliser="standard", hidden=8, layers=1)
    g = torch.Generator().manual_seed(2)
    f, t = _hetero(512, g)
    m = GRUEstimator(cfg, fit_normaliser(cfg, f[:, -1], t, fitted_on={"split": "train"}))
    with torch.no_grad():
        y, _ = m.forward_normalised(f)
        t_n = m.normalise_targets(targets(cfg, f[:, -1], t))
        target = (y - t_n).abs().mean(0)  # (12,)
    best = {}
    for mu_loss in ("mse", "laplace"):
        scales = torch.linspace(0.5, 1.5, 41)
        losses = []
        for s in scales:
            bias = torch.log(torch.expm1(s * target))  # softplus⁻¹: μ_n = s · mean |e|
            with torch.no_grad():
                m.head.weight[12:] = 0.0
                m.head.bias[12:] = bias
                _, parts = gru_loss(m, f, t, None, 1.0, mu_loss)
            losses.append(parts["loss_mu"])
        best[mu_loss] = float(scales[int(np.argmin(losses))])
    assert best["laplace"] == pytest.approx(1.0, abs=0.03)
    assert best["mse"] == pytest.approx(1.0, abs=0.03)


def test_mu_only_windows_train_mu_and_not_the_estimate():
    cfg = GRUConfig(variant="no_vision", hidden=8, layers=1, mu_head="mlp")
    g = torch.Generator().manual_seed(3)
    f, t = _hetero(16, g)
    m = GRUEstimator(cfg, fit_normaliser(cfg, f[:, -1], t, fitted_on={"split": "train"}))
    only = torch.ones(16, dtype=torch.bool)
    loss, parts = gru_loss(m, f, t, None, 1.0, "laplace", mu_only=only)
    loss.backward()
    assert parts["loss_state"] == 0.0
    assert m.head.weight.grad.abs().sum() == 0 and m.gru.weight_ih_l0.grad.abs().sum() == 0
    assert m.mu_net[0].weight.grad.abs().sum() > 0


def tiny(dataset, out, **over) -> dict:
    """A 1 × 16 GRU for 6 steps (the μ options only need to run and round-trip)."""
    small = {"model.hidden": 16, "model.layers": 1, "optim.batch_size": 16, "optim.steps": 6}
    return tiny_config(dataset, out, **{**small, "checkpoint.eval_every": 6, **over})


def test_mu_options_round_trip_through_checkpoints(small_dataset, tmp_path):
    over = {"loss.mu": "laplace", "loss.mu_calibration": 0.25, "model.mu_head": "mlp"}
    r = train(tiny(small_dataset, tmp_path, **over))
    assert math.isfinite(r["train_loss_final"]) and "within_mu" in r["heldout_last"]
    doc = torch.load(tmp_path / "last.pt", weights_only=True)
    assert doc["config"]["loss"]["mu"] == "laplace"
    assert doc["config"]["loss"]["mu_calibration"] == 0.25
    m = load_model(tmp_path / "last.pt")
    assert m.cfg.mu_head == "mlp" and m.mu_net is not None
    # resuming with the same options continues; another μ head is another model config
    r = train(
        tiny(
            small_dataset,
            tmp_path / "b",
            **over,
            **{"checkpoint.resume": str(tmp_path / "last.pt"), "optim.steps": 8},
        )
    )
    assert r["steps"] == 8
    with pytest.raises(ValueError, match=r"another model config.*mu_head"):
        train(
            tiny(small_dataset, tmp_path / "c", **{"checkpoint.resume": str(tmp_path / "last.pt")})
        )


def test_checkpoint_saved_before_the_mu_head_option_loads_as_shared(tmp_path):
    from optistate_env.learning import save_checkpoint

    cfg = GRUConfig(variant="no_vision", hidden=8, layers=1)
    g = torch.Generator().manual_seed(4)
    f, t = _hetero(64, g)
    m = GRUEstimator(cfg, fit_normaliser(cfg, f[:, -1], t, fitted_on={"split": "train"}))
    path = save_checkpoint(tmp_path / "old.pt", m, {"loss": {"mu_weight": 1.0}})
    doc = torch.load(path, weights_only=True)
    for k in ("mu_head", "mu_hidden"):  # the model config of the version before
        del doc["model_config"][k]
    torch.save(doc, path)
    old = load_model(path)
    assert old.cfg.mu_head == "shared"
    torch.testing.assert_close(old(f[:4], None), m(f[:4], None))


def test_bad_mu_options_are_refused(small_dataset, tmp_path):
    with pytest.raises(ValueError, match=r"loss.mu: expected one of \('mse', 'laplace'\)"):
        train(tiny(small_dataset, tmp_path, **{"loss.mu": "gauss"}))
    with pytest.raises(ValueError, match=r"model\.mu_head: expected one of"):
        GRUConfig(mu_head="ensemble")
    with pytest.raises(ValueError, match=r"model\.mu_hidden"):
        GRUConfig(mu_head="mlp", mu_hidden=0)
    with pytest.raises(ValueError, match=r"loss.mu_calibration: expected a fraction"):
        train(tiny(small_dataset, tmp_path, **{"loss.mu_calibration": 1.0}))
    cfg = GRUConfig(variant="no_vision", hidden=8, layers=1)
    f, t = _hetero(8, torch.Generator().manual_seed(5))
    m = GRUEstimator(cfg, fit_normaliser(cfg, f[:, -1], t, fitted_on={"split": "train"}))
    with pytest.raises(ValueError, match=r"loss\.mu: expected"):
        gru_loss(m, f, t, None, 1.0, "nll")


def test_mu_calibration_marks_the_end_of_every_trajectory(small_dataset):
    from optistate_env.data.dataset import open_dataset

    ds = open_dataset(small_dataset)
    assert with_mu_calibration(ds, 0.0) is ds
    ticks = with_mu_calibration(ds, 0.25).ticks
    for i in torch.unique(ticks["traj_id"]):
        rows = ticks["traj_id"] == i
        flag, step = ticks[MU_ONLY_KEY][rows], ticks["step"][rows]
        n = int(rows.sum())
        assert int(flag.sum()) == n - math.ceil(0.75 * n)
        assert bool(flag[step.argmax()]) and not bool(flag[step.argmin()])


def test_heldout_metrics_wrap_angles_and_count_within_mu():
    """A 2π angle error is no error; μ ranks a known error exactly; within_mu by hand."""
    n = 200
    truth = np.zeros((n, 12))
    err = np.linspace(0.001, 0.1, n)[:, None] * np.ones((1, 12))
    xbar = truth + err
    xbar[:, 2] += 2 * np.pi  # wrapped: the same θz error
    mu = 2.0 * err  # perfectly ranked
    mu[:, 5] = 0.05  # r_z: constant μ
    h = heldout_metrics(xbar, mu, truth, truth)
    rho = h["spearman_mu_abs_error"]
    assert rho["theta_z"] == pytest.approx(1.0) and rho["r_z"] == 0.0  # constant μ: 0
    assert rho["mean"] == pytest.approx(11 / 12)  # and it counts in the mean
    assert h["rmse_gru"]["theta_z"] == pytest.approx(h["rmse_gru"]["theta_x"])
    assert h["within_mu"]["theta_x"] == 1.0
    assert h["within_mu"]["r_z"] == pytest.approx(np.mean(err[:, 5] <= 0.05))

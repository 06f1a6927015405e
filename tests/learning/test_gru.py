"""The GRU estimator: layout, shapes, normaliser (train split only), streaming, checkpoints."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from optistate_env.conventions import FEATURE_NAMES
from optistate_env.data.dataset import open_dataset
from optistate_env.learning import (
    GRUConfig,
    GRUEstimator,
    GRUStreamer,
    check_compatible,
    fit_normaliser,
    input_layout,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from optistate_env.learning.gru import targets
from trainers.train_gru import make_normaliser, make_splits

N, F, D = 10, len(FEATURE_NAMES), 128


def _rows(n: int = 300, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(n, F, generator=g)
    truth = feats[:, :12].double() + 0.1 * torch.randn(n, 12, generator=g).double()
    return feats, truth, torch.randn(n, D, generator=g)


def _model(**kw) -> GRUEstimator:
    cfg = GRUConfig(**{"hidden": 16, "layers": 2, **kw})
    f, t, lat = _rows()
    norm = fit_normaliser(
        cfg,
        f,
        t,
        lat if cfg.uses_vision else None,
        traj_id=torch.zeros(len(f), dtype=torch.int64),
        fitted_on={"split": "train"},
    )
    torch.manual_seed(0)
    return GRUEstimator(cfg, norm).eval()


def test_input_layout_per_variant():
    full, _ = input_layout(GRUConfig(variant="full"))
    assert len(full) == 12 + 128 + 12 + 12 + 3 + 3 + 12
    assert full[:12] == list(FEATURE_NAMES[:12]) and full[12] == "latent_0"
    assert full[-1] == "f_RR_z"
    no_kf, _ = input_layout(GRUConfig(variant="no_kf"))
    assert no_kf[0] == "latent_0" and len(no_kf) == 128 + 42
    no_vision, idx = input_layout(GRUConfig(variant="no_vision", contact=True))
    assert len(no_vision) == 12 + 42 + 4 and no_vision[-4:] == [
        f"c_{k}" for k in ("FL", "FR", "RL", "RR")
    ]
    assert [FEATURE_NAMES[i] for i in idx] == no_vision


def test_bad_configs_refused():
    with pytest.raises(ValueError, match="variant"):
        GRUConfig(variant="vision_only")
    with pytest.raises(ValueError, match="no x̂"):
        GRUConfig(variant="no_kf", residual="all")
    with pytest.raises(ValueError, match="relative_pose needs"):
        GRUConfig(variant="no_vision", relative_pose=True, residual="yaw")
    with pytest.raises(ValueError, match="unknown key"):
        GRUConfig.from_dict({"variant": "full", "heads": 4})


@pytest.mark.parametrize(
    "kw",
    [
        {"variant": "full"},
        {"variant": "no_kf"},
        {"variant": "no_vision", "contact": True},
        {"variant": "no_vision", "residual": "all", "relative_pose": True},
    ],
)
def test_shapes_and_finite_outputs(kw):
    m = _model(**kw)
    feats = torch.randn(5, N, F)
    lat = torch.randn(5, N, D) if m.cfg.uses_vision else None
    xbar, mu = m(feats, lat)
    assert xbar.shape == (5, 12) and mu.shape == (5, 12)
    assert torch.all(torch.isfinite(xbar)) and torch.all(mu >= 0)


def test_vision_variant_without_latents_says_encode():
    m = _model(variant="full")
    with pytest.raises(ValueError, match="encode"):
        m(torch.randn(2, N, F), None)


def test_residual_targets_wrap_yaw_and_keep_unwrapped_convention():
    cfg = GRUConfig(variant="no_vision", residual="yaw")
    feats = torch.zeros(1, F)
    feats[0, 2] = 3.1 + 2 * math.pi  # x̂ yaw, unwrapped
    truth = torch.zeros(1, 12, dtype=torch.float64)
    truth[0, 2] = -3.1 + 4 * math.pi  # the same heading + 0.083 rad, another unwrapping
    t = targets(cfg, feats, truth)
    assert t[0, 2].item() == pytest.approx(2 * math.pi - 6.2, abs=1e-5)
    assert t[0, 5] == 0.0  # a non-residual component's target is the truth itself


def test_normaliser_is_fitted_on_the_training_split_only(small_dataset):
    ds = open_dataset(small_dataset)
    cfg = GRUConfig(variant="no_vision")
    dcfg = {"data": {"test_per_terrain": 1, "split_seed": 0}}
    train_ids, test_ids = make_splits(dcfg, ds)
    assert set(train_ids).isdisjoint(test_ids) and len(test_ids) == 2
    before = make_normaliser(cfg, ds, train_ids)
    assert before.fitted_on["split"] == "train" and before.fitted_on["traj_ids"] == train_ids
    ticks = ds.ticks.to_tensordict()
    test_rows = torch.isin(ticks["traj_id"], torch.tensor(test_ids))
    ticks["features"][test_rows] *= 100.0
    ticks["true_state"][test_rows] += 50.0
    after = make_normaliser(cfg, dataclasses.replace(ds, ticks=ticks), train_ids)
    assert after.equals(before)
    ticks["features"][~test_rows] *= 2.0  # the check can fail: train data do move it
    assert not make_normaliser(cfg, dataclasses.replace(ds, ticks=ticks), train_ids).equals(before)


@pytest.mark.parametrize("variant", ["no_vision", "full"])
def test_streaming_carry_equals_windowed_from_zero_state(variant):
    m = _model(variant=variant)
    feats = torch.randn(1, N, F)
    lat = torch.randn(1, N, D) if m.cfg.uses_vision else None
    ref_x, ref_mu = m(feats, lat)
    s = GRUStreamer(m, mode="carry")
    for k in range(N):
        x, mu = s.step(feats[0, k], None if lat is None else lat[0, k])
    torch.testing.assert_close(x, ref_x[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(mu, ref_mu[0], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kw", [{}, {"residual": "all", "relative_pose": True}])
def test_streaming_window_mode_equals_the_env_window_every_tick(kw):
    from optistate_env.features import FeatureWindow

    m = _model(variant="no_vision", **kw)
    rows = torch.randn(25, F)
    s, win = GRUStreamer(m, mode="window"), FeatureWindow(N)
    for k in range(25):
        win.push(rows[k].numpy())
        x, _ = s.step(rows[k])
        ref, _ = m(torch.as_tensor(win.array())[None])
        torch.testing.assert_close(x, ref[0], atol=1e-5, rtol=1e-5)


def test_checkpoint_round_trip_weights_only(tmp_path):
    m = _model(variant="no_vision", contact=True)
    path = save_checkpoint(tmp_path / "m.pt", m, {"data": {"window": 10}}, step=7)
    doc = torch.load(path, weights_only=True)  # plain tensors and values only
    assert doc["schema"] == "optistate-gru" and doc["step"] == 7
    assert doc["input_names"] == input_layout(m.cfg)[0]
    m2 = load_model(path)
    feats = torch.randn(3, N, F)
    torch.testing.assert_close(m2(feats, None), m(feats, None))
    assert m2.cfg == m.cfg and m2.normaliser.equals(m.normaliser)


def _saved(tmp_path, **kw):
    m = _model(**{"variant": "no_vision", **kw})
    path = save_checkpoint(tmp_path / "m.pt", m, {"data": {"window": 10}})
    return m, path, torch.load(path, weights_only=True)


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda d: d.update(schema="optistate-vit"), "schema tag"),
        (lambda d: d.update(schema_version=99), "schema version"),
        (lambda d: d.pop("normaliser"), r"missing key\(s\) \['normaliser'\]"),
        (lambda d: d["feature_names"].__setitem__(3, "kf_px"), "other feature columns"),
        (lambda d: d["input_names"].__setitem__(0, "latent_0"), "input layout"),
        (lambda d: d["normaliser"].update(in_scale=torch.ones(3)), "in_scale"),
        (lambda d: d["model_config"].update(variant="full"), "input layout"),
    ],
)
def test_invalid_checkpoints_are_refused_with_the_reason(tmp_path, edit, reason):
    _, path, doc = _saved(tmp_path)
    edit(doc)
    torch.save(doc, path)
    with pytest.raises(ValueError, match=reason):
        load_checkpoint(path)


def test_checkpoint_of_another_config_or_normaliser_refused(tmp_path):
    m, path, _ = _saved(tmp_path)
    doc = load_checkpoint(path)
    check_compatible(doc, m.cfg, m.normaliser, {"window": 10})  # its own: fine
    with pytest.raises(ValueError, match=r"another model config.*hidden"):
        check_compatible(doc, dataclasses.replace(m.cfg, hidden=32))
    other = m.normaliser
    other.in_shift = other.in_shift + 1.0
    with pytest.raises(ValueError, match="normaliser differs"):
        check_compatible(doc, m.cfg, other)
    with pytest.raises(ValueError, match="another data config"):
        check_compatible(doc, m.cfg, None, {"window": 20})
    torch.save({"not": "a checkpoint"}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="schema tag"):
        load_checkpoint(tmp_path / "x.pt")


@pytest.mark.parametrize("variant", ["full", "no_vision"])
def test_fast_inference_core_equals_nn_gru(variant):
    """Inference at small batch runs the compiled core (fast_gru.py); it equals nn.GRU's path,
    follows weight changes, and training (autograd) still runs nn.GRU."""
    m = _model(variant=variant, hidden=32, layers=3)
    g = torch.Generator().manual_seed(1)
    for batch in (1, 4):
        w = torch.randn(batch, 10, F, generator=g)
        lat = torch.randn(batch, 10, D, generator=g) if m.cfg.uses_vision else None
        with torch.inference_mode():
            fast = m(w, lat)
            m.fast_inference = False
            ref = m(w, lat)
            m.fast_inference = True
        for a, b in zip(fast, ref, strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    assert m._fast is not None  # the compiled core did run
    with torch.no_grad():
        m.gru.weight_hh_l1.add_(0.05)  # an in-place change (what an optimiser step does)
        changed = m(w, lat)
        m.fast_inference = False
        ref = m(w, lat)
        m.fast_inference = True
    torch.testing.assert_close(changed[0], ref[0], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(changed[0], fast[0])
    y, _ = m.forward_normalised(w, lat)  # grad enabled: nn.GRU, differentiable
    assert y.requires_grad

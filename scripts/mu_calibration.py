"""How well μ, and the base filter's own σ, rank and bound a study's held-out errors.

Reproduces the analysis "μ from the base filter's σ" of ``docs/study.md``: for one GRU of a
``reproduce`` folder (``gru/LABEL/best.pt``), on its trainer's validation split (the training
dataset's split, or its ``data.validation`` dataset: ``trainers.train_gru.make_splits``) and on the
study's held-out dataset, the absolute errors ``|e|`` of its estimate (position corrections
low-passed at ``position_tau``, as the study scores them), its μ and the base filter's σ
(``√kf_cov`` over the GRU's base, :func:`~optistate_env.data.rebase.with_base`). Reported per
component group (the mean over its components), held out: Spearman of μ and of σ against ``|e|``;
the fraction within μ; the fraction within ``k·σ`` and within ``k·(a μ + b σ + c)`` (non-negative
least squares fitted on the validation split, ``k`` the 0.6 quantile there of ``|e|`` over the fit,
so that 60 % of the validation errors lie within); and the ratio of the held-out to the validation
median error.

python scripts/mu_calibration.py STUDY_DIR [LABEL] [POSITION_TAU]   (LABEL default full_inekf)
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import nnls
from scipy.stats import spearmanr

from optistate_env.data.dataset import Dataset, open_dataset
from optistate_env.data.loaders import window_starts
from optistate_env.data.rebase import with_base
from optistate_env.learning.checkpoint import load_checkpoint
from optistate_env.learning.policy import LearnedEstimator
from optistate_env.learning.smoothing import smooth_positions
from optistate_env.metrics import state_error
from trainers.train_gru import make_splits

log = logging.getLogger("mu_calibration")

GROUPS = {
    "angles": [0, 1, 2],
    "positions": [3, 4, 5],
    "rates": [6, 7, 8],
    "velocities": [9, 10, 11],
}
WITHIN = 0.6  # the validation fraction the scales are set to


def errors(
    model: LearnedEstimator, ds: Dataset, ids: list[int] | None, tau: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``|e|``, μ and the base filter's σ (n, 12) at the last tick of every full window of the
    trajectories ``ids`` (None: all) of ``ds``."""
    ds = with_base(ds, model.base)
    t = ds.ticks.to_tensordict()
    n = model.config.window
    starts = window_starts(t["traj_id"], n)
    if ids is not None:
        starts = starts[torch.isin(t["traj_id"][starts], torch.tensor(ids))]
    idx = starts[:, None] + torch.arange(n)
    last = idx[:, -1]
    latents = ds.tick_latents()[idx].numpy() if model.config.variant == "full" else None
    xs, mus = [], []
    for a in range(0, len(idx), 4096):
        lat = None if latents is None else latents[a : a + 4096]
        x, mu = model.estimate(t["features"][idx[a : a + 4096]].numpy(), lat)
        xs.append(x)
        mus.append(mu)
    x = np.concatenate(xs).astype(np.float64)
    xhat = t["features"][last, :12].numpy().astype(np.float64)
    traj = t["traj_id"][last].numpy()
    if tau > 0:
        for tid in np.unique(traj):
            sel = traj == tid
            x[sel] = smooth_positions(x[sel], xhat[sel], tau)
    err = np.abs(state_error(x, t["true_state"][last].numpy()))
    return err, np.concatenate(mus), np.sqrt(t["kf_cov"][last].numpy().astype(np.float64))


def report(val: tuple, held: tuple) -> dict[str, dict[str, float]]:
    """The figures of the module docstring, per group."""
    ev, muv, sv = val
    eh, muh, sh = held
    out = {}
    for name, comps in GROUPS.items():
        rows = []
        for c in comps:
            k_s = np.quantile(ev[:, c] / sv[:, c], WITHIN)
            fit_v = np.stack([muv[:, c], sv[:, c], np.ones(len(sv))], 1)
            coef, _ = nnls(fit_v, ev[:, c])
            k_f = np.quantile(ev[:, c] / np.maximum(fit_v @ coef, 1e-12), WITHIN)
            fit_h = k_f * (np.stack([muh[:, c], sh[:, c], np.ones(len(sh))], 1) @ coef)
            rows.append([
                spearmanr(muh[:, c], eh[:, c])[0],
                spearmanr(sh[:, c], eh[:, c])[0],
                spearmanr(fit_h, eh[:, c])[0],
                np.mean(eh[:, c] <= muh[:, c]),
                np.mean(eh[:, c] <= k_s * sh[:, c]),
                np.mean(eh[:, c] <= fit_h),
                np.median(eh[:, c]) / np.median(ev[:, c]),
            ])  # fmt: skip
        keys = ("spearman_mu", "spearman_sigma", "spearman_fit", "within_mu", "within_k_sigma",
                "within_fit", "heldout_over_validation_median")  # fmt: skip
        out[name] = dict(zip(keys, np.nanmean(np.array(rows), axis=0).round(3).tolist(),
                             strict=True))  # fmt: skip
    return out


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not argv:
        raise SystemExit(__doc__)
    study = Path(argv[0])
    label = argv[1] if len(argv) > 1 else "full_inekf"
    tau = float(argv[2]) if len(argv) > 2 else 10.0
    ck = study / "gru" / label / "best.pt"
    checkpoint = load_checkpoint(ck)
    base = checkpoint["model_config"]["base"]
    model = LearnedEstimator.load(ck, base=base)
    train = open_dataset(study / "dataset")
    vpath = checkpoint["config"]["data"].get("validation")  # its own validation dataset, if any
    val = open_dataset(vpath) if vpath else train
    _, val_ids = make_splits(checkpoint["config"], train, val)
    log.info("%s over %s; validation trajectories %s", ck, base, val_ids)
    figures = report(errors(model, val, val_ids, tau),
                     errors(model, open_dataset(study / "heldout"), None, tau))  # fmt: skip
    for name, row in figures.items():
        log.info("%-10s %s", name, "  ".join(f"{k} {v:.2f}" for k, v in row.items()))


if __name__ == "__main__":
    main(sys.argv[1:])

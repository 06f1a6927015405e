"""How much smoothing a filter's angles or angular rates could gain: the bound behind "ω sits at
1.0" in docs/study.md.

For each held-out trajectory of a dataset, the filter ``base`` (default ``inekf``) is replayed
on the recorded inputs (:func:`~optistate_env.study.heldout.features_over`) and its estimate of
one component group (``angles`` or ``rates``) is smoothed two ways, then scored against the
truth as a ratio to the unsmoothed RMSE:

- a causal exponential average ``y_k = α x_k + (1 − α) y_{k−1}`` (what a causal estimator could
  do with the filter's output alone);
- a centred moving average of ``n`` ticks (non-causal: it sees the future, so it is more than
  any causal smoother of the same signal gets).

It also reports the truth's standard deviation and the standard deviation of its change per
tick. Where the truth moves more per tick than the filter's error, every smoother loses.

python scripts/smoothing_bound.py DATASET [angles|rates] [BASE]
"""

from __future__ import annotations

import logging
import sys

import numpy as np

from optistate_env.data.dataset import open_dataset
from optistate_env.study.heldout import features_over

log = logging.getLogger("smoothing_bound")

GROUPS = {"angles": slice(0, 3), "rates": slice(6, 9)}
ALPHAS = (0.9, 0.7, 0.5)
WIDTHS = (3, 5, 9)


def smoothing_ratios(dataset: str, group: str = "rates", base: str = "inekf") -> dict:
    """The ratios of the module docstring: ``{"rmse", "ema": {α: 3 ratios}, "centred": {n: 3
    ratios}, "truth_std", "truth_step_std"}``."""
    if group not in GROUPS:
        raise ValueError(f"group: expected one of {list(GROUPS)}, got {group!r}")
    ds = open_dataset(dataset)
    t = ds.ticks.to_tensordict()
    g = GROUPS[group]
    x = features_over(ds, t, base)[:, g].numpy().astype(np.float64)
    truth = t["true_state"][:, g].numpy().astype(np.float64)
    traj = t["traj_id"].numpy()
    rows = [np.nonzero(traj == tid)[0] for tid in np.unique(traj)]

    def rmse(y: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean((y - truth) ** 2, axis=0))

    ref = rmse(x)
    out = {"rmse": ref.tolist(), "ema": {}, "centred": {}}
    for a in ALPHAS:
        y = x.copy()
        for idx in rows:
            for k in range(1, len(idx)):
                y[idx[k]] = a * x[idx[k]] + (1 - a) * y[idx[k - 1]]
        out["ema"][a] = (rmse(y) / ref).tolist()
    for n in WIDTHS:
        y = x.copy()
        for idx in rows:
            for j in range(3):
                y[idx, j] = np.convolve(x[idx, j], np.ones(n) / n, mode="same")
        out["centred"][n] = (rmse(y) / ref).tolist()
    steps = np.concatenate([np.diff(truth[idx], axis=0) for idx in rows])
    out["truth_std"] = truth.std(0).tolist()
    out["truth_step_std"] = steps.std(0).tolist()
    return out


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not 1 <= len(argv) <= 3:
        log.error(__doc__.strip().splitlines()[-1])
        return 2
    r = smoothing_ratios(*argv)
    fmt = lambda v: ", ".join(f"{x:.4g}" for x in v)  # noqa: E731
    log.info("RMSE: %s", fmt(r["rmse"]))
    for a, v in r["ema"].items():
        log.info("causal exponential average α = %.1f: ratio %s", a, fmt(v))
    for n, v in r["centred"].items():
        log.info("centred mean of %d ticks: ratio %s", n, fmt(v))
    log.info("truth: std %s; its change per tick: std %s", fmt(r["truth_std"]),
             fmt(r["truth_step_std"]))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

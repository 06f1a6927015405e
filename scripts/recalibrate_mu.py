"""Refit a GRU checkpoint's μ calibration on another dataset and score both calibrations held out.

The lever behind the ``standard`` profile's validation dataset (docs/learning.md, "μ calibrated
with the base filter's σ"): a checkpoint calibrated on its 20 s validation split against the same
network calibrated on trajectories drawn as the held-out ones are. Copies ``CHECKPOINT`` to
``OUT/recalibrated.pt``, fits the calibration there on every window of ``DATASET`` (over the
checkpoint's base filter, :func:`trainers.train_gru.make_mu_calibration`), and scores both on
every trajectory of ``HELDOUT`` (``evaluate_heldout``, position corrections low-passed at
``POSITION_TAU`` s as the study scores them). Logs the Spearman of μ with |error| and the fraction
within μ per component group (θ, r, ω, v) for each.

python scripts/recalibrate_mu.py CHECKPOINT DATASET HELDOUT OUT [POSITION_TAU]   (default 10)
"""

from __future__ import annotations

import logging
import shutil
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger("recalibrate_mu")


def recalibrate(
    checkpoint: str | Path, dataset: str | Path, heldout: str | Path, out: str | Path,
    position_tau: float = 10.0,
) -> dict[str, dict[str, list[float]]]:  # fmt: skip
    """``{"original" | "recalibrated": {"spearman": [θ, r, ω, v], "within": [θ, r, ω, v]}}``
    (group means) of ``checkpoint`` as stored and refitted on ``dataset``, held out on
    ``heldout``."""
    from optistate_env.data.dataset import open_dataset
    from optistate_env.data.metrics import split_rows, split_windows
    from optistate_env.data.rebase import with_base
    from optistate_env.learning import load_model
    from optistate_env.learning.checkpoint import load_checkpoint, update_checkpoint
    from optistate_env.study.heldout import evaluate_heldout
    from optistate_env.study.report import _groups
    from trainers.train_gru import make_mu_calibration

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    refit = out / "recalibrated.pt"
    shutil.copy(checkpoint, refit)
    model = load_model(refit)
    if model.cfg.uses_vision:
        raise ValueError(f"{checkpoint}: a vision GRU; this script refits no-vision models only")
    ds = with_base(open_dataset(dataset), load_checkpoint(refit)["model_config"]["base"])
    ids = ds.trajectory_ids().tolist()
    windows = split_windows(split_rows(ds, ids), model.cfg.window)
    update_checkpoint(refit, mu_calibration=make_mu_calibration(model, windows, ids, str(dataset)))
    m = evaluate_heldout(heldout, {"original": str(checkpoint), "recalibrated": str(refit)}, out,
                         split="all", position_tau=position_tau)  # fmt: skip
    res: dict[str, Any] = {}
    for name in ("original", "recalibrated"):
        mm = m["mu"][name]
        res[name] = {"spearman": _groups(mm["spearman"]), "within": _groups(mm["within_mu"])}
    return res


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if len(argv) not in (4, 5):
        print(__doc__, file=sys.stderr)
        return 2
    tau = float(argv[4]) if len(argv) == 5 else 10.0
    for name, row in recalibrate(*argv[:4], position_tau=tau).items():
        log.info("%-12s Spearman θ, r, ω, v %s; within μ %s", name,
                 ", ".join(f"{v:.2f}" for v in row["spearman"]),
                 ", ".join(f"{v:.2f}" for v in row["within"]))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""`optistate evaluate`'s closed loop: a non-finite estimate is a failure of its estimator."""

from __future__ import annotations

import numpy as np

from optistate_env import estimators as registry
from optistate_env.estimation.base import Estimator
from optistate_env.metrics import per_component
from optistate_env.study.evaluate import write_report
from optistate_env.study.trial import run_trial


class _Broken(Estimator):
    """Returns NaN from its fifth tick on."""

    name = "broken"

    def reset(self, x0=None):
        self.x0 = np.zeros(12) if x0 is None else np.asarray(x0, dtype=float)
        self.k = 0
        self.state = self.x0.copy()
        self.cov = np.eye(12)

    def step(self, reading, forces_w, contact):
        self.k += 1
        self.state = self.x0.copy() if self.k < 5 else np.full(12, np.nan)
        return self.state


def test_non_finite_estimates_are_counted_as_substituted_ticks(
    builtin_robot, tmp_path, monkeypatch
):
    monkeypatch.setitem(registry.BUILTIN, "broken", lambda robot, **options: _Broken())
    r = run_trial("broken", "flat", 0, 0.2, robot=builtin_robot)
    ticks = round(r["seconds"] / 0.005)
    # the action of every NaN tick is replaced, none of the finite ones (the estimator steps
    # once at the reset, so the actions of steps 4 on are NaN)
    assert r["substituted_ticks"] == ticks - 4
    good = run_trial("optistate_kf", "flat", 0, 0.2, robot=builtin_robot)
    assert good["substituted_ticks"] == 0

    m = {"broken": {"flat": {"fell": r["fell"], "seconds": r["seconds"],
                             "vel_rmse": r["vel_rmse"],
                             "est_rmse": per_component([float("nan")] * 12),
                             "substituted_ticks": r["substituted_ticks"],
                             "failures": int(r["fell"]) + r["substituted_ticks"]}}}  # fmt: skip
    write_report(tmp_path, {"closed_loop": m}, {}, [])
    row = next(x for x in (tmp_path / "report.md").read_text().splitlines() if "| broken |" in x)
    n = r["substituted_ticks"]
    assert f"| {n} | {int(r['fell']) + n} |" in row

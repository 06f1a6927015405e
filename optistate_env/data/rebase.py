"""A dataset's feature rows over another base filter: the GRU's x̂ columns from any estimator.

The 58-column feature row of a tick (:mod:`optistate_env.features`) is the env's filter
estimate x̂ (columns 0:12) followed by columns computed from the tick's inputs alone (foot
positions and velocities from the encoders, the IMU accelerations, the MPC's forces, the
contact). A dataset stores each tick's raw estimator inputs as float64
(:meth:`~optistate_env.data.dataset.Dataset.recording`), so any registered estimator can be
replayed on its trajectories and the rows rebuilt by the env's own rule
(:class:`~optistate_env.features.FeatureRows`) with that estimator's x̂: :func:`base_features`.
The rebuilt columns 12: must equal the stored ones exactly (they depend on the inputs only), and
each is checked; the replay of the filter the data was collected with gives the stored rows
bit for bit (tested). ``kf_cov`` is rebuilt the same way from the base's covariance, as the env
puts it in its observation.

:func:`with_base` gives the dataset with ``features`` and ``kf_cov`` over the base ``base``
(``model.base`` of the GRU trainer); trajectories collected with that filter keep their stored
rows (no replay).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from optistate_env import estimators
from optistate_env.data.dataset import Dataset
from optistate_env.envs.base import ENV_KWARGS, OBS_BOUND
from optistate_env.features import FeatureRows
from optistate_env.robots.robot import Robot, load_robot

__all__ = ["DEFAULT_BASE", "base_features", "check_base", "stored_base", "with_base"]

DEFAULT_BASE = ENV_KWARGS["estimator"]  # the env's filter: the one collected datasets store
# registered names that cannot be a base: they read the truth, or are learned themselves
_NOT_A_BASE = {
    "truth": "it reads the ground truth (a model over it would learn nothing it can run with)",
    "gru": "it is a learned estimator itself (a base is a filter that runs on the inputs)",
    "gru_gated": "it is a learned estimator itself (a base is a filter that runs on the inputs)",
}


def check_base(base: Any) -> str:
    """``base`` if it can be a GRU's base filter: a registered estimator name (plugins
    included) other than ``truth`` and the learned ones.

    Raises:
        ValueError: an unknown name (listing the registry) or one that cannot be a base.
    """
    if not isinstance(base, str) or not base:
        raise ValueError(f"model.base: expected an estimator name, got {base!r}")
    try:
        estimators.check_names([base])
    except ValueError as e:
        raise ValueError(f"model.base: {e}") from None
    if base in _NOT_A_BASE:
        raise ValueError(f"model.base: {base!r} cannot be a base filter: {_NOT_A_BASE[base]}")
    return base


def stored_base(ds: Dataset, traj_id: int) -> str:
    """The estimator whose x̂ the stored ``features`` of trajectory ``traj_id`` hold (the env's
    ``estimator`` of its collection settings)."""
    rec = ds.trajectory_records()[int(traj_id)]
    settings = ds.meta["settings"].get(rec["settings_key"]) or {}
    return estimators.canonical(str(settings.get("estimator") or DEFAULT_BASE))


def _robot(ds: Dataset, traj_id: int, cache: dict[Any, Robot]) -> Robot:
    rec = ds.trajectory_records()[int(traj_id)]
    key = (ds.meta["settings"].get(rec["settings_key"]) or {}).get("robot")
    if key not in cache:
        cache[key] = load_robot(key)
    return cache[key]


def _replay_rows(rec, est: Any, rows: FeatureRows) -> tuple[np.ndarray, np.ndarray]:
    """The env's rows and ``kf_cov`` of one recording with ``est`` as its filter: reset at the
    first true state (as the env's reset), one step per tick on the recorded inputs."""
    n = len(rec)
    feats = np.empty((n, 58), dtype=np.float32)
    cov = np.empty((n, 12), dtype=np.float32)
    est.reset(rec["true_state"][0])
    rows.reset()
    for k in range(n):
        reading, forces_w, contact = rec.inputs(k)
        est.step(reading, forces_w, contact)
        feats[k] = rows.row(est.state, reading, forces_w, contact)
        d = np.minimum(np.maximum(np.diag(est.cov), 0.0), OBS_BOUND)  # as the env's kf_cov
        cov[k] = d.astype(np.float32)
    return feats, cov


def base_features(
    ds: Dataset, base: str, traj_ids: list[int] | None = None
) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
    """Replay ``base`` on each trajectory (all by default): traj_id → (``features`` (T, 58)
    float32, ``kf_cov`` (T, 12) float32) as the env would have stored them with ``base`` as its
    filter.

    Raises:
        ValueError: a name that cannot be a base (:func:`check_base`); a rebuilt row whose
            input columns (12:) differ from the stored ones (the dataset's rows were made by
            another rule or robot: the message names the trajectory, tick and column).
    """
    check_base(base)
    ids = [int(i) for i in (ds.trajectory_ids().tolist() if traj_ids is None else traj_ids)]
    robots: dict[Any, Robot] = {}
    out: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for tid in ids:
        rec = ds.recording(tid)
        robot = _robot(ds, tid, robots)
        est = estimators.make(base, robot)
        rows = FeatureRows(robot.kinematics, robot.stand_pose, float(rec.meta["dt"]), OBS_BOUND)
        feats, cov = _replay_rows(rec, est, rows)
        stored = ds.ticks["features"][ds.ticks["traj_id"] == tid].numpy()
        bad = np.argwhere(~((feats[:, 12:] == stored[:, 12:]) | (np.isnan(feats[:, 12:])
                            & np.isnan(stored[:, 12:]))))  # fmt: skip
        if len(bad):
            k, j = bad[0]
            name = ds.meta["feature_names"][12 + j]
            raise ValueError(
                f"dataset {ds.root}, trajectory {tid}: the feature row rebuilt from its inputs "
                f"differs from the stored one at tick {k}, column {name!r} ({feats[k, 12 + j]} "
                f"vs {stored[k, 12 + j]}): its rows were made by another rule or robot; "
                "collect it again with this version"
            )
        out[tid] = (torch.from_numpy(feats), torch.from_numpy(cov))
    return out


def with_base(ds: Dataset, base: str) -> Dataset:
    """``ds`` with ``features`` and ``kf_cov`` over the base filter ``base``: the trajectories
    whose stored rows are another filter's are replayed (:func:`base_features`), the others kept.
    ``meta["base"]`` records it. Unchanged (the same object) when every trajectory already
    stores ``base``."""
    check_base(base)
    ids = [int(i) for i in ds.trajectory_ids().tolist()]
    todo = [i for i in ids if stored_base(ds, i) != base]
    if not todo:
        return ds
    ticks = ds.ticks.to_tensordict()
    feats, cov = ticks["features"].clone(), ticks["kf_cov"].clone()
    for tid, (f, c) in base_features(ds, base, todo).items():
        mask = ticks["traj_id"] == tid
        feats[mask], cov[mask] = f, c
    ticks["features"], ticks["kf_cov"] = feats, cov
    return dataclasses.replace(ds, ticks=ticks, meta={**ds.meta, "base": base})

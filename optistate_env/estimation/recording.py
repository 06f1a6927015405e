"""A recording: one trajectory's per-tick estimator inputs and ground truth, in memory.

What every estimator steps on (:data:`~optistate_env.conventions.INPUT_COLUMNS`: the IMU and
encoder readings, the MPC's forces over the tick, the reference contact), the tick's time, the
true state and the command, all float64. It is a *view*, not a file format: the one recording
format on disk is the dataset (:mod:`optistate_env.data.dataset`), whose trajectories give one
(:meth:`~optistate_env.data.dataset.Dataset.recording`), and a trial recorded through the env
(:func:`optistate_env.study.trial.run_trial` with ``record=True``) gives one from the same
``info["inputs"]`` rows a dataset stores. :func:`replay` runs any
:class:`~optistate_env.estimation.base.Estimator` over it; a replayed filter equals the filter
that ran live (the inputs are the same float64 values, in the same order).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from optistate_env.conventions import (
    INPUT_COLUMNS,
    INPUT_SLICES,
    N_INPUTS,
    SensorReading,
    unpack_inputs,
)

__all__ = ["RECORDING_COLUMNS", "Recording", "replay"]

# name -> per-tick shape, all float64
RECORDING_COLUMNS: dict[str, tuple[int, ...]] = {
    "time": (),
    **INPUT_COLUMNS,
    "true_state": (12,),
    "command": (3,),
}


@dataclass
class Recording:
    """Columns of :data:`RECORDING_COLUMNS`, each (N, …) float64; ``meta`` says where it came
    from (robot, terrain, seed, dt, ``fell``, the dataset and trajectory when it has one)."""

    columns: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [k for k in RECORDING_COLUMNS if k not in self.columns]
        if missing:
            raise ValueError(f"recording: missing columns {missing}")
        n = len(self.columns["time"])
        for k, shape in RECORDING_COLUMNS.items():
            a = np.asarray(self.columns[k], dtype=np.float64)
            if a.shape != (n, *shape):
                raise ValueError(
                    f"recording column {k}: expected shape {(n, *shape)}, got {a.shape}"
                )
            self.columns[k] = a
        self._inputs = np.concatenate(
            [self.columns[k].reshape(n, -1) for k in INPUT_COLUMNS], axis=1
        )

    @classmethod
    def from_rows(
        cls,
        time: np.ndarray,
        inputs: np.ndarray,
        true_state: np.ndarray,
        command: np.ndarray,
        meta: dict[str, Any] | None = None,
    ) -> Recording:
        """From packed input rows (N, :data:`~optistate_env.conventions.N_INPUTS`), as the
        env's ``info["inputs"]``, and the other columns."""
        inputs = np.asarray(inputs, dtype=np.float64)
        if inputs.ndim != 2 or inputs.shape[1] != N_INPUTS:
            raise ValueError(f"recording inputs: expected (N, {N_INPUTS}), got {inputs.shape}")
        n = len(inputs)
        cols = {k: inputs[:, sl].reshape(n, *INPUT_COLUMNS[k]) for k, sl in INPUT_SLICES.items()}
        cols |= {"time": time, "true_state": true_state, "command": command}
        return cls(cols, dict(meta or {}))

    def __len__(self) -> int:
        return len(self.columns["time"])

    def __getitem__(self, key: str) -> np.ndarray:
        return self.columns[key]

    def inputs(self, k: int) -> tuple[SensorReading, np.ndarray, np.ndarray]:
        """(reading, forces_w, contact) of tick ``k``, what an estimator's ``step`` takes."""
        return unpack_inputs(self.columns["time"][k], self._inputs[k])

    def reading(self, k: int) -> SensorReading:
        """The sensor reading of tick ``k``."""
        return self.inputs(k)[0]

    @property
    def forces_w(self) -> np.ndarray:
        return self.columns["forces_w"]

    @property
    def contact(self) -> np.ndarray:
        return self.columns["contact"]


def replay(rec: Recording, estimator: Any, x0_from_truth: bool = True) -> np.ndarray:
    """Run ``estimator`` over the recording; returns its estimates (N, 12).

    With ``x0_from_truth`` the estimator starts at the first true state (the motion-capture
    frame alignment of the paper's experiments, and what the env does at reset); its later
    estimates use only the recorded inputs. An estimator that reads the truth must have it
    attached by the caller (:func:`optistate_env.estimators.attach_truth`).
    """
    estimator.reset(rec["true_state"][0] if x0_from_truth else None)
    out = np.empty((len(rec), 12))
    for k in range(len(rec)):
        out[k] = estimator.step(*rec.inputs(k))
    return out

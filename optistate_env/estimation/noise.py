"""Process and measurement noise (Q, R) of the filters: layout, validation, files, defaults.

A noise file is JSON::

    {"schema": "optistate-noise/1", "filter": "optistate_kf",
     "state_names": [...], "meas_names": [...], "Q": [[...]], "R": [[...]], "meta": {...}}

It is refused (``ValueError`` with the reason) when the schema, the filter, the state or
measurement layout, or the matrix sizes do not match what the loading filter expects, or when a
matrix is not symmetric positive definite. The package ships fitted defaults
(``optistate_env/data/noise_<filter>.json``, written by ``optistate fit-noise``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = [
    "NOISE_SCHEMA",
    "NoiseModel",
    "default_noise_path",
    "load_noise",
]

NOISE_SCHEMA = "optistate-noise/1"


def _check_spd(name: str, M: np.ndarray, n: int) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != (n, n):
        raise ValueError(f"{name}: expected a ({n}, {n}) matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name}: expected finite entries")
    if not np.allclose(M, M.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name}: expected a symmetric matrix")
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: expected a positive definite matrix") from None
    return 0.5 * (M + M.T)


@dataclass
class NoiseModel:
    """Q (n_x, n_x) and R (n_z, n_z) for one filter and its state / measurement layout."""

    filter: str
    state_names: tuple[str, ...]
    meas_names: tuple[str, ...]
    Q: np.ndarray
    R: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.state_names = tuple(self.state_names)
        self.meas_names = tuple(self.meas_names)
        self.Q = _check_spd("Q", self.Q, len(self.state_names))
        self.R = _check_spd("R", self.R, len(self.meas_names))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {
            "schema": NOISE_SCHEMA,
            "filter": self.filter,
            "state_names": list(self.state_names),
            "meas_names": list(self.meas_names),
            "Q": self.Q.tolist(),
            "R": self.R.tolist(),
            "meta": self.meta,
        }
        path.write_text(json.dumps(doc, indent=1))
        return path

    def scaled(self, length_ratio: float, state_scale: np.ndarray, meas_scale: np.ndarray):
        """This model for a robot ``length_ratio`` (λ) times the size of the one it was fitted
        on, at equal Froude number: each state and measurement component's standard deviation
        times its scale (``state_scale``, ``meas_scale``: the powers of λ of their units, e.g.
        λ for a position, √λ for a velocity, 1/√λ for an angular rate, 1 for an angle or a
        sensor's own noise), so ``Q' = S Q S`` and ``R' = S_z R S_z``. Recorded in ``meta``.

        Raises:
            ValueError: λ not positive and finite, or scales of the wrong length.
        """
        lam = float(length_ratio)
        if not (np.isfinite(lam) and lam > 0):
            raise ValueError(f"length_ratio: expected a positive number, got {length_ratio!r}")
        s, sz = np.asarray(state_scale, dtype=float), np.asarray(meas_scale, dtype=float)
        if s.shape != (len(self.state_names),) or sz.shape != (len(self.meas_names),):
            raise ValueError(
                f"noise scales: expected ({len(self.state_names)},) and "
                f"({len(self.meas_names)},), got {s.shape} and {sz.shape}"
            )
        meta = {**self.meta, "scaled": {"length_ratio": lam, "from": self.meta.get("source")}}
        return NoiseModel(
            self.filter, self.state_names, self.meas_names, s[:, None] * self.Q * s[None, :],
            sz[:, None] * self.R * sz[None, :], meta,
        )  # fmt: skip

    def check_layout(
        self, filter: str, state_names: tuple[str, ...], meas_names: tuple[str, ...]
    ) -> None:
        """Refuse a model made for another filter or layout."""
        if self.filter != filter:
            raise ValueError(f"noise model is for filter {self.filter!r}, expected {filter!r}")
        if self.state_names != tuple(state_names):
            raise ValueError(
                f"noise model state layout {list(self.state_names)} differs from the filter's "
                f"{list(state_names)}"
            )
        if self.meas_names != tuple(meas_names):
            raise ValueError(
                f"noise model measurement layout {list(self.meas_names)} differs from the "
                f"filter's {list(meas_names)}"
            )


def default_noise_path(filter: str) -> Path:
    """The shipped noise file of ``filter``."""
    return Path(str(resources.files("optistate_env") / "data" / f"noise_{filter}.json"))


def load_noise(
    path: str | Path,
    filter: str | None = None,
    state_names: tuple[str, ...] | None = None,
    meas_names: tuple[str, ...] | None = None,
) -> NoiseModel:
    """Read a noise file; with ``filter``/``state_names``/``meas_names``, check it fits them."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"noise file {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"noise file {path} is not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("schema") != NOISE_SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"noise file {path}: expected schema {NOISE_SCHEMA!r}, got {got!r}")
    missing = [k for k in ("filter", "state_names", "meas_names", "Q", "R") if k not in doc]
    if missing:
        raise ValueError(f"noise file {path}: missing keys {missing}")
    try:
        model = NoiseModel(
            doc["filter"], doc["state_names"], doc["meas_names"], doc["Q"], doc["R"],
            doc.get("meta", {}),
        )  # fmt: skip
    except ValueError as e:
        raise ValueError(f"noise file {path}: {e}") from None
    if filter is not None:
        model.check_layout(filter, state_names or model.state_names, meas_names or model.meas_names)
    return model

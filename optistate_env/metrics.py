"""The error measures every report, trial and trainer uses: one home for each formula.

- :func:`state_error`: ``estimate − truth`` for states in the layout of DESIGN §3 (…, 12),
  float64, with the three angle errors wrapped to (−π, π];
- :func:`rmse` / :func:`state_rmse`: root mean square over the first axis (ticks), per component;
- :func:`per_component`: a (12,) vector as ``{name: value}`` named as :data:`STATE_NAMES`, with
  ``"mean"`` over the components;
- :func:`body_velocity` / :func:`velocity_tracking_error`: the true body-frame planar velocity
  and yaw rate ``(vx_b, vy_b, ωz)`` against the controller's command;
- :func:`trajectory_metrics`: the trajectory measures of the field, computed by ``evo``: ATE
  (unaligned, the ranking one, and SE(3) Umeyama-aligned), RPE over 1 m and 5 m of path, and
  horizontal / vertical drift as % of the distance travelled (:class:`TrajectoryMetrics`;
  exact definitions in ``docs/metrics.md``).

NumPy, the state names and the rotation helpers at import: the core layers (trials, noise
fitting, the trainers' metrics) and the reports use it alike. ``evo`` is imported inside
:func:`trajectory_metrics` only, when it first runs: it brings scipy.spatial, several times
the import cost of the rest of this module (``docs/metrics.md`` has the measurement).

>>> import numpy as np
>>> from optistate_env.metrics import per_component, state_rmse
>>> truth = np.zeros((4, 12))
>>> est = truth.copy(); est[:, 2] = 2 * np.pi      # a full turn of yaw is no error
>>> per_component(state_rmse(est, truth))["theta_z"]
0.0
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from optistate_env.conventions import STATE_NAMES
from optistate_env.rotations import quat_wxyz_from_euler, wrap_angle

__all__ = [
    "STATE_NAMES",
    "TRAJECTORY_COLUMNS",
    "TrajectoryMetrics",
    "body_velocity",
    "per_component",
    "rmse",
    "state_error",
    "state_rmse",
    "trajectory_metrics",
    "velocity_tracking_error",
]


def state_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``estimate − truth`` (…, 12) as float64, angle components (0:3) wrapped to (−π, π]."""
    e = np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    e[..., :3] = wrap_angle(e[..., :3])
    return e


def rmse(errors: np.ndarray) -> np.ndarray:
    """Root mean square over the first axis: (T, k) errors → (k,)."""
    return np.sqrt(np.mean(np.square(np.asarray(errors, dtype=np.float64)), axis=0))


def state_rmse(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-component RMSE (12,) of estimates (T, 12) against the truth (T, 12), angles wrapped."""
    return rmse(state_error(estimate, truth))


def per_component(values: np.ndarray | list[float]) -> dict[str, float]:
    """A (12,) vector as ``{STATE_NAMES[j]: values[j]}`` plus ``"mean"``: the mean over the
    finite components (nan ones left out; nan when none is finite)."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (len(STATE_NAMES),):
        raise ValueError(f"per_component: expected ({len(STATE_NAMES)},) values, got {v.shape}")
    out = {name: float(x) for name, x in zip(STATE_NAMES, v, strict=True)}
    out["mean"] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
    return out


def body_velocity(x: np.ndarray) -> np.ndarray:
    """``(vx_b, vy_b, ωz)`` (3,): the world-frame planar velocity of the state ``x`` (12,)
    rotated by −yaw into the heading frame, and the yaw rate."""
    c, s = np.cos(x[2]), np.sin(x[2])
    return np.array([c * x[9] + s * x[10], -s * x[9] + c * x[10], x[8]])


def velocity_tracking_error(x: np.ndarray, commanded: np.ndarray) -> np.ndarray:
    """:func:`body_velocity` of the true state ``x`` minus the commanded ``(vx, vy, ωz)`` (3,)."""
    return body_velocity(x) - commanded


# The trajectory measures as report columns, in table order (TrajectoryMetrics fields).
TRAJECTORY_COLUMNS = ("ate_m", "ate_aligned_m", "rpe_1m", "rpe_5m", "drift_h_pct", "drift_v_pct")


@dataclass(frozen=True)
class TrajectoryMetrics:
    """The trajectory measures of one estimated run against its truth (m, %; definitions in
    ``docs/metrics.md``). A measure the run cannot give is nan, and ``notes`` says why."""

    ate_m: float  # RMSE of ‖r̂_k − r_k‖ over the ticks, no alignment (the ranking measure)
    ate_aligned_m: float  # the same after the SE(3) Umeyama alignment of r̂ onto r
    rpe_1m: float  # RMSE of the RPE's translation over consecutive 1 m segments of true path
    rpe_5m: float  # the same over 5 m segments
    drift_h_pct: float  # 100 ‖(r̂_N − r_N)_xy‖ / distance_h_m
    drift_v_pct: float  # 100 |(r̂_N − r_N)_z| / distance_h_m
    distance_h_m: float  # the true horizontal path length Σ ‖(r_k+1 − r_k)_xy‖
    path_length_m: float  # the true 3-D path length (evo's path_length)
    rpe_1m_segments: int  # segments behind rpe_1m (0: nan)
    rpe_5m_segments: int
    non_finite_ticks: int  # estimate rows with a nan or inf (any: every measure is nan)
    rmse: dict[str, float] = field(default_factory=dict)  # per_component(state_rmse(...))
    notes: tuple[str, ...] = ()  # why a measure is nan, one line each

    def as_dict(self) -> dict:
        """The fields as plain Python values (JSON-ready; ``notes`` as a list)."""
        d = asdict(self)
        d["notes"] = list(self.notes)
        return d


def trajectory_metrics(
    estimate: np.ndarray,
    truth: np.ndarray,
    times: np.ndarray,
    *,
    all_pairs: bool = False,
    min_distance_m: float = 1.0,
) -> TrajectoryMetrics:
    """ATE, aligned ATE, RPE over 1 m and 5 m, drift (% of distance) and per-component RMSE
    of ``estimate`` (N, 12) against ``truth`` (N, 12) at ``times`` (N,) s, states in the layout
    of DESIGN §3 (the pose is ``r = x[3:6]``, ``w_R_b`` from the ZYX Euler ``x[0:3]``).

    The two are sampled at the same ticks (no time association). evo builds the trajectories
    (:class:`evo.core.trajectory.PoseTrajectory3D`, quaternions from
    :func:`~optistate_env.rotations.quat_wxyz_from_euler`) and computes the ATE and RPE
    (:class:`evo.core.metrics.APE` / :class:`~evo.core.metrics.RPE`, translation part, RMSE
    statistic). RPE segments are chosen on the true path (``pairs_from_reference``), so every
    estimator is scored on the same segments; consecutive segments (evo's default) unless
    ``all_pairs``. Drift is nan when the truth travels less than ``min_distance_m``
    horizontally, an RPE when the true path holds no segment of its length, the aligned ATE
    when the positions are degenerate for Umeyama (a straight line, a robot standing); each
    with a line in ``notes``. An estimate with non-finite rows gives nan everywhere and
    counts them in ``non_finite_ticks`` (a diverged estimator is scored, not a crash).

    Raises:
        ValueError: shapes other than (N, 12), (N, 12), (N,); fewer than 2 ticks; non-finite
            or non-increasing times; a non-finite truth.
    """
    est = np.asarray(estimate, dtype=np.float64)
    ref = np.asarray(truth, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    n = len(STATE_NAMES)
    if ref.ndim != 2 or ref.shape[1] != n:
        raise ValueError(f"trajectory_metrics: truth must be (N, {n}), got {ref.shape}")
    if est.shape != ref.shape:
        raise ValueError(
            f"trajectory_metrics: estimate {est.shape} and truth {ref.shape} differ in shape"
        )
    if t.shape != (len(ref),):
        raise ValueError(f"trajectory_metrics: times must be ({len(ref)},), got {t.shape}")
    if len(ref) < 2:
        raise ValueError(f"trajectory_metrics: need at least 2 ticks, got {len(ref)}")
    if not np.isfinite(t).all() or not (np.diff(t) > 0).all():
        raise ValueError("trajectory_metrics: times must be finite and strictly increasing")
    if not np.isfinite(ref).all():
        bad = int((~np.isfinite(ref)).any(axis=1).sum())
        raise ValueError(f"trajectory_metrics: the truth has {bad} non-finite rows")

    distance_h = float(np.linalg.norm(np.diff(ref[:, 3:5], axis=0), axis=1).sum())
    nan = float("nan")
    non_finite = int((~np.isfinite(est)).any(axis=1).sum())
    with np.errstate(invalid="ignore"):  # an inf angle wraps to nan, as state_rmse's nan
        rms = per_component(state_rmse(est, ref))
    if non_finite:
        return TrajectoryMetrics(
            nan, nan, nan, nan, nan, nan, distance_h, nan, 0, 0, non_finite, rms,
            (f"{non_finite} of {len(est)} estimate rows are not finite: no trajectory measure",),
        )  # fmt: skip

    from evo.core import metrics as evo_metrics  # here, not at the top: see the module doc
    from evo.core.filters import FilterException
    from evo.core.geometry import GeometryException
    from evo.core.trajectory import PoseTrajectory3D

    def pose(x: np.ndarray) -> PoseTrajectory3D:
        q = np.array([quat_wxyz_from_euler(th) for th in x[:, :3]])
        return PoseTrajectory3D(positions_xyz=x[:, 3:6], orientations_quat_wxyz=q, timestamps=t)

    notes: list[str] = []
    traj_ref, traj_est = pose(ref), pose(est)
    translation = evo_metrics.PoseRelation.translation_part
    rmse_stat = evo_metrics.StatisticsType.rmse

    def ate(traj: PoseTrajectory3D) -> float:
        ape = evo_metrics.APE(translation)
        ape.process_data((traj_ref, traj))
        return float(ape.get_statistic(rmse_stat))

    ate_m = ate(traj_est)
    aligned = pose(est)
    try:
        aligned.align(traj_ref, correct_scale=False)
        ate_aligned = ate(aligned)
    except GeometryException as exc:
        ate_aligned = nan
        notes.append(f"ate_aligned_m: no Umeyama alignment ({exc})")

    def rpe(delta_m: float) -> tuple[float, int]:
        m = evo_metrics.RPE(
            translation, delta_m, evo_metrics.Unit.meters,
            all_pairs=all_pairs, pairs_from_reference=True,
        )  # fmt: skip
        try:
            m.process_data((traj_ref, traj_est))
        except FilterException:
            notes.append(
                f"rpe_{delta_m:g}m: the true path ({traj_ref.path_length:.2f} m) holds no "
                f"{delta_m:g} m segment"
            )
            return nan, 0
        return float(m.get_statistic(rmse_stat)), len(m.error)

    rpe_1, n_1 = rpe(1.0)
    rpe_5, n_5 = rpe(5.0)

    if distance_h >= min_distance_m:
        e_end = est[-1, 3:6] - ref[-1, 3:6]
        drift_h = 100.0 * math.hypot(e_end[0], e_end[1]) / distance_h
        drift_v = 100.0 * abs(float(e_end[2])) / distance_h
    else:
        drift_h = drift_v = nan
        notes.append(
            f"drift: the truth travels {distance_h:.2f} m horizontally, under "
            f"min_distance_m={min_distance_m:g}"
        )
    return TrajectoryMetrics(
        ate_m, ate_aligned, rpe_1, rpe_5, drift_h, drift_v, distance_h,
        float(traj_ref.path_length), n_1, n_5, 0, rms, tuple(notes),
    )  # fmt: skip

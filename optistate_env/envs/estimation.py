"""The two task layers: estimator evaluation and closed-loop trials."""

from __future__ import annotations

from typing import Any

import numpy as np

from optistate_env.envs.base import OptiStateBaseEnv
from optistate_env.numerics import all_finite

__all__ = ["ClosedLoopEnv", "EstimationEnv"]

_MANUAL = """
    **Step.** One step is one estimator tick (``dt`` = 5 ms, 200 Hz). Inside it the convex MPC
    re-plans at 50 Hz, the world runs at 1 kHz under the motor drivers, the IMU and encoders are
    read, the OptiState KF steps, and the depth camera renders at 60 Hz (when ``depth`` or an
    ``encoder`` is on).

    **Action.** ``Box(12,)`` float32: the estimate of the trunk state at the time of the current
    observation, ``[θx, θy, θz, rx, ry, rz, ωx, ωy, ωz, vx, vy, vz]`` (rad, m, rad/s, m/s; world
    frame, ZYX Euler, yaw unwrapped; DESIGN §3). Bounds are generous (|θx|, |θy| ≤ 10, |θz|, |r| ≤
    1e4, |ω| ≤ 100, |v| ≤ 50). Where the action feeds the MPC (``feedback="action"``), one outside
    the ``Box`` or non-finite never reaches the controller: the MPC acts on the env's own filter
    estimate (``obs["kf_state"]``) for that tick, ``info["action_fallbacks"]`` counts the tick,
    and an :class:`~optistate_env.envs.base.ActionSubstitutedWarning` says so once an episode.
    The reward always scores the action as given. A wrong shape, or anything that is not 12
    numbers, is a ``ValueError``.

    **Observation.** ``Dict``:

    ================  ===========  ========================================================
     key               shape        meaning
    ================  ===========  ========================================================
     kf_state          (12,)        OptiState KF estimate x̂ now (layout of the action)
     kf_cov            (12,)        diagonal of the KF covariance P
     sensor_window     (N, 58)      the last N ticks of features, oldest first; columns in
                                    :mod:`optistate_env.conventions` (x̂, p, ṗ, IMU linear
                                    and angular accelerations, MPC forces f, contact c)
     imu_euler         (3,)         AHRS orientation now: ZYX Euler (roll, pitch, yaw), rad,
                                    body → world, yaw wrapped to (−π, π], drifting slowly
     imu_quat_wxyz     (4,)         the same AHRS orientation, unit quaternion (w, x, y, z)
     gyro_b            (3,)         gyro rate now, rad/s, body frame (noise and bias)
     accel_b           (3,)         accelerometer specific force now, m/s², body frame
                                    (≈ +9.81 on z at rest; noise and bias)
     joint_pos         (12,)        encoder angles now, rad, FL, FR, RL, RR × (hip, thigh,
                                    knee)
     joint_vel         (12,)        encoder rates now, rad/s, same order
     readings_valid    (5,)         1/0 per reading group (orientation, gyro, accel,
                                    joint_pos, joint_vel): 0 = non-finite this tick, the
                                    key then holds the group's last valid value
     depth_latent      (N, 128)     ViT latent of the latest depth frame at each tick (only
                                    with ``encoder``)
     depth             (224, 224)   latest depth frame, m, 0 = missing (only with ``depth``)
    ================  ===========  ========================================================

    The raw readings (``imu_euler`` … ``joint_vel``) are what the env's own filter steps on, for
    users' own filters (:mod:`optistate_env.envs.readings`). Every observation is finite:
    values are clipped to ±1e6, and a non-finite sensor reading is held and flagged, never
    passed on.

    **Reward.** ``−Σ_g w_g ‖e_g‖²`` over the groups orientation (angles wrapped), position,
    angular velocity and linear velocity, ``e = action − x_true``, each component's error capped
    at 1e3 (a non-finite one scores the cap), so the reward is always finite; the terms are in
    ``info`` as ``reward_orientation``, ``reward_position``, ``reward_angular_velocity``,
    ``reward_linear_velocity`` and sum to the reward. Weights: ``reward_weights``.

    **Info** (every step, and from ``reset``): ``true_state`` (12,) and ``kf_state`` (12,) at the
    new observation's time, ``baseline_state`` (12,) (see ``baseline``), ``command`` (3,)
    (vx, vy, yaw rate in force), ``time`` (s), ``inputs`` (54,) float64 (the tick's estimator
    inputs exactly as the env's filter stepped on them: the raw IMU and encoder readings, the
    MPC's forces over the tick and the reference contact, layout
    :data:`optistate_env.conventions.INPUT_COLUMNS`; what a dataset records for replay),
    ``rejected_measurements`` (KF), ``mpc_fallbacks``, ``action_fallbacks`` (ticks of this
    episode whose action was replaced by the filter's estimate, see **Action**),
    ``depth_frame`` (index of the latest frame, −1 before any), ``depth_new`` (a frame arrived
    this step), ``fell``, ``left_terrain``, ``pushing`` (a push force of ``disturbances`` acted
    on the trunk during this step), and the reward terms.

    **Episode end.** ``terminated`` when the robot falls (trunk below 45 % of its standing height
    or roll/pitch beyond 1 rad), with ``info["fell"] = True``; ``truncated`` after
    ``episode_seconds``, or with ``info["left_terrain"] = True`` if the trunk is ever beyond the
    simulated ground (never a fall; the ground follows the robot, so this marks a world's
    failure, not an estimator's). ``step`` after either (or before the first ``reset``) raises
    ``gymnasium.error.ResetNeeded``: call ``reset``.

    **Rendering** (``render_mode``): ``"rgb_array"``, (``render_height``, ``render_width``, 3)
    uint8 frames from a camera tracking the trunk (offscreen, EGL); ``"human"``, the same view
    in MuJoCo's passive viewer, drawn at every ``reset`` and ``step`` and paced to real time,
    only where a display exists (else ``ValueError`` at construction); ``"depth_array"``, the
    depth camera's noise-free (224, 224) float32 image, m. ``metadata["render_modes"]`` of an
    instance lists the modes usable on this machine; ``render_fps`` is the step rate.

    **Arguments** (``gym.make(id, **kwargs)``; anything else is a ``ValueError`` listing these):

    ==================  ===================================================================
     terrain             "flat", "slippery", "incline" or "rough" (drawn from the seed)
     robot               None (built-in Go1-class robot) or a path to an MJCF quadruped
     feedback            what the MPC acts on: "truth", "kf" or "action"
     command             "random" (piecewise constant), "straight", or a fixed
                         (vx, vy, yaw_rate) within ±3 (m/s, m/s, rad/s)
     episode_seconds     episode length, s (default 30)
     encoder             None or a ViT checkpoint path (adds ``depth_latent``)
     depth               include the raw depth image (default False)
     window              N, ticks in the sensor window (default 10)
     dt                  estimator tick, s (default 0.005; must match the controller)
     estimator           the estimator behind ``kf_state``, ``kf_cov`` and the window's first
                         columns: a name of ``optistate_env.estimators.available()``
                         ("optistate_kf", the paper's filter, default; "linear_kf", the
                         Cheetah-style baseline; "truth"; "gru:checkpoint=PATH"; plugins),
                         or an ``EstimatorSpec`` (docs/estimators.md)
     baseline            also run the other filter on the same inputs; its estimate is
                         ``info["baseline_state"]`` (zeros when off)
     reward_weights      4 weights in [0, 1e6] (orientation, position, angular, linear
                         velocity)
     render_mode         None, "rgb_array", "human" or "depth_array" (see **Rendering**)
     render_width        width of "rgb_array" frames, pixels (default 640)
     render_height       height of "rgb_array" frames, pixels (default 480)
     disturbances        None (none), a dict or a ``Disturbances``
                         (:mod:`optistate_env.sim.disturbances`): pushes on the trunk
                         (``push_every``, ``push_speed`` ≤ 1 m/s, ``push_duration``,
                         ``push_start``, or explicit ``pushes``), a trunk ``payload`` (fraction
                         of the robot's mass, unknown to the MPC and the filters), a slippery
                         patch in time (``slip_at``, ``slip_friction``); physics only
     faults              None (none), a dict or a ``Faults``: an IMU bias step
                         (``imu_bias_at``, ``imu_bias``, ``gyro_bias``), a dead encoder
                         (``encoder_dead_at``, ``encoder_dead_joint``,
                         ``encoder_dead_seconds``), a NaN burst (``nan_at``, ``nan_seconds``)
                         on every reading the filters, the controller, the observation and
                         ``info["inputs"]`` get; the truth is untouched
     start_pose          where an episode starts: None or "origin" (the origin facing +x,
                         default), "random" (x, y uniform in ±5 m, yaw in [−π, π), drawn from
                         the reset's seed) or a fixed (x, y, yaw) (m, m, rad)
    ==================  ===================================================================

    **Reset options.** ``reset(seed=..., options={"start_pose": (x, y, yaw)})`` starts that
    episode at that pose (world frame, level trunk, standing in the stand pose on the ground
    under its feet; the true state, and the filters aligned with it, start there, yaw as given);
    ``{"start_pose": "random"}`` or ``None`` as for the keyword, which is the default for a reset
    without the option. Any other option key is a ``ValueError``.

    Seeding only through ``reset(seed=...)``: terrain, sensor noise, commands, random pushes and
    random start poses all come from ``np_random`` (a random start pose is drawn after the
    others, so the other streams of a seed do not depend on it). Unknown
    ``disturbances``/``faults`` keys and values out of their ranges are a ``ValueError`` naming
    the key, with the valid keys or the range.
"""


class EstimationEnv(OptiStateBaseEnv):
    __doc__ = (
        """``OptiState/Estimation-v0``: evaluate a state estimator through ``env.step``.

    A quadruped trots under convex MPC on one of four terrains with seeded, realistic sensors.
    By default the MPC acts on the OptiState KF (``feedback="kf"``), so the robot's motion does
    not depend on the agent; the action is scored against the ground truth. A non-finite action
    raises ``ValueError``; a finite one outside the ``Box`` is scored as it is (and, with
    ``feedback="action"``, replaced for the MPC as described under **Action**).
"""
        + _MANUAL
    )

    default_feedback = "kf"

    def _check_action(self, action: Any) -> tuple[np.ndarray, bool]:
        a, in_box = super()._check_action(action)
        if not in_box and not all_finite(a):
            raise ValueError(f"action: expected a finite state estimate, got {a}")
        return a, in_box


class ClosedLoopEnv(OptiStateBaseEnv):
    __doc__ = (
        """``OptiState/ClosedLoop-v0``: the action is the state estimate the MPC acts on.

    The same world as Estimation-v0, but by default (``feedback="action"``) the controller is fed
    by the agent's estimate: a bad estimator makes the robot stumble or fall. An action outside
    the action ``Box`` or non-finite never reaches the controller: for that tick the MPC acts on
    the env's own filter estimate (``obs["kf_state"]``, not a frozen state), the tick is counted
    in ``info["action_fallbacks"]`` and an ``ActionSubstitutedWarning`` is issued once an
    episode. The reward still scores the action as given (non-finite entries as errors of 1e3),
    and the trials (:mod:`optistate_env.study.closed_loop`) count every substituted tick as a
    failure of the estimator that produced it.
"""
        + _MANUAL
    )

    default_feedback = "action"

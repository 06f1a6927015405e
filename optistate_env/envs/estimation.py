"""The two task layers: estimator evaluation and closed-loop trials."""

from __future__ import annotations

from typing import Any

import numpy as np

from optistate_env.envs.base import OptiStateBaseEnv

__all__ = ["ClosedLoopEnv", "EstimationEnv"]

_MANUAL = """
    **Step.** One step is one estimator tick (``dt`` = 5 ms, 200 Hz). Inside it the convex MPC
    re-plans at 50 Hz, the world runs at 1 kHz under the motor drivers, the IMU and encoders are
    read, the OptiState KF steps, and the depth camera renders at 60 Hz (when ``depth`` or an
    ``encoder`` is on).

    **Action.** ``Box(12,)`` float32: the estimate of the trunk state at the time of the current
    observation, ``[θx, θy, θz, rx, ry, rz, ωx, ωy, ωz, vx, vy, vz]`` (rad, m, rad/s, m/s; world
    frame, ZYX Euler, yaw unwrapped; DESIGN §3). Bounds are generous (|θx|, |θy| ≤ 10, |θz|, |r| ≤
    1e4, |ω| ≤ 100, |v| ≤ 50); they only describe the space.

    **Observation.** ``Dict``:

    ================  ===========  ========================================================
     key               shape        meaning
    ================  ===========  ========================================================
     kf_state          (12,)        OptiState KF estimate x̂ now (layout of the action)
     kf_cov            (12,)        diagonal of the KF covariance P
     sensor_window     (N, 58)      the last N ticks of features, oldest first; columns in
                                    :mod:`optistate_env.envs.features` (x̂, p, ṗ, IMU linear
                                    and angular accelerations, MPC forces f, contact c)
     depth_latent      (N, 128)     ViT latent of the latest depth frame at each tick (only
                                    with ``encoder``)
     depth             (224, 224)   latest depth frame, m, 0 = missing (only with ``depth``)
    ================  ===========  ========================================================

    **Reward.** ``−Σ_g w_g ‖e_g‖²`` over the groups orientation (angles wrapped), position,
    angular velocity and linear velocity, ``e = action − x_true``; the terms are in ``info`` as
    ``reward_orientation``, ``reward_position``, ``reward_angular_velocity``,
    ``reward_linear_velocity`` and sum to the reward. Weights: ``reward_weights``.

    **Info** (every step, and from ``reset``): ``true_state`` (12,) and ``kf_state`` (12,) at the
    new observation's time, ``baseline_state`` (12,) (see ``baseline``), ``command`` (3,)
    (vx, vy, yaw rate in force), ``time`` (s),
    ``rejected_measurements`` (KF), ``mpc_fallbacks``, ``action_fallbacks``, ``depth_frame``
    (index of the latest frame, −1 before any), ``depth_new`` (a frame arrived this step),
    ``fell``, and the reward terms.

    **Episode end.** ``terminated`` when the robot falls (trunk below 45 % of its standing height
    or roll/pitch beyond 1 rad), with ``info["fell"] = True``; ``truncated`` after
    ``episode_seconds``.

    **Arguments** (``gym.make(id, **kwargs)``; anything else is a ``ValueError`` listing these):

    ==================  ===================================================================
     terrain             "flat", "slippery", "incline" or "rough" (drawn from the seed)
     robot               None (built-in Go1-class robot) or a path to an MJCF quadruped
     feedback            what the MPC acts on: "truth", "kf" or "action"
     command             "random" (piecewise constant), "straight", or (vx, vy, yaw_rate)
     episode_seconds     episode length, s (default 30)
     encoder             None or a ViT checkpoint path (adds ``depth_latent``)
     depth               include the raw depth image (default False)
     window              N, ticks in the sensor window (default 10)
     dt                  estimator tick, s (default 0.005; must match the controller)
     estimator           the model-based filter behind ``kf_state``: "optistate_kf" (the
                         paper's, default) or "linear_kf" (the Cheetah-style baseline)
     baseline            also run the other filter on the same inputs; its estimate is
                         ``info["baseline_state"]`` (zeros when off)
     reward_weights      4 weights (orientation, position, angular, linear velocity)
    ==================  ===================================================================

    Seeding only through ``reset(seed=...)``: terrain, sensor noise and commands all come from
    ``np_random``.
"""


class EstimationEnv(OptiStateBaseEnv):
    __doc__ = (
        """``OptiState/Estimation-v0``: evaluate a state estimator through ``env.step``.

    A quadruped trots under convex MPC on one of four terrains with seeded, realistic sensors.
    By default the MPC acts on the OptiState KF (``feedback="kf"``), so the robot's motion does
    not depend on the agent; the action is scored against the ground truth. A non-finite action
    raises ``ValueError``.
"""
        + _MANUAL
    )

    default_feedback = "kf"

    def _check_action(self, action: Any) -> tuple[np.ndarray, bool]:
        a, usable = super()._check_action(action)
        if not usable:
            raise ValueError(f"action: expected a finite state estimate, got {a}")
        return a, usable


class ClosedLoopEnv(OptiStateBaseEnv):
    __doc__ = (
        """``OptiState/ClosedLoop-v0``: the action is the state estimate the MPC acts on.

    The same world as Estimation-v0, but by default (``feedback="action"``) the controller is fed
    by the agent's estimate: a bad estimator makes the robot stumble or fall. A non-finite action
    never reaches the physics: the controller keeps its last valid state and the step is counted
    in ``info["action_fallbacks"]`` (the reward scores the non-finite entries as errors of 1e3).
"""
        + _MANUAL
    )

    default_feedback = "action"

"""The locomotion controller: gait + convex MPC for stance legs + swing trajectories, fed by any
state estimate.

Each control tick (the estimator rate, 200 Hz by default) :meth:`LocomotionController.act` takes

- ``x`` (12,): the trunk state it acts on (ground truth, the KF, a learned estimate, an action:
  the controller does not care where it came from),
- the encoder readings ``q``, ``q̇`` (12,) and the velocity command ``(vx, vy, yaw_rate)``,

and returns a :class:`MotorCommand` ``(q_des, q̇_des, kp, kd, τ_ff)`` that the world's motor
drivers execute at the physics rate, like a real quadruped's low-level interface:

- stance legs: ``τ_ff = Jᵀ (−w_R_bᵀ f)`` with ``f`` the MPC's world-frame ground reaction force
  (the foot pushes the ground with ``−f``), no position gain;
- swing legs: joint-space PD to the joint targets of a swing trajectory in the world frame from
  the lift-off point to a Raibert-heuristic foothold, with a lift of ``swing_height`` that
  leaves and reaches the ground at zero vertical speed (:func:`swing_lift`).

The MPC re-plans every ``mpc_every`` ticks (50 Hz by default); between re-plans the stance legs
follow the plan's step for the elapsed time. Solver failures never raise here: the MPC returns a
fallback plan and counts it. A non-finite state or command raises ``ValueError`` from
:meth:`act` unless ``strict=False``, in which case the last good input is reused and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from optistate_env.control.gait import GaitScheduler
from optistate_env.control.mpc import ConvexMPC, MPCConfig
from optistate_env.robots.robot import Robot
from optistate_env.rotations import cross3, matrix_from_euler, rot_z

__all__ = ["ControllerConfig", "LocomotionController", "MotorCommand", "swing_lift"]

# Mini-Cheetah-style weights for [θ, r, ω, v].
_WEIGHTS = (20.0, 20.0, 10.0, 0.0, 0.0, 50.0, 0.5, 0.5, 0.5, 2.0, 2.0, 0.5)


def swing_lift(s: float, height: float, swing_time: float) -> tuple[float, float]:
    """Height (m) and vertical velocity (m/s) of the lift added to a swing foot at swing
    progress ``s`` in [0, 1]: ``16 h s² (1 − s)²``, peak ``h`` at mid-swing.

    Its velocity is zero at lift-off and at touch-down. A half sine (``h sin(π s)``) reaches
    the ground at ``π h / T_swing`` (1.2 m/s for 7 cm in 0.18 s); on the soft rough terrain
    such a foot sank 2-3 cm, wedged in the height field and could not lift off at the next
    swing, which tipped the robot over.
    """
    return (
        height * 16.0 * s * s * (1.0 - s) ** 2,
        height * 32.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / swing_time,
    )


@dataclass(frozen=True)
class MotorCommand:
    """What the motor drivers execute each physics step:
    ``τ = kp (q_des − q) + kd (q̇_des − q̇) + τ_ff``, all (12,)."""

    q_des: np.ndarray
    dq_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray

    @staticmethod
    def pd(q_des: np.ndarray, kp: float, kd: float) -> MotorCommand:
        """Pure joint PD to ``q_des`` (standing)."""
        z = np.zeros(12)
        return MotorCommand(np.asarray(q_des, float), z, np.full(12, kp), np.full(12, kd), z)


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and timing of the locomotion controller (SI units)."""

    gait: str = "trot"
    control_dt: float = 0.005  # s, one tick (200 Hz)
    mpc_every: int = 4  # ticks between re-plans (50 Hz)
    mpc: MPCConfig = field(
        default_factory=lambda: MPCConfig(
            horizon=10, dt=0.03, mu=0.15, fz_max=250.0, state_weights=_WEIGHTS, force_weight=2e-5
        )
    )
    swing_height: float = 0.07  # m
    raibert_gain: float = 0.03  # s
    kp_swing: float = 40.0  # N m/rad
    kd_swing: float = 1.0  # N m s/rad
    kd_stance: float = 0.3  # N m s/rad
    accel_limit: float = 1.5  # m/s², ramp of the commanded velocity
    yaw_accel_limit: float = 2.0  # rad/s²
    foothold_max: float = 0.15  # m, clamp of the Raibert offset from the hip

    def __post_init__(self) -> None:
        checks = {
            "control_dt": (1e-4, 0.05),
            "swing_height": (0.0, 0.3),
            "raibert_gain": (0.0, 1.0),
            "kp_swing": (0.0, 1000.0),
            "kd_swing": (0.0, 100.0),
            "kd_stance": (0.0, 100.0),
            "accel_limit": (0.01, 50.0),
            "yaw_accel_limit": (0.01, 50.0),
            "foothold_max": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"controller {name}: expected a number in [{lo}, {hi}], got {v!r}")
        if not isinstance(self.mpc_every, int) or not 1 <= self.mpc_every <= 100:
            raise ValueError(
                f"controller mpc_every: expected an int in [1, 100], got {self.mpc_every!r}"
            )


class LocomotionController:
    """Trot (or another gait) under convex MPC for one robot.

    Args:
        robot: the loaded robot (its kinematics and mass properties are used).
        config: gains and timing.
    """

    def __init__(self, robot: Robot, config: ControllerConfig | None = None) -> None:
        self.robot = robot
        self.config = config or ControllerConfig()
        c = self.config
        self.kin = robot.kinematics
        self.gait = GaitScheduler(c.gait)
        mass, com_b, inertia_b = self.kin.centroidal(robot.stand_pose)
        self.mass, self.com_b, self.inertia_b = mass, com_b, inertia_b
        self.mpc = ConvexMPC(mass, inertia_b, c.mpc)
        p_stand = self.kin.foot_positions(robot.stand_pose)
        self.p_stand_b = p_stand  # (4, 3) nominal feet, body frame
        self.height = float(-np.mean(p_stand[:, 2]))  # base above the foot centres
        self.torque_limit = robot.torque_limit
        self.reset()

    def reset(self) -> None:
        """Start a new episode: gait, filters and the MPC's warm start from scratch, so that a
        reset controller acts exactly like a new one on the same inputs."""
        self.mpc.reset()
        self._tick = 0
        self._plan: np.ndarray | None = None
        self._plan_tick = 0
        self._prev_contact = np.ones(4)
        self._liftoff_w = np.zeros((4, 3))
        self._ground_z: float | None = None
        self._v_cmd = np.zeros(3)
        self._last_x: np.ndarray | None = None
        self._last_cmd = np.zeros(3)
        self.input_fallbacks = 0
        self.last_forces = np.zeros(12)
        self.last_contact = np.ones(4)
        self.last_solve = None

    @property
    def mpc_fallbacks(self) -> int:
        """MPC solves since the last reset that returned a fallback plan (counted by the MPC)."""
        return self.mpc.fallback_count

    @property
    def commanded_velocity(self) -> np.ndarray:
        """(3,) the ramped command (vx, vy, yaw rate) the controller is tracking."""
        return self._v_cmd.copy()

    # -- inputs -----------------------------------------------------------------------------
    def _checked(
        self, x: np.ndarray, command: np.ndarray, strict: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        command = np.asarray(command, dtype=float)
        if x.shape != (12,) or command.shape != (3,):
            raise ValueError(
                f"expected a state (12,) and a command (3,), got {x.shape} and {command.shape}"
            )
        ok = bool(np.isfinite(x).all() and np.isfinite(command).all())
        if not ok:
            if strict:
                raise ValueError(f"expected a finite state and command, got {x} and {command}")
            self.input_fallbacks += 1
            x = self._last_x if self._last_x is not None else np.zeros(12)
            command = self._last_cmd
        self._last_x, self._last_cmd = x, command
        return x, command

    # -- control ----------------------------------------------------------------------------
    def act(
        self,
        t: float,
        x: np.ndarray,
        q: np.ndarray,
        dq: np.ndarray,
        command: np.ndarray,
        strict: bool = True,
    ) -> MotorCommand:
        """One control tick at time ``t`` (s); see the module docstring."""
        c = self.config
        x, command = self._checked(x, command, strict)
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            if strict:
                raise ValueError("expected finite joint readings")
            self.input_fallbacks += 1
            return MotorCommand.pd(self.robot.stand_pose, 20.0, 1.0)
        p_b, _, J = self.kin.foot_state(q, dq)
        R = matrix_from_euler(x[:3])
        r, w, v = x[3:6], x[6:9], x[9:12]
        feet_w = r + p_b @ R.T
        contact = self.gait.contact(t)
        # Commanded velocity, ramped.
        dv = np.clip(
            command - self._v_cmd,
            -np.array([c.accel_limit, c.accel_limit, c.yaw_accel_limit]) * c.control_dt,
            np.array([c.accel_limit, c.accel_limit, c.yaw_accel_limit]) * c.control_dt,
        )
        self._v_cmd = self._v_cmd + dv
        # Ground height under the stance feet (foot centres), low-pass filtered.
        stance = contact > 0.5
        if stance.any():
            gz = float(np.mean(feet_w[stance, 2]))
            self._ground_z = gz if self._ground_z is None else 0.9 * self._ground_z + 0.1 * gz
        # Lift-off bookkeeping.
        lifted = (self._prev_contact > 0.5) & ~stance
        self._liftoff_w[lifted] = feet_w[lifted]
        self._prev_contact = contact

        if self._plan is None or self._tick - self._plan_tick >= c.mpc_every:
            self._replan(t, x, R, p_b)
        k = min((self._tick - self._plan_tick) * c.control_dt / c.mpc.dt, c.mpc.horizon - 1)
        f = self._plan[int(k)].reshape(4, 3)
        self._tick += 1

        q_des, dq_des = q.copy(), np.zeros(12)
        kp, kd, tau = np.zeros(12), np.full(12, c.kd_stance), np.zeros(12)
        s_prog = self.gait.swing_progress(t)
        yaw = x[2]
        v_des_w = rot_z(yaw) @ np.array([self._v_cmd[0], self._v_cmd[1], 0.0])
        for i in range(4):
            sl = slice(3 * i, 3 * i + 3)
            if stance[i]:
                tau[sl] = J[i].T @ (-(R.T @ f[i]))
                continue
            p_des_w, v_des_foot_w = self._swing_target(i, s_prog[i], x, R, v_des_w)
            rel = p_des_w - r
            p_des_b = R.T @ rel
            pdot_des_b = R.T @ (v_des_foot_w - v - cross3(w, rel))
            Ji = J[i]
            Jinv = np.linalg.solve(Ji.T @ Ji + 1e-4 * np.eye(3), Ji.T)
            q_des[sl] = q[sl] + Jinv @ (p_des_b - p_b[i])
            dq_des[sl] = Jinv @ pdot_des_b
            kp[sl], kd[sl] = c.kp_swing, c.kd_swing
        lo, hi = self.robot.joint_range[:, 0], self.robot.joint_range[:, 1]
        q_des = np.clip(q_des, lo, hi)
        tau = np.clip(tau, -self.torque_limit, self.torque_limit)
        self.last_forces = f.ravel().copy()
        self.last_contact = contact
        return MotorCommand(q_des, dq_des, kp, kd, tau)

    def _replan(self, t: float, x: np.ndarray, R: np.ndarray, p_b: np.ndarray) -> None:
        H, dt = self.config.mpc.horizon, self.config.mpc.dt
        yaw = x[2]
        yaw_rate = self._v_cmd[2]
        x_ref = np.zeros((H, 12))
        ground = self._ground_z if self._ground_z is not None else x[5] - self.height
        pos = x[3:5].copy()
        for k in range(H):
            yk = yaw + yaw_rate * dt * (k + 1)
            vw = rot_z(yk) @ np.array([self._v_cmd[0], self._v_cmd[1], 0.0])
            pos = pos + vw[:2] * dt
            x_ref[k] = [
                0.0,
                0.0,
                yk,
                pos[0],
                pos[1],
                ground + self.height,
                0.0,
                0.0,
                yaw_rate,
                vw[0],
                vw[1],
                0.0,
            ]
        contact = self.gait.plan(t, H, dt)
        feet_rel_w = (p_b - self.com_b) @ R.T
        sol = self.mpc.solve_safe(x, x_ref, feet_rel_w, contact)
        self.last_solve = sol
        self._plan = sol.forces
        self._plan_tick = self._tick

    def _swing_target(
        self, i: int, s: float, x: np.ndarray, R: np.ndarray, v_des_w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Desired foot position and velocity (world) of swing leg ``i`` at swing progress s."""
        c = self.config
        Ts, Tsw = self.gait.stance_time, self.gait.swing_time
        r, v = x[3:6], x[9:12]
        yaw_rate = self._v_cmd[2]
        t_left = (1.0 - s) * Tsw
        # Hip (nominal foot) at touch-down, predicted with the commanded motion.
        R_td = rot_z(yaw_rate * t_left) @ rot_z(x[2])
        hip_td = (
            r
            + v_des_w * t_left
            + R_td @ np.array([self.p_stand_b[i, 0], self.p_stand_b[i, 1], 0.0])
        )
        offset = (
            v[:2] * Ts / 2
            + c.raibert_gain * (v[:2] - v_des_w[:2])
            + 0.5 * self.height / 9.81 * cross3(v, np.array([0, 0, yaw_rate]))[:2]
        )
        offset = np.clip(offset, -c.foothold_max, c.foothold_max)
        ground = self._ground_z if self._ground_z is not None else self._liftoff_w[i, 2]
        target = np.array([hip_td[0] + offset[0], hip_td[1] + offset[1], ground])
        start = self._liftoff_w[i]
        # Smooth blend in xy and z; the lift on top.
        b = 3 * s * s - 2 * s**3
        db = (6 * s - 6 * s * s) / Tsw
        p = start + (target - start) * b
        dp = (target - start) * db
        lift, dlift = swing_lift(s, c.swing_height, Tsw)
        p[2] += lift
        dp[2] += dlift
        return p, dp

"""The locomotion controller: gait + convex MPC for stance legs + swing trajectories, fed by any
state estimate.

Each control tick (the estimator rate, 200 Hz by default) :meth:`LocomotionController.act` takes

- ``x`` (12,): the trunk state it acts on (ground truth, the KF, a learned estimate, an action:
  the controller does not care where it came from),
- the encoder readings ``q``, ``q̇`` (12,) and the velocity command ``(vx, vy, yaw_rate)``,

and returns a :class:`MotorCommand` ``(q_des, q̇_des, kp, kd, τ_ff)`` that the world's motor
drivers execute at the physics rate, like a real quadruped's low-level interface:

- stance legs: ``τ_ff = Jᵀ (−w_R_bᵀ f)`` with ``f`` the MPC's world-frame ground reaction force
  (the foot pushes the ground with ``−f``), no position gain; with ``stance_compensation``
  (default) their damping aims at the joint rates ``q̇ₙ`` of a foot still in the world while the
  trunk moves as commanded, and the model's own joint losses at those rates are fed forward
  (``+ b q̇ₙ + c tanh(q̇ₙ / 0.1)``, ``b`` the joints' damping, ``c`` their friction loss), so the
  contacts deliver the planned force instead of dragging the trunk;
- swing legs: joint-space PD to the joint targets of a swing trajectory in the world frame from
  the lift-off point to a Raibert-heuristic foothold, with a lift of ``swing_height`` that
  leaves and reaches the ground at zero vertical speed (:func:`swing_lift`); the foot is over
  its foothold ``swing_settle`` of the swing before touch-down, so it lands still in the world.

The MPC re-plans every ``mpc_every`` ticks (50 Hz by default); between re-plans the stance legs
follow the plan's step for the elapsed time. The reference velocity the MPC plans for is the
ramped command less a bounded integral of the fed state's velocity error
(``velocity_integral``), so an unmodelled force does not leave a steady tracking error. Solver
failures never raise here: the MPC returns a fallback plan and counts it. A non-finite state or
command raises ``ValueError`` from :meth:`act` unless ``strict=False``, in which case the last
good input is reused and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from optistate_env.control.config import ControllerConfig, controller_config
from optistate_env.control.gait import Gait, GaitScheduler
from optistate_env.control.mpc import ConvexMPC
from optistate_env.numerics import all_finite
from optistate_env.robots.robot import Robot
from optistate_env.rotations import euler_matrix_kernel

__all__ = ["ControllerConfig", "LocomotionController", "MotorCommand", "swing_lift"]


@nb.njit(cache=True)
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


# Positions in the packed parameter vector of the compiled leg kernel.
(
    _P_TS, _P_TSW, _P_RAIBERT, _P_FOOTHOLD, _P_HEIGHT, _P_LIFT, _P_KP, _P_KD, _P_KD_ST, _P_SETTLE,
    _P_COMP, _P_LAND_KD, _P_LAND_PHASE,
) = range(13)  # fmt: skip


@nb.njit(cache=True)
def _tick_kernel(
    x, p_b, contact, command, ramp, state, liftoff_w, prev_contact, R, feet_w, footholds, slope
):  # pragma: no cover - compiled
    """The bookkeeping of one tick, in place: ``R = w_R_b(θ)``, the feet in the world frame,
    the commanded velocity ramped by at most ``ramp`` (3,) towards ``command``
    (``state[0:3]``), the low-pass ground height under the stance feet (``state[3]``, NaN
    before the first stance) and their low-pass centroid (``state[6:8]``), the lift-off points
    of legs that just left the ground, each foot's latest stance position (``footholds``) and,
    when ``slope[0]`` > 0 and every foot has stood once, the low-pass ground slope
    ``(∂z/∂x, ∂z/∂y)`` of the plane through the four footholds (``state[4:6]``), its gradient
    clamped to ``slope[1]``."""
    euler_matrix_kernel(x[0], x[1], x[2], R)
    for i in range(4):
        for r in range(3):
            feet_w[i, r] = (
                x[3 + r] + R[r, 0] * p_b[i, 0] + R[r, 1] * p_b[i, 1] + R[r, 2] * p_b[i, 2]
            )
    for k in range(3):
        state[k] += min(max(command[k] - state[k], -ramp[k]), ramp[k])
    n, gz, gx, gy = 0, 0.0, 0.0, 0.0
    for i in range(4):
        if contact[i] > 0.5:
            n += 1
            gz += feet_w[i, 2]
            gx += feet_w[i, 0]
            gy += feet_w[i, 1]
            footholds[i, :] = feet_w[i, :]
        elif prev_contact[i] > 0.5:
            liftoff_w[i, :] = feet_w[i, :]
        prev_contact[i] = contact[i]
    if n > 0:
        gz, gx, gy = gz / n, gx / n, gy / n
        if np.isnan(state[3]):
            state[3], state[6], state[7] = gz, gx, gy
        else:
            state[3] = 0.9 * state[3] + 0.1 * gz
            state[6] = 0.9 * state[6] + 0.1 * gx
            state[7] = 0.9 * state[7] + 0.1 * gy
    if slope[0] <= 0.0 or np.isnan(footholds[:, 2]).any():
        return
    # least-squares plane z = a + sx x + sy y through the four footholds
    mx, my, mz = footholds[:, 0].mean(), footholds[:, 1].mean(), footholds[:, 2].mean()
    sxx = sxy = syy = sxz = syz = 0.0
    for i in range(4):
        dx, dy, dz = footholds[i, 0] - mx, footholds[i, 1] - my, footholds[i, 2] - mz
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
        sxz += dx * dz
        syz += dy * dz
    det = sxx * syy - sxy * sxy
    if det <= 1e-12:
        return
    sx = (syy * sxz - sxy * syz) / det
    sy = (sxx * syz - sxy * sxz) / det
    g = np.hypot(sx, sy)
    if g > slope[1]:
        sx, sy = sx * slope[1] / g, sy * slope[1] / g
    state[4] = 0.9 * state[4] + 0.1 * sx
    state[5] = 0.9 * state[5] + 0.1 * sy


@nb.njit(cache=True)
def _leg_kernel(
    x,
    R,
    q,
    p_b,
    J,
    contact,
    s_prog,
    f,
    state,
    liftoff_w,
    p_stand_b,
    prm,
    lo,
    hi,
    tau_lim,
    damping,
    friction,
    q_des,
    dq_des,
    kp,
    kd,
    tau,
):  # pragma: no cover - compiled
    """Joint commands of one tick (see :meth:`LocomotionController.act`), written into
    ``q_des, dq_des, kp, kd, tau`` (12,): stance legs ``τ = Jᵀ(−w_R_bᵀ f)``, damped towards
    rate 0, or, with ``prm[_P_COMP]``, towards the rates ``q̇ₙ`` of a foot still in the world
    under the commanded motion (:func:`still_foot_rates_kernel`) with the joint losses there fed
    forward, ``+ damping q̇ₙ + friction tanh(q̇ₙ / 0.1)``; swing legs joint-space PD towards the
    swing trajectory (:func:`swing_target_kernel`) through the damped least-squares inverse
    ``(JᵀJ + 10⁻⁴ I)⁻¹ Jᵀ``, its damping ``prm[_P_LAND_KD]`` times the swing's over the last
    ``prm[_P_LAND_PHASE]`` of the swing (the foot brought to rest before touch-down)."""
    r0, r1, r2 = x[3], x[4], x[5]
    w0, w1, w2 = x[6], x[7], x[8]
    v0, v1, v2 = x[9], x[10], x[11]
    p_des = np.empty(3)
    v_des = np.empty(3)
    dq_n = np.zeros(3)
    for i in range(4):
        b = 3 * i
        if contact[i] > 0.5:
            # world force on the robot -> body frame, the foot pushes with −f
            g0 = -(R[0, 0] * f[i, 0] + R[1, 0] * f[i, 1] + R[2, 0] * f[i, 2])
            g1 = -(R[0, 1] * f[i, 0] + R[1, 1] * f[i, 1] + R[2, 1] * f[i, 2])
            g2 = -(R[0, 2] * f[i, 0] + R[1, 2] * f[i, 1] + R[2, 2] * f[i, 2])
            if prm[_P_COMP] > 0.5:
                still_foot_rates_kernel(i, x, R, p_b, J, state, dq_n)
            for k in range(3):
                t = J[i, 0, k] * g0 + J[i, 1, k] * g1 + J[i, 2, k] * g2
                if prm[_P_COMP] > 0.5:
                    t += damping[b + k] * dq_n[k] + friction[b + k] * np.tanh(dq_n[k] / 0.1)
                tau[b + k] = min(max(t, -tau_lim[b + k]), tau_lim[b + k])
                q_des[b + k] = min(max(q[b + k], lo[b + k]), hi[b + k])
                dq_des[b + k] = dq_n[k]
                kp[b + k] = 0.0
                kd[b + k] = prm[_P_KD_ST]
            continue
        swing_target_kernel(i, s_prog[i], x, state, liftoff_w, p_stand_b, prm, p_des, v_des)
        e0, e1, e2 = p_des[0] - r0, p_des[1] - r1, p_des[2] - r2
        # ω × rel, then body-frame position and velocity targets
        c0, c1, c2 = w1 * e2 - w2 * e1, w2 * e0 - w0 * e2, w0 * e1 - w1 * e0
        u0, u1, u2 = v_des[0] - v0 - c0, v_des[1] - v1 - c1, v_des[2] - v2 - c2
        dp = np.empty(3)
        dv = np.empty(3)
        for k in range(3):
            dp[k] = R[0, k] * e0 + R[1, k] * e1 + R[2, k] * e2 - p_b[i, k]
            dv[k] = R[0, k] * u0 + R[1, k] * u1 + R[2, k] * u2
        # A = JᵀJ + 10⁻⁴ I (symmetric positive definite), solve A y = Jᵀ d
        A = np.empty((3, 3))
        for m in range(3):
            for n in range(3):
                A[m, n] = (
                    J[i, 0, m] * J[i, 0, n] + J[i, 1, m] * J[i, 1, n] + J[i, 2, m] * J[i, 2, n]
                )
            A[m, m] += 1e-4
        jp = np.empty(3)
        jv = np.empty(3)
        for m in range(3):
            jp[m] = J[i, 0, m] * dp[0] + J[i, 1, m] * dp[1] + J[i, 2, m] * dp[2]
            jv[m] = J[i, 0, m] * dv[0] + J[i, 1, m] * dv[1] + J[i, 2, m] * dv[2]
        yp = np.linalg.solve(A, jp)
        yv = np.linalg.solve(A, jv)
        kd_i = prm[_P_KD] * (prm[_P_LAND_KD] if s_prog[i] > 1.0 - prm[_P_LAND_PHASE] else 1.0)
        for k in range(3):
            q_des[b + k] = min(max(q[b + k] + yp[k], lo[b + k]), hi[b + k])
            dq_des[b + k] = yv[k]
            kp[b + k] = prm[_P_KP]
            kd[b + k] = kd_i
            tau[b + k] = 0.0


@nb.njit(cache=True)
def still_foot_rates_kernel(i, x, R, p_b, J, state, dq):  # pragma: no cover - compiled
    """Joint rates ``dq`` (3,) of leg ``i`` whose foot stays still in the world while the trunk
    moves as commanded: the commanded (heading-frame) velocity ``state[0:2]`` and yaw rate
    ``state[2]``, along the ground plane's slope ``state[4:6]``, at the fed orientation ``R``
    (``w_R_b``) and yaw ``x[2]``. The foot's velocity relative to the trunk is then
    ``ṗ_b = w_R_bᵀ (−v − ω × w_R_b p_b)``, and ``dq = (JᵀJ + 10⁻⁴ I)⁻¹ Jᵀ ṗ_b``. The command,
    not the fed velocity: a stance leg is damped against the trunk's deviation from it (a
    slipping foot included) but does not drag the trunk at the commanded speed."""
    cy, sy = np.cos(x[2]), np.sin(x[2])
    v0 = cy * state[0] - sy * state[1]
    v1 = sy * state[0] + cy * state[1]
    v2 = state[4] * v0 + state[5] * v1  # along the ground plane
    wz = state[2]
    r0 = R[0, 0] * p_b[i, 0] + R[0, 1] * p_b[i, 1] + R[0, 2] * p_b[i, 2]
    r1 = R[1, 0] * p_b[i, 0] + R[1, 1] * p_b[i, 1] + R[1, 2] * p_b[i, 2]
    u0, u1, u2 = -v0 + wz * r1, -v1 - wz * r0, -v2  # −v − (0, 0, ωz) × r
    d = np.empty(3)
    for k in range(3):
        d[k] = R[0, k] * u0 + R[1, k] * u1 + R[2, k] * u2
    A = np.empty((3, 3))
    jd = np.empty(3)
    for m in range(3):
        for n in range(3):
            A[m, n] = J[i, 0, m] * J[i, 0, n] + J[i, 1, m] * J[i, 1, n] + J[i, 2, m] * J[i, 2, n]
        A[m, m] += 1e-4
        jd[m] = J[i, 0, m] * d[0] + J[i, 1, m] * d[1] + J[i, 2, m] * d[2]
    y = np.linalg.solve(A, jd)
    for k in range(3):
        dq[k] = y[k]


@nb.njit(cache=True)
def swing_target_kernel(
    i, s, x, state, liftoff_w, p_stand_b, prm, p, dp
):  # pragma: no cover - compiled
    """Desired world position ``p`` and velocity ``dp`` (3,) of swing leg ``i`` at swing
    progress ``s``: from its lift-off point to a Raibert foothold next to where its hip will be
    at touch-down (commanded motion), blended smoothly, with :func:`swing_lift` on top.

    The horizontal blend ends a fraction ``prm[_P_SETTLE]`` of the swing early (the foot then
    holds still in the world over its foothold while it descends); the vertical one, like the
    lift, ends at touch-down. Either way the planned world velocity at touch-down is zero, so
    the target relative to the trunk is ``−(v + ω × r)``; the settle lets the joint PD, which
    lags its target, actually bring the foot to rest before it lands."""
    Ts, Tsw = prm[_P_TS], prm[_P_TSW]
    yaw, yaw_rate = x[2], state[2]
    cy, sy = np.cos(yaw), np.sin(yaw)
    vd0 = cy * state[0] - sy * state[1]  # commanded velocity, world frame
    vd1 = sy * state[0] + cy * state[1]
    t_left = (1.0 - s) * Tsw
    a = yaw + yaw_rate * t_left  # heading at touch-down
    ca, sa = np.cos(a), np.sin(a)
    hx = x[3] + vd0 * t_left + ca * p_stand_b[i, 0] - sa * p_stand_b[i, 1]
    hy = x[4] + vd1 * t_left + sa * p_stand_b[i, 0] + ca * p_stand_b[i, 1]
    k_c = 0.5 * prm[_P_HEIGHT] / 9.81  # centrifugal term, v × (0, 0, yaw rate)
    o0 = x[9] * Ts / 2 + prm[_P_RAIBERT] * (x[9] - vd0) + k_c * x[10] * yaw_rate
    o1 = x[10] * Ts / 2 + prm[_P_RAIBERT] * (x[10] - vd1) - k_c * x[9] * yaw_rate
    lim = prm[_P_FOOTHOLD]
    o0, o1 = min(max(o0, -lim), lim), min(max(o1, -lim), lim)
    tx, ty = hx + o0, hy + o1
    if np.isnan(state[3]):
        tz = liftoff_w[i, 2]
    else:  # the ground plane under the foothold (level when the slope is not followed)
        tz = state[3] + state[4] * (tx - state[6]) + state[5] * (ty - state[7])
    span = 1.0 - prm[_P_SETTLE]  # of the swing, in which the foot moves horizontally
    u = min(s / span, 1.0)
    b = 3 * u * u - 2 * u**3
    db = (6 * u - 6 * u * u) / (Tsw * span)
    bz = 3 * s * s - 2 * s**3
    dbz = (6 * s - 6 * s * s) / Tsw
    sx, sy_, sz = liftoff_w[i, 0], liftoff_w[i, 1], liftoff_w[i, 2]
    lift, dlift = swing_lift(s, prm[_P_LIFT], Tsw)
    p[0], p[1], p[2] = sx + (tx - sx) * b, sy_ + (ty - sy_) * b, sz + (tz - sz) * bz + lift
    dp[0], dp[1], dp[2] = (tx - sx) * db, (ty - sy_) * db, (tz - sz) * dbz + dlift


class LocomotionController:
    """Trot (or another gait) under convex MPC for one robot.

    Args:
        robot: the loaded robot (its kinematics and mass properties are used).
        config: gains and timing; default: derived from the robot model
            (:func:`~optistate_env.control.config.controller_config`: the built-in robot's
            hand-tuned gains, scaled to this robot).
    """

    def __init__(self, robot: Robot, config: ControllerConfig | None = None) -> None:
        self.robot = robot
        self.config = config or controller_config(robot)
        c = self.config
        self.kin = robot.kinematics
        gait = GaitScheduler(c.gait).gait
        if c.gait_period is not None:
            gait = Gait(gait.name, c.gait_period, gait.duty, gait.offsets)
        self.gait = GaitScheduler(gait)
        mass, com_b, inertia_b = self.kin.centroidal(robot.stand_pose)
        self.mass, self.com_b, self.inertia_b = mass, com_b, inertia_b
        self.mpc = ConvexMPC(mass, inertia_b, c.mpc)
        p_stand = self.kin.foot_positions(robot.stand_pose)
        self.p_stand_b = p_stand  # (4, 3) nominal feet, body frame
        # base above the foot centres while walking: the stand pose's, or the config's
        self.height = float(-np.mean(p_stand[:, 2])) if c.height is None else float(c.height)
        self.torque_limit = np.ascontiguousarray(robot.torque_limit, dtype=float)
        self._q_lo = np.ascontiguousarray(robot.joint_range[:, 0], dtype=float)
        self._q_hi = np.ascontiguousarray(robot.joint_range[:, 1], dtype=float)
        prm = np.empty(13)
        prm[_P_TS], prm[_P_TSW] = self.gait.stance_time, self.gait.swing_time
        prm[_P_RAIBERT], prm[_P_FOOTHOLD] = c.raibert_gain, c.foothold_max
        prm[_P_HEIGHT], prm[_P_LIFT] = self.height, c.swing_height
        prm[_P_KP], prm[_P_KD], prm[_P_KD_ST] = c.kp_swing, c.kd_swing, c.kd_stance
        prm[_P_SETTLE] = c.swing_settle
        prm[_P_COMP] = 1.0 if c.stance_compensation else 0.0
        prm[_P_LAND_KD], prm[_P_LAND_PHASE] = c.swing_land_damping, c.swing_land_phase
        self._prm = prm
        self._damping = np.ascontiguousarray(robot.joint_damping, dtype=float)
        self._friction = np.ascontiguousarray(robot.joint_friction, dtype=float)
        self._slope = np.array(
            [1.0 if c.follow_slope else 0.0, np.tan(np.radians(c.slope_max_deg))]
        )
        lin, yaw = c.accel_limit * c.control_dt, c.yaw_accel_limit * c.control_dt
        self._ramp = np.array([lin, lin, yaw])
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
        # [ramped command vx, vy, yaw rate, low-pass ground height (NaN: no stance yet),
        #  ground slope ∂z/∂x, ∂z/∂y, low-pass stance centroid x, y]
        self._cmd_state = np.array([0.0, 0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
        self._footholds = np.full((4, 3), np.nan)
        # integral of the fed state's velocity error (heading frame, vx and vy; m), bounded
        self._velocity_integral = np.zeros(2)
        self._last_x: np.ndarray | None = None
        self._last_cmd = np.zeros(3)
        self.input_fallbacks = 0  # ticks with a non-finite state, command or joint reading
        self.state_fallbacks = 0  # of those, ticks whose state estimate was non-finite
        self.last_forces = np.zeros(12)
        self.last_contact = np.ones(4)
        self.last_solve = None
        self.last_reference: np.ndarray | None = None  # the MPC's latest (H, 12) reference

    @property
    def mpc_fallbacks(self) -> int:
        """MPC solves since the last reset that returned a fallback plan (counted by the MPC)."""
        return self.mpc.fallback_count

    @property
    def commanded_velocity(self) -> np.ndarray:
        """(3,) the ramped command (vx, vy, yaw rate) the controller is tracking."""
        return self._cmd_state[:3].copy()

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
        ok = all_finite(x) and all_finite(command)
        if not ok:
            if strict:
                raise ValueError(f"expected a finite state and command, got {x} and {command}")
            self.input_fallbacks += 1
            self.state_fallbacks += int(not all_finite(x))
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
        if not (all_finite(q) and all_finite(dq)):
            if strict:
                raise ValueError("expected finite joint readings")
            self.input_fallbacks += 1
            return MotorCommand.pd(self.robot.stand_pose, 20.0, 1.0)
        p_b, _, J = self.kin.foot_state(q, dq)
        contact = self.gait.contact(t)
        R, feet_w = np.empty((3, 3)), np.empty((4, 3))
        _tick_kernel(
            x, p_b, contact, command, self._ramp, self._cmd_state, self._liftoff_w,
            self._prev_contact, R, feet_w, self._footholds, self._slope,
        )  # fmt: skip
        if self._plan is None or self._tick - self._plan_tick >= c.mpc_every:
            self._replan(t, x, R, p_b)
        k = min((self._tick - self._plan_tick) * c.control_dt / c.mpc.dt, c.mpc.horizon - 1)
        f = self._plan[int(k)].reshape(4, 3)
        self._tick += 1
        out = [np.empty(12) for _ in range(5)]
        _leg_kernel(
            x, R, q, p_b, J, contact, self.gait.swing_progress(t), f, self._cmd_state,
            self._liftoff_w, self.p_stand_b, self._prm, self._q_lo, self._q_hi,
            self.torque_limit, self._damping, self._friction, *out,
        )  # fmt: skip
        self.last_forces = f.ravel().copy()
        self.last_contact = contact
        return MotorCommand(*out)

    def _reference_velocity(self, x: np.ndarray) -> tuple[float, float]:
        """The MPC's reference velocity (heading frame, m/s): the ramped command less
        ``velocity_integral`` times the integral of the fed state's velocity error, that
        correction bounded by ``velocity_integral_max``. The integral holds while the command
        ramps (a step in the command is the ramp's to follow, not an error to integrate) and
        stops growing at the bound."""
        c = self.config
        vx, vy = float(self._cmd_state[0]), float(self._cmd_state[1])
        if c.velocity_integral <= 0.0:
            return vx, vy
        acc = self._velocity_integral
        if abs(self._last_cmd[0] - vx) < 1e-9 and abs(self._last_cmd[1] - vy) < 1e-9:
            cy, sy = math.cos(x[2]), math.sin(x[2])
            dt = c.mpc_every * c.control_dt  # since the last re-plan
            acc[0] += (cy * x[9] + sy * x[10] - vx) * dt
            acc[1] += (-sy * x[9] + cy * x[10] - vy) * dt
        lim = c.velocity_integral_max / c.velocity_integral
        np.clip(acc, -lim, lim, out=acc)
        return vx - c.velocity_integral * acc[0], vy - c.velocity_integral * acc[1]

    def _replan(self, t: float, x: np.ndarray, R: np.ndarray, p_b: np.ndarray) -> None:
        H, dt = self.config.mpc.horizon, self.config.mpc.dt
        _, _, yaw_rate, ground, gx, gy, mx, my = self._cmd_state
        vx, vy = self._reference_velocity(x)
        if np.isnan(ground):
            ground = x[5] - self.height
        else:  # the ground plane under the trunk
            ground += gx * (x[3] - mx) + gy * (x[4] - my)
        # The reference: trunk at standing height above the ground, along the ground's slope
        # (level on level ground), turning at the commanded yaw rate and moving with the
        # commanded (body-frame) velocity.
        yk = x[2] + yaw_rate * dt * np.arange(1, H + 1)
        cy, sy = np.cos(yk), np.sin(yk)
        x_ref = np.zeros((H, 12))
        x_ref[:, 2], x_ref[:, 5], x_ref[:, 8] = yk, ground + self.height, yaw_rate
        if gx != 0.0 or gy != 0.0:
            # ZYX Euler: the body x axis rises by −sin θy, the y axis by cos θy sin θx
            x_ref[:, 1] = -np.arctan(gx * cy + gy * sy)
            x_ref[:, 0] = np.arctan(-gx * sy + gy * cy)
        x_ref[:, 9], x_ref[:, 10] = cy * vx - sy * vy, sy * vx + cy * vy
        x_ref[:, 3] = x[3] + np.cumsum(x_ref[:, 9]) * dt
        x_ref[:, 4] = x[4] + np.cumsum(x_ref[:, 10]) * dt
        contact = self.gait.plan(t, H, dt)
        feet_rel_w = (p_b - self.com_b) @ R.T
        sol = self.mpc.solve_safe(x, x_ref, feet_rel_w, contact)
        self.last_reference = x_ref
        self.last_solve = sol
        self._plan = sol.forces
        self._plan_tick = self._tick

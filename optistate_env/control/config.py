"""The controller's settings, and the controller derived from the robot model by dynamic
similarity: gains, timing and MPC weights.

The built-in robot's controller (:class:`~optistate_env.control.locomotion.ControllerConfig`'s
defaults) was tuned by hand. Another robot gets the same controller *scaled* to its size, the way
two geometrically similar animals move alike at equal Froude number: lengths scale with the
leg's reach ratio ``λ = L / L₀``, times with ``√λ`` (gravity sets the clock), masses with
``μ = m / m₀``, forces with ``μ`` (gravity again). Each setting follows from its units:

======================  ==========================  =============================================
 setting                 rule                        why
======================  ==========================  =============================================
 gait period             ``T₀ √λ``                   pendulum time of the leg
 MPC step ``dt``         ``dt₀ √λ``                  the horizon spans the same part of a stride
 swing height            ``h₀ λ``, ≤ 0.3 m           a length
 foothold clamp          ``c₀ λ``                    a length
 Raibert gain (s)        ``k₀ √λ``                   a time
 velocity integral       ``k₀ / √λ``                 a rate
 its bound               ``b₀ √λ``                   a speed
 swing ``kp``            ``kp₀ (I / I₀) / λ``        ``I ω²`` with ``ω² ∝ 1/λ``; ``I`` the leg's
                                                     joint-space inertia (pinocchio's CRBA at the
                                                     stand pose, plus the motors' reflected
                                                     inertia, MJCF ``armature``), mean per joint
 swing ``kd``            ``kd₀ max(μ λ^1.5,          the larger of the mass rule (a torque per
                         (I / I₀) / √λ)``            joint speed, ``μ λ · λ / √λ``) and the
                                                     inertia rule (``I ω``): a light-legged robot
                                                     is not left under-damped (the 5 kg test
                                                     robot's swing feet overshot on slippery
                                                     ground: vx RMSE 0.16 m/s at the mass rule,
                                                     0.10 at twice it), a heavy one keeps the
                                                     mass rule (the 50 kg robot fell on slippery
                                                     ground at the inertia rule)
 stance ``kd``           ``kd₀ μ λ^1.5``             the mass rule
 MPC ``fz_max``          ``fz₀ μ``                   a force
 MPC weights             θ 1, r ``1/λ²``, ω ``λ``,    each state error made dimensionless by its
                         v ``1/λ``, force ``1/μ²``    scale (angle, length, 1/time, length/time,
                                                     weight), so the trade-offs stay the same
 velocity ramps          unchanged                   accelerations scale with g
 swing settle, landing   unchanged                   a fraction of the swing, and a
 damping and its phase                               ratio of the swing damping
 stance compensation     the robot's own joint       ``damping`` and ``frictionloss`` of the model
                         losses                      at the still foot's joint rates
======================  ==========================  =============================================

``L`` is the mean hip-to-foot reach with the leg straight
(:meth:`~optistate_env.robots.kinematics.Kinematics.leg_geometry`), ``m`` the whole robot's
mass. For the built-in robot every ratio is exactly 1, so :func:`controller_config` returns the
hand-tuned defaults unchanged. :func:`froude_command` scales a velocity command the same way
(linear speeds by ``√λ``, yaw rates by ``1/√λ``), for comparing tracking across robots.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from optistate_env.control.gait import GAITS
from optistate_env.control.mpc import MPCConfig
from optistate_env.robots.robot import Robot, load_robot
from optistate_env.robots.scale import leg_reach, length_ratio

__all__ = ["ControllerConfig", "RobotScale", "controller_config", "froude_command", "robot_scale"]

# Mini-Cheetah-style weights for [θ, r, ω, v], with the yaw rate and the horizontal velocity
# weighted 8 (issue 19: 0.5, 2, 2 before). The landing damping cost the yaw-rate tracking 4-9 %
# against the code at the filing; with these weights every component tracks better than
# there on the same 600 s episode (built-in, flat, truth: vx, vy, yaw rate 0.085, 0.050, 0.095 at
# 1a4f74b, 0.075, 0.053, 0.104 with 0.5, 2, 2, 0.064, 0.044, 0.092 with 8; docs/control.md).
# On the incline's old 4 cm height field these weights fell 1-3 times an hour: a foot landing
# fast sank under the surface and the walls between MuJoCo's prisms held it (docs/world.md);
# on its 1 m grid the incline hours hold (docs/study.md, endurance).
_WEIGHTS = (20.0, 20.0, 10.0, 0.0, 0.0, 50.0, 0.5, 0.5, 8.0, 8.0, 8.0, 0.5)


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and timing of the locomotion controller (SI units)."""

    gait: str = "trot"
    gait_period: float | None = None  # s; None: the gait's own (trot 0.36 s)
    # m, the trunk (base) height above the stance feet the MPC holds; None: the stand pose's
    height: float | None = None
    control_dt: float = 0.005  # s, one tick (200 Hz)
    mpc_every: int = 4  # ticks between re-plans (50 Hz)
    # OSQP polishing off in the loop: it took 45 % of each solve (~250 µs) and changed no
    # walk: velocity RMSE within 0.001 on every terrain, seeds 0-1, 30 s (docs/control.md);
    # the applied force moves by 0.14 N median, 2.1 N at most in a walk (m·g = 125 N)
    mpc: MPCConfig = field(
        default_factory=lambda: MPCConfig(
            horizon=10,
            dt=0.03,
            mu=0.15,
            fz_max=250.0,
            state_weights=_WEIGHTS,
            force_weight=2e-5,
            polish=False,
        )
    )
    swing_height: float = 0.07  # m
    # fraction of the swing before touch-down from which the swing foot's horizontal target is
    # its foothold: the joint PD lags its target, and a foot whose blend ended at touch-down
    # landed moving forward at about the trunk's speed and slid (slippery ground, issue 14:
    # 0.34 m/s at the first contact, 0.04 with 0.2); 0: the blend ends at touch-down. 0 by
    # default since issue 19: the landing damping below stills the foot instead, without
    # ending its step early (the 9 kg test robot tracked vx 0.068 with a settle of 0.2, 0.061
    # with the damping; docs/study.md)
    swing_settle: float = 0.0
    # the swing PD's damping is ``kd_swing`` times this over the last ``swing_land_phase`` of
    # the swing: the joint PD, not an early end of the trajectory, brings the foot to rest in
    # the world before touch-down; 1: the same damping all swing
    swing_land_damping: float = 3.0
    swing_land_phase: float = 0.2
    raibert_gain: float = 0.03  # s
    # stance legs: damping towards the joint rates of a foot still in the world under the
    # commanded motion, and the model's joint damping and friction loss at those rates fed
    # forward (False: damping towards rate 0, nothing fed forward): the losses otherwise took
    # 0.09 m g of the MPC's planned forward force (built-in robot, slippery, truth fed), which
    # the OptiState KF, predicting with the planned force, read as acceleration (issue 14)
    stance_compensation: bool = False
    # 1/s: the MPC's reference velocity is the ramped command less this times the integral of
    # the fed state's velocity error (heading frame, vx and vy); 0: none. Offset-free tracking
    # of whatever force the single rigid body does not model (issue 14: the 9 kg test robot
    # ran 0.07 m/s over its command on slippery ground, truth fed)
    velocity_integral: float = 1.0
    velocity_integral_max: float = 0.15  # m/s, bound of that correction
    kp_swing: float = 40.0  # N m/rad
    kd_swing: float = 1.0  # N m s/rad
    kd_stance: float = 0.3  # N m s/rad
    accel_limit: float = 1.5  # m/s², ramp of the commanded velocity
    yaw_accel_limit: float = 2.0  # rad/s²
    foothold_max: float = 0.15  # m, clamp of the Raibert offset from the hip
    # the ground as a plane through the latest footholds: footholds placed on it and the
    # trunk's pitch and roll references along it (False: level trunk, footholds at the mean
    # stance height, as before the endurance issue); its slope is clamped to slope_max_deg
    follow_slope: bool = True
    slope_max_deg: float = 25.0

    def __post_init__(self) -> None:
        checks = {
            "control_dt": (1e-4, 0.05),
            "swing_height": (0.0, 0.3),
            "swing_settle": (0.0, 0.6),
            "swing_land_damping": (1.0, 20.0),
            "swing_land_phase": (0.0, 0.6),
            "raibert_gain": (0.0, 1.0),
            "velocity_integral": (0.0, 100.0),
            "velocity_integral_max": (0.0, 3.0),
            "kp_swing": (0.0, 1000.0),
            "kd_swing": (0.0, 100.0),
            "kd_stance": (0.0, 100.0),
            "accel_limit": (0.01, 50.0),
            "yaw_accel_limit": (0.01, 50.0),
            "foothold_max": (0.0, 1.0),
            "slope_max_deg": (0.0, 45.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"controller {name}: expected a number in [{lo}, {hi}], got {v!r}")
        for name in ("follow_slope", "stance_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"controller {name}: expected a bool, got {getattr(self, name)!r}")
        h = self.height
        if h is not None and not (
            isinstance(h, (int, float)) and math.isfinite(h) and 0.02 <= h <= 2.0
        ):
            raise ValueError(
                f"controller height: expected None or a number in [0.02, 2] m, got {h!r}"
            )
        gp = self.gait_period
        if gp is not None and not (isinstance(gp, (int, float)) and math.isfinite(gp)
                                   and 0.05 <= gp <= 5.0):  # fmt: skip
            raise ValueError(
                f"controller gait_period: expected None or a number in [0.05, 5] s, got {gp!r}"
            )
        if not isinstance(self.mpc_every, int) or not 1 <= self.mpc_every <= 100:
            raise ValueError(
                f"controller mpc_every: expected an int in [1, 100], got {self.mpc_every!r}"
            )


@dataclass(frozen=True)
class RobotScale:
    """The ratios of a robot to the built-in one: ``length`` (λ, leg reach), ``mass`` (μ),
    ``leg_inertia`` (the swing leg's joint-space inertia) and ``time`` (√λ); and the figures
    they come from."""

    length: float
    mass: float
    leg_inertia: float
    reach: float  # m, mean hip-to-foot reach, leg straight
    robot_mass: float  # kg
    joint_inertia: float  # kg m², mean over the leg joints, reflected motor inertia included

    @property
    def time(self) -> float:
        return math.sqrt(self.length)


def _figures(robot: Robot) -> tuple[float, float]:
    """(mass kg, mean leg-joint inertia kg m²) of ``robot``."""
    kin = robot.kinematics
    model = robot.compile()
    dofs = [model.jnt_dofadr[model.joint(name).id] for leg in robot.legs for name in leg.joints]
    armature = model.dof_armature[dofs]  # the motors' reflected inertia
    inertia = kin.joint_inertia(robot.stand_pose) + armature
    return float(robot.mass), float(np.mean(inertia))


@functools.cache
def _reference_robot() -> Robot:
    return load_robot()


@functools.cache
def _reference() -> tuple[float, float]:
    """The built-in robot's figures, measured the same way as any robot's."""
    return _figures(_reference_robot())


def robot_scale(robot: Robot) -> RobotScale:
    """``robot``'s :class:`RobotScale` against the built-in robot."""
    mass, inertia = _figures(robot)
    mass0, inertia0 = _reference()
    lam = length_ratio(robot)  # the leg-reach ratio, shared with the filters' noise scaling
    return RobotScale(lam, mass / mass0, inertia / inertia0, leg_reach(robot), mass, inertia)


def controller_config(robot: Robot, base: ControllerConfig | None = None) -> ControllerConfig:
    """The controller for ``robot``: ``base`` (default: the built-in robot's hand-tuned
    :class:`ControllerConfig`) scaled by the rules of the module docstring. The built-in
    robot gets ``base`` itself."""
    base = base or ControllerConfig()
    s = robot_scale(robot)
    lam, mu, tau = s.length, s.mass, s.time
    if lam == 1.0 and mu == 1.0 and s.leg_inertia == 1.0:
        return base
    w = np.asarray(base.mpc.state_weights, dtype=float)
    w_scale = np.repeat([1.0, 1.0 / lam**2, lam, 1.0 / lam], 3)
    mpc = replace(
        base.mpc,
        dt=base.mpc.dt * tau,
        fz_max=base.mpc.fz_max * mu,
        state_weights=tuple(float(v) for v in w * w_scale),
        force_weight=base.mpc.force_weight / mu**2,
    )
    period = base.gait_period if base.gait_period is not None else GAITS[base.gait].period

    return replace(
        base,
        mpc=mpc,
        gait_period=float(period * tau),
        swing_height=float(min(base.swing_height * lam, 0.3)),
        foothold_max=float(min(base.foothold_max * lam, 1.0)),
        raibert_gain=float(base.raibert_gain * tau),
        velocity_integral=float(base.velocity_integral / tau),
        velocity_integral_max=float(base.velocity_integral_max * tau),
        kp_swing=float(base.kp_swing * s.leg_inertia / lam),
        kd_swing=float(base.kd_swing * max(mu * lam**1.5, s.leg_inertia / tau)),
        kd_stance=float(base.kd_stance * mu * lam**1.5),
    )


def froude_command(command: tuple[float, float, float], robot: Robot) -> tuple[float, ...]:
    """A velocity command ``(vx, vy, yaw_rate)`` for the built-in robot, scaled to ``robot`` at
    equal Froude number: linear speeds by ``√λ``, the yaw rate by ``1/√λ``."""
    tau = robot_scale(robot).time
    vx, vy, wz = (float(v) for v in command)
    return (vx * tau, vy * tau, wz / tau)

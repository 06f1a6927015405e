"""The standing pose a robot starts from: a keyframe only if it is a plausible stand, else IK.

A keyframe named ``home``, ``stand``, ``standing``, ``init`` or ``default`` is used only when it
passes every check below; otherwise the pose is solved (:meth:`Kinematics.stand_pose_ik`, each
foot under its hip at :data:`IK_HEIGHT_FRACTION` of the leg's reach, seeded from the rejected
keyframe so its knees bend the intended way) and a :class:`StandPoseWarning` names the checks
that failed. The checks are geometric, on the legs' joint placements (:meth:`leg_geometry`), so
they hold whatever a model's zero angles and joint signs are:

- ``joint limits``: every angle within its joint's range;
- ``feet below hips``: every foot centre lower than its hip joint;
- ``stand height``: the hip-to-foot drop between :data:`HEIGHT_FRACTION` (0.45 to 0.95) of the
  leg's reach (hip to foot with thigh and calf in line): lower is a crouch or a folded leg,
  higher a leg locked straight;
- ``feet under hips``: each foot within :data:`UNDER_HIP_FRACTION` (0.3) of the reach,
  horizontally, of the point below its hip in the leg's plane;
- ``self-collision`` (the MuJoCo loader): no contact between two of the robot's geoms;
- ``torque`` (the MuJoCo loader): the static joint torques ``Jᵀ f`` holding ``f = m g / 4`` on
  each foot within the motors' limits.

The solved pose must pass the last two as well, else the robot cannot stand: ``ValueError``.
No MuJoCo here (the pinocchio-only :func:`~optistate_env.robots.model.load_robot_model` uses the
geometric checks).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from optistate_env.robots.kinematics import Kinematics

__all__ = [
    "HEIGHT_FRACTION",
    "IK_HEIGHT_FRACTION",
    "STAND_KEYFRAMES",
    "UNDER_HIP_FRACTION",
    "StandPose",
    "StandPoseWarning",
    "choose_stand_pose",
    "geometric_failures",
    "static_torques",
    "torque_failure",
]

STAND_KEYFRAMES = ("home", "stand", "standing", "init", "default")
HEIGHT_FRACTION = (0.45, 0.95)  # hip-to-foot drop / leg reach of a plausible stand
UNDER_HIP_FRACTION = 0.3  # horizontal foot offset from below the hip / leg reach, at most
IK_HEIGHT_FRACTION = 0.75  # the solved stand's drop / reach
# tried in turn when a leg's joint limits keep it from the first
_IK_FRACTIONS = (IK_HEIGHT_FRACTION, 0.65, 0.85, 0.55, 0.9, 0.5)
GRAVITY = 9.81  # m/s²

Check = Callable[[np.ndarray], "str | None"]


class StandPoseWarning(UserWarning):
    """A keyframe was rejected as a standing pose; the message names the failed checks."""


@dataclass(frozen=True)
class StandPose:
    """A standing pose and where it came from."""

    q: np.ndarray  # (12,) joint angles, legs FL, FR, RL, RR × (hip, thigh, knee), rad
    source: str  # "keyframe", "ik" or "argument"
    reason: str  # why: the keyframe's name, or why it was rejected / absent


def geometric_failures(kin: Kinematics, q: np.ndarray) -> list[str]:
    """The geometric checks of the module that ``q`` (12,) fails, each as ``"check: detail"``."""
    names = [leg.name for leg in kin.legs]
    hips, reach, plane_y = kin.leg_geometry()
    feet = kin.foot_positions(q)
    drop = hips[:, 2] - feet[:, 2]
    out = []
    lo, hi = kin.joint_range[:, 0], kin.joint_range[:, 1]
    outside = np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))
    if len(outside):
        joints = [leg.joints[k] for leg in kin.legs for k in range(3)]
        out.append(f"joint limits: outside the range at {[joints[j] for j in outside]}")
    above = [f"{n} {-d:+.3f} m" for n, d in zip(names, drop, strict=True) if d <= 0.0]
    if above:
        out.append(f"feet below hips: feet above their hips ({', '.join(above)})")
    frac = drop / reach
    lo, hi = HEIGHT_FRACTION
    off = [f"{n} {f:.2f}" for n, f in zip(names, frac, strict=True) if not lo <= f <= hi]
    if off:
        out.append(
            f"stand height: hip-to-foot drop {np.mean(drop):.3f} m is {np.mean(frac):.2f} of the "
            f"leg's reach {np.mean(reach):.3f} m ({', '.join(off)}), expected {lo} to {hi}"
        )
    horiz = np.hypot(feet[:, 0] - hips[:, 0], feet[:, 1] - plane_y) / reach
    wide = [f"{n} {h:.2f}" for n, h in zip(names, horiz, strict=True) if h > UNDER_HIP_FRACTION]
    if wide:
        out.append(
            f"feet under hips: feet off the point below the hip by ({', '.join(wide)}) of the "
            f"leg's reach, expected at most {UNDER_HIP_FRACTION}"
        )
    return out


def static_torques(kin: Kinematics, q: np.ndarray, mass: float) -> np.ndarray:
    """(12,) joint torques, N m, that hold ``m g / 4`` up on each foot at joint angles ``q``
    (base level): ``τ_i = J_iᵀ f`` with ``f = (0, 0, m g / 4)``, base frame."""
    f = np.array([0.0, 0.0, mass * GRAVITY / 4.0])
    return np.concatenate([J.T @ f for J in kin.jacobians(q)])


def torque_failure(
    kin: Kinematics,
    q: np.ndarray,
    mass: float,
    torque_limit: np.ndarray,
    joint_names: Sequence[str],
) -> str | None:
    """``"torque: ..."`` naming the joints whose static torque (:func:`static_torques`) exceeds
    its limit at ``q``, else None."""
    tau = np.abs(static_torques(kin, q, mass))
    over = np.flatnonzero(tau > np.asarray(torque_limit))
    if not len(over):
        return None
    worst = ", ".join(
        f"{joint_names[j]} {tau[j]:.1f} N m > {torque_limit[j]:.1f}" for j in over[:4]
    )
    return (
        f"torque: holding m g / 4 = {mass * GRAVITY / 4:.1f} N on each foot needs more than the "
        f"motors give ({worst}{', …' if len(over) > 4 else ''})"
    )


def choose_stand_pose(
    kin: Kinematics,
    keyframe: tuple[str, np.ndarray] | None,
    checks: Sequence[Check] = (),
    *,
    stacklevel: int = 2,
) -> StandPose:
    """The standing pose of the module: ``keyframe`` (name, (12,) angles) if it passes the
    geometric checks and ``checks`` (each ``q -> "check: detail" | None``), else solved by IK
    (with a :class:`StandPoseWarning` when a keyframe was rejected).

    Raises:
        ValueError: no pose within the joint limits puts the feet under the hips, or the solved
            pose fails one of ``checks`` (self-collision, torque): the message names it.
    """
    seed = None
    if keyframe is None:
        reason = f"no keyframe named one of {STAND_KEYFRAMES}"
    else:
        name, q_key = keyframe
        q_key = np.asarray(q_key, dtype=float)
        failed = geometric_failures(kin, q_key) + [msg for msg in (c(q_key) for c in checks) if msg]
        if not failed:
            return StandPose(q_key, "keyframe", f"keyframe {name!r}")
        reason = f"keyframe {name!r} rejected: {'; '.join(failed)}"
        warnings.warn(
            f"{reason}: standing at the IK pose instead", StandPoseWarning, stacklevel=stacklevel
        )
        seed = q_key
    q, frac, errors = None, IK_HEIGHT_FRACTION, []
    for frac in _IK_FRACTIONS:
        try:
            q = kin.stand_pose_ik(frac, seed_pose=seed)
            break
        except ValueError as exc:
            errors.append(str(exc))
    if q is None:
        raise ValueError(
            f"the legs cannot stand at any pose within the joint limits (feet under the hips "
            f"at {min(_IK_FRACTIONS)} to {max(_IK_FRACTIONS)} of the leg's reach): {errors[0]}"
        )
    for c in checks:
        msg = c(q)
        if msg:
            raise ValueError(f"the robot cannot stand: at the solved stand pose, {msg}")
    note = f" at {frac:.2f} of the leg's reach" if frac != IK_HEIGHT_FRACTION else ""
    return StandPose(q, "ik", reason + note)

"""The simulated world: a robot on a terrain, stepped at the physics rate, with sensors and truth.

>>> world = World(terrain="rough")
>>> world.reset(seed=0)
>>> for _ in range(1000):
...     world.step(torques)            # (12,) N m, legs FL, FR, RL, RR × (hip, thigh, knee)
>>> x = world.true_state()             # (12,) [θ, r, ω, v], DESIGN §3
>>> s = world.read_sensors()           # IMU + encoders, noisy, seeded

Seeding: :meth:`World.reset` takes a seed or a :class:`numpy.random.Generator` (the env passes
its ``np_random``); terrain randomisation and every sensor's noise are drawn from it, so the same
seed gives bit-identical streams. Nothing reads the global numpy random state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numba as nb
import numpy as np

from optistate_env.conventions import SensorReading
from optistate_env.numerics import all_finite
from optistate_env.robots.robot import Robot, load_robot
from optistate_env.rotations import (
    euler_from_matrix,
    matrix_euler_kernel,
    matrix_from_quat_wxyz,
    quat_matrix_kernel,
    wrap_angle_kernel,
)
from optistate_env.sim.depth import DepthCamera, DepthConfig
from optistate_env.sim.sensors import IMU, EncoderConfig, Encoders, IMUConfig
from optistate_env.sim.terrain import TERRAIN_GEOM, Terrain, TerrainConfig, terrain_config

__all__ = ["POSE_LIMIT", "World", "WorldConfig", "check_pose"]


FRICTION_CONES = {
    "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC,
    "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
}


@dataclass(frozen=True)
class WorldConfig:
    """Physics and sensor settings of a world."""

    physics_dt: float = 0.001  # s (1 kHz)
    imu: IMUConfig = field(default_factory=IMUConfig)
    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    randomize_terrain: bool = True  # draw terrain parameters from the seed at each reset
    fall_height_fraction: float = 0.45  # fallen when base height < this × standing height
    fall_tilt: float = 1.0  # rad, fallen when |roll| or |pitch| exceeds it
    # MuJoCo's friction cone. "elliptic": Coulomb friction, the same μ in every horizontal
    # direction. "pyramidal" (MuJoCo's default, and this world's before the endurance issue) is
    # the convex hull of n ± μ t₁, n ± μ t₂: a diamond in the tangent plane, so a foot pushed
    # along the diagonal of its contact frame slides at μ/√2 (a box on μ = 0.2 ground slid at a
    # force ratio 0.15 at 45°, held to 0.19 along an axis), and the MPC's square pyramid
    # (|f_x|, |f_y| ≤ 0.15 f_z, corners at 0.21) asked slippery ground for more than it had:
    # the 50 kg test robot fell about once a minute there, the truth fed (issue 19,
    # docs/study.md). The world's choice overrides the robot file's.
    friction_cone: str = "elliptic"

    def __post_init__(self) -> None:
        if self.friction_cone not in FRICTION_CONES:
            raise ValueError(
                f"friction_cone: expected one of {list(FRICTION_CONES)}, got {self.friction_cone!r}"
            )
        if not (isinstance(self.physics_dt, float) and 1e-4 <= self.physics_dt <= 0.01):
            raise ValueError(
                f"physics_dt: expected a float in [1e-4, 0.01] s, got {self.physics_dt!r}"
            )
        if not 0.0 < self.fall_height_fraction < 1.0:
            raise ValueError("fall_height_fraction: expected a number in (0, 1)")
        if not 0.0 < self.fall_tilt <= math.pi:
            raise ValueError("fall_tilt: expected a number in (0, π]")


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A contiguous ascending index array as a slice (views instead of fancy-index copies)."""
    idx = np.asarray(idx)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


@nb.njit(cache=True)
def _true_state_kernel(qpos, qvel, a, b, prev_yaw, out):  # pragma: no cover - compiled
    """The free joint's pose and twist as the state (12,), into ``out``; returns the yaw,
    unwrapped to be within π of ``prev_yaw``. MuJoCo's free joint: position and quaternion
    (w, x, y, z) at ``qpos[a:a+7]``; world linear and body angular velocity at ``qvel[b:b+6]``."""
    R = np.empty((3, 3))
    quat_matrix_kernel(qpos[a + 3 : a + 7], R)
    matrix_euler_kernel(R, out[0:3])
    d = out[2] - prev_yaw
    out[2] = prev_yaw + wrap_angle_kernel(d)
    for k in range(3):
        out[3 + k] = qpos[a + k]
        out[6 + k] = R[k, 0] * qvel[b + 3] + R[k, 1] * qvel[b + 4] + R[k, 2] * qvel[b + 5]
        out[9 + k] = qvel[b + k]
    return out[2]


@nb.njit(cache=True)
def _motor_torque(qd, dqd, kp, kd, ff, q, dq, lim, out):  # pragma: no cover - compiled
    """``out = clip(kp (q_des − q) + kd (q̇_des − q̇) + τ_ff, ±lim)``, all (12,)."""
    for j in range(12):
        t = kp[j] * (qd[j] - q[j]) + kd[j] * (dqd[j] - dq[j]) + ff[j]
        out[j] = min(max(t, -lim[j]), lim[j])


POSE_LIMIT = 1000.0  # |x|, |y| of a start pose, m


def check_pose(pose: Any) -> tuple[float, float, float]:
    """A start pose ``(x, y, yaw)`` as floats: finite, |x| and |y| ≤ :data:`POSE_LIMIT` m.

    Raises:
        ValueError: anything else, saying what was expected.
    """
    try:
        vals = tuple(float(v) for v in pose)
    except (TypeError, ValueError):
        vals = ()
    if (
        isinstance(pose, (str, bytes))
        or len(vals) != 3
        or not all(math.isfinite(v) for v in vals)
        or max(abs(vals[0]), abs(vals[1])) > POSE_LIMIT
    ):
        raise ValueError(
            f"start pose: expected (x, y, yaw): finite numbers, |x|, |y| <= {POSE_LIMIT:g} m, "
            f"yaw in rad, got {pose!r}"
        )
    return vals  # type: ignore[return-value]


class World:
    """A quadruped on a terrain in MuJoCo.

    Args:
        robot: ``None`` (built-in), a path to an MJCF quadruped, or a loaded :class:`Robot`.
        terrain: a terrain name (``flat``, ``slippery``, ``incline``, ``rough``) or a
            :class:`TerrainConfig`.
        config: physics and sensor settings.
        seed: seed of the first :meth:`reset` (a world is usable right after construction).
    """

    def __init__(
        self,
        robot: Robot | str | None = None,
        terrain: str | TerrainConfig = "flat",
        config: WorldConfig | None = None,
        seed: int | None = None,
    ) -> None:
        self.robot = robot if isinstance(robot, Robot) else load_robot(robot)
        self.terrain_config = (
            terrain if isinstance(terrain, TerrainConfig) else terrain_config(terrain)
        )
        self.config = config or WorldConfig()
        self.kinematics = self.robot.kinematics
        self.model: mujoco.MjModel | None = None
        self._camera: DepthCamera | None = None
        self.reuse_forward = True  # see step_motors; a test compares it with plain mj_step
        self.payload = 0.0  # extra trunk mass, fraction of the robot's mass (set_payload)
        self.reset(seed=seed)

    # -- building -----------------------------------------------------------------------------
    def _build(self, terrain_cfg: TerrainConfig, rng: np.random.Generator) -> None:
        self._check_surrounds(terrain_cfg)
        terrain = Terrain(terrain_cfg, rng)
        spec = self.robot.spec.copy()
        spec.option.timestep = self.config.physics_dt
        spec.option.cone = FRICTION_CONES[self.config.friction_cone]
        terrain.add_to(spec)
        spec.worldbody.add_light(pos=[0.0, 0.0, 5.0], dir=[0.0, 0.0, -1.0])
        try:
            model = spec.compile()
        except Exception as exc:
            raise ValueError(f"could not compile the world ({terrain_cfg.kind}): {exc}") from exc
        terrain.bind(model)
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        self.terrain = terrain
        self.model = model
        self.data = mujoco.MjData(model)
        self.index = self.robot.index(model)
        self._terrain_key = terrain_cfg
        self._motor_slices = tuple(
            _as_slice(a)
            for a in (self.index.joint_qpos, self.index.joint_dof, self.index.actuators)
        )
        self._torque_limit = np.ascontiguousarray(self.robot.torque_limit, dtype=float)
        # the disturbance hooks' nominal values (set_payload, set_ground_friction)
        base = self.index.base_body
        self._trunk_nominal = (float(model.body_mass[base]), model.body_inertia[base].copy())
        self._robot_mass = float(np.sum(model.body_mass[self.index.robot_bodies]))
        self._ground_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TERRAIN_GEOM)
        self._ground_friction = float(model.geom_friction[self._ground_geom, 0])
        if self.payload:
            self._apply_payload()

    def _check_surrounds(self, cfg: TerrainConfig) -> None:
        """A height-field window must reach 1 m past the robot's feet on every side even when it
        is about to move (the robot ``size / 2`` from its centre)."""
        if cfg.kind not in ("rough", "incline"):
            return
        hips, reach, _ = self.kinematics.leg_geometry()
        need = 1.0 + float(np.max(np.linalg.norm(hips[:, :2], axis=1)) + np.max(reach))
        if 0.5 * cfg.size < need:
            raise ValueError(
                f"terrain size {cfg.size} m cannot surround this robot: the height-field window "
                f"moves when the robot is size / 2 from its centre, and must then still reach "
                f"1 m past its farthest foot ({need:.2f} m from the base); expected size >= "
                f"{2 * need:.2f} m"
            )

    def reset(
        self,
        seed: int | None = None,
        rng: np.random.Generator | None = None,
        pose: tuple[float, float, float] | None = None,
    ) -> None:
        """Start an episode: terrain (re)drawn from the generator, robot standing in its stand
        pose, sensor biases redrawn. Give either ``seed`` or ``rng`` (the env's ``np_random``).

        ``pose``: ``(x, y, yaw)`` of the trunk (m, m, rad; world frame, level trunk), or None for
        the origin facing +x. The trunk is placed ``stand_height`` (+ 2 mm) above the highest
        ground point under the feet, the heights from the terrain's world function at the
        rotated feet, so it starts standing on every terrain (on a slope or bumps the lower feet
        touch down within the first ticks). The true yaw starts at ``yaw`` as given (yaw is
        unwrapped from there on).
        """
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        cfg = (
            self.terrain_config.sample(self.rng)
            if self.config.randomize_terrain
            else (self.terrain_config)
        )
        # Rough ground is drawn from the generator every episode; other terrains rebuild only when
        # their parameters change.
        if self.model is None or cfg != self._terrain_key or cfg.kind == "rough":
            self._build(cfg, self.rng)
        m, d = self.model, self.data
        assert m is not None
        mujoco.mj_resetData(m, d)  # clears any trunk force (xfrc_applied)
        self.set_ground_friction(None)
        idx = self.index
        feet_b = self.kinematics.foot_positions(self.robot.stand_pose)[:, :2]
        if pose is None:  # the origin, facing +x (kept apart: bit-identical to before poses)
            x0, y0, yaw = 0.0, 0.0, 0.0
            ground = max(self.terrain.height(x, y) for x, y in feet_b)
            quat = [1.0, 0.0, 0.0, 0.0]
        else:
            x0, y0, yaw = check_pose(pose)
            c, s = math.cos(yaw), math.sin(yaw)
            ground = max(
                self.terrain.height(x0 + c * fx - s * fy, y0 + s * fx + c * fy) for fx, fy in feet_b
            )
            quat = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]
        d.qpos[idx.free_qpos : idx.free_qpos + 3] = [
            x0,
            y0,
            ground + self.robot.stand_height + 0.002,
        ]
        d.qpos[idx.free_qpos + 3 : idx.free_qpos + 7] = quat
        d.qpos[idx.joint_qpos] = self.robot.stand_pose
        if self.terrain.recentre(m, x0, y0) and self._camera is not None:
            self._camera.upload_terrain()
        mujoco.mj_forward(m, d)
        self.imu = IMU(self.config.imu, self.rng)
        self.encoders = Encoders(self.config.encoders, self.rng)
        self._yaw = yaw
        self._forward_time = d.time

    # -- stepping -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulation time since reset, s."""
        return float(self.data.time)

    @property
    def dt(self) -> float:
        return self.config.physics_dt

    def step(self, torque: np.ndarray, n: int = 1) -> None:
        """Apply joint torques (12,) N m (clipped to the robot's limits) for ``n`` physics steps.

        Raises:
            ValueError: wrong shape or non-finite torque.
        """
        tau = np.asarray(torque, dtype=float)
        if tau.shape != (12,):
            raise ValueError(f"expected torques of shape (12,), got {tau.shape}")
        if not np.isfinite(tau).all():
            raise ValueError(f"expected finite torques, got {tau}")
        lim = self.robot.torque_limit
        self.data.ctrl[self.index.actuators] = np.clip(tau, -lim, lim)
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
        self._follow()

    def step_motors(
        self,
        q_des: np.ndarray,
        dq_des: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
        tau_ff: np.ndarray,
        n: int = 1,
    ) -> None:
        """Run the motor drivers for ``n`` physics steps: each step
        ``τ = kp (q_des − q) + kd (q̇_des − q̇) + τ_ff`` on the true joint state (the motor's own
        encoder), clipped to the torque limits. All arguments (12,).

        Raises:
            ValueError: wrong shape or non-finite values.
        """
        args = [np.ascontiguousarray(a, dtype=float) for a in (q_des, dq_des, kp, kd, tau_ff)]
        if any(a.shape != (12,) for a in args) or not all(all_finite(a) for a in args):
            raise ValueError("expected finite motor commands of shape (12,) each")
        m, d, lim = self.model, self.data, self._torque_limit
        qa, va, act = self._motor_slices
        # contiguous actuators: the torque is written straight into MjData's ctrl (a view)
        direct = isinstance(act, slice)
        tau = d.ctrl[act] if direct else np.empty(12)
        for k in range(n):
            # joint state views of MjData (copies if a robot's indices are not contiguous)
            _motor_torque(*args, d.qpos[qa], d.qvel[va], lim, tau)
            if not direct:
                d.ctrl[act] = tau
            if k == 0 and self._forward_time == d.time and self.reuse_forward:
                # read_sensors ran mj_forward at this instant: its position and velocity
                # stages are what mj_step would compute first, so only the rest is run
                mujoco.mj_step2(m, d)
            else:
                mujoco.mj_step(m, d)
        self._follow()

    def _follow(self) -> None:
        """Keep the terrain's height-field window under the robot (see :class:`Terrain`)."""
        a = self.index.free_qpos
        x, y = float(self.data.qpos[a]), float(self.data.qpos[a + 1])
        if self.terrain.needs_recentre(x, y):
            self.terrain.recentre(self.model, x, y)
            if self._camera is not None:
                self._camera.upload_terrain()

    def _sync(self) -> None:
        """Make derived quantities (sensors, kinematics) match the current qpos/qvel."""
        if self._forward_time != self.data.time:
            mujoco.mj_forward(self.model, self.data)
            self._forward_time = self.data.time

    # -- truth --------------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """True joint angles and rates (12,) each (rad, rad/s)."""
        return self.data.qpos[self.index.joint_qpos].copy(), self.data.qvel[
            self.index.joint_dof
        ].copy()

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True base position (3,) world frame, m, and ``w_R_b`` (3, 3)."""
        a = self.index.free_qpos
        return self.data.qpos[a : a + 3].copy(), matrix_from_quat_wxyz(
            self.data.qpos[a + 3 : a + 7]
        )

    def true_state(self) -> np.ndarray:
        """(12,) ground truth ``[θx, θy, θz, rx, ry, rz, ωx, ωy, ωz, vx, vy, vz]`` (DESIGN §3):
        ZYX Euler angles with unwrapped yaw; base origin position, angular and linear velocity,
        all in the world frame."""
        out = np.empty(12)
        a, b = self.index.free_qpos, self.index.free_dof
        self._yaw = _true_state_kernel(self.data.qpos, self.data.qvel, a, b, self._yaw, out)
        return out

    def fallen(self, state: np.ndarray | None = None) -> bool:
        """True when the trunk is too low above the ground or tilted past ``fall_tilt``.
        ``state``: this instant's :meth:`true_state`, if already at hand (saves recomputing)."""
        if state is None:
            r, R = self.base_pose()
            roll, pitch, _ = euler_from_matrix(R)
        else:
            roll, pitch, r = state[0], state[1], state[3:6]
        height = r[2] - self.terrain.height(r[0], r[1])
        c = self.config
        return bool(
            height < c.fall_height_fraction * self.robot.stand_height
            or abs(roll) > c.fall_tilt
            or abs(pitch) > c.fall_tilt
        )

    def left_terrain(self, state: np.ndarray | None = None) -> bool:
        """True when the trunk is beyond the ground MuJoCo simulates (a height-field window that
        failed to follow: never in normal use, a world's failure and not a fall)."""
        if state is None:
            r, _ = self.base_pose()
        else:
            r = state[3:6]
        return not self.terrain.contains(float(r[0]), float(r[1]))

    # -- disturbance hooks (sim/disturbances.py) ----------------------------------------------
    @property
    def total_mass(self) -> float:
        """The simulated robot's mass, kg (payload included)."""
        return float(np.sum(self.model.body_mass[self.index.robot_bodies]))

    def set_trunk_force(self, force_w: np.ndarray) -> None:
        """Apply a force (3,), N, world frame, at the trunk's centre of mass until cleared
        (MuJoCo's ``xfrc_applied``; a reset clears it)."""
        f = np.asarray(force_w, dtype=float)
        if f.shape != (3,) or not all_finite(f):
            raise ValueError(f"set_trunk_force: expected a finite (3,) force, got {force_w!r}")
        self.data.xfrc_applied[self.index.base_body] = [*f, 0.0, 0.0, 0.0]

    def clear_trunk_force(self) -> None:
        self.data.xfrc_applied[self.index.base_body] = 0.0

    def set_ground_friction(self, mu: float | None) -> None:
        """The terrain's sliding friction μ (it outranks the robot's geoms in contacts); None
        restores the terrain's own (every reset does)."""
        if mu is not None and not (math.isfinite(mu) and 0.0 < mu <= 3.0):
            raise ValueError(f"set_ground_friction: expected None or μ in (0, 3], got {mu!r}")
        self.model.geom_friction[self._ground_geom, 0] = self._ground_friction if mu is None else mu

    def set_payload(self, fraction: float) -> None:
        """Add ``fraction`` × the robot's mass to the trunk body of the simulated model (its
        inertia scaled by the same ratio; MuJoCo's derived constants recomputed), from the
        nominal trunk: setting it again replaces it, and it stays through resets and rebuilds.
        The robot model (pinocchio, what the MPC and the filters use) is not changed."""
        if not (math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"set_payload: expected a fraction in [0, 1], got {fraction!r}")
        self.payload = float(fraction)
        self._apply_payload()

    def _apply_payload(self) -> None:
        m, base = self.model, self.index.base_body
        mass0, inertia0 = self._trunk_nominal
        mass = mass0 + self.payload * self._robot_mass
        m.body_mass[base] = mass
        m.body_inertia[base] = inertia0 * (mass / mass0)
        # subtree masses, inverse weights, ...: on a scratch MjData (mj_setConst writes its qpos);
        # it also recomputes what the terrain's bind overrides (bounding volumes), so bind again
        mujoco.mj_setConst(m, mujoco.MjData(m))
        self.terrain.bind(m)

    # -- sensors ------------------------------------------------------------------------------
    def read_sensors(self) -> SensorReading:
        """IMU and encoder readings now (noise from the world's generator)."""
        self._sync()
        d, idx, t = self.data, self.index, self.time
        imu = self.imu.read(
            t,
            d.sensordata[idx.quat_adr : idx.quat_adr + 4],
            d.sensordata[idx.gyro_adr : idx.gyro_adr + 3],
            d.sensordata[idx.accel_adr : idx.accel_adr + 3],
        )
        q, dq = self.joint_state()
        qm, dqm = self.encoders.read(t, q, dq)
        return SensorReading(t, imu, qm, dqm)

    @property
    def camera(self) -> DepthCamera:
        """The robot's depth camera (created on first use)."""
        if self._camera is None:
            self._camera = DepthCamera(self.model, self.data, self.index.camera, self.config.depth)
        return self._camera

    def render_depth(self, noisy: bool = True, backend: str | None = None) -> np.ndarray:
        """Depth image (H, W) float32 m, 0 = missing; noise from the world's generator."""
        self._sync()
        if noisy:
            return self.camera.render(self.rng, backend)
        return self.camera.render_clean(backend)

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

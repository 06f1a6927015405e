"""Walking trials: the world, a velocity command and the locomotion controller fed by a state
source, with falls and velocity-tracking error measured.

A *state source* is any callable ``source(world) -> (12,) state`` called once per control tick;
:func:`truth_source` returns the ground truth. Estimators plug in here in later milestones.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from optistate_env.control.locomotion import ControllerConfig, LocomotionController
from optistate_env.robots.robot import Robot
from optistate_env.sim.commands import CommandConfig, CommandGenerator
from optistate_env.sim.terrain import TerrainConfig
from optistate_env.sim.world import World

__all__ = ["StateSource", "WalkResult", "run_walk", "truth_source"]

StateSource = Callable[[World], np.ndarray]


def truth_source(world: World) -> np.ndarray:
    """The ground-truth state (12,) of the world."""
    return world.true_state()


@dataclass(frozen=True)
class WalkResult:
    """What one trial measured. Velocity errors compare the true body-frame velocity
    ``(vx, vy)`` and yaw rate with the (ramped) command, after the first command starts."""

    terrain: str
    seconds: float  # simulated time reached
    fell: bool
    vel_rmse: tuple[float, float, float]  # (vx m/s, vy m/s, yaw rate rad/s)
    max_tilt: float  # rad, max |roll|, |pitch|
    distance: float  # m travelled in the plane
    mpc_fallbacks: int
    input_fallbacks: int
    mpc_solves: int
    wall_seconds: float

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def run_walk(
    robot: Robot,
    terrain: str | TerrainConfig = "flat",
    seconds: float = 30.0,
    command: CommandConfig | None = None,
    seed: int = 0,
    source: StateSource = truth_source,
    controller: ControllerConfig | None = None,
    world: World | None = None,
) -> WalkResult:
    """Trot for ``seconds`` under the command; stop early if the robot falls."""
    world = world or World(robot=robot, terrain=terrain, seed=seed)
    ctl = LocomotionController(world.robot, controller)
    commands = CommandGenerator(command or CommandConfig(), np.random.default_rng(seed + 10_000))
    dt = ctl.config.control_dt
    n_sub = max(1, round(dt / world.dt))
    errs, tilt, fell = [], 0.0, False
    start = world.true_state()[3:5].copy()
    solves = 0
    t0 = time.perf_counter()
    for _ in range(round(seconds / dt)):
        t = world.time
        x = source(world)
        reading = world.read_sensors()  # the controller sees encoders, not joint truth
        q, dq = reading.q, reading.dq
        cmd = commands(t)
        before = ctl.last_solve
        mc = ctl.act(t, x, q, dq, cmd, strict=False)
        solves += ctl.last_solve is not before
        world.step_motors(mc.q_des, mc.dq_des, mc.kp, mc.kd, mc.tau_ff, n=n_sub)
        truth = world.true_state()
        if world.fallen():
            fell = True
            break
        tilt = max(tilt, float(np.max(np.abs(truth[:2]))))
        if t >= commands.config.start_delay:
            c, s = np.cos(truth[2]), np.sin(truth[2])
            v_b = np.array([c * truth[9] + s * truth[10], -s * truth[9] + c * truth[10], truth[8]])
            errs.append(v_b - ctl.commanded_velocity)
    e = np.asarray(errs) if errs else np.zeros((1, 3))
    rmse = np.sqrt(np.mean(e**2, axis=0))
    end = world.true_state()[3:5]
    return WalkResult(
        terrain=world.terrain.config.kind,
        seconds=world.time,
        fell=fell,
        vel_rmse=(float(rmse[0]), float(rmse[1]), float(rmse[2])),
        max_tilt=tilt,
        distance=float(np.linalg.norm(end - start)),
        mpc_fallbacks=ctl.mpc_fallbacks,
        input_fallbacks=ctl.input_fallbacks,
        mpc_solves=solves,
        wall_seconds=time.perf_counter() - t0,
    )

"""Walking trials: the world, a velocity command and the locomotion controller fed by a state
source, with falls and velocity-tracking error measured.

A *state source* is any callable ``source(world) -> (12,) state`` called once per control tick;
:func:`truth_source` returns the ground truth. An *estimator*
(:class:`~optistate_env.estimation.base.Estimator`) instead sees only the sensor readings, the
MPC's last forces and the gait's reference contact, and its estimate feeds the controller.
With ``record=True`` every tick is logged (:class:`~optistate_env.estimation.runlog.RunLog`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from optistate_env.control.locomotion import ControllerConfig, LocomotionController
from optistate_env.estimation.runlog import RunLog, RunLogBuilder
from optistate_env.metrics import rmse, state_error, velocity_tracking_error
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
    # ticks whose state estimate was non-finite and the controller kept its last valid state:
    # failures of the estimator, never a rescue (evaluate counts them as such)
    substituted_ticks: int
    wall_seconds: float
    estimator: str = "truth"
    est_rmse: tuple[float, ...] | None = None  # (12,) estimate vs truth, angles wrapped
    rejected: int = 0  # measurements the estimator rejected
    log: RunLog | None = None

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "log"}


def run_walk(
    robot: Robot,
    terrain: str | TerrainConfig = "flat",
    seconds: float = 30.0,
    command: CommandConfig | None = None,
    seed: int = 0,
    source: StateSource = truth_source,
    controller: ControllerConfig | None = None,
    world: World | None = None,
    estimator=None,
    record: bool = False,
) -> WalkResult:
    """Trot for ``seconds`` under the command; stop early if the robot falls.

    ``estimator``: an :class:`~optistate_env.estimation.base.Estimator` whose estimate feeds the
    controller instead of ``source`` (it starts at the true initial state, the motion-capture
    alignment). ``record``: keep a per-tick :class:`RunLog` in the result.
    """
    world = world or World(robot=robot, terrain=terrain, seed=seed)
    ctl = LocomotionController(world.robot, controller)
    commands = CommandGenerator(command or CommandConfig(), np.random.default_rng(seed + 10_000))
    dt = ctl.config.control_dt
    n_sub = max(1, round(dt / world.dt))
    errs, tilt, fell = [], 0.0, False
    start = world.true_state()[3:5].copy()
    solves = 0
    builder = RunLogBuilder(
        {"robot": world.robot.name, "terrain": world.terrain.config.kind, "seed": seed, "dt": dt}
    )
    if estimator is not None:
        estimator.reset(world.true_state())
    est_err = []
    t0 = time.perf_counter()
    for _ in range(round(seconds / dt)):
        t = world.time
        reading = world.read_sensors()  # the controller sees encoders, not joint truth
        q, dq = reading.q, reading.dq
        cmd = commands(t)
        contact = ctl.gait.contact(t)
        if estimator is not None or record:
            x_true = world.true_state()
        if estimator is not None:
            x = estimator.step(reading, ctl.last_forces, contact)
            est_err.append(state_error(x, x_true))
        else:
            x = source(world)
        if record:
            builder.add(reading, ctl.last_forces, contact, x_true, cmd)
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
            errs.append(velocity_tracking_error(truth, ctl.commanded_velocity))
    vel = rmse(np.asarray(errs) if errs else np.zeros((1, 3)))
    end = world.true_state()[3:5]
    return WalkResult(
        terrain=world.terrain.config.kind,
        seconds=world.time,
        fell=fell,
        vel_rmse=(float(vel[0]), float(vel[1]), float(vel[2])),
        max_tilt=tilt,
        distance=float(np.linalg.norm(end - start)),
        mpc_fallbacks=ctl.mpc_fallbacks,
        input_fallbacks=ctl.input_fallbacks,
        mpc_solves=solves,
        substituted_ticks=ctl.state_fallbacks,
        wall_seconds=time.perf_counter() - t0,
        estimator="truth" if estimator is None else estimator.name,
        est_rmse=(tuple(float(v) for v in rmse(est_err)) if est_err else None),
        rejected=0 if estimator is None else estimator.rejected_total,
        log=builder.build() if record else None,
    )

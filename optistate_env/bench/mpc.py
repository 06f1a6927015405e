"""MPC timings for ``optistate bench only=mpc``: the convex MPC exactly as the locomotion
controller builds it (:class:`~optistate_env.control.locomotion.ControllerConfig`'s ``mpc``: its
horizon, step, weights and solver settings), with the robot model's mass and inertia at the
standing pose and its standing feet, on the trot plan of :mod:`optistate_env.control.gait`;
and the same QPs solved the reference research code's way
(:func:`~optistate_env.control.mpc.solve_reference_opti`)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from optistate_env.control.gait import GaitScheduler
from optistate_env.control.locomotion import ControllerConfig
from optistate_env.control.mpc import ConvexMPC, MPCConfig, solve_reference_opti
from optistate_env.robots import Robot, load_robot

__all__ = ["bench_mpc"]


class _TrotScenario:
    """Trot inputs at ``v_fwd`` m/s around the robot's standing height, the state and feet
    randomly perturbed: what the controller hands the MPC at each re-plan."""

    def __init__(self, robot: Robot, cfg: MPCConfig, v_fwd: float = 0.4) -> None:
        kin = robot.kinematics
        _, com_b, _ = kin.centroidal(robot.stand_pose)
        p_stand_b = kin.foot_positions(robot.stand_pose)
        self.feet_rel = p_stand_b - com_b  # (4, 3) feet from the CoM, level trunk, yaw 0
        self.height = float(-np.mean(self.feet_rel[:, 2]))  # CoM above the foot centres
        self.cfg, self.v_fwd = cfg, v_fwd
        self.gait = GaitScheduler("trot")

    def inputs(
        self, rng: np.random.Generator, t: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x0, x_ref, feet, contact) of re-plan ``t`` (at ``t · dt`` s into the trot)."""
        h, dt, v = self.cfg.horizon, self.cfg.dt, self.v_fwd
        x_nom = np.array([0, 0, 0, 0, 0, self.height, 0, 0, 0, v, 0, 0], dtype=float)
        x0 = x_nom + rng.normal(0.0, 1.0, 12) * np.repeat([0.02, 0.005, 0.1, 0.05], 3)
        x_ref = np.tile(x_nom, (h, 1))
        x_ref[:, 3] = x0[3] + v * dt * np.arange(1, h + 1)
        feet = np.repeat((self.feet_rel + rng.normal(0.0, 0.01, (4, 3)))[None], h, axis=0)
        feet[:, :, 0] -= v * dt * np.arange(h)[:, None]
        return x0, x_ref, feet, self.gait.plan(t * dt, h, dt)


def bench_mpc(n_iters: int = 200, seed: int = 0, n_reference: int = 30) -> dict[str, Any]:
    """Time the loop's MPC on a trot scenario; returns a JSON-ready dict (times in ms).

    ``mpc_iter_ms_*``: one :meth:`ConvexMPC.solve_safe` (QP data + OSQP update + solve), the
    call the controller makes at each re-plan, after the first (setup) call.
    ``reference_opti_ms_median``: :func:`solve_reference_opti` on the first ``n_reference``
    inputs, whose forces are also compared with the OSQP ones.
    """
    robot = load_robot()
    cfg = ControllerConfig().mpc
    mass, _, inertia_b = robot.kinematics.centroidal(robot.stand_pose)
    scenario = _TrotScenario(robot, cfg)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    mpc = ConvexMPC(mass, inertia_b, cfg)
    t1 = time.perf_counter()
    mpc.solve_safe(*scenario.inputs(rng, 0))
    t2 = time.perf_counter()
    times, iters, saved = [], [], []
    for t in range(1, n_iters + 1):
        inputs = scenario.inputs(rng, t)
        ts = time.perf_counter()
        sol = mpc.solve_safe(*inputs)
        times.append(time.perf_counter() - ts)
        iters.append(sol.iterations)
        if len(saved) < n_reference:
            saved.append((inputs, sol.forces))
    ref_times, max_err = [], 0.0
    for inputs, forces in saved:
        ts = time.perf_counter()
        ref = solve_reference_opti(mpc, *inputs)
        ref_times.append(time.perf_counter() - ts)
        max_err = max(max_err, float(np.max(np.abs(ref - forces))))
    ms = np.asarray(times) * 1e3
    med, ref_med = float(np.median(ms)), float(np.median(ref_times) * 1e3)
    return {
        "robot": robot.name,
        "mass_kg": float(mass),
        "n_iters": n_iters,
        "horizon": cfg.horizon,
        "dt": cfg.dt,
        "polish": cfg.polish,
        "construct_s": t1 - t0,
        "first_solve_s": t2 - t1,
        "mpc_iter_ms_median": med,
        "mpc_iter_ms_p99": float(np.percentile(ms, 99)),
        "mpc_iter_ms_max": float(ms.max()),
        "osqp_iterations_median": float(np.median(iters)),
        "fallback_count": mpc.fallback_count,
        "n_reference": len(ref_times),
        "reference_opti_ms_median": ref_med,
        "speedup_vs_reference": ref_med / med,
        "max_abs_force_diff_vs_reference_N": max_err,
    }

"""KF timings for ``optistate bench only=kf``: one filter's predict+update, the whole per-tick step
(leg odometry included), the invariant EKF's and the linear KF's whole step (kinematics
included), and batched filter-steps per second (the structure-of-arrays
:class:`~optistate_env.estimation.kf_batch.BatchKF`, and for comparison
:func:`kf_core.step_batch`, which loops the single-filter kernels over the filters)."""

from __future__ import annotations

import time
from typing import Any

import numba
import numpy as np

from optistate_env.estimation import kf_core
from optistate_env.estimation.inekf import InEKF
from optistate_env.estimation.kf_batch import BatchKF
from optistate_env.estimation.linear_kf import LinearKF
from optistate_env.estimation.optistate_kf import OptiStateKF
from optistate_env.robots import Robot, load_robot
from optistate_env.rotations import matrix_from_euler
from optistate_env.study.trial import run_trial

__all__ = ["bench_kf"]


def _inputs(robot: Robot, rng: np.random.Generator, B: int | None = None):
    """A filter's inputs on ``robot`` standing (B filters, or one when ``B`` is None): state,
    covariance, orientation, inverse inertia, the feet's lever arms from the CoM, a trot pair's
    forces (half the weight each on FL and RR), measurement and mask."""
    shape = () if B is None else (B,)
    n = 1 if B is None else B
    mass, com_b, inertia_b = robot.kinematics.centroidal(robot.stand_pose)
    feet_rel = robot.kinematics.foot_positions(robot.stand_pose) - com_b
    x = np.zeros((n, 12))
    x[:, 5] = -np.mean(feet_rel[:, 2])
    P = np.tile(np.eye(12) * 1e-3, (n, 1, 1))
    R_wb = np.array([matrix_from_euler(rng.normal(size=3) * 0.1) for _ in range(n)])
    Iinv = np.tile(np.linalg.inv(inertia_b), (n, 1, 1))
    lever = np.tile(feet_rel, (n, 1, 1))
    half_weight = 0.5 * mass * 9.81
    f = np.tile(np.array([0, 0, half_weight, 0, 0, 0, 0, 0, 0, 0, 0, half_weight]), (n, 1))
    z = x[:, kf_core.MEAS_TO_STATE] + rng.normal(size=(n, 10)) * 1e-3
    mask = np.ones((n, 10), dtype=bool)
    if B is None:
        return x[0], P[0], R_wb[0], Iinv[0], lever[0], f[0], z[0], mask[0]
    assert shape == (B,)
    return x, P, R_wb, Iinv, lever, f, z, mask


def _steps_per_s(step, n_filters: int, n_steps: int) -> float:
    """Median filter-steps per second of ``step()`` (called once first, untimed)."""
    step()
    rates = []
    for _ in range(n_steps):
        t0 = time.perf_counter()
        step()
        rates.append(n_filters / (time.perf_counter() - t0))
    return float(np.median(rates))


def _step_us(kf: Any, run: Any) -> float:
    """Median µs of the estimator ``kf``'s ``step`` (kinematics included) over the recording
    ``run``, after one untimed pass (compilation, caches)."""
    times = []
    for rep in range(2):
        kf.reset(run["true_state"][0])
        for k in range(len(run)):
            inputs = run.inputs(k)
            t0 = time.perf_counter()
            kf.step(*inputs)
            if rep:
                times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def bench_kf(
    n_single: int = 20000,
    batch: int = 8192,
    batch_steps: int = 20,
    batch_sizes: tuple[int, ...] = (4096, 8192, 16384, 32768, 65536),
) -> dict[str, Any]:
    """Median wall time of one predict+update (µs), of a full OptiStateKF.step, InEKF.step and
    LinearKF.step on a logged trot, and filter-steps per second (median over ``batch_steps``
    steps, numba threads) of a :class:`BatchKF` for each of ``batch_sizes`` filters (the best
    is reported as the headline) and of ``kf_core.step_batch`` on ``batch`` filters."""
    robot = load_robot()
    mass = float(robot.kinematics.centroidal(robot.stand_pose)[0])
    dt = 0.005  # the filter's tick (200 Hz)
    rng = np.random.default_rng(0)
    Q, R = np.eye(12) * 1e-5, np.eye(10) * 1e-4
    x, P, R_wb, Iinv, lever, f, z, mask = _inputs(robot, rng)
    kf_core.predict(x, P, R_wb, Iinv, lever, f, mass, dt, Q)  # compile / load the cache
    kf_core.update(x, P, z, mask, R)
    blocks = []
    per_block = 1000
    for _ in range(n_single // per_block):
        t0 = time.perf_counter()
        for _ in range(per_block):
            kf_core.predict(x, P, R_wb, Iinv, lever, f, mass, dt, Q)
            kf_core.update(x, P, z, mask, R)
        blocks.append((time.perf_counter() - t0) / per_block)
    single_us = float(np.median(blocks) * 1e6)

    run = run_trial("optistate_kf", "flat", 0, 2.0, command="random", feedback="truth",
                    robot=robot, record=True)["recording"]  # fmt: skip
    kf = OptiStateKF(robot)
    kf.reset(run["true_state"][0])
    times = []
    for k in range(len(run)):
        inputs = run.inputs(k)
        t0 = time.perf_counter()
        kf.step(*inputs)
        times.append(time.perf_counter() - t0)
    step_us = float(np.median(times[10:]) * 1e6)
    inekf_us = _step_us(InEKF(robot), run)
    linear_kf_us = _step_us(LinearKF(robot), run)

    xb, Pb, Rb, Ib, lb, fb, zb, mb = _inputs(robot, rng, max(batch, *batch_sizes))
    soa_rates = {}
    for n in batch_sizes:
        bkf = BatchKF(mass, dt, Q, R, xb[:n], Pb[:n])
        args = (Rb[:n], Ib[:n], lb[:n], fb[:n], zb[:n], mb[:n])
        soa_rates[n] = _steps_per_s(lambda bkf=bkf, args=args: bkf.step(*args), n, batch_steps)
    best = max(soa_rates, key=soa_rates.get)

    xl, Pl = xb[:batch].copy(), Pb[:batch].copy()
    loop_args = (Rb[:batch], Ib[:batch], lb[:batch], fb[:batch], mass, dt, Q)
    loop_rate = _steps_per_s(
        lambda: kf_core.step_batch(xl, Pl, *loop_args, zb[:batch], mb[:batch], R),
        batch,
        batch_steps,
    )
    return {
        "single_predict_update_us_median": single_us,
        "single_target_us": 15.0,
        "filter_step_with_odometry_us_median": step_us,
        "inekf_step_us_median": inekf_us,
        "inekf_step_target_us": 40.0,
        "linear_kf_step_us_median": linear_kf_us,
        "batched_filters": best,
        "batched_filter_steps_per_s_median": soa_rates[best],
        "batched_filter_steps_per_s_by_filters": {str(n): r for n, r in soa_rates.items()},
        "batched_target_steps_per_s": 1e6,
        "batched_loop_filters": batch,
        "batched_loop_filter_steps_per_s_median": loop_rate,
        "numba_threads": numba.get_num_threads(),
    }

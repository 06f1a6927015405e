"""Disturbances and faults on the world: a push delivers its impulse, pushes follow the
generator, payload and friction hooks restore, faults act on readings only, bad settings refused."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from optistate_env.conventions import IMUReading, SensorReading
from optistate_env.sim import World
from optistate_env.sim.disturbances import DisturbanceRun, Disturbances, Faults

DT = 0.005  # the env's tick
N_SUB = 5  # physics steps a tick


def _momentum(world: World) -> np.ndarray:
    """The whole robot's linear momentum (3,), kg m/s, world frame (MuJoCo's subtree velocity
    of the base body: the robot's centre-of-mass velocity)."""
    m, d = world.model, world.data
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    b = world.index.base_body
    return m.body_subtreemass[b] * d.subtree_linvel[b].copy()


def _floating(robot) -> World:
    """A world without gravity, the robot lifted clear of the ground (no contact forces)."""
    w = World(robot=robot, seed=0)
    w.model.opt.gravity[:] = 0.0
    w.data.qpos[w.index.free_qpos + 2] += 0.2
    mujoco.mj_forward(w.model, w.data)
    return w


def _tick(world: World, run: DisturbanceRun) -> bool:
    """One env tick: the run's hooks, then the legs held at the standing pose by PD only."""
    r = world.robot
    pushing = run.before_tick(world.time)
    z = np.zeros(12)
    world.step_motors(r.stand_pose, z, np.full(12, 30.0), np.full(12, 1.0), z, n=N_SUB)
    return pushing


def test_explicit_push_changes_momentum_by_its_impulse(builtin_robot):
    w = _floating(builtin_robot)
    impulse = np.array([3.0, -2.0])
    d = Disturbances(pushes=((0.012, *impulse),), push_duration=0.1)
    run = DisturbanceRun(d, Faults(), w, DT)
    p0 = _momentum(w)
    flags = [_tick(w, run) for _ in range(40)]
    # begins at the first tick at or after 12 ms (15 ms, tick 3), 20 ticks of force
    assert flags == [False] * 3 + [True] * 20 + [False] * 17
    assert run.pushes[0].time == pytest.approx(0.015) and run.pushes[0].ticks == 20
    dp = _momentum(w) - p0
    np.testing.assert_allclose(dp[:2], impulse, rtol=1e-3)
    assert abs(dp[2]) < 1e-3 * np.linalg.norm(impulse)
    assert not w.data.xfrc_applied.any()  # cleared after the push


def test_random_push_is_a_velocity_change_of_push_speed(builtin_robot):
    w = _floating(builtin_robot)
    d = Disturbances(push_every=(0.05, 0.06), push_start=0.0, push_speed=0.3, push_duration=0.05)
    run = DisturbanceRun(d, Faults(), w, DT, np.random.default_rng(7))
    v0 = _momentum(w) / w.total_mass
    while not run.pushes:
        _tick(w, run)
    for _ in range(run.pushes[0].ticks - 1):  # the rest of the first push
        _tick(w, run)
    dv = _momentum(w) / w.total_mass - v0
    assert np.linalg.norm(dv[:2]) == pytest.approx(0.3, rel=1e-3)
    direction = np.asarray(run.pushes[0].impulse_w) / np.linalg.norm(run.pushes[0].impulse_w)
    np.testing.assert_allclose(dv[:2] / np.linalg.norm(dv[:2]), direction, atol=1e-3)
    assert 0.05 - 1e-9 <= run.pushes[0].time <= 0.06 + DT


def _schedule(seed: int, n_ticks: int = 400) -> list[tuple[float, tuple[float, float]]]:
    w = World(seed=0)
    d = Disturbances(push_every=(0.1, 0.3), push_start=0.0, push_duration=0.02)
    run = DisturbanceRun(d, Faults(), w, DT, np.random.default_rng(seed))
    for k in range(n_ticks):
        run.before_tick(k * DT)  # the schedule alone (no physics)
    return [(p.time, p.impulse_w) for p in run.pushes]


def test_pushes_follow_the_generator():
    a, b, c = _schedule(1), _schedule(1), _schedule(2)
    assert a == b and len(a) >= 6
    assert [t for t, _ in a] != [t for t, _ in c]
    gaps = np.diff([t for t, _ in a])
    assert np.all(gaps >= 0.1 - DT) and np.all(gaps <= 0.3 + DT)
    angles = [math.atan2(j[1], j[0]) for _, j in a + c]
    assert np.ptp(angles) > 2.0  # directions spread around the circle


def test_payload_is_in_the_simulated_model_only_and_never_accumulates(builtin_robot):
    w = World(robot=builtin_robot, terrain="rough", seed=0)
    b = w.index.base_body
    m0, i0, total0 = float(w.model.body_mass[b]), w.model.body_inertia[b].copy(), w.total_mass
    w.set_payload(0.2)
    for seed in (1, 2, 3):  # rough ground recompiles the model at every reset
        assert w.total_mass == pytest.approx(1.2 * total0, rel=1e-12)
        ratio = w.model.body_mass[b] / m0
        np.testing.assert_allclose(w.model.body_inertia[b], ratio * i0, rtol=1e-12)
        assert w.model.body_subtreemass[b] == pytest.approx(1.2 * total0)
        w.reset(seed=seed)
    w.set_payload(0.5)  # replaces, from the nominal trunk
    assert w.total_mass == pytest.approx(1.5 * total0, rel=1e-12)
    assert builtin_robot.mass == pytest.approx(total0)  # the robot model is untouched
    assert builtin_robot.kinematics.centroidal(builtin_robot.stand_pose)[0] == pytest.approx(total0)


def test_ground_friction_hook_is_restored_by_reset(builtin_robot):
    w = World(robot=builtin_robot, terrain="flat", seed=0)
    g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "optistate_terrain")
    mu = float(w.model.geom_friction[g, 0])
    w.set_ground_friction(0.1)
    w.set_trunk_force(np.array([10.0, 0.0, 0.0]))
    assert w.model.geom_friction[g, 0] == 0.1 and w.data.xfrc_applied.any()
    w.reset(seed=0)  # the same terrain: the model is kept, its friction restored
    assert w.model.geom_friction[g, 0] == mu and not w.data.xfrc_applied.any()


def test_slip_window_sets_and_restores_friction(builtin_robot):
    w = World(robot=builtin_robot, terrain="flat", seed=0)
    g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "optistate_terrain")
    mu = float(w.model.geom_friction[g, 0])
    run = DisturbanceRun(Disturbances(slip_at=(0.02, 0.03), slip_friction=0.1), Faults(), w, DT)
    seen = []
    for k in range(12):
        run.before_tick(k * DT)
        seen.append(float(w.model.geom_friction[g, 0]))
    assert seen == [mu] * 4 + [0.1] * 6 + [mu] * 2


def _reading(t: float, rng: np.random.Generator) -> SensorReading:
    gravity = np.array([0.0, 0.0, 9.81])
    imu = IMUReading(t, np.array([1.0, 0, 0, 0]), np.zeros(3), rng.normal(size=3),
                     rng.normal(size=3) + gravity)  # fmt: skip
    return SensorReading(t, imu, rng.normal(size=12), rng.normal(size=12))


def test_faults_change_readings_only_inside_their_windows():
    f = Faults(imu_bias_at=0.1, imu_bias=(1.0, 2.0, 3.0), gyro_bias=(0.1, 0.0, -0.1),
               encoder_dead_at=0.2, encoder_dead_joint=4, encoder_dead_seconds=0.05,
               nan_at=0.3, nan_seconds=0.02)  # fmt: skip
    run = DisturbanceRun(Disturbances(), f, World(seed=0), DT)
    rng = np.random.default_rng(0)
    held = prev_q4 = None
    for k in range(80):
        t = k * DT
        raw = _reading(t, rng)
        out = run.reading(raw)
        bias = t >= 0.1 - 1e-9
        nan = 0.3 - 1e-9 <= t < 0.32 - 1e-9
        dead = 0.2 - 1e-9 <= t < 0.25 - 1e-9
        if nan:
            assert np.isnan(out.q).all() and np.isnan(out.dq).all()
            assert np.isnan(out.imu.accel_b).all() and np.isnan(out.imu.quat_wxyz).all()
            assert out.imu.time == t
            continue
        d_accel, d_gyro = out.imu.accel_b - raw.imu.accel_b, out.imu.gyro_b - raw.imu.gyro_b
        np.testing.assert_allclose(d_accel, [1, 2, 3] if bias else 0, atol=1e-12)
        np.testing.assert_allclose(d_gyro, [0.1, 0, -0.1] if bias else 0, atol=1e-12)
        if dead:
            held = prev_q4 if held is None else held  # the last reading before the fault
            assert out.q[4] == held and out.dq[4] == 0.0
            np.testing.assert_array_equal(np.delete(out.q, 4), np.delete(raw.q, 4))
        else:
            np.testing.assert_array_equal(out.q, raw.q)
            np.testing.assert_array_equal(out.dq, raw.dq)
        prev_q4 = float(raw.q[4])
        assert np.isnan(raw.q).sum() == 0  # the raw reading itself is never changed
    assert held is not None


@pytest.mark.parametrize(
    ("kind", "kwargs", "match"),
    [
        (Disturbances, {"push_speed": 2.0}, r"push_speed: expected a number in \[0.0, 1.0\] m/s"),
        (Disturbances, {"push_speed": -0.1}, r"push_speed.*\[0.0, 1.0\]"),
        (Disturbances, {"push_duration": 0.01}, r"push_duration.*\[0.02, 0.5\]"),
        (Disturbances, {"payload": 1.5}, r"payload.*\[0.0, 1.0\]"),
        (Disturbances, {"payload": True}, r"payload.*\[0.0, 1.0\]"),
        (Disturbances, {"slip_friction": 0.0}, r"slip_friction.*\[0.01, 1.0\]"),
        (Disturbances, {"slip_at": (1.0, -2.0)}, r"slip_at.*duration in \(0, 3600"),
        (Disturbances, {"slip_at": 3.0}, r"slip_at.*\(start, duration\)"),
        (Disturbances, {"push_every": (0.05, 1.0)}, r"push_every.*push_duration \(0.1\) <= lo"),
        (Disturbances, {"push_every": (3.0, 2.0)}, r"push_every.*lo <= hi <= 3600"),
        (Disturbances, {"pushes": ((1.0, 500.0, 0.0),)}, r"pushes.*\|J\| <= 200"),
        (Disturbances, {"pushes": ((1.0, 1.0, 0.0), (1.05, 1.0, 0.0))}, r"pushes.*apart"),
        (Disturbances, {"pushes": ((1.0, 1.0),)}, r"pushes: expected a sequence of \(t, Jx, Jy\)"),
        (Disturbances, {"pushes": ((1.0, 1, 0),), "push_every": (1, 2)}, r"pushes: expected \(\)"),
        (Faults, {"encoder_dead_joint": 12}, r"encoder_dead_joint: expected an int in \[0, 11\]"),
        (Faults, {"encoder_dead_joint": 1.0}, r"encoder_dead_joint.*int"),
        (Faults, {"nan_seconds": 0.0}, r"nan_seconds.*\[0.001, 10.0\] s"),
        (Faults, {"encoder_dead_seconds": 100}, r"encoder_dead_seconds.*\[0.001, 60.0\]"),
        (Faults, {"imu_bias": (1.0, 2.0)}, r"imu_bias: expected 3 numbers in \[-5.0, 5.0\] m/s²"),
        (Faults, {"gyro_bias": (0.0, 0.0, 2.0)}, r"gyro_bias.*\[-1.0, 1.0\] rad/s"),
        (Faults, {"nan_at": -1.0}, r"nan_at.*\[0.0, 3600.0\]"),
        (Faults, {"imu_bias_at": float("nan")}, r"imu_bias_at.*\[0.0, 3600.0\]"),
    ],
)
def test_out_of_range_values_are_refused_with_the_range(kind, kwargs, match):
    with pytest.raises(ValueError, match=match):
        kind(**kwargs)
    with pytest.raises(ValueError, match=match):
        kind.from_value(dict(kwargs))


@pytest.mark.parametrize("kind", [Disturbances, Faults])
def test_from_value(kind):
    assert kind.from_value(None) == kind()
    inst = kind()
    assert kind.from_value(inst) is inst
    with pytest.raises(ValueError, match=r"unknown key 'push_sped'; expected some of \[") as e:
        kind.from_value({"push_sped": 0.3})
    assert all(repr(f.name) in str(e.value) for f in dataclasses.fields(kind))
    with pytest.raises(ValueError, match="expected None, a dict of its fields"):
        kind.from_value("strong")


def test_settings_normalise_to_hashable_floats():
    d = Disturbances.from_value({"push_every": [2, 4], "slip_at": [5, 1]})
    assert d.push_every == (2.0, 4.0) and d.slip_at == (5.0, 1.0)
    assert Disturbances(pushes=[[1, 2, 3]]).pushes == ((1.0, 2.0, 3.0),)
    assert hash(d) == hash(Disturbances.from_value(d))
    assert Disturbances().timed is False and d.timed is True
    assert Faults().timed is False and Faults(nan_at=1.0).timed is True

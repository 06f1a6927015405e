"""Terrains that surround the robot: the height-field window follows it without changing the
ground, the same seed gives the same ground everywhere, and a robot off the ground is
"left the terrain", never a fall."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import optistate_env  # noqa: F401  (registers the envs)
from optistate_env.sim import DepthConfig, World, WorldConfig, terrain_config


def _ray_height(world: World, x: float, y: float) -> float:
    geomid = np.zeros(1, dtype=np.int32)
    top = 5.0
    down = np.array([0, 0, -1.0])
    body = world.index.base_body
    start = np.array([x, y, top])
    dist = mujoco.mj_ray(world.model, world.data, start, down, None, 1, body, geomid)
    assert dist >= 0
    return top - dist


def _teleport(world: World, x: float, y: float) -> None:
    a = world.index.free_qpos
    world.data.qpos[a : a + 2] = [x, y]
    world.data.qpos[a + 2] = world.terrain.height(x, y) + world.robot.stand_height + 0.01
    world._follow()
    mujoco.mj_forward(world.model, world.data)


@pytest.mark.parametrize("kind", ["rough", "incline"])
def test_window_samples_the_world_function_wherever_it_is(builtin_robot, kind):
    w = World(robot=builtin_robot, terrain=kind, seed=5)
    t = w.terrain
    first = t._heights.copy()
    ci, cj = t._centre_cell
    # move by an odd number of cells (a third of the window) in both directions and back: the
    # overlap is bit-identical
    ni, nj = first.shape
    t.recentre(w.model, ((ni // 3) | 1) * t._res[0], -((nj // 3) | 1) * t._res[1])
    moved = t._heights
    di, dj = t._centre_cell[0] - ci, t._centre_cell[1] - cj
    assert di > 0 and dj < 0
    if di >= 0 and dj <= 0:
        np.testing.assert_array_equal(first[di:, : nj + dj], moved[: ni - di, -dj:])
    t.recentre(w.model, 0.0, 0.0)
    np.testing.assert_array_equal(t._heights, first)


@pytest.mark.parametrize("kind", ["rough", "incline"])
def test_ground_is_there_far_from_the_start(builtin_robot, kind):
    w = World(robot=builtin_robot, terrain=kind, seed=2)
    c = w.terrain.config
    rng = np.random.default_rng(0)
    for x, y in [(63.7, -41.2), (-250.3, 12.9), (3.3, 801.0)]:
        _teleport(w, x, y)
        assert w.terrain.contains(x, y) and not w.left_terrain()
        (cx, cy), (rx, ry) = w.terrain.centre, w.terrain._res
        assert abs(cx - x) <= 0.5 * rx + 1e-9 and abs(cy - y) <= 0.5 * ry + 1e-9
        pts = np.array([x, y]) + rng.uniform(-3, 3, size=(40, 2))
        ray = np.array([_ray_height(w, px, py) for px, py in pts])
        ours = np.array([w.terrain.height(px, py) for px, py in pts])
        # the incline's creases lie on its grid lines: exact to the height field's float32
        tol = 0.1 * c.bump_height if kind == "rough" else 1e-5
        assert np.max(np.abs(ray - ours)) < tol
        if kind == "rough":
            assert np.ptp(ray) > 0.01  # bumps there too, not a flat fill


def test_same_seed_same_ground_everywhere(builtin_robot):
    a, b, c = (World(robot=builtin_robot, terrain="rough", seed=s) for s in (9, 9, 10))
    pts = [(120.4, -7.7), (0.9, 1.3), (-33.0, 58.2)]
    ha = [a.terrain.height(*p) for p in pts]
    assert ha == [b.terrain.height(*p) for p in pts]
    assert ha != [c.terrain.height(*p) for p in pts]
    _teleport(a, 120.0, -8.0)  # a moved window answers as the function does
    assert a.terrain.height(*pts[0]) == ha[0]


def test_incline_courses_repeat_along_x(builtin_robot):
    w = World(robot=builtin_robot, terrain="incline", seed=0)
    c = w.terrain.config
    period = 2 * c.ramp_start + 2 * c.ramp_length + c.plateau_length
    xs = np.linspace(-period, period, 97)
    h = np.array([w.terrain.height(x, 0.0) for x in xs])
    np.testing.assert_allclose(h, [w.terrain.height(x + 7 * period, 3.0) for x in xs], atol=1e-9)
    assert h.max() == pytest.approx(np.tan(np.radians(c.slope_deg)) * c.ramp_length)
    assert w.terrain.height(0.0, 0.0) == 0.0  # the spawn is on the flat between two courses


def test_moving_the_window_does_not_move_the_physics(builtin_robot):
    """The same trot, one run with the window moved under the robot every 50 ticks."""

    def run(move: bool) -> np.ndarray:
        env = gym.make("OptiState/ClosedLoop-v0", robot=builtin_robot, terrain="rough",
                       feedback="truth", episode_seconds=2.0)  # fmt: skip
        env.reset(seed=3)
        world = env.unwrapped.world
        out = []
        for k in range(300):
            _, _, term, trunc, info = env.step(np.zeros(12))
            if move and k % 50 == 25:
                x, y = info["true_state"][3:5]
                sign = 1 if (k // 50) % 2 else -1
                assert world.terrain.recentre(world.model, x + sign * 2.0, y - sign * 1.0)
            out.append(info["true_state"])
            assert not term
        env.close()
        return np.array(out)

    plain, moved = run(False), run(True)
    assert np.max(np.abs(plain - moved)) < 1e-8


def test_egl_depth_follows_the_window(builtin_robot):
    w = World(robot=builtin_robot, terrain="rough", seed=4,
              config=WorldConfig(depth=DepthConfig(backend="auto")))  # fmt: skip
    if w.camera.backend != "egl":
        pytest.skip("EGL not available here")
    w.render_depth(noisy=False)  # the renderer exists before the window moves
    _teleport(w, 41.3, -17.9)
    egl = w.render_depth(noisy=False, backend="egl")
    ray = w.render_depth(noisy=False, backend="raycast")
    both = (egl > 0) & (ray > 0)
    assert both.mean() > 0.95
    assert np.median(np.abs(egl[both] - ray[both])) < 1e-4


def test_a_window_too_small_for_the_robot_is_refused(builtin_robot):
    with pytest.raises(ValueError, match=r"terrain size 2.0 m cannot surround this robot.*"
                       r"expected size >= "):  # fmt: skip
        World(robot=builtin_robot, terrain=terrain_config("rough", size=2.0))
    with pytest.raises(ValueError, match="height field would have"):
        World(robot=builtin_robot, terrain=terrain_config("rough", size=100.0, resolution=0.01))


def test_left_the_terrain_is_not_a_fall(builtin_robot, monkeypatch):
    env = gym.make("OptiState/ClosedLoop-v0", robot=builtin_robot, terrain="rough",
                   feedback="truth", episode_seconds=2.0)  # fmt: skip
    env.reset(seed=0)
    world = env.unwrapped.world
    monkeypatch.setattr(world.terrain, "needs_recentre", lambda x, y: False)  # a stuck window
    a = world.index.free_qpos
    world.data.qpos[a] = 11.0  # past the window's 10 m half-extent
    _, _, term, trunc, info = env.step(np.zeros(12))
    assert info["left_terrain"] and not info["fell"]
    assert trunc and not term
    env.close()


@pytest.mark.parametrize("kind", ["rough", "incline"])
def test_robot_stands_on_the_ground_far_away(builtin_robot, kind):
    """Contacts (not only ray casts) find the moved window: the robot stands, 60 m out."""
    w = World(robot=builtin_robot, terrain=kind, seed=1)
    _teleport(w, -61.9, 47.3)
    q0 = builtin_robot.stand_pose
    kp, kd = np.full(12, 60.0), np.full(12, 2.0)
    for _ in range(500):
        w.step_motors(q0, np.zeros(12), kp, kd, np.zeros(12))
    r, _ = w.base_pose()
    clearance = r[2] - w.terrain.height(r[0], r[1])
    assert clearance > 0.7 * builtin_robot.stand_height
    assert not w.fallen()

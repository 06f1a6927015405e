"""Terrains: validation, seeded randomisation, and ground height against MuJoCo ray casts."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from optistate_env.sim import TERRAINS, TerrainConfig, World, terrain_config


def _ray_height(world: World, x: float, y: float) -> float:
    geomid = np.zeros(1, dtype=np.int32)
    top = 5.0
    # static geoms only (flg_static=1) and exclude the robot: cast from above onto the ground
    dist = mujoco.mj_ray(
        world.model,
        world.data,
        np.array([x, y, top]),
        np.array([0, 0, -1.0]),
        None,
        1,
        world.index.base_body,
        geomid,
    )
    assert dist >= 0
    return top - dist


def test_unknown_terrain_lists_valid_ones():
    with pytest.raises(ValueError, match=r"unknown terrain 'lava'.*flat.*slippery.*incline.*rough"):
        terrain_config("lava")
    with pytest.raises(ValueError, match="unknown terrain"):
        World(terrain="ice")


@pytest.mark.parametrize(
    ("kind", "param", "value"),
    [
        ("flat", "friction", -0.1),
        ("slippery", "friction", 5.0),
        ("incline", "slope_deg", 45.0),
        ("incline", "ramp_length", 0.0),
        ("rough", "bump_height", 0.5),
        ("rough", "softness", 0.0),
        ("rough", "resolution", float("nan")),
    ],
)
def test_out_of_range_parameters(kind, param, value):
    with pytest.raises(ValueError, match=f"terrain parameter {param}: expected a number in"):
        terrain_config(kind, **{param: value})


def test_unknown_parameter():
    with pytest.raises(ValueError, match="unknown terrain parameter"):
        terrain_config("flat", stickiness=1.0)


def test_friction_defaults():
    assert terrain_config("flat").friction == pytest.approx(0.8)
    assert terrain_config("slippery").friction == pytest.approx(0.2)
    w = World(terrain="slippery", seed=3)
    g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "optistate_terrain")
    assert 0.17 <= w.model.geom_friction[g, 0] <= 0.23


def test_randomised_only_from_the_seed():
    a, b, c = (World(terrain="rough", seed=s) for s in (7, 7, 8))
    ha = a.model.hfield_data.copy()
    np.testing.assert_array_equal(ha, b.model.hfield_data)
    assert not np.array_equal(ha, c.model.hfield_data)
    ia, ib, ic = (World(terrain="incline", seed=s).terrain.config.slope_deg for s in (7, 7, 8))
    assert ia == ib != ic
    assert 9.0 <= ia <= 11.0


def test_incline_height_matches_geometry():
    w = World(terrain="incline", seed=0)
    c = w.terrain.config
    xs = np.linspace(-0.5, c.ramp_start + 2 * c.ramp_length + c.plateau_length + 1.0, 60)
    for x in xs:
        assert _ray_height(w, x, 0.3) == pytest.approx(w.terrain.height(x, 0.3), abs=1e-6)
    top = w.terrain.height(c.ramp_start + c.ramp_length + 0.1, 0.0)
    assert top == pytest.approx(np.tan(np.radians(c.slope_deg)) * c.ramp_length)


def test_incline_grid_puts_every_crease_on_a_grid_line():
    from optistate_env.sim.terrain import incline_spacing

    assert incline_spacing(terrain_config("incline")) == 1.0  # creases at 1, 4, 6, 9 m
    assert incline_spacing(terrain_config("incline", ramp_start=1.25)) == 0.25
    # lengths with no common step as coarse as the resolution: the resolution, as before
    assert incline_spacing(terrain_config("incline", ramp_start=1.02)) == 0.04
    w = World(terrain="incline", seed=0)
    assert w.terrain._res == (1.0, 1.0)


def _held_drops(
    config: TerrainConfig, n: int = 100, speed: float = 2.5, push: float = 200.0, area=(4.05, 5.95)
):
    """Of ``n`` foot spheres (2 cm, 0.3 kg) driven into the ground at ``speed`` m/s under
    ``push`` N at random x in ``area`` (the incline's plateau by default), |y| < 2 m, sliding
    0.5 m/s in a random direction, the number still below 5 cm above the ground after being
    lifted with 30 N for 0.1 s."""
    from optistate_env.sim.terrain import Terrain

    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    terrain = Terrain(config.sample(np.random.default_rng(0)), np.random.default_rng(0))
    terrain.add_to(spec)
    body = spec.worldbody.add_body(name="foot", pos=[0.0, 0.0, 1.0])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0.0, 0.0], mass=0.3)
    m = spec.compile()
    terrain.bind(m)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    held = 0
    for _ in range(n):
        mujoco.mj_resetData(m, d)
        x, y, a = rng.uniform(*area), rng.uniform(-2.0, 2.0), rng.uniform(0, 2 * np.pi)
        d.qpos[:3] = [x, y, terrain.height(x, y) + 0.022]
        d.qvel[:3] = [0.5 * np.cos(a), 0.5 * np.sin(a), -speed]
        d.xfrc_applied[1, 2] = -push
        mujoco.mj_step(m, d, 60)
        d.xfrc_applied[1, 2] = 30.0
        mujoco.mj_step(m, d, 100)
        held += d.qpos[2] - terrain.height(d.qpos[0], d.qpos[1]) < 0.05
    return held


def test_incline_lets_a_fast_landing_foot_go():
    """A foot that lands fast sinks deeper than its radius; on a fine height field the walls
    between MuJoCo's collision prisms then hold it (a replayed incline fall, docs/world.md). The
    incline's grid is as coarse as its creases allow, so few landings meet a wall."""
    coarse = _held_drops(terrain_config("incline"))
    fine = _held_drops(terrain_config("incline", ramp_start=1.02))  # the 0.04 m grid
    assert coarse <= 3
    assert fine >= 15  # the check can fail: the fine grid holds a quarter of them


def test_rough_ground_lets_a_fast_landing_foot_go():
    """The same on rough ground, whose 4 cm grid puts a prism wall within a foot's radius
    everywhere: only a contact stiff enough that the foot's centre stays above the surface lets
    it go. Replayed, a pushed, filter-fed walk fell so at 0.02 s (docs/world.md)."""
    assert _held_drops(terrain_config("rough"), n=50, area=(1.0, 4.0)) == 0
    held = _held_drops(terrain_config("rough", softness=0.02), n=50, area=(1.0, 4.0))
    assert held >= 40  # the check can fail: at MuJoCo's default softness 48 of 50 are held


def test_rough_height_field_bumps_and_softness():
    w = World(terrain="rough", seed=1)
    c = w.terrain.config
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3, 3, size=(200, 2))
    ray = np.array([_ray_height(w, x, y) for x, y in pts])
    ours = np.array([w.terrain.height(x, y) for x, y in pts])
    # MuJoCo triangulates the grid where we interpolate bilinearly: agree to a small fraction
    assert np.max(np.abs(ray - ours)) < 0.1 * c.bump_height
    assert 0.02 < np.ptp(ray) <= c.bump_height + 1e-6  # bumps of a few cm
    g = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_GEOM, "optistate_terrain")
    assert w.model.geom_solref[g, 0] == pytest.approx(0.01)  # stiffer than MuJoCo's 0.02


def test_all_terrains_build(builtin_robot):
    for kind in TERRAINS:
        w = World(robot=builtin_robot, terrain=TerrainConfig(kind=kind), seed=0)
        assert w.model.ngeom > 0


def _tilted_force_share(monkeypatch, softness: float, seconds: float = 8.0) -> float:
    """Share of the feet's normal contact force, over a truth-fed trot on rough ground (seed 0,
    random commands), that comes through contact normals tilted more than 25° from the
    terrain's own surface normal (its slopes are a few degrees)."""
    import gymnasium as gym

    import optistate_env.sim.terrain as terrain_mod

    monkeypatch.setitem(terrain_mod._DEFAULTS["rough"], "softness", softness)
    env = gym.make("OptiState/ClosedLoop-v0", terrain="rough", episode_seconds=seconds,
                   command="random", feedback="truth")  # fmt: skip
    core = env.unwrapped
    _, info = env.reset(seed=0)
    w = core.world
    assert w.model.geom_solref[w.terrain._geom, 0] == pytest.approx(softness)
    feet = set(int(g) for g in w.index.foot_geoms)
    f6, tilted, total, h = np.zeros(6), 0.0, 0.0, 1e-3
    while True:
        _, _, term, trunc, info = env.step(np.asarray(info["true_state"], dtype=np.float32))
        d = w.data
        for i in range(d.ncon):
            c = d.contact[i]
            if int(c.geom1) not in feet and int(c.geom2) not in feet:
                continue
            x, y = c.pos[0], c.pos[1]
            z = w.terrain.height
            n = np.array([z(x - h, y) - z(x + h, y), z(x, y - h) - z(x, y + h), 2 * h])
            mujoco.mj_contactForce(w.model, d, i, f6)
            total += f6[0]
            if abs(c.frame[:3] @ n) / np.linalg.norm(n) < np.cos(np.radians(25.0)):
                tilted += f6[0]
        if term or trunc:
            break
    env.close()
    assert not info["fell"]
    return tilted / total


def test_rough_ground_holds_the_feet_through_its_surface_not_its_prism_walls(monkeypatch):
    """MuJoCo collides a height field as one triangular prism per grid triangle (4 cm cells
    here: each prism's inscribed circle is 1.2 cm in radius, a foot 2 cm). A foot sunk deep enough
    also meets the walls between prisms, whose normals are horizontal, and their friction holds
    it down: at the old softness (solref 0.03 s) a fifth of the feet's normal force came that
    way, and filter-fed walks fell with a swing foot stuck in the ground (docs/world.md). With
    the landing damping (issue 19): 23.9 % at 0.03, 8.4 % at 0.02, 0.4 % at 0.01 (the default)."""
    assert _tilted_force_share(monkeypatch, terrain_config("rough").softness) < 0.02
    assert _tilted_force_share(monkeypatch, 0.03) > 0.15  # the old terrain: the check can fail

"""The four terrains of the paper, parametrised, validated and randomised only from a seed.

=========  ========================================================================
flat       a plane, friction μ ≈ 0.8
slippery   a plane, μ ≈ 0.2
incline    courses repeating along x: flat, a ramp up (≈ 10°), a plateau, a ramp down, flat
rough      smooth random bumps (a few cm) of a height field, everywhere
=========  ========================================================================

Terrain geoms get a higher contact ``priority`` than the robot's, so the terrain's friction and
contact softness govern every foot contact whatever the robot's MJCF says.

A :class:`TerrainConfig` holds nominal parameters; :meth:`TerrainConfig.sample` draws the
parameters of one episode from a :class:`numpy.random.Generator` (spreads around the nominal values
given by the ``*_spread`` fields), so the same seed always builds the same ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import mujoco
import numpy as np
from scipy.ndimage import correlate1d

__all__ = ["TERRAINS", "Terrain", "TerrainConfig", "terrain_config", "terrain_list"]

TERRAINS: tuple[str, ...] = ("flat", "slippery", "incline", "rough")

TERRAIN_PRIORITY = 10  # above any robot geom's priority
TERRAIN_GEOM = "optistate_terrain"  # the name of the ground's geom (plane or height field)
TILE = 64  # rough terrain: cells per side of a tile of white noise drawn from one seed
MAX_CELLS = 4_000_000  # height-field window cells (memory, compile and render cost)
INCLINE_CELL_MAX = 1.0  # incline: the coarsest grid spacing along x, m (see incline_spacing)


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of one terrain kind (units SI, angles in degrees).

    Attributes:
        kind: one of :data:`TERRAINS`.
        friction: sliding friction coefficient μ of the ground, in (0, 3].
        friction_spread: μ is drawn uniformly in friction ± friction_spread.
        slope_deg: incline angle, in [1, 30] (incline only).
        slope_spread_deg: slope drawn in slope ± spread.
        ramp_start: x of the foot of the up ramp, m (the robot spawns at x = 0).
        ramp_length: horizontal length of each ramp, m, in [0.5, 20].
        plateau_length: horizontal length of the plateau between the ramps, m, in [0, 20].
        bump_height: peak-to-peak height of the rough terrain's bumps, m, in [0, 0.15].
        bump_scale: horizontal size (std of each Gaussian bump) of the bumps, m, in [0.03, 2].
        softness: contact time constant (MuJoCo solref), s, in [0.002, 0.2]; 0.02 is
            MuJoCo's default and every terrain's but rough ground's (0.01), larger is softer.
            On a height field a softer contact lets a foot sink into the walls between MuJoCo's
            collision prisms, which then hold it (docs/world.md: at 0.03, a fifth of the feet's
            normal force on rough ground came through those walls, and filter-fed walks fell 4
            times an hour; at 0.02 a foot landing at 2 m/s under 200 N was held every time).
        damping_ratio: contact damping ratio (solref), in (0, 5].
        size: half-extent of the height-field window that follows the robot, m (rough and
            incline), in [2, 100]; the window moves when the robot is size / 2 from its centre.
        resolution: height-field grid spacing, m, in [0.01, 0.5]: rough ground's; incline
            ground uses the coarsest spacing that puts every crease on a grid line
            (:func:`incline_spacing`) and this one only when there is none as coarse.
    """

    kind: str = "flat"
    friction: float = 0.8
    friction_spread: float = 0.05
    slope_deg: float = 10.0
    slope_spread_deg: float = 1.0
    ramp_start: float = 1.0
    ramp_length: float = 3.0
    plateau_length: float = 2.0
    bump_height: float = 0.04
    bump_scale: float = 0.15
    softness: float = 0.02
    damping_ratio: float = 1.0
    size: float = 10.0
    resolution: float = 0.04

    def __post_init__(self) -> None:
        if self.kind not in TERRAINS:
            raise ValueError(f"unknown terrain {self.kind!r}: expected one of {TERRAINS}")
        bounds = {
            "friction": (1e-3, 3.0),
            "friction_spread": (0.0, 1.0),
            "slope_deg": (1.0, 30.0),
            "slope_spread_deg": (0.0, 10.0),
            "ramp_start": (0.3, 50.0),
            "ramp_length": (0.5, 20.0),
            "plateau_length": (0.0, 20.0),
            "bump_height": (0.0, 0.15),
            "bump_scale": (0.03, 2.0),
            "softness": (0.002, 0.2),
            "damping_ratio": (1e-3, 5.0),
            "size": (2.0, 100.0),
            "resolution": (0.01, 0.5),
        }
        for f in fields(self):
            if f.name == "kind":
                continue
            v = getattr(self, f.name)
            lo, hi = bounds[f.name]
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(
                    f"terrain parameter {f.name}: expected a number in [{lo}, {hi}], got {v!r}"
                )
        if self.friction - self.friction_spread <= 0:
            raise ValueError(
                f"terrain friction: expected friction - friction_spread > 0, got "
                f"{self.friction} - {self.friction_spread}"
            )
        if self.slope_deg - self.slope_spread_deg < 0.5:
            raise ValueError("terrain slope: expected slope_deg - slope_spread_deg >= 0.5")

    def sample(self, rng: np.random.Generator) -> TerrainConfig:
        """The parameters of one episode, drawn around the nominal ones (spreads set to 0)."""
        mu = self.friction + rng.uniform(-1.0, 1.0) * self.friction_spread
        slope = self.slope_deg + rng.uniform(-1.0, 1.0) * self.slope_spread_deg
        return replace(
            self,
            friction=float(mu),
            slope_deg=float(slope),
            friction_spread=0.0,
            slope_spread_deg=0.0,
        )


_DEFAULTS: dict[str, dict[str, float]] = {
    "flat": {"friction": 0.8},
    "slippery": {"friction": 0.2, "friction_spread": 0.03},
    "incline": {"friction": 0.8},
    # softness 0.01, stiffer than MuJoCo's default 0.02: a foot landing fast sank deeper than
    # its radius and the height field's prism walls held it (at 0.03 a fifth of the feet's
    # force came through them; at 0.02 a pushed, filter-fed walk fell so; docs/world.md, issue 19)
    "rough": {"friction": 0.8, "softness": 0.01},
}


def terrain_config(kind: str, **overrides: float) -> TerrainConfig:
    """The default :class:`TerrainConfig` of a terrain kind, with keyword overrides.

    Raises:
        ValueError: unknown kind, unknown parameter name or out-of-range value.
    """
    if kind not in TERRAINS:
        raise ValueError(f"unknown terrain {kind!r}: expected one of {TERRAINS}")
    names = {f.name for f in fields(TerrainConfig)} - {"kind"}
    bad = set(overrides) - names
    if bad:
        raise ValueError(f"unknown terrain parameter(s) {sorted(bad)}: expected {sorted(names)}")
    return TerrainConfig(kind=kind, **{**_DEFAULTS[kind], **overrides})


def incline_spacing(config: TerrainConfig) -> float:
    """Grid spacing along x of an incline's height field, m: the coarsest ``INCLINE_CELL_MAX / k``
    (k = 1, 2, ...) of which ``ramp_start``, ``ramp_length`` and ``plateau_length`` are whole
    multiples, so that every crease lies on a grid line and the piecewise-planar ground is exact;
    ``config.resolution`` if no such spacing is at least that fine.

    Why coarse: MuJoCo collides with a height field as a union of prisms, one per triangle of
    the grid. A foot sphere that lands fast enough to sink deeper than its radius (its centre
    below the surface) is pushed sideways by the walls of the neighbouring prisms and held there;
    on a 0.04 m grid every point is within a foot's radius of such a wall. A replayed incline
    fall (docs/world.md) was a front foot whose centre sank 5–11 mm under the plateau, held by
    two walls at ±500 N through its next swing.
    """
    lengths = (config.ramp_start, config.ramp_length, config.plateau_length)
    k = 1
    while INCLINE_CELL_MAX / k >= config.resolution - 1e-12:
        d = INCLINE_CELL_MAX / k
        if all(abs(v / d - round(v / d)) < 1e-9 for v in lengths):
            return d
        k += 1
    return config.resolution


class Terrain:
    """One built terrain: adds its geoms to an MjSpec and answers ground-height queries.

    The ground surrounds the robot however far it walks. Flat and slippery ground is a plane.
    Rough and incline ground is defined over the whole plane as a function of world position
    (:meth:`height`), and MuJoCo holds a window of it: a height field of half-extent ``size``
    that :meth:`recentre` moves under the robot by whole grid cells whenever the robot is more
    than ``size / 2`` from the window's centre. The window's samples are those of the world
    function at the same world cells wherever the window is, so the surface under the feet does
    not change when it moves (a test compares a run with and without re-centring).

    - rough: white noise on the world grid, drawn per tile of :data:`TILE` cells from
      ``(terrain seed, tile index)``, smoothed by a Gaussian of width ``bump_scale``, scaled to
      ``bump_height`` peak to peak (a soft ``tanh`` limit keeps it inside), and levelled within
      0.4 m of the spawn point. The terrain seed is drawn from the episode's generator, so the
      same seed gives the same ground everywhere.
    - incline: courses repeating along x every ``2·ramp_start + 2·ramp_length +
      plateau_length``: flat, a ramp up, a plateau, a ramp down, flat; constant along y. The
      robot spawns on the flat between two courses.

    Args:
        config: the episode's parameters (already sampled: spreads are ignored here).
        rng: generator for the random parts (rough terrain: one seed).
    """

    def __init__(self, config: TerrainConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.follows = config.kind in ("rough", "incline")
        self._seed = int(rng.integers(2**63)) if config.kind == "rough" else 0
        c = config
        # grid spacing along x and y: the incline is constant along y, so a coarse y grid is
        # exact, and planar between its creases, so a grid with the creases on its lines is
        self._res = (c.resolution, c.resolution) if c.kind == "rough" else (incline_spacing(c), 1.0)
        self._half = tuple(max(1, round(c.size / r)) for r in self._res)  # cells from centre
        cells = [2 * h + 1 for h in self._half]
        if cells[0] * cells[1] > MAX_CELLS:
            raise ValueError(
                f"terrain size {c.size} m at resolution {c.resolution} m: the height field "
                f"would have {cells[0]} x {cells[1]} cells; expected at most {MAX_CELLS} "
                "(a smaller size or a coarser resolution)"
            )
        if c.kind == "rough":
            sigma = c.bump_scale / c.resolution
            r = math.ceil(4.0 * sigma)
            w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
            self._kernel = w / w.sum()
            self._noise_std = float(np.sum(self._kernel**2))  # std of the 2-D smoothed noise
        self._lo, self._span = self._range()
        self._centre_cell = (0, 0)
        self._heights = self._window_heights() if self.follows else None
        self._geom = -1
        self._hfield = -1

    # -- the world function ---------------------------------------------------------------------
    def _range(self) -> tuple[float, float]:
        """Lowest height and height span the window can hold (fixed, so moving it is exact)."""
        c = self.config
        if c.kind == "rough":
            return -0.5 * c.bump_height, max(c.bump_height, 1e-6)
        if c.kind == "incline":
            return 0.0, math.tan(math.radians(c.slope_deg)) * c.ramp_length + 1e-6
        return 0.0, 1e-6

    def _incline(self, x: np.ndarray) -> np.ndarray:
        c = self.config
        slope = math.tan(math.radians(c.slope_deg))
        x0, L, P = c.ramp_start, c.ramp_length, c.plateau_length
        period = 2 * x0 + 2 * L + P
        u = np.mod(x - x0, period)  # distance past the foot of the latest up ramp
        top = slope * L
        return np.where(
            u <= L,
            slope * u,
            np.where(u <= L + P, top, np.where(u <= 2 * L + P, top - slope * (u - L - P), 0.0)),
        )

    def _noise(self, i0: int, j0: int, ni: int, nj: int) -> np.ndarray:
        """Unit white noise of world cells [i0, i0 + ni) × [j0, j0 + nj), drawn per tile."""
        out = np.empty((ni, nj))
        for ti in range(i0 // TILE, (i0 + ni - 1) // TILE + 1):
            for tj in range(j0 // TILE, (j0 + nj - 1) // TILE + 1):
                seq = np.random.SeedSequence([self._seed, ti + 2**31, tj + 2**31])
                tile = np.random.default_rng(seq).standard_normal((TILE, TILE))
                a0, b0 = max(i0, ti * TILE), max(j0, tj * TILE)
                a1, b1 = min(i0 + ni, (ti + 1) * TILE), min(j0 + nj, (tj + 1) * TILE)
                out[a0 - i0 : a1 - i0, b0 - j0 : b1 - j0] = tile[
                    a0 - ti * TILE : a1 - ti * TILE, b0 - tj * TILE : b1 - tj * TILE
                ]
        return out

    def _cells(self, i0: int, j0: int, ni: int, nj: int) -> np.ndarray:
        """Heights (ni, nj) of world grid cells ``x = i·res_x``, ``y = j·res_y``, from i0, j0."""
        c = self.config
        rx, ry = self._res
        xs = (i0 + np.arange(ni)) * rx
        if c.kind == "incline":
            return np.repeat(self._incline(xs)[:, None], nj, axis=1)
        if c.kind != "rough":
            return np.zeros((ni, nj))
        r = len(self._kernel) // 2
        noise = self._noise(i0 - r, j0 - r, ni + 2 * r, nj + 2 * r)
        f = correlate1d(correlate1d(noise, self._kernel, axis=0), self._kernel, axis=1)
        f = f[r : r + ni, r : r + nj] / self._noise_std
        # ±3.5 std of the smoothed noise spans bump_height (the peak to peak of a 20 m patch);
        # tanh keeps every height inside the window's fixed range
        h = 0.5 * c.bump_height * np.tanh(f / 3.5)
        ys = (j0 + np.arange(nj)) * ry
        rad = np.hypot(xs[:, None], ys[None, :])
        return h * np.clip((rad - 0.4) / 0.4, 0.0, 1.0)  # level at the spawn point

    def _window_heights(self) -> np.ndarray:
        (ci, cj), (hi, hj) = self._centre_cell, self._half
        return self._cells(ci - hi, cj - hj, 2 * hi + 1, 2 * hj + 1)

    @property
    def centre(self) -> tuple[float, float]:
        """World (x, y) of the height-field window's centre, m (0, 0 for planes)."""
        return self._centre_cell[0] * self._res[0], self._centre_cell[1] * self._res[1]

    def contains(self, x: float, y: float) -> bool:
        """Whether the ground MuJoCo simulates reaches (x, y): always for a plane; for a height
        field, inside its window (which :meth:`recentre` keeps under the robot)."""
        if not self.follows:
            return True
        cx, cy = self.centre
        return (
            abs(x - cx) <= self._half[0] * self._res[0]
            and abs(y - cy) <= self._half[1] * self._res[1]
        )

    def height(self, x: float, y: float) -> float:
        """Ground height at world (x, y), m (bilinear on the height-field grid for rough)."""
        c = self.config
        if c.kind == "incline":
            return float(self._incline(np.array(x)))
        if c.kind != "rough":
            return 0.0
        assert self._heights is not None
        rx, ry = self._res
        fx, fy = x / rx, y / ry
        i, j = math.floor(fx), math.floor(fy)
        tx, ty = fx - i, fy - j
        (ci, cj), (hi, hj) = self._centre_cell, self._half
        a, b = i - (ci - hi), j - (cj - hj)
        if 0 <= a < 2 * hi and 0 <= b < 2 * hj:
            h = self._heights[a : a + 2, b : b + 2]
        else:  # off the window: the same world function, computed for this cell
            h = self._cells(i, j, 2, 2)
        return float(
            (1 - tx) * (1 - ty) * h[0, 0]
            + tx * (1 - ty) * h[1, 0]
            + (1 - tx) * ty * h[0, 1]
            + tx * ty * h[1, 1]
        )

    # -- following the robot --------------------------------------------------------------------
    def needs_recentre(self, x: float, y: float) -> bool:
        """Whether (x, y) is more than ``size / 2`` from the window's centre (height fields)."""
        if not self.follows:
            return False
        cx, cy = self.centre
        lim = 0.5 * self.config.size
        return abs(x - cx) > lim or abs(y - cy) > lim

    def recentre(self, model: mujoco.MjModel, x: float, y: float) -> bool:
        """Move the height-field window of ``model`` (built by :meth:`add_to`) to the grid cell
        nearest (x, y), refilling it from the world function. Returns whether it moved (then a
        renderer must re-upload the height field)."""
        if not self.follows:
            return False
        cell = (round(x / self._res[0]), round(y / self._res[1]))
        if cell == self._centre_cell:
            return False
        self._centre_cell = cell
        self._heights = self._window_heights()
        self._write(model)
        return True

    def bind(self, model: mujoco.MjModel) -> None:
        """Write the window into the compiled ``model``: MuJoCo rescales a height field's data to
        [0, 1] when it compiles, while the window keeps one fixed range wherever it is."""
        if self.follows:
            self._geom = self._hfield = -1
            self._write(model)
            # a geom compiled at its body's frame (pos 0, no rotation) has its pose copied from
            # the body and its own pos ignored: this one moves
            model.geom_sameframe[self._geom] = 0
            # MuJoCo culls ray casts and contacts with the world body's bounding volumes, compiled
            # around where its geoms were: widen them to cover the plane horizontally (keeping
            # their heights, so the trunk and thighs are still culled against the ground)
            b = int(model.geom_bodyid[self._geom])
            a, n = int(model.body_bvhadr[b]), int(model.body_bvhnum[b])
            if a >= 0:
                nodes = model.bvh_aabb[a : a + n]
                nodes[:, 0:2] = 0.0
                nodes[:, 3:5] = 1e6

    def _write(self, model: mujoco.MjModel) -> None:
        assert self._heights is not None
        if self._geom < 0:
            self._geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TERRAIN_GEOM)
            self._hfield = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "optistate_heights")
        adr = int(model.hfield_adr[self._hfield])
        n = self._heights.size
        model.hfield_data[adr : adr + n] = self._normalised()
        cx, cy = self.centre
        model.geom_pos[self._geom] = [cx, cy, self._lo]

    def _normalised(self) -> np.ndarray:
        """The window as MuJoCo stores it: rows along y (data[iy, ix]), in [0, 1] of the span."""
        assert self._heights is not None
        data = (self._heights - self._lo) / self._span
        return np.clip(data, 0.0, 1.0).T.astype(np.float32).ravel()

    # -- MJCF -----------------------------------------------------------------------------------
    def add_to(self, spec: mujoco.MjSpec) -> None:
        """Add this terrain's geoms (and height field) to ``spec``'s world body."""
        c = self.config
        world = spec.worldbody
        common = {
            "friction": [c.friction, 0.005, 0.0001],
            "priority": TERRAIN_PRIORITY,
            "solref": [c.softness, c.damping_ratio],
            "condim": 3,
        }
        spec.add_texture(
            name="optistate_grid",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            width=256,
            height=256,
            rgb1=[0.35, 0.4, 0.45],
            rgb2=[0.25, 0.3, 0.35],
        )
        spec.add_material(
            name="optistate_ground",
            textures=["", "optistate_grid"],
            texrepeat=[8, 8],
            texuniform=True,
        )
        if self.follows:
            (hi, hj), (rx, ry) = self._half, self._res
            spec.add_hfield(
                name="optistate_heights",
                size=[hi * rx, hj * ry, self._span, 0.1],
                nrow=2 * hj + 1,
                ncol=2 * hi + 1,
                userdata=self._normalised().tolist(),
            )
            cx, cy = self.centre
            world.add_geom(
                name=TERRAIN_GEOM,
                type=mujoco.mjtGeom.mjGEOM_HFIELD,
                hfieldname="optistate_heights",
                pos=[cx, cy, self._lo],
                material="optistate_ground",
                **common,
            )
            return
        world.add_geom(
            name=TERRAIN_GEOM,
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.0, 0.0, 0.05],
            material="optistate_ground",
            **common,
        )


def terrain_list(value: str | list[str] | tuple[str, ...]) -> list[str]:
    """``"all"``, ``"flat,rough"`` or a list of names -> the terrain names, checked.

    Raises:
        ValueError: an unknown name; the message lists the valid ones.
    """
    if isinstance(value, str):
        names = list(TERRAINS) if value == "all" else [t for t in value.split(",") if t]
    else:
        names = [str(t) for t in value]
    bad = [t for t in names if t not in TERRAINS]
    if bad or not names:
        raise ValueError(f"unknown terrain(s) {bad}: expected some of {list(TERRAINS)} or 'all'")
    return names

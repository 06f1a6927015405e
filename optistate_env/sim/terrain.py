"""The four terrains of the paper, parametrised, validated and randomised only from a seed.

=========  ========================================================================
flat       a plane, friction μ ≈ 0.8
slippery   a plane, μ ≈ 0.2
incline    flat start, a ramp up (≈ 10°), a plateau, a ramp down, flat again (along +x)
rough      a height field of smooth random bumps (a few cm) with soft, compliant contact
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

__all__ = ["TERRAINS", "Terrain", "TerrainConfig", "terrain_config", "terrain_list"]

TERRAINS: tuple[str, ...] = ("flat", "slippery", "incline", "rough")

TERRAIN_PRIORITY = 10  # above any robot geom's priority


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
            MuJoCo's stiff default, larger is softer (rough terrain default 0.03).
        damping_ratio: contact damping ratio (solref), in (0, 5].
        size: half-extent of the terrain patch, m (rough and incline), in [2, 100].
        resolution: height-field grid spacing, m (rough), in [0.01, 0.5].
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
    "rough": {"friction": 0.8, "softness": 0.03},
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


class Terrain:
    """One built terrain: adds its geoms to an MjSpec and answers ground-height queries.

    Args:
        config: the episode's parameters (already sampled: spreads are ignored here).
        rng: generator for the random parts (rough terrain bumps).
    """

    def __init__(self, config: TerrainConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._heights: np.ndarray | None = None
        if config.kind == "rough":
            self._heights = self._make_bumps(rng)

    # -- geometry -----------------------------------------------------------------------------
    def _make_bumps(self, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        n = round(2 * c.size / c.resolution) + 1
        xs = np.linspace(-c.size, c.size, n)
        # Smooth random field: white noise low-passed with a Gaussian of width bump_scale (FFT).
        noise = rng.standard_normal((n, n))
        k = np.fft.fftfreq(n, d=c.resolution)
        kx, ky = np.meshgrid(k, k, indexing="ij")
        filt = np.exp(-2.0 * (np.pi * c.bump_scale) ** 2 * (kx**2 + ky**2))
        field = np.real(np.fft.ifft2(np.fft.fft2(noise) * filt))
        field -= field.min()
        peak = field.max()
        field = field / peak if peak > 0 else field
        # Flatten the ground under the spawn point (0, 0) smoothly, so every episode starts level.
        r = np.hypot(*np.meshgrid(xs, xs, indexing="ij"))
        w = np.clip((r - 0.4) / 0.4, 0.0, 1.0)
        heights = c.bump_height * (field - 0.5) * w  # zero-mean-ish, level at the spawn
        return heights  # (n, n) indexed [ix, iy]

    def height(self, x: float, y: float) -> float:
        """Ground height at world (x, y), m (bilinear on the height-field grid for rough)."""
        c = self.config
        if c.kind == "incline":
            slope = math.tan(math.radians(c.slope_deg))
            x0, L, P = c.ramp_start, c.ramp_length, c.plateau_length
            top = slope * L
            if x <= x0:
                return 0.0
            if x <= x0 + L:
                return slope * (x - x0)
            if x <= x0 + L + P:
                return top
            if x <= x0 + 2 * L + P:
                return top - slope * (x - x0 - L - P)
            return 0.0
        if c.kind == "rough":
            assert self._heights is not None
            n = self._heights.shape[0]
            fx = (x + c.size) / c.resolution
            fy = (y + c.size) / c.resolution
            ix, iy = int(np.clip(np.floor(fx), 0, n - 2)), int(np.clip(np.floor(fy), 0, n - 2))
            tx, ty = float(np.clip(fx - ix, 0, 1)), float(np.clip(fy - iy, 0, 1))
            h = self._heights
            return float(
                (1 - tx) * (1 - ty) * h[ix, iy]
                + tx * (1 - ty) * h[ix + 1, iy]
                + (1 - tx) * ty * h[ix, iy + 1]
                + tx * ty * h[ix + 1, iy + 1]
            )
        return 0.0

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
        if c.kind == "rough":
            assert self._heights is not None
            h = self._heights
            lo, hi = float(h.min()), float(h.max())
            span = max(hi - lo, 1e-6)
            n = h.shape[0]
            # MuJoCo height fields are row-major with rows along y: data[iy, ix].
            data = ((h - lo) / span).T.astype(np.float32).ravel()
            spec.add_hfield(
                name="optistate_rough",
                size=[c.size, c.size, span, 0.1],
                nrow=n,
                ncol=n,
                userdata=data.tolist(),
            )
            world.add_geom(
                name="optistate_terrain",
                type=mujoco.mjtGeom.mjGEOM_HFIELD,
                hfieldname="optistate_rough",
                pos=[0.0, 0.0, lo],
                material="optistate_ground",
                **common,
            )
            return
        world.add_geom(
            name="optistate_terrain",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.0, 0.0, 0.05],
            material="optistate_ground",
            **common,
        )
        if c.kind == "incline":
            self._add_ramps(world, common)

    def _add_ramps(self, world: mujoco.MjsBody, common: dict) -> None:
        c = self.config
        a = math.radians(c.slope_deg)
        x0, L, P = c.ramp_start, c.ramp_length, c.plateau_length
        top = math.tan(a) * L
        half_w = c.size / 2
        t = 0.05  # half-thickness of the ramp slabs
        slab = L / math.cos(a) / 2
        # Up ramp: top surface from (x0, 0) to (x0 + L, top).
        for sign, xa in ((+1, x0), (-1, x0 + 2 * L + P)):
            mid = np.array([xa + sign * L / 2, 0.0, top / 2])
            normal = np.array([-sign * math.sin(a), 0.0, math.cos(a)])
            pos = mid - t * normal
            q = [math.cos(-sign * a / 2), 0.0, math.sin(-sign * a / 2), 0.0]
            world.add_geom(
                name=f"optistate_ramp_{'up' if sign > 0 else 'down'}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[slab, half_w, t],
                pos=pos,
                quat=q,
                material="optistate_ground",
                **common,
            )
        if P > 0:
            world.add_geom(
                name="optistate_plateau",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[P / 2, half_w, top / 2],
                pos=[x0 + L + P / 2, 0.0, top / 2],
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

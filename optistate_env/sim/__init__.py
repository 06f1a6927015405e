"""The simulated world: MuJoCo physics, terrains, sensors and ground truth.

The reading types are re-exported from :mod:`optistate_env.conventions`, where they live.
"""

from optistate_env.conventions import IMUReading, SensorReading
from optistate_env.sim.depth import DEPTH_BACKENDS, DepthCamera, DepthConfig
from optistate_env.sim.disturbances import DisturbanceRun, Disturbances, Faults, Push
from optistate_env.sim.sensors import IMU, EncoderConfig, Encoders, IMUConfig
from optistate_env.sim.terrain import TERRAINS, Terrain, TerrainConfig, terrain_config
from optistate_env.sim.world import World, WorldConfig

__all__ = [
    "DEPTH_BACKENDS",
    "IMU",
    "TERRAINS",
    "DepthCamera",
    "DepthConfig",
    "DisturbanceRun",
    "Disturbances",
    "EncoderConfig",
    "Encoders",
    "Faults",
    "IMUConfig",
    "IMUReading",
    "Push",
    "SensorReading",
    "Terrain",
    "TerrainConfig",
    "World",
    "WorldConfig",
    "terrain_config",
]

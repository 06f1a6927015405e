"""The simulated world: MuJoCo physics, terrains, sensors and ground truth."""

from optistate_env.sim.depth import DEPTH_BACKENDS, DepthCamera, DepthConfig
from optistate_env.sim.sensors import IMU, EncoderConfig, Encoders, IMUConfig, IMUReading
from optistate_env.sim.terrain import TERRAINS, Terrain, TerrainConfig, terrain_config
from optistate_env.sim.world import SensorReading, World, WorldConfig

__all__ = [
    "DEPTH_BACKENDS",
    "IMU",
    "TERRAINS",
    "DepthCamera",
    "DepthConfig",
    "EncoderConfig",
    "Encoders",
    "IMUConfig",
    "IMUReading",
    "SensorReading",
    "Terrain",
    "TerrainConfig",
    "World",
    "WorldConfig",
    "terrain_config",
]
